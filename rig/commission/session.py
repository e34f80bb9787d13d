"""One commissioning session: runs motions through the ordinary loop, one MCAP log each.

Every motion goes through `RigLoop` with the configured devices (CAN, or the
in-process model with `--sim`), the same `SafetySupervisor` as `rig run`, the
same estimator and the same log writer; only the controller and its reference
are the commissioning motion. Before anything moves, the session asks (or
`--yes` answers for it).
"""

from __future__ import annotations

import datetime as dt
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controllers.types import ValveLayout
from logs.record import CycleRecord, Event, EventLevel
from logs.sink import Sink
from plant_emulator.plant import Plant
from plant_emulator.sensors import SensorModel
from rig import build
from rig.clock import Clock, SimulatedClock, WallClock
from rig.config import ConfigError, RigConfig
from rig.loop import StopRequest
from rig.outcome import records_to_columns
from rig.rig_io import RigIO
from rig.run_log import log_path_for
from rig.sim_io import SimulatedRig

Columns = dict[str, np.ndarray]


class CommissionError(RuntimeError):
    """A step cannot go on: one line saying why and what to do; the valve is already safe."""


@dataclass
class MotionRun:
    """What a motion's run left: the cycle columns, the trip (None if none) and the log path."""

    columns: Columns
    trip: str | None
    log_path: Path | None
    events: list[Event]


class Session:
    """Devices, safety and logs for the steps; `config` is replaced as calibration accumulates."""

    def __init__(self, config: RigConfig, sim: bool = False, assume_yes: bool = False, progress: bool = True,
                 ask: Callable[[str], str] | None = None, io_factory: Callable[[RigConfig], RigIO] | None = None,
                 out=None, motion_sinks: Callable[[RigConfig], Sequence[Sink]] | None = None) -> None:
        self.config = config
        self._motion_sinks = motion_sinks   # more sinks for each motion (the service's live stream)
        self.sim = sim
        self.assume_yes = assume_yes
        self.progress = progress
        self.out = out or sys.stderr
        self._ask = ask
        self._io_factory = io_factory
        self._plant: Plant | None = None
        self._sensors: SensorModel | None = None
        self.logs: list[Path] = []
        self._stop = StopRequest()
        self._reversed = False
        if sim and io_factory is None:
            self._plant, self._sensors = _simulated_plant(config)
            # The emulator's wiring faults, in process too: a reversed valve, an encoder stuck from the start.
            faults = config.emulator.faults
            self._reversed = faults.reversed_valve
            if faults.stuck_encoder_after_s is not None:
                self._sensors.sample(self._plant.state, self._plant.supply_pa)
                self._sensors.freeze_encoder()

    # ------------------------------------------------------------------ facts

    @property
    def layout(self) -> ValveLayout:
        return ValveLayout(self.config.plant.valve.layout)

    @property
    def period_s(self) -> float:
        return self.config.loop.period_s

    @property
    def resolution_m(self) -> float:
        """The encoder's count as the rig decodes it."""
        if self.sim or self._io_factory is not None:
            return self.config.emulator.sensors.encoder_resolution_m
        from drivers.protocol import CanProtocol

        return CanProtocol(build.node_ids(self.config.can.nodes)).encoder_resolution_m

    def io(self, clock: Clock | None = None) -> RigIO:
        """The devices of one motion; clock: its loop's (a bus's heartbeats count on it)."""
        if self._io_factory is not None:
            return self._io_factory(self.config)
        if self._plant is not None:
            rig = SimulatedRig(self._plant, self._sensors,
                               encoder_zero_counts=self.config.calibration.encoder_zero_counts,
                               encoder_resolution_m=self.resolution_m)
            return _ReversedValve(rig) if self._reversed else rig
        return build.can_rig(self.config, clock)

    # --------------------------------------------------------------- talking

    def say(self, line: str) -> None:
        print(line, file=self.out, flush=True)

    def confirm(self, what: str) -> None:
        """Ask before the piston moves: one line saying what moves and how far."""
        self.say(f"about to move: {what}")
        if self.assume_yes:
            return
        if self._ask is None and not sys.stdin.isatty():
            raise CommissionError("the piston is about to move and nobody can be asked: run with --yes to allow it")
        answer = (self._ask or input)("proceed? [y/N] ").strip().lower()
        if answer not in ("y", "yes"):
            raise CommissionError(f"not confirmed: {what}")

    # ---------------------------------------------------------------- motion

    def run_motion(self, step: str, label: str, motion, soft_limits_m: tuple[float, float] | None = None,
                   arm_valve: bool = True) -> MotionRun:
        """Run one motion through the loop with rig run's safety; soft_limits_m widens them (stroke search)."""
        config = self.config
        lockstep = self.sim or self._io_factory is not None or config.loop.lockstep
        clock = SimulatedClock() if lockstep else WallClock(spin_s=config.loop.realtime.spin_s)
        io: _FaultResetOnStart | _ValveDisabled = _FaultResetOnStart(self.io(clock))
        if not arm_valve:
            io = _ValveDisabled(io)
        path = None
        if config.logging.enabled:
            mode = f"commission-{step}"
            stamp = dt.datetime.now().strftime("%Y%m%d-%H%M%S-%f")
            path = log_path_for(config, mode, Path(config.logging.directory) / f"{stamp}-{mode}-{label}.mcap")
        extra = [_Progress(self, step, label, config.loop.period_s, self.progress),
                 *(self._motion_sinks(config) if self._motion_sinks else ())]
        sinks = build.sinks(config, f"commission-{step}", log_path=path, extra=extra)
        if path is not None:
            self.logs.append(path)
        # A motion's reference starts where the piston is (no approach); a controller run approaches its start.
        loop = build.rig_loop(config, io, clock, sinks=list(sinks), stop=self._stop, motion=motion,
                              soft_limits_m=soft_limits_m)
        try:
            result = loop.run()
        finally:
            io.make_safe()
            io.close()
            sinks.close()
        return MotionRun(records_to_columns(result.records), result.trip, path, result.events)

    def run_controller(self, step: str, label: str, config: RigConfig) -> MotionRun:
        """The configured controller on the configured trajectory, as rig run drives it (verification)."""
        trajectory = build.trajectory(config)
        motion_like = _ControllerRun(build.controller(config), trajectory)
        saved = self.config
        self.config = config
        try:
            return self.run_motion(step, label, motion_like)
        finally:
            self.config = saved

    def request_stop(self, reason: str) -> None:
        """SIGINT/SIGTERM: the running motion trips (valve safe) and no further step starts."""
        self._stop.request(reason)

    @property
    def stop_reason(self) -> str | None:
        """Why a stop was requested (a signal, the service's e-stop), or None."""
        return self._stop.reason

    def replace_config(self, config: RigConfig) -> None:
        self.config = config

    def sim_truth(self) -> Plant | None:
        """The in-process plant (tests compare identified values with it); None on a bus."""
        return self._plant


class _ControllerRun:
    """A law and its trajectory in the shape run_motion takes (controller and trajectory in one)."""

    def __init__(self, controller, trajectory) -> None:
        self.controller = controller
        self.trajectory = trajectory
        self.layout = controller.layout
        self.duration_s = trajectory.duration_s
        self.finished = False

    def sample(self, t: float):
        return self.trajectory.sample(t)

    def reset(self) -> None:
        self.controller.reset()

    def update(self, t, state, reference):
        return self.controller.update(t, state, reference)


class _ReversedValve:
    """--sim with emulator.faults.reversed_valve: the valve wired the other way round."""

    def __init__(self, io: RigIO) -> None:
        self._io = io
        self.valve_count = io.valve_count

    def send(self, spool_m: tuple[float, ...], now_s: float) -> None:
        self._io.send(tuple(-u for u in spool_m), now_s)

    def __getattr__(self, name: str):
        return getattr(self._io, name)


class _FaultResetOnStart:
    """Each motion is a run of its own: between two, the valve misses the rig's heartbeat and latches
    its safe position, so every motion starts with a fault reset after bring-up (as a second rig run would)."""

    def __init__(self, io: RigIO) -> None:
        self._io = io
        self.valve_count = io.valve_count

    def configure(self, now_s: float) -> None:
        self._io.configure(now_s)
        reset = getattr(self._io, "reset_faults", None)
        if reset is not None:
            reset()

    def __getattr__(self, name: str):
        return getattr(self._io, name)


class _ValveDisabled:
    """The devices with the valve amplifier left disabled (the sensors step): nothing is commanded."""

    def __init__(self, io: RigIO) -> None:
        self._io = io
        self.valve_count = io.valve_count

    def arm(self, now_s: float) -> None:
        pass

    def send(self, spool_m: tuple[float, ...], now_s: float) -> None:
        pass

    def fault(self, now_s: float) -> str | None:
        reason = self._io.fault(now_s)
        # A disabled amplifier reports its safe position: here that is the point, not a fault.
        if reason is not None and reason.endswith(")") and "reports safe position" in reason:
            return None
        return reason

    def __getattr__(self, name: str):
        return getattr(self._io, name)


class _Progress:
    """A sink: one progress line a second of loop time (when enabled); warnings and trips always."""

    failed = None

    def __init__(self, session: Session, step: str, label: str, period_s: float, enabled: bool) -> None:
        self.session = session
        self.prefix = f"  {step}/{label}"
        self.every = max(1, int(round(1.0 / period_s)))
        self.enabled = enabled
        self._n = 0

    def write_event(self, event: Event) -> None:
        if event.level >= EventLevel.WARNING:
            self.session.say(f"  [{event.t_s:7.3f} s] {event.level.name.lower()}: {event.message}")

    def write_stats(self, stats) -> None:
        pass

    def close(self) -> None:
        pass

    def write_cycle(self, record: CycleRecord, frames=()) -> None:
        self._n += 1
        if self.enabled and self._n % self.every == 0:
            self.session.say(f"{self.prefix}: t {record.t_s:6.2f} s  x {record.position_m * 1e3:+8.2f} mm  "
                             f"v {record.velocity_mps:+6.3f} m/s  spool {record.sent_a_m * 1e3:+6.3f} mm  "
                             f"pA {record.pressure_a_pa / 1e5:5.2f}  pB {record.pressure_b_pa / 1e5:5.2f} bar")


def _simulated_plant(config: RigConfig) -> tuple[Plant, SensorModel]:
    """The in-process truth of --sim: plant.* with emulator.plant.* on top, the emulator's sensor models."""
    true_plant = config.true_plant()
    params, initial = build.plant_params(true_plant), build.initial_state(true_plant)
    try:
        plant = Plant(params, initial, substep_s=config.simulate.substep_s)
    except ValueError as exc:
        raise ConfigError(f"emulator.plant: {exc}") from None
    return plant, SensorModel(build.sensor_params(config.emulator.sensors))


def finite(values: np.ndarray) -> np.ndarray:
    return values[np.isfinite(values)]


def net_force(columns: Columns, area_a_m2: float, area_b_m2: float) -> np.ndarray:
    """Aa pA - Ab pB from the measured pressures."""
    return area_a_m2 * columns["pressure_a_pa"] - area_b_m2 * columns["pressure_b_pa"]


def nan_to(value: float, default: float) -> float:
    return default if value is None or math.isnan(value) else value
