"""What the loop hands the logger each cycle, and the run's events.

Every mode (simulate, run against the emulator, run on the rig) fills the same
record, so logs of all three read the same way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum

NAN = math.nan


class LoopState(IntEnum):
    """Device-like states of the rig loop (see rig.loop): CONFIGURE, ARM, [APPROACH,] RUN, STOP or FAULT.

    APPROACH (the move from where the piston was to the trajectory's start) is numbered last so
    that logs written before it existed read unchanged.
    """

    CONFIGURE = 0
    ARM = 1
    RUN = 2
    STOP = 3
    FAULT = 4
    APPROACH = 5


@dataclass(slots=True)
class CycleRecord:
    """One control cycle. SI units; nan where a value does not exist in this mode."""

    cycle: int
    t_s: float                      # trajectory time: 0 when tracking starts, < 0 while approaching
    # reference
    theta1_m: float = NAN
    theta2_mps: float = NAN
    theta3_mps2: float = NAN
    omega: float = NAN
    # measured and estimated state
    position_m: float = NAN
    velocity_mps: float = NAN
    acceleration_mps2: float = NAN
    pressure_a_pa: float = NAN
    pressure_b_pa: float = NAN
    pressure_supply_pa: float = NAN
    # the plant's true state, known only in simulation
    true_position_m: float = NAN
    true_velocity_mps: float = NAN
    # commands: computed by the controller, sent after safety, reported by the valve
    command_a_m: float = NAN
    command_b_m: float = NAN
    sent_a_m: float = NAN
    sent_b_m: float = NAN
    spool_actual_a_m: float = NAN
    spool_actual_b_m: float = NAN
    breakaway: bool = False
    correction: float = 1.0
    # timing
    lateness_s: float = 0.0
    compute_s: float = 0.0
    io_out_s: float = 0.0           # part of compute_s spent in the sending I/O calls (SYNC, setpoints)
    age_encoder_s: float = NAN
    age_pressure_s: float = NAN
    age_valve_s: float = NAN
    frames_received: int = 0
    frames_missing: int = 0
    overrun: bool = False
    state: int = int(LoopState.RUN)
    control_s: float = NAN          # part of compute_s in state estimation + controller.update (observer included)
    position_lag_s: float = NAN     # how many seconds before this cycle's SYNC the position taken was sampled


@dataclass(frozen=True, slots=True)
class CanFrame:
    """A raw frame as seen by the rig, with its driver/kernel timestamp."""

    timestamp_s: float
    arbitration_id: int
    data: bytes
    is_extended_id: bool = False
    is_error_frame: bool = False
    is_rx: bool = True              # False: sent by the rig
    is_remote_frame: bool = False


class EventLevel(IntEnum):
    INFO = 0
    WARNING = 1
    ERROR = 2


@dataclass(frozen=True, slots=True)
class Event:
    """A state change, trip, warning or overrun; `kind` is a short machine-readable tag."""

    t_s: float
    level: EventLevel
    kind: str
    message: str


@dataclass(slots=True)
class LoopStats:
    """Running loop statistics, written every second and at the end."""

    t_s: float
    cycles: int = 0
    overruns: int = 0
    frames_lost: int = 0
    frames_bad: int = 0
    lateness_p50_s: float = NAN
    lateness_p99_s: float = NAN
    lateness_max_s: float = NAN
    compute_p50_s: float = NAN
    compute_p99_s: float = NAN
    bus_load: float = NAN
    extra: dict[str, float] = field(default_factory=dict)
