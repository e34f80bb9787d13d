"""Section 6 friction compensation, as a wrapper around any tracking law.

Stuck (breakaway): the piston is at rest, judged from the measured signals only
(|estimated velocity| <= stuck_velocity_mps and the position moving by less
than stuck_motion_m for at least stuck_dwell_s), and motion is required. The
valve is then held fully open towards the required motion, the sign of the
position error (erratum 9): -sign(e1) with e1 = x1 - theta1, or, while
|e1| < breakaway_error_m, the sign of the reference velocity; with neither
(holding still on target) the inner law keeps control. Command.breakaway=True.

Moving: u* = u (1 + kappa a_er e1 / x1max), a_er = (a~ - a^)/|a^| (erratum 9),
a^ = (-Kf x2 + Aa x3 - Ab x4)/M from the measured pressures and a~ the measured
acceleration (State.a, or the attached estimator fed with x1 when State.a is
NaN). The correction is zero for |a^| < accel_threshold_mps2 and the multiplier
is clipped to [correction_min, correction_max]; Command.correction is the
multiplier. Sign check: moving forwards against Coulomb friction, a~ < a^ so
a_er < 0, the piston lags so e1 < 0, hence the multiplier is > 1.

Without measured pressures (NaN x3/x4, e.g. with the pressure-free law (24) on
a rig without transmitters) a^ is unknown: only the breakaway part acts and the
multiplier stays 1. Two 3-port valves: breakaway opens A to supply and B to
exhaust (or the reverse); the multiplier scales both spools.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from ._common import saturate
from .types import Command, Controller, CylinderParams, Reference, State, ValveLayout


class _Estimator(Protocol):
    def update(self, t_s: float, position_m: float | None) -> tuple[float, float, float]: ...

    def reset(self, position_m: float | None = None) -> None: ...


@dataclass(frozen=True, slots=True)
class FrictionCompensationParams:
    kappa: float = 100.0
    x1max_m: float = 0.5
    accel_threshold_mps2: float = 0.1
    correction_min: float = 0.0
    correction_max: float = 3.0
    stuck_velocity_mps: float = 2e-3
    stuck_motion_m: float = 2e-5
    stuck_dwell_s: float = 2e-3
    breakaway_error_m: float = 2e-4
    breakaway_reference_velocity_mps: float = 1e-3

    def __post_init__(self) -> None:
        for name in ("kappa", "accel_threshold_mps2", "stuck_velocity_mps", "stuck_motion_m", "stuck_dwell_s",
                     "breakaway_error_m", "breakaway_reference_velocity_mps"):
            value = getattr(self, name)
            if not (value >= 0.0 and math.isfinite(value)):
                raise ValueError(f"{name} must be a finite number >= 0, got {value}")
        if not (self.x1max_m > 0.0 and math.isfinite(self.x1max_m)):
            raise ValueError(f"x1max_m must be positive, got {self.x1max_m}")
        if not (self.correction_min <= 1.0 <= self.correction_max):
            raise ValueError(
                f"the multiplier range [{self.correction_min}, {self.correction_max}] must contain 1 (no correction)")


class FrictionCompensation:
    """Wraps `inner`; the cylinder gives a^ and the spool limit."""

    def __init__(self, inner: Controller, cylinder: CylinderParams,
                 params: FrictionCompensationParams = FrictionCompensationParams(),
                 estimator: _Estimator | None = None) -> None:
        if inner.layout is not cylinder.layout:
            raise ValueError(f"inner law is {inner.layout.value} but the cylinder is {cylinder.layout.value}")
        self.inner = inner
        self.layout: ValveLayout = inner.layout
        self.params = params
        self.estimator = estimator
        self._umax = cylinder.max_spool_m
        self._inv_mass = 1.0 / cylinder.mass_kg
        self._kf = cylinder.viscous_nspm
        self._aa = cylinder.area_a_m2
        self._ab = cylinder.area_b_m2
        self._gain = params.kappa / params.x1max_m
        self.reset()

    def reset(self) -> None:
        self.inner.reset()
        if self.estimator is not None:
            self.estimator.reset()
        self._rest_since: float | None = None
        self._rest_position = 0.0

    def _stuck(self, t: float, x1: float, x2: float) -> bool:
        p = self.params
        if not abs(x2) <= p.stuck_velocity_mps:  # also False for NaN
            self._rest_since = None
            return False
        if self._rest_since is None or abs(x1 - self._rest_position) > p.stuck_motion_m:
            self._rest_since, self._rest_position = t, x1
        return t - self._rest_since >= p.stuck_dwell_s

    def _breakaway_direction(self, e1: float, theta2: float) -> float:
        p = self.params
        if abs(e1) >= p.breakaway_error_m:
            return -1.0 if e1 > 0.0 else 1.0
        if abs(theta2) >= p.breakaway_reference_velocity_mps:
            return 1.0 if theta2 > 0.0 else -1.0
        return 0.0

    def multiplier(self, state: State, e1: float, measured_acceleration: float) -> float:
        """1 + kappa a_er e1 / x1max, clipped; 1 when a^ is small or unknown."""
        a_hat = (-self._kf * state.x2 + self._aa * state.x3 - self._ab * state.x4) * self._inv_mass
        if not (abs(a_hat) >= self.params.accel_threshold_mps2 and math.isfinite(a_hat)
                and math.isfinite(measured_acceleration)):
            return 1.0
        value = 1.0 + self._gain * (measured_acceleration - a_hat) / abs(a_hat) * e1
        if value > self.params.correction_max:
            return self.params.correction_max
        if value < self.params.correction_min:
            return self.params.correction_min
        return value if value == value else 1.0

    def update(self, t: float, state: State, reference: Reference) -> Command:
        measured_acceleration = state.a
        if self.estimator is not None:
            estimated = self.estimator.update(t, state.x1)[2]
            if measured_acceleration != measured_acceleration:
                measured_acceleration = estimated
        command = self.inner.update(t, state, reference)
        e1 = state.x1 - reference.theta1
        if self._stuck(t, state.x1, state.x2):
            direction = self._breakaway_direction(e1, reference.theta2)
            if direction != 0.0:
                opening = direction * self._umax
                spool = (opening,) if self.layout is ValveLayout.FIVE_PORT else (opening, -opening)
                return Command(spool, breakaway=True, correction=1.0)
        factor = self.multiplier(state, e1, measured_acceleration)
        requested = tuple(u * factor for u in command.requested_spool_m)
        return Command(tuple(saturate(u, self._umax) for u in requested), correction=factor, requested_m=requested)
