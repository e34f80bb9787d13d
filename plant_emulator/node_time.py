"""Time of the emulator: when the plant runs and how far it is advanced (ModelTime), and the
time the devices' timers count (TimerClock).

The model clock starts when a valve amplifier is first enabled (at power-on for
self-starting devices): until then the plant rests in its initial state, as with
the supply shut off, so a run starts from the state a simulation starts from.
Real time: model time follows the wall clock from then (t_model = now - origin).
Lockstep: exactly one period per SYNC, the first SYNC samples t = 0 without
advancing, so SYNC k sees t = (k - 1) period, as `rig simulate` samples.
"""

from __future__ import annotations

import math

from plant_emulator.plant import Plant

_MIN_ADVANCE_S = 1.0e-6   # shorter real-time gaps wait for the next event


class ModelTime:
    def __init__(self, plant: Plant, period_s: float, lockstep: bool) -> None:
        self.plant = plant
        self.period_s = period_s
        self.lockstep = lockstep
        self.origin_s: float | None = None   # wall time of model time 0 (None: not running yet)
        self._primed = False                  # lockstep: the t = 0 sample has been taken

    @property
    def running(self) -> bool:
        return self.origin_s is not None

    def start(self, now_s: float) -> None:
        if self.origin_s is None:
            self.origin_s = now_s - self.plant.t_s   # model time t_s corresponds to wall time now

    def catch_up(self, now_s: float, commands: tuple[float, ...]) -> bool:
        """Real time: integrate up to wall time now_s with the held commands; True if it advanced."""
        if self.lockstep or self.origin_s is None:
            return False
        return self.advance_to(now_s - self.origin_s, commands)

    def advance_to(self, t_model_s: float, commands: tuple[float, ...]) -> bool:
        dt = t_model_s - self.plant.t_s
        if dt < _MIN_ADVANCE_S:
            return False
        self.plant.advance(dt, commands)
        return True

    def step_for_sync(self, commands: tuple[float, ...]) -> bool:
        """Lockstep: the model time of the next SYNC (one period on, none for the first); True if it advanced."""
        if not self.lockstep or self.origin_s is None:
            return False
        if not self._primed:
            self._primed = True
            return False
        self.plant.advance(self.period_s, commands)
        return True

    def advance_for_next_sync(self, last_sync_t_s: float | None, commands: tuple[float, ...]) -> bool:
        """Ahead of the next SYNC: lockstep one step, real time to one period after the last SYNC."""
        if self.lockstep:
            return self.step_for_sync(commands)
        if self.origin_s is None or last_sync_t_s is None:
            return False
        return self.advance_to(last_sync_t_s + self.period_s, commands)


class TimerClock:
    """The time the devices' timers count: heartbeat producers and consumers, the RPDO deadline.

    Real time: the wall clock, for all of them. Lockstep: the watchdogs (the valves' consumer of the
    rig's heartbeat, the RPDO deadline) count one period per SYNC (`watchdog_s`), as the rig's loop
    counts its own watchdogs, so whether one fires never depends on how fast either process computes.
    The heartbeat producers run on a time that advances by the larger of the wall clock and the SYNCs
    (`producer_s`): while the rig's loop runs, at least one heartbeat per heartbeat period of SYNCs
    (the rig never finds one late because its loop outran the wall clock); at bring-up and between
    runs, when no SYNC comes, on the wall clock (the rig waits for them in wall time there).
    """

    def __init__(self, period_s: float, lockstep: bool) -> None:
        self.period_s = period_s
        self.lockstep = lockstep
        self.syncs = 0                          # lockstep: SYNCs counted (one period of watchdog time each)
        self._heard_wall_s: float | None = None
        self._producer_s = math.nan             # the producers' time, at the last call
        self._seen_wall_s = math.nan
        self._seen_syncs = 0

    @property
    def ticks_on_sync(self) -> bool:
        """Whether the timers must be looked at on every SYNC (their time moves with it)."""
        return self.lockstep

    def on_sync(self) -> None:
        self.syncs += 1

    def heard(self, wall_s: float) -> None:
        """A frame from the rig arrived (any: SYNC, set-point, heartbeat, NMT)."""
        self._heard_wall_s = wall_s

    def silent_s(self, wall_s: float) -> float:
        """Lockstep: wall time since the rig's last frame, which the watchdogs (counting SYNCs) cannot
        see; 0 in real time, where they run on the wall clock and notice a silent rig themselves."""
        last = self._heard_wall_s
        return wall_s - last if self.lockstep and last is not None else 0.0

    def watchdog_s(self, wall_s: float) -> float:
        return self.syncs * self.period_s if self.lockstep else wall_s

    def producer_s(self, wall_s: float) -> float:
        if not self.lockstep:
            return wall_s
        if math.isnan(self._producer_s):
            self._producer_s = wall_s
        else:
            by_syncs = (self.syncs - self._seen_syncs) * self.period_s
            self._producer_s += max(wall_s - self._seen_wall_s, by_syncs, 0.0)
        self._seen_wall_s = wall_s if not wall_s < self._seen_wall_s else self._seen_wall_s
        self._seen_syncs = self.syncs
        return self._producer_s

    def wall_until(self, producer_deadline_s: float, wall_s: float) -> float:
        """The wall time by which a producer deadline is due at the latest (its time never runs slower)."""
        return wall_s + max(0.0, producer_deadline_s - self.producer_s(wall_s))
