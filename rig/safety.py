"""Always-on safety: every check returns a one-line trip reason or None.

The supervisor is pure (no I/O): the loop calls it each cycle and, on a trip,
puts the valves safe itself. Keeping it pure makes every limit testable alone.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from controllers.types import Reference, State, Trajectory


@dataclass(frozen=True, slots=True)
class SafetyLimits:
    soft_limits_m: tuple[float, float]
    braking_mps2: float
    following_error_m: float
    stale_cycles: int
    pressure_range_pa: tuple[float, float]
    max_spool_m: float
    # A piston resting on a limit that is also the cylinder's end must not trip on one count of noise.
    limit_tolerance_m: float = 2.0e-4
    # Where the piston's end stops are (+-plant.stroke_m/2); unknown before the encoder's zero is.
    cylinder_ends_m: tuple[float, float] = (-math.inf, math.inf)


class SafetySupervisor:
    def __init__(self, limits: SafetyLimits, refusal_hint: Callable[[], str] | None = None) -> None:
        """refusal_hint: what would fit, appended to a refused trajectory's reason (the config knows its keys)."""
        self.limits = limits
        self.refusal_hint = refusal_hint
        self._stale_position = 0
        self._stale_pressure = 0
        self._returning_from: float | None = None   # armed outside the soft limits: where it started
        self._seen_position = False

    def reset(self) -> None:
        self._stale_position = 0
        self._stale_pressure = 0
        self._returning_from = None
        self._seen_position = False

    def refuse_trajectory(self, trajectory: Trajectory, samples: int = 2001) -> str | None:
        """Check the whole reference against the soft limits before the valve moves."""
        lo, hi = self.limits.soft_limits_m
        duration = trajectory.duration_s
        for i in range(samples):
            theta = trajectory.sample(duration * i / (samples - 1)).theta1
            if theta < lo or theta > hi:
                reason = (
                    f"trajectory reaches {theta:+.4f} m at t = {duration * i / (samples - 1):.3f} s, "
                    f"outside safety.soft_limits_m [{lo:g}, {hi:g}]"
                )
                hint = self.refusal_hint() if self.refusal_hint is not None else ""
                return f"{reason}; {hint}" if hint else reason
        return None

    def check(
        self, state: State, reference: Reference, fresh_position: bool, fresh_pressure: bool,
        pressures_measured: bool, measured_position_m: float = math.nan,
    ) -> str | None:
        """measured_position_m: this cycle's encoder reading (nan: none, or no encoder)."""
        return (
            self._check_staleness(fresh_position, fresh_pressure, pressures_measured)
            or self._check_position(state, measured_position_m)
            or self._check_following(state, reference)
            or (self._check_pressure(state) if pressures_measured else None)
        )

    def clamp(self, spool_m: tuple[float, ...]) -> tuple[float, ...]:
        limit = self.limits.max_spool_m
        return tuple([min(limit, max(-limit, u)) if u == u else 0.0 for u in spool_m])  # a list: no generator

    def _check_staleness(self, fresh_position: bool, fresh_pressure: bool, pressures_measured: bool) -> str | None:
        self._stale_position = 0 if fresh_position else self._stale_position + 1
        self._stale_pressure = 0 if fresh_pressure or not pressures_measured else self._stale_pressure + 1
        n = self.limits.stale_cycles
        if self._stale_position >= n:
            return f"sensor stale: no fresh encoder frame for {self._stale_position} cycles"
        if self._stale_pressure >= n:
            return f"sensor stale: no fresh pressure frame for {self._stale_pressure} cycles"
        return None

    def _check_position(self, state: State, measured_position_m: float) -> str | None:
        lo, hi = self.limits.soft_limits_m
        tol = self.limits.limit_tolerance_m
        x, v = self._position(state.x1, measured_position_m), state.x2
        if math.isnan(x):
            return None
        stop_at = x + v * abs(v) / (2.0 * self.limits.braking_mps2) if not math.isnan(v) else x
        if not self._seen_position:
            # Resting on an end stop beyond a soft limit (commissioning leaves a margin to the stops) is
            # where a rig often starts: the approach may bring it back in, but never move it further out.
            self._seen_position = True
            if x < lo - tol or x > hi + tol:
                self._returning_from = x
        if self._returning_from is not None:
            if lo - tol <= x <= hi + tol:
                self._returning_from = None          # back inside: the ordinary rule from here on
            else:
                start = self._returning_from
                if (stop_at < start - tol) if start < lo else (stop_at > start + tol):
                    return (f"soft limit: started outside [{lo:g}, {hi:g}] at {start:+.4f} m and would stop further "
                            f"out, at {stop_at:+.4f} m ({x:+.4f} m at {v:+.3f} m/s)")
                return None
        if stop_at < lo - tol or stop_at > hi + tol:
            return (
                f"soft limit: position {x:+.4f} m at {v:+.3f} m/s would stop at {_metres(stop_at)} m, "
                f"outside [{lo:g}, {hi:g}]"
            )
        return None

    def _position(self, estimate_m: float, measured_m: float) -> float:
        """Where the piston is: the encoder's reading when this cycle has one, else the estimate held
        inside the cylinder. The estimate coasts on for a few ms past a piston stopped dead by its end
        stop (the observer's lag, the carry-forward of a late reading), which passed a soft limit set
        on the cylinder's end; a real reading beyond it is never held in."""
        if not math.isnan(measured_m):
            return measured_m
        if math.isnan(estimate_m):
            return math.nan
        lo, hi = self.limits.cylinder_ends_m
        return min(hi, max(lo, estimate_m))

    def _check_following(self, state: State, reference: Reference) -> str | None:
        error = state.x1 - reference.theta1
        if abs(error) > self.limits.following_error_m:
            return (
                f"following error {error * 1e3:+.1f} mm exceeds safety.following_error_m "
                f"= {self.limits.following_error_m * 1e3:g} mm"
            )
        return None

    def _check_pressure(self, state: State) -> str | None:
        lo, hi = self.limits.pressure_range_pa
        for name, p in (("A", state.x3), ("B", state.x4)):
            if math.isnan(p) or p < lo or p > hi:
                return f"pressure {name} {p / 1e5:.2f} bar outside safety.pressure_range_pa [{lo / 1e5:g}, {hi / 1e5:g}] bar"
        return None


def _metres(x: float) -> str:
    """A position in a message: 4 decimals, or 4 digits when it is far off any stroke."""
    return f"{x:+.4f}" if abs(x) < 1e3 else f"{x:+.4g}"
