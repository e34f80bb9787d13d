"""The loop's view of the devices: one protocol, a simulated and a CAN implementation.

Like a pyvisa-sim backend, the simulated rig is a first-class peer of the real
one: the loop cannot tell them apart, so what passes in simulation exercises
exactly the loop code that runs on a cylinder.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

from logs.record import CanFrame

NAN = math.nan


@dataclass(slots=True)
class Sample:
    """What one cycle collected. Times are in the loop clock's base; nan = never received."""

    position_m: float = NAN
    pressure_a_pa: float = NAN
    pressure_b_pa: float = NAN
    pressure_supply_pa: float = NAN
    spool_actual_m: tuple[float, ...] = ()
    position_time_s: float = NAN
    pressure_time_s: float = NAN
    valve_time_s: float = NAN
    fresh_position: bool = False
    fresh_pressure: bool = False
    # A fresh position may answer the previous SYNC (it came after that cycle's wait): how much earlier
    # than this cycle's SYNC it was sampled. The estimation takes it at that time, not now.
    position_lag_s: float = 0.0
    frames_received: int = 0
    frames_missing: int = 0
    frames: Sequence[CanFrame] = ()
    # The plant's truth: only a simulation knows it (nan on a bus).
    true_position_m: float = NAN
    true_velocity_mps: float = NAN
    true_acceleration_mps2: float = NAN


@dataclass
class DeviceReport:
    """Counters and facts the IO layer reports at the end of a run."""

    frames_bad: int = 0
    bus_load: float = NAN
    peak_bus_load: float = NAN     # the highest load of one window (CanRig: safety.max_bus_load's measure)
    details: dict[str, float] = field(default_factory=dict)


class RigIO(Protocol):
    """The devices as the loop drives them (see DESIGN.md's one-cycle data flow)."""

    valve_count: int

    def configure(self, now_s: float) -> None:
        """Bring the bus up and find the devices (raise RigIOError with one line if absent)."""
        ...

    def reset_faults(self) -> list[str]:
        """Clear latched valve faults (control word fault reset) before arming; the valves that had one."""
        ...

    def arm(self, now_s: float) -> None:
        """Enable the valve amplifier(s) at their safe setpoint."""
        ...

    def trigger(self, cycle: int, now_s: float) -> None:
        """Start a cycle (send SYNC)."""
        ...

    def collect(self, cycle: int, wait_until_s: float) -> Sample:
        """This cycle's sensor frames, waiting at most until wait_until_s."""
        ...

    def send(self, spool_m: tuple[float, ...], now_s: float) -> None:
        """Send the valve setpoint(s)."""
        ...

    def fault(self, now_s: float) -> str | None:
        """A device-side reason to stop: EMCY, missing heartbeat, e-stop frame (None if all well)."""
        ...

    def make_safe(self) -> None:
        """Valve(s) to the safe setpoint and amplifier(s) disabled. Never raises."""
        ...

    def take_frames(self) -> Sequence[CanFrame]:
        """Frames sent and received since the last collect (at the end: the safe command's); () without a bus."""
        ...

    def close(self) -> DeviceReport: ...


class RigIOError(RuntimeError):
    """The devices could not be brought up or answered wrongly; one line for the user."""


class BusInUseError(RigIOError):
    """Another master was heard on the bus before this one sent anything: a refusal to start (exit 1)."""
