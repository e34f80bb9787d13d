"""Reference trajectories theta(t) with derivatives and the input omega of (14).

omega = theta''' + (Kf/M) theta'' makes theta the output of (14), the linear
model the tracking error is measured against. Every trajectory starts at t = 0,
holds its start value (zero derivatives) before, and its end value (zero
derivatives) after duration_s. position_range() gives the extreme positions
reached, so the rig can check soft limits before it starts.
"""

from __future__ import annotations

import bisect
import inspect
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from .types import CylinderParams, Reference

_QUINTIC_PEAK_VELOCITY = 1.875           # max of s'(r) for s = 10r^3 - 15r^4 + 6r^5
_QUINTIC_PEAK_ACCELERATION = 10.0 / math.sqrt(3.0)  # max of |s''(r)|


class _Piece(Protocol):
    duration_s: float
    start_m: float
    end_m: float

    def local(self, tau: float) -> tuple[float, float, float, float]: ...

    def position_range(self) -> tuple[float, float]: ...


def _positive(name: str, value: float) -> float:
    value = float(value)
    if not (value > 0.0 and math.isfinite(value)):
        raise ValueError(f"{name} must be a positive finite number, got {value}")
    return value


def _finite(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value}")
    return value


class Sinusoid:
    """theta = offset + amplitude sin(2 pi t / period + phase) for 0 <= t <= duration."""

    def __init__(self, amplitude_m: float, period_s: float, offset_m: float = 0.0, phase_rad: float = 0.0,
                 duration_s: float | None = None) -> None:
        self.amplitude_m = _finite("amplitude_m", amplitude_m)
        self.period_s = _positive("period_s", period_s)
        self.offset_m = _finite("offset_m", offset_m)
        self.phase_rad = _finite("phase_rad", phase_rad)
        self.duration_s = _positive("duration_s", self.period_s if duration_s is None else duration_s)
        self._w = 2.0 * math.pi / self.period_s
        self.start_m = self.local(0.0)[0]
        self.end_m = self.local(self.duration_s)[0]

    def local(self, tau: float) -> tuple[float, float, float, float]:
        a, w = self.amplitude_m, self._w
        s = math.sin(w * tau + self.phase_rad)
        c = math.cos(w * tau + self.phase_rad)
        return self.offset_m + a * s, a * w * c, -a * w * w * s, -a * w * w * w * c

    def position_range(self) -> tuple[float, float]:
        # Extremes: the end points and every velocity zero (phase = pi/2 + n pi) inside.
        values = [self.start_m, self.end_m]
        first = math.ceil((self.phase_rad - 0.5 * math.pi) / math.pi)
        last = math.floor((self._w * self.duration_s + self.phase_rad - 0.5 * math.pi) / math.pi)
        for n in range(first, min(last, first + 1) + 1):  # two consecutive extremes cover max and min
            values.append(self.offset_m + self.amplitude_m * math.sin(0.5 * math.pi + n * math.pi))
        return min(values), max(values)


class Quintic:
    """Point-to-point move start -> end with zero velocity and acceleration at both ends."""

    def __init__(self, start_m: float, end_m: float, duration_s: float | None = None,
                 max_velocity_mps: float | None = None, max_acceleration_mps2: float | None = None) -> None:
        self.start_m = _finite("start_m", start_m)
        self.end_m = _finite("end_m", end_m)
        distance = abs(self.end_m - self.start_m)
        if duration_s is None:
            if max_velocity_mps is None and max_acceleration_mps2 is None:
                raise ValueError("point_to_point needs duration_s or max_velocity_mps / max_acceleration_mps2")
            needed = 0.0
            if max_velocity_mps is not None:
                needed = max(needed, _QUINTIC_PEAK_VELOCITY * distance / _positive("max_velocity_mps", max_velocity_mps))
            if max_acceleration_mps2 is not None:
                needed = max(needed, math.sqrt(
                    _QUINTIC_PEAK_ACCELERATION * distance / _positive("max_acceleration_mps2", max_acceleration_mps2)))
            duration_s = needed if needed > 0.0 else 1e-3  # a zero-length move still takes one tick
        elif max_velocity_mps is not None or max_acceleration_mps2 is not None:
            raise ValueError("point_to_point takes either duration_s or the velocity/acceleration limits, not both")
        self.duration_s = _positive("duration_s", duration_s)

    def local(self, tau: float) -> tuple[float, float, float, float]:
        d, big_t = self.end_m - self.start_m, self.duration_s
        r = tau / big_t
        r2 = r * r
        position = self.start_m + d * r2 * r * (10.0 - 15.0 * r + 6.0 * r2)
        velocity = d * 30.0 * r2 * (1.0 - 2.0 * r + r2) / big_t
        acceleration = d * 60.0 * r * (1.0 - 3.0 * r + 2.0 * r2) / (big_t * big_t)
        jerk = d * 60.0 * (1.0 - 6.0 * r + 6.0 * r2) / (big_t * big_t * big_t)
        return position, velocity, acceleration, jerk

    def position_range(self) -> tuple[float, float]:
        return min(self.start_m, self.end_m), max(self.start_m, self.end_m)


class Hold:
    """Stay at position_m for duration_s."""

    def __init__(self, position_m: float, duration_s: float) -> None:
        self.start_m = self.end_m = _finite("position_m", position_m)
        self.duration_s = _positive("duration_s", duration_s)

    def local(self, tau: float) -> tuple[float, float, float, float]:
        return self.start_m, 0.0, 0.0, 0.0

    def position_range(self) -> tuple[float, float]:
        return self.start_m, self.start_m


class JerkLimitedMove:
    """Rest-to-rest move start -> end, time-optimal under |v| <= v_max, |a| <= a_max, |j| <= j_max.

    The double-S profile (Biagiotti & Melchiorri, Trajectory Planning for Automatic Machines and
    Robots, 2008, Sec. 3.4): jerk +-j_max or 0 in seven phases, acceleration and velocity continuous
    (acceleration ramps, then cruise, then the mirror image). Short moves never reach a_max or v_max:
    the phases shrink, the limits still hold. This is how a rig approaches a trajectory's start
    from wherever the piston is.
    """

    def __init__(self, start_m: float, end_m: float, max_velocity_mps: float, max_acceleration_mps2: float,
                 max_jerk_mps3: float) -> None:
        self.start_m = _finite("start_m", start_m)
        self.end_m = _finite("end_m", end_m)
        v_max = _positive("max_velocity_mps", max_velocity_mps)
        a_max = _positive("max_acceleration_mps2", max_acceleration_mps2)
        j_max = _positive("max_jerk_mps3", max_jerk_mps3)
        distance = abs(self.end_m - self.start_m)
        if distance == 0.0:
            raise ValueError("a move needs distinct start_m and end_m")
        ramp_s, accelerate_s, cruise_s = _double_s_times(distance, v_max, a_max, j_max)
        sign = 1.0 if self.end_m > self.start_m else -1.0
        jerk = sign * j_max
        constant_s = accelerate_s - 2.0 * ramp_s
        phases = ((ramp_s, jerk), (constant_s, 0.0), (ramp_s, -jerk), (cruise_s, 0.0),
                  (ramp_s, -jerk), (constant_s, 0.0), (ramp_s, jerk))
        self._knots: list[float] = []
        self._states: list[tuple[float, float, float, float]] = []   # (position, velocity, acceleration, jerk)
        t, position, velocity, acceleration = 0.0, self.start_m, 0.0, 0.0
        for length, j in phases:
            if length <= 0.0:
                continue
            self._knots.append(t)
            self._states.append((position, velocity, acceleration, j))
            position, velocity, acceleration = _integrate(position, velocity, acceleration, j, length)
            t += length
        self.duration_s = t
        self.peak_velocity_mps = _double_s_peak_velocity(ramp_s, accelerate_s, cruise_s, v_max, j_max, a_max)

    def local(self, tau: float) -> tuple[float, float, float, float]:
        if tau >= self.duration_s:
            return self.end_m, 0.0, 0.0, 0.0       # exact, not the integration's rounding
        index = max(0, bisect.bisect_right(self._knots, tau) - 1)
        position, velocity, acceleration, jerk = self._states[index]
        position, velocity, acceleration = _integrate(position, velocity, acceleration, jerk,
                                                      tau - self._knots[index])
        return position, velocity, acceleration, jerk

    def position_range(self) -> tuple[float, float]:
        return min(self.start_m, self.end_m), max(self.start_m, self.end_m)   # monotonic: no overshoot


def _integrate(position: float, velocity: float, acceleration: float, jerk: float,
               dt: float) -> tuple[float, float, float]:
    """The exact state after dt at constant jerk."""
    return (position + dt * (velocity + dt * (0.5 * acceleration + dt * jerk / 6.0)),
            velocity + dt * (acceleration + 0.5 * dt * jerk),
            acceleration + dt * jerk)


def _double_s_times(distance: float, v_max: float, a_max: float, j_max: float) -> tuple[float, float, float]:
    """(jerk ramp, whole acceleration phase, cruise) durations of a rest-to-rest double S."""
    if v_max * j_max >= a_max * a_max:        # v_max is reached with a constant-acceleration stretch
        ramp, accelerate = a_max / j_max, a_max / j_max + v_max / a_max
    else:                                     # v_max is reached before a_max
        ramp = math.sqrt(v_max / j_max)
        accelerate = 2.0 * ramp
    cruise = distance / v_max - accelerate
    if cruise >= 0.0:
        return ramp, accelerate, cruise
    # v_max is not reached: no cruise; distance = v_lim * accelerate with v_lim = a_max (accelerate - ramp).
    ramp = a_max / j_max
    accelerate = 0.5 * (ramp + math.sqrt(ramp * ramp + 4.0 * distance / a_max))
    if accelerate >= 2.0 * ramp:
        return ramp, accelerate, 0.0
    ramp = (distance / (2.0 * j_max)) ** (1.0 / 3.0)   # not even a_max: two jerk ramps each way
    return ramp, 2.0 * ramp, 0.0


def _double_s_peak_velocity(ramp: float, accelerate: float, cruise: float, v_max: float, j_max: float,
                            a_max: float) -> float:
    if cruise > 0.0:
        return v_max
    return j_max * ramp * ramp if accelerate <= 2.0 * ramp else a_max * (accelerate - ramp)


class PieceTrajectory:
    """A sequence of pieces, continuous in position, as a Trajectory (one piece is the common case)."""

    def __init__(self, pieces: Sequence[_Piece], viscous_per_mass: float, tolerance_m: float = 1e-9) -> None:
        if not pieces:
            raise ValueError("a trajectory needs at least one segment")
        for index in range(1, len(pieces)):
            gap = pieces[index].start_m - pieces[index - 1].end_m
            if abs(gap) > tolerance_m:
                raise ValueError(
                    f"segment {index} starts at {pieces[index].start_m:.6g} m but segment {index - 1} ends at "
                    f"{pieces[index - 1].end_m:.6g} m: segments must be continuous in position")
        self.pieces = tuple(pieces)
        self.viscous_per_mass = _finite("viscous_per_mass", viscous_per_mass)
        self._starts = []
        start = 0.0
        for piece in self.pieces:
            self._starts.append(start)
            start += piece.duration_s
        self.duration_s = start
        self.start_m = self.pieces[0].start_m
        self.end_m = self.pieces[-1].end_m
        self._hold_start = Reference(self.start_m, 0.0, 0.0, 0.0)
        self._hold_end = Reference(self.end_m, 0.0, 0.0, 0.0)

    def sample(self, t: float) -> Reference:
        if t < 0.0:
            return self._hold_start
        if t > self.duration_s:
            return self._hold_end
        index = bisect.bisect_right(self._starts, t) - 1
        position, velocity, acceleration, jerk = self.pieces[index].local(t - self._starts[index])
        return Reference(position, velocity, acceleration, jerk + self.viscous_per_mass * acceleration)

    def position_range(self) -> tuple[float, float]:
        ranges = [piece.position_range() for piece in self.pieces]
        return min(r[0] for r in ranges), max(r[1] for r in ranges)

    def max_abs_position(self) -> float:
        low, high = self.position_range()
        return max(abs(low), abs(high))


def _viscous_per_mass(params: dict[str, Any]) -> float:
    """Kf/M from `viscous_per_mass` or `cylinder` (default: the paper's cylinder, 15/10 1/s)."""
    if "viscous_per_mass" in params and "cylinder" in params:
        raise ValueError("give either cylinder or viscous_per_mass, not both")
    if "viscous_per_mass" in params:
        return float(params.pop("viscous_per_mass"))
    cylinder = params.pop("cylinder", None) or CylinderParams()
    return cylinder.viscous_nspm / cylinder.mass_kg


def _piece(kind: str, params: Mapping[str, Any]) -> _Piece:
    params = dict(params)
    takes = _parameters(kind)
    unknown = sorted(set(params) - takes)
    if takes and unknown:
        raise ValueError(f"{kind}: unknown parameter {unknown[0]!r} (it takes {', '.join(sorted(takes))})")
    try:
        if kind == "cosine":
            # The paper: theta1 = -0.5 cos(0.5 pi t), 0 <= t <= 2.
            return Sinusoid(amplitude_m=-params.pop("amplitude_m", 0.5), period_s=params.pop("period_s", 4.0),
                            offset_m=params.pop("offset_m", 0.0), phase_rad=0.5 * math.pi,
                            duration_s=params.pop("duration_s", 2.0), **params)
        if kind == "sine":
            return Sinusoid(**params)
        if kind == "point_to_point":
            return Quintic(**params)
        if kind == "hold":
            return Hold(**params)
    except TypeError as error:
        raise ValueError(f"bad parameters for a {kind} trajectory: {error}") from None
    raise ValueError(f"unknown trajectory kind {kind!r}; valid: {', '.join(TRAJECTORY_KINDS)}")


def _parameters(kind: str) -> set[str]:
    """The keyword parameters a kind takes (empty for a kind not built here)."""
    cls = {"cosine": Sinusoid, "sine": Sinusoid, "point_to_point": Quintic, "hold": Hold}.get(kind)
    if cls is None:
        return set()
    names = set(inspect.signature(cls).parameters)
    return names - {"phase_rad"} if kind == "cosine" else names


TRAJECTORY_KINDS = ("cosine", "point_to_point", "sine", "hold", "segments")


@dataclass(frozen=True, slots=True)
class ApproachLimits:
    """How a rig moves the piston to a trajectory's start: the double S's limits, then a settling hold."""

    max_velocity_mps: float = 0.25
    max_acceleration_mps2: float = 1.0
    max_jerk_mps3: float = 10.0
    settle_s: float = 0.2          # hold at the start before tracking: the approach's own lag dies out
    tolerance_m: float = 1.0e-3    # closer than this, tracking starts without an approach

    def __post_init__(self) -> None:
        for name in ("max_velocity_mps", "max_acceleration_mps2", "max_jerk_mps3"):
            _positive(name, getattr(self, name))
        for name in ("settle_s", "tolerance_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value}")


def approach(from_m: float, to_m: float, limits: ApproachLimits, viscous_per_mass: float) -> PieceTrajectory | None:
    """The move from a measured position to a trajectory's start (None: already within the tolerance)."""
    if abs(_finite("from_m", from_m) - _finite("to_m", to_m)) <= limits.tolerance_m:
        return None
    pieces: list[_Piece] = [JerkLimitedMove(from_m, to_m, limits.max_velocity_mps, limits.max_acceleration_mps2,
                                            limits.max_jerk_mps3)]
    if limits.settle_s > 0.0:
        pieces.append(Hold(to_m, limits.settle_s))
    return PieceTrajectory(pieces, viscous_per_mass)


def build_trajectory(kind: str, **params: Any) -> PieceTrajectory:
    """A trajectory by kind: cosine (paper default), point_to_point, sine, hold, segments.

    segments=[{"kind": ..., **params}, ...]: a point_to_point without start_m or a
    hold without position_m starts where the previous segment ended.
    Kf/M for omega: pass cylinder=CylinderParams or viscous_per_mass=...
    """
    viscous_per_mass = _viscous_per_mass(params)
    if kind != "segments":
        return PieceTrajectory([_piece(kind, params)], viscous_per_mass)
    segments = params.pop("segments", None)
    if params:
        raise ValueError(f"unexpected parameters for segments: {', '.join(sorted(params))}")
    if not segments:
        raise ValueError("segments needs a non-empty list of {'kind': ..., ...} entries")
    pieces: list[_Piece] = []
    for index, spec in enumerate(segments):
        spec = dict(spec)
        sub_kind = spec.pop("kind", None)
        if sub_kind not in TRAJECTORY_KINDS or sub_kind == "segments":
            raise ValueError(f"segment {index}: kind must be one of cosine, point_to_point, sine, hold; got {sub_kind!r}")
        if pieces and sub_kind == "point_to_point":
            spec.setdefault("start_m", pieces[-1].end_m)
        if pieces and sub_kind == "hold":
            spec.setdefault("position_m", pieces[-1].end_m)
        try:
            pieces.append(_piece(sub_kind, spec))
        except ValueError as error:
            raise ValueError(f"segment {index}: {error}") from None
    return PieceTrajectory(pieces, viscous_per_mass)
