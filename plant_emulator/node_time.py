"""Model time of the emulator: when the plant runs and how far it is advanced.

The model clock starts when a valve amplifier is first enabled (at power-on for
self-starting devices): until then the plant rests in its initial state, as with
the supply shut off, so a run starts from the state a simulation starts from.
Real time: model time follows the wall clock from then (t_model = now - origin).
Lockstep: exactly one period per SYNC, the first SYNC samples t = 0 without
advancing, so SYNC k sees t = (k - 1) period, as `rig simulate` samples.
"""

from __future__ import annotations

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
