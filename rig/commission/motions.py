"""Commissioning motions: pure "controllers" the ordinary loop runs (no I/O, no clock).

Each motion is both the loop's controller and its trajectory: `sample(t)` returns
the reference it is following (for open-loop spool scripts, the measured position,
so the following-error check has nothing to say while the soft limits, staleness
and pressure checks of `rig run` stay on). A motion sets `finished` when it has
what it came for; its Command says so (`Command.finished`), the loop then stops and
the valve goes to its safe position as after any run. `outcome` says why a motion
gave up ("reversed", "travel", ...); None means it ended as planned.

A motion says the flow opening it wants (relative to the valve's null, what a law
wants); the base turns it into each valve's command with `ValveModel.command` (the null
offset and dead band known so far). Two 3-port valves get the opening and its mirror
(B exhausts while A fills), each compensated: mirroring A's *command* gave B twice the
null offset the wrong way.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from controllers.types import Command, Reference, State, ValveLayout
from controllers.valve_compensation import ValveCompensationParams, compensate


@dataclass(frozen=True, slots=True)
class ValveModel:
    """What is known of the valve so far (null offset and dead band, from the valve step)."""

    null_offset_m: float = 0.0
    dead_band_m: float = 0.0
    max_spool_m: float = 1.0e-3

    def command(self, opening_m: float) -> float:
        """The spool command for a flow opening (0 = the null: no flow if the band is known)."""
        params = ValveCompensationParams(self.null_offset_m, self.dead_band_m)
        return compensate(opening_m, params)

    @property
    def null_command_m(self) -> float:
        return -self.null_offset_m


class Motion:
    """Base: a controller and its own trajectory; subclasses implement spool(t, state)."""

    def __init__(self, layout: ValveLayout, duration_s: float, valve: ValveModel | None = None,
                 b_command_m: float | None = None) -> None:
        """b_command_m: two-valve rigs, valve B held at this command instead of mirroring A (the null
        search pins the piston on its stop with chamber B while valve A's edges are found)."""
        self.layout = layout
        self.duration_s = duration_s
        self.valve = valve if valve is not None else ValveModel()   # zero: raw commands (an unknown valve)
        self.b_command_m = b_command_m
        self.finished = False
        self.outcome: str | None = None
        self.marks: list[tuple[float, str]] = []
        self._reference = Reference(math.nan, 0.0, 0.0, 0.0)

    # Trajectory protocol
    def sample(self, t: float) -> Reference:
        return self._reference

    # Controller protocol
    def reset(self) -> None:
        pass

    def update(self, t: float, state: State, reference: Reference) -> Command:
        opening = self.rest_opening() if self.finished else self.opening(t, state)
        if self.layout is ValveLayout.FIVE_PORT:
            return Command((self.valve.command(opening),), finished=self.finished)
        b = self.valve.command(-opening) if self.b_command_m is None else self.b_command_m
        return Command((self.valve.command(opening), b), finished=self.finished)

    def opening(self, t: float, state: State) -> float:
        """The flow opening wanted now [m] (valve A's; B gets its mirror)."""
        raise NotImplementedError

    def rest_opening(self) -> float:
        return 0.0

    def finish(self, t: float, outcome: str | None = None) -> None:
        self.finished = True
        self.outcome = outcome
        self.marks.append((t, outcome or "done"))

    def follow_measured(self, state: State) -> None:
        self._reference = Reference(state.x1, 0.0, 0.0, 0.0)


class Hold(Motion):
    """The valve at its null for a while (pressures frozen, the piston at rest)."""

    def __init__(self, layout: ValveLayout, valve: ValveModel, duration_s: float) -> None:
        super().__init__(layout, duration_s, valve)

    def opening(self, t: float, state: State) -> float:
        self.follow_measured(state)
        return 0.0


class Ramp(Motion):
    """A slow move at `speed_mps` to `target_m` (None: until an end stop), by flow.

    A valve opening sets a flow and the flow a velocity, so the law is a velocity trim
    on the opening: opening = o_i + kp (v_ref - v), o_i' = ki (v_ref - v). The trim
    also finds an unknown null offset and dead band (the integral grows until the piston
    moves), and it eases off as the target nears (v_ref = sqrt(2 a remaining)). Ends:
    - at the target (within `settle_m`, or past it): valve to its null;
    - at an end stop (target None): at rest for `stall_s` while the net pressure force
      pushes towards it by more than `stop_force_n`: `stall_position_m` is where;
    - outcome "reversed": the piston went `reverse_m` the wrong way while the opening
      pushed the right way beyond `reverse_opening_m`;
    - outcome "travel": it travelled `max_travel_m` without reaching the target or a stop.
    """

    def __init__(self, layout: ValveLayout, valve: ValveModel, speed_mps: float, duration_s: float,
                 areas_m2: tuple[float, float], stop_force_n: float, target_m: float | None = None,
                 direction: float = 0.0, accel_mps2: float = 0.3, max_travel_m: float = math.inf,
                 kp: float = 1.0e-4, ki: float = 1.0e-3, opening_limit_m: float = 4e-4,
                 stall_s: float = 0.3, stall_motion_m: float = 2e-4, settle_m: float = 2e-3,
                 reverse_m: float = 5e-3, reverse_opening_m: float = 3e-4) -> None:
        super().__init__(layout, duration_s, valve)
        if target_m is None and direction == 0.0:
            raise ValueError("a ramp needs a target or a direction")
        self.speed = abs(speed_mps)
        self.areas = areas_m2
        self.stop_force = stop_force_n
        self.accel = accel_mps2
        self.target = target_m
        self.direction = direction
        self.max_travel = max_travel_m
        self.kp, self.ki, self.opening_limit = kp, ki, opening_limit_m
        self.stall_s = stall_s
        self.stall_motion = stall_motion_m
        self.settle = settle_m
        self.reverse = reverse_m
        self.reverse_opening = reverse_opening_m
        self.start_m = math.nan
        self.stall_position_m = math.nan
        self.opening_m = 0.0
        self._integral = 0.0
        self._history: deque[tuple[float, float]] = deque()
        self._t_last: float | None = None
        self._against_since: float | None = None

    def opening(self, t: float, state: State) -> float:
        x = state.x1
        self.follow_measured(state)
        if math.isnan(x) or math.isnan(state.x2):
            return 0.0
        if math.isnan(self.start_m):
            self.start_m = x
            if self.target is not None:
                self.direction = math.copysign(1.0, self.target - x) if self.target != x else 1.0
        dt = 0.0 if self._t_last is None else max(0.0, t - self._t_last)
        self._t_last = t
        self._watch(t, state)
        if self.finished:
            return 0.0
        v_ref = self.direction * self._speed_now(x)
        self._reference = Reference(x, v_ref, 0.0, 0.0)   # the log shows the speed asked for
        error = v_ref - state.x2
        limit = self.opening_limit
        self._integral = max(-limit, min(limit, self._integral + self.ki * error * dt))
        self.opening_m = max(-limit, min(limit, self._integral + self.kp * error))
        return self.opening_m

    def _speed_now(self, x: float) -> float:
        if self.target is None:
            return self.speed
        remaining = max(0.0, (self.target - x) * self.direction)
        return min(self.speed, math.sqrt(2.0 * self.accel * remaining))

    def _watch(self, t: float, state: State) -> None:
        x = state.x1
        travelled = (x - self.start_m) * self.direction
        # The wrong way while the trim pushes the right way harder than any null offset could explain
        # (an unknown offset drifts it the wrong way at first, fast with a big one).
        if travelled < -self.reverse and self.opening_m * self.direction > self.reverse_opening:
            self.finish(t, "reversed")
            return
        # Or moving against an opening that no null offset explains (a reversed valve running away
        # the right way: the trim pulls back, the piston goes faster).
        against = abs(self.opening_m) > self.reverse_opening and self.opening_m * state.x2 < 0.0 and abs(state.x2) > 0.02
        self._against_since = (self._against_since if self._against_since is not None else t) if against else None
        if self._against_since is not None and t - self._against_since > 0.1:
            self.finish(t, "reversed")
            return
        if abs(x - self.start_m) > self.max_travel:
            self.finish(t, "travel")
            return
        if self.target is not None and (self.target - x) * self.direction < self.settle:
            self.finish(t)
            return
        self._history.append((t, x))
        while self._history and self._history[0][0] < t - self.stall_s:
            self._history.popleft()
        if self.target is None and t - self._history[0][0] >= 0.98 * self.stall_s:
            moved = max(p for _, p in self._history) - min(p for _, p in self._history)
            force = self.areas[0] * state.x3 - self.areas[1] * state.x4
            if moved < self.stall_motion and force * self.direction > self.stop_force:
                self.stall_position_m = x
                self.finish(t)



class Staircase(Motion):
    """Spool command levels held `dwell_s` each (the null-offset search), ending early on request.

    levels: the commands in order. `stop_after(level_index, rates)` may be set by the
    caller's analysis; here the staircase simply ends after `stop_after_active` levels
    whose chamber-A pressure rate has the staircase's sign beyond `rate_threshold_pas`.
    """

    def __init__(self, layout: ValveLayout, levels: list[float], dwell_s: float, settle_s: float,
                 rate_threshold_pas: float, sign: float, stop_after_active: int = 4,
                 rest_command_m: float = 0.0, b_command_m: float | None = None) -> None:
        if not levels:
            raise ValueError("a staircase needs at least one level")
        super().__init__(layout, duration_s=dwell_s * len(levels) + 0.05, b_command_m=b_command_m)
        self.levels = levels
        self.dwell = dwell_s
        self.settle = settle_s
        self.threshold = rate_threshold_pas
        self.sign = sign
        self.stop_after_active = stop_after_active
        self.rest = rest_command_m
        self.rates: list[tuple[float, float]] = []        # (command, dPa/dt) per finished level
        self.completed = False                             # ended on stop_after_active active levels
        self._samples: list[tuple[float, float]] = []
        self._index = 0
        self._level_start: float | None = None
        self._active = 0

    def opening(self, t: float, state: State) -> float:
        self.follow_measured(state)
        if self._level_start is None:
            self._level_start = t
        if t - self._level_start >= self.dwell - 1e-9:
            self._close_level()
            if self.finished:
                return self.rest
            self._level_start = t
        if t - self._level_start >= self.settle and not math.isnan(state.x3):
            self._samples.append((t, state.x3))
        return self.levels[self._index]

    def _close_level(self) -> None:
        rate = _slope(self._samples)
        command = self.levels[self._index]
        self.rates.append((command, rate))
        self._samples = []
        self._active = self._active + 1 if rate * self.sign > self.threshold else 0
        self._index += 1
        if self._active >= self.stop_after_active:
            self.completed = True
            self.finish(self._level_start or 0.0)
        elif self._index >= len(self.levels):
            self.finish(self._level_start or 0.0, "exhausted")

    def rest_opening(self) -> float:
        return self.rest


class FillChamberA(Motion):
    """A fixed command until chamber A reaches `target_pa` (or `timeout_s`), then `rest_command_m`."""

    def __init__(self, layout: ValveLayout, command_m: float, target_pa: float, timeout_s: float,
                 rest_command_m: float, b_command_m: float | None = None) -> None:
        super().__init__(layout, duration_s=timeout_s, b_command_m=b_command_m)
        self.command = command_m
        self.target = target_pa
        self.rest = rest_command_m

    def opening(self, t: float, state: State) -> float:
        self.follow_measured(state)
        if state.x3 >= self.target:
            self.finish(t)
            return self.rest
        return self.command

    def rest_opening(self) -> float:
        return self.rest


class ConstantOpening(Motion):
    """A fixed spool command until the piston has moved `travel_m` (or `timeout_s`), then the null.

    The breakaway ramp (a small opening: the pressure force ramps until the piston breaks
    away) and the step response (a large one) are both this motion.
    """

    def __init__(self, layout: ValveLayout, valve: ValveModel, opening_m: float, travel_m: float,
                 timeout_s: float, coast_s: float = 0.3) -> None:
        super().__init__(layout, duration_s=timeout_s + coast_s, valve=valve)
        self.opening_m = opening_m
        self.travel = travel_m
        self.timeout = timeout_s
        self.coast = coast_s
        self.start_m = math.nan
        self.moved_at_s: float | None = None
        self._closed_at: float | None = None

    def opening(self, t: float, state: State) -> float:
        self.follow_measured(state)
        x = state.x1
        if math.isnan(self.start_m) and not math.isnan(x):
            self.start_m = x
        if self._closed_at is None:
            if abs(x - self.start_m) >= self.travel:
                self.moved_at_s = t
                self._closed_at = t
                self.marks.append((t, "moved"))
            elif t >= self.timeout:
                self._closed_at = t
                self.marks.append((t, "timeout"))
        if self._closed_at is not None:
            if t - self._closed_at >= self.coast:
                self.finish(t, None if self.moved_at_s is not None else "timeout")
            return 0.0
        return self.opening_m


def _slope(samples: list[tuple[float, float]]) -> float:
    """Least-squares slope of (t, y) samples (0 with fewer than 3)."""
    n = len(samples)
    if n < 3:
        return 0.0
    mt = sum(t for t, _ in samples) / n
    my = sum(y for _, y in samples) / n
    stt = sum((t - mt) ** 2 for t, _ in samples)
    if stt <= 0.0:
        return 0.0
    return sum((t - mt) * (y - my) for t, y in samples) / stt
