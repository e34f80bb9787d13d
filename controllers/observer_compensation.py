"""Friction compensation by a force observer, as a wrapper around a linearising law.

Each cycle the `ForceObserver` turns the measured position and pressures into
(x1^, v^, a^, d^); the inner law gets the state with v^ and d^ (State.friction_n),
so the acceleration it feeds back is the true one, x2' = (F - Kf x2 - d^)/M,
and the friction force is a known force term of the linearisation.

Holding: a piston at rest (v^ ~ 0 and the encoder still) on a reference at
rest within `hold_window_m` of the target is left where it is: the inner law
gets a reference that asks for no change of the pneumatic force (zero position
and acceleration error, omega = 0: the laws then keep Aa x3 - Ab x4 constant), instead of a position
error it would integrate into a force ramp until the seal breaks away and the
piston hunts around the target (stick-slip limit cycle). Out of the window,
or once the reference moves, the law takes over again.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

from .observer import ForceObserver
from .types import Command, Controller, CylinderParams, Reference, State, ValveLayout

HOLD_WINDOW_M = 5e-5   # a positioner's target window (+-), the default of controller.observer.hold_window_m


class Mode(Enum):
    TRACK = "track"          # the inner law on the reference (stiffer gains on a reference at rest)
    HOLD = "hold"            # at rest in the window: keep the pneumatic force, do nothing else
    BREAKAWAY = "breakaway"  # at rest, motion required: ramp the force towards it
    RELEASE = "release"      # just broke away: drop the force the ramp built beyond the need


@dataclass(frozen=True, slots=True)
class HoldParams:
    """hold_window_m: target window; rest_velocity_mps / rest_dwell_s: what counts as at rest.

    release_window_m (> hold_window_m) leaves the hold; reference_rest_mps: the reference is at rest.
    """

    hold_window_m: float = HOLD_WINDOW_M
    release_window_m: float = 1e-4
    rest_velocity_mps: float = 2e-3
    rest_motion_m: float = 1.5e-6
    rest_dwell_s: float = 1e-2
    stick_dwell_s: float = 3e-3      # stuck while the reference moves: breakaway sooner
    max_widen: float = 8.0           # anti-hunting: the window grows at most this much
    reference_rest_mps: float = 1e-4
    reference_rest_mps2: float = 1e-3
    enabled: bool = True
    breakaway: bool = True       # stuck with motion required: ramp the force towards it
    breakaway_rate_nps: float = 3000.0
    release_s: float = 0.02
    release_rate_per_s: float = 300.0   # registry: 2.5 x the observer bandwidth

    def __post_init__(self) -> None:
        for name in ("hold_window_m", "release_window_m", "rest_velocity_mps", "rest_motion_m", "rest_dwell_s",
                     "stick_dwell_s", "reference_rest_mps", "reference_rest_mps2", "breakaway_rate_nps",
                     "release_s", "release_rate_per_s"):
            value = getattr(self, name)
            if not (value >= 0.0 and math.isfinite(value)):
                raise ValueError(f"{name} must be a finite number >= 0, got {value}")
        if self.release_window_m < self.hold_window_m:
            raise ValueError(f"release_window_m ({self.release_window_m}) must be >= hold_window_m "
                             f"({self.hold_window_m})")


class ObserverCompensation:
    """Wraps a law that takes State.friction_n; its Command carries the inner law's requested command."""

    def __init__(self, inner: Controller, cylinder: CylinderParams, observer: ForceObserver,
                 hold: HoldParams = HoldParams(), settle_gains: tuple[float, float, float] | None = None) -> None:
        if inner.layout is not cylinder.layout:
            raise ValueError(f"inner law is {inner.layout.value} but the cylinder is {cylinder.layout.value}")
        self.inner = inner
        self.layout: ValveLayout = inner.layout
        self.observer = observer
        self.hold = hold
        self._mass = cylinder.mass_kg
        self._kf = cylinder.viscous_nspm
        self._inv_m = 1.0 / cylinder.mass_kg
        self._aa, self._ab = cylinder.area_a_m2, cylinder.area_b_m2
        self._umax = cylinder.max_spool_m
        # Settling on a reference at rest: the gains of faster poles, as the extra the inner law lacks.
        inner_gains = getattr(getattr(inner, "params", None), "gains", None)
        self._extra_gains: tuple[float, ...] | None = None
        self._outer = None if not inner_gains or not inner_gains[2] > 0.0 else (
            inner_gains[0] / inner_gains[2], inner_gains[1] / inner_gains[2])
        if settle_gains is not None and inner_gains is not None:
            self._extra_gains = tuple(f - g for f, g in zip(settle_gains, inner_gains, strict=True))
        self.reset()

    def reset(self) -> None:
        self.inner.reset()
        self.observer.reset()
        self._rest_since: float | None = None
        self._rest_position = 0.0
        self.mode = Mode.TRACK
        self._direction = 0.0
        self._release_until = -math.inf
        self._widen = 1.0              # the window's factor: doubles each time a re-positioning overshoots
        self._reposition_sign = 0.0    # sign of the error a re-positioning set out to remove

    def update(self, t: float, state: State, reference: Reference) -> Command:
        x1, v, a, d = self.observer.update(t, state.x1, state.x3, state.x4)
        d = self._anticipate_reversal(d, v, reference)
        a = (self._aa * state.x3 - self._ab * state.x4 - self._kf * v - d) * self._inv_m if a == a else a
        estimated = State(x1, v, state.x3, state.x4, a, d)
        mode = self._next_mode(t, state.x1, reference)
        if mode is Mode.HOLD:
            reference = self._hold_reference(estimated)
        elif mode is Mode.BREAKAWAY:
            reference = self._hold_reference(estimated, self._direction * self.hold.breakaway_rate_nps)
        elif mode is Mode.RELEASE:
            reference = self._release_reference(estimated, reference)
        elif self._extra_gains is not None and not self._reference_moves(reference):
            reference = self._stiffer(estimated, reference, self._extra_gains)
        command = self.inner.update(t, estimated, reference)
        if mode is Mode.BREAKAWAY:
            return Command(command.spool_m, breakaway=True, requested_m=command.requested_m)
        return command

    def _anticipate_reversal(self, d: float, v: float, reference: Reference) -> float:
        """Slow and the reference reversing: the Coulomb part the law is told about takes the reference's
        direction now (friction feed-forward), instead of after the piston has stuck and broken away."""
        coulomb = getattr(self.observer, "coulomb_n", 0.0)
        sign = getattr(self.observer, "coulomb_sign", 0.0)
        if coulomb <= 0.0 or sign == 0.0 or abs(reference.theta2) <= self.hold.reference_rest_mps:
            return d
        wanted = 1.0 if reference.theta2 > 0.0 else -1.0
        if wanted == sign or abs(v) > self.observer.params.sliding_velocity_mps:
            return d
        return d + 2.0 * wanted * coulomb

    def _reference_moves(self, reference: Reference) -> bool:
        h = self.hold
        return abs(reference.theta2) > h.reference_rest_mps or abs(reference.theta3) > h.reference_rest_mps2

    def _next_mode(self, t: float, x1: float, reference: Reference) -> Mode:
        """The state machine, on the measured position (the observer's x1^ moves while d^ catches up)."""
        h = self.hold
        rest_s = self._rest_time(t, x1)
        at_rest = rest_s >= h.rest_dwell_s
        error = x1 - reference.theta1
        moves = self._reference_moves(reference)
        stuck = at_rest or (moves and rest_s >= h.stick_dwell_s)   # a moving reference waits less
        if moves:
            self._widen, self._reposition_sign = 1.0, 0.0
        window, release = h.hold_window_m * self._widen, h.release_window_m * self._widen
        mode = self.mode
        if mode is Mode.HOLD and (moves or not at_rest or not abs(error) <= release):
            mode = Mode.TRACK          # the reference moves, or the piston does (creeping, pushed)
        elif mode is Mode.BREAKAWAY and not stuck:
            mode, self._release_until = Mode.RELEASE, t + h.release_s
        elif mode is Mode.RELEASE and t > self._release_until:
            mode = Mode.TRACK
        if mode in (Mode.TRACK, Mode.BREAKAWAY) and stuck:
            if self._reposition_sign and at_rest and error * self._reposition_sign < 0.0:
                # A re-positioning stopped beyond the target: widen the window instead of hunting.
                self._widen = min(2.0 * self._widen, h.max_widen)
                window, release = h.hold_window_m * self._widen, h.release_window_m * self._widen
                self._reposition_sign = 0.0
            if h.enabled and at_rest and not moves and abs(error) <= window:
                mode = Mode.HOLD
            elif h.breakaway:
                self._direction = self._breakaway_direction(error, reference.theta2, moves, release)
                if mode is Mode.TRACK and self._direction != 0.0 and not moves:
                    self._reposition_sign = 1.0 if error > 0.0 else -1.0
                mode = Mode.BREAKAWAY if self._direction != 0.0 else Mode.TRACK
        self.mode = mode
        return mode

    def _rest_time(self, t: float, x1: float) -> float:
        """How long the encoder has stayed within rest_motion_m: measured, not the observer's
        prediction (which moves while d^ catches up with a force change)."""
        h = self.hold
        if x1 != x1:
            return 0.0
        if self._rest_since is None or t < self._rest_since:   # first sample, or the clock went back
            # The loop arms with the valve closed and the piston still: the first sample counts as
            # at rest already (a piston that moves leaves rest with its first counts).
            self._rest_since, self._rest_position = t - h.rest_dwell_s, x1
        elif abs(x1 - self._rest_position) > h.rest_motion_m:
            self._rest_since, self._rest_position = t, x1
        return t - self._rest_since

    def _breakaway_direction(self, error: float, theta2: float, reference_moves: bool, release: float) -> float:
        """Stuck: towards a reference that moves away from the piston, or towards the target from out of
        the window; 0 when the reference comes to the piston by itself (no kick, no overshoot)."""
        towards = -1.0 if error > 0.0 else 1.0
        if reference_moves:
            moving = 1.0 if theta2 > 0.0 else -1.0
            return moving if towards == moving else 0.0
        return towards if abs(error) > release else 0.0

    def _hold_reference(self, state: State, force_rate: float = 0.0) -> Reference:
        """The reference the piston already satisfies (e = 0), with omega making the pneumatic force
        change at force_rate [N/s]: the laws make (Aa x3' - Ab x4')/M = V, and V = omega at e = 0."""
        accel = state.a if state.a == state.a else 0.0
        return Reference(state.x1, state.x2, accel, force_rate * self._inv_m)

    def _stiffer(self, state: State, reference: Reference, extra_gains: tuple[float, ...]) -> Reference:
        """Settling on a reference at rest: omega adds the extra gains, so the error dynamics have the
        settle poles (a stiff position loop for the last fraction of a millimetre, as positioners do)."""
        k1, k2, k3 = extra_gains
        accel = state.a if state.a == state.a else 0.0
        extra = (k1 * (state.x1 - reference.theta1) + k2 * (state.x2 - reference.theta2)
                 + k3 * (accel - reference.theta3))
        return Reference(reference.theta1, reference.theta2, reference.theta3, reference.omega - extra)

    def _ramp_reference(self, state: State, direction: float) -> Reference:
        """Stuck with motion required: the pneumatic force ramps towards it at breakaway_rate_nps."""
        return self._hold_reference(state, direction * self.hold.breakaway_rate_nps)

    def _release_reference(self, state: State, reference: Reference) -> Reference:
        """Just broke away: the force the ramp built beyond what the motion needs (Fs - Fc) goes at
        once, F -> M a* + Kf x2 + d^ at release_rate_per_s, not at the tracking poles' pace;
        a* = theta3 - (K1 e1 + K2 e2)/K3 is the acceleration the law's outer loop asks for."""
        desired = reference.theta3
        if self._outer is not None:
            k1, k2 = self._outer
            desired -= k1 * (state.x1 - reference.theta1) + k2 * (state.x2 - reference.theta2)
        target = desired * self._mass + self._kf * state.x2 + state.friction_n
        force = self._aa * state.x3 - self._ab * state.x4
        return self._hold_reference(state, self.hold.release_rate_per_s * (target - force))
