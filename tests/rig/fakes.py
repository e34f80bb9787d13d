"""Small fakes for loop tests: an IO whose piston follows the spool command, a fixed law."""

from __future__ import annotations

import math
from dataclasses import dataclass

from controllers.types import Command, Reference, State, ValveLayout
from logs.sink import MemorySink
from rig.rig_io import DeviceReport, Sample


class FakeIO:
    """Position integrates the spool command (1 m/s per mm); pressures constant."""

    valve_count = 1

    def __init__(self, clock, stale_after_cycle: int | None = None, fault_at_cycle: int | None = None) -> None:
        self.clock = clock
        self.position = 0.0
        self.spool = 0.0
        self.log: list[tuple[str, float]] = []
        self.stale_after_cycle = stale_after_cycle
        self.fault_at_cycle = fault_at_cycle
        self.cycle = -1
        self.armed = False
        self.safe_calls = 0

    def configure(self, now_s: float) -> None:
        self.log.append(("configure", now_s))

    def reset_faults(self) -> list[str]:
        return []

    def arm(self, now_s: float) -> None:
        self.armed = True
        self.log.append(("arm", now_s))

    def trigger(self, cycle: int, now_s: float) -> None:
        self.cycle = cycle
        self.position += self.spool * 1e3 * 1e-3

    def collect(self, cycle: int, wait_until_s: float) -> Sample:
        now = self.clock.now()
        fresh = self.stale_after_cycle is None or cycle < self.stale_after_cycle
        return Sample(
            position_m=self.position, pressure_a_pa=4e5, pressure_b_pa=4e5, pressure_supply_pa=6e5,
            spool_actual_m=(self.spool,), position_time_s=now if fresh else math.nan,
            pressure_time_s=now, valve_time_s=now, fresh_position=fresh, fresh_pressure=True,
            frames_received=3 if fresh else 2, frames_missing=0 if fresh else 1,
            true_position_m=self.position, true_velocity_mps=self.spool * 1e3, true_acceleration_mps2=0.0,
        )

    def send(self, spool_m: tuple[float, ...], now_s: float) -> None:
        self.log.append(("send", now_s))
        self.spool = spool_m[0]

    def fault(self, now_s: float) -> str | None:
        if self.fault_at_cycle is not None and self.cycle >= self.fault_at_cycle:
            return "valve EMCY 0x5000"
        return None

    def make_safe(self) -> None:
        self.safe_calls += 1
        self.spool = 0.0
        self.log.append(("safe", self.clock.now()))

    def take_frames(self) -> tuple[()]:
        return ()

    def close(self) -> DeviceReport:
        return DeviceReport()


@dataclass
class ProportionalLaw:
    """u = -gain * (x - theta), saturated."""

    gain: float = 0.01
    layout: ValveLayout = ValveLayout.FIVE_PORT
    max_spool_m: float = 1e-3

    def reset(self) -> None:
        pass

    def update(self, t: float, state: State, reference: Reference) -> Command:
        u = -self.gain * (state.x1 - reference.theta1)
        return Command((max(-self.max_spool_m, min(self.max_spool_m, u)),))


@dataclass
class RampTrajectory:
    duration_s: float = 0.1
    speed_mps: float = 0.1

    def sample(self, t: float) -> Reference:
        t = min(t, self.duration_s)
        return Reference(self.speed_mps * t, self.speed_mps, 0.0, 0.0)


@dataclass
class FailingSink(MemorySink):
    """A memory sink whose disk fills up after `fail_after` cycles."""

    fail_after: int = 30

    @property
    def failed(self) -> str | None:
        if len(self.cycles) >= self.fail_after:
            return "writing runs/x.mcap failed: No space left on device"
        return None
