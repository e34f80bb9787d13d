"""`rig simulate`: the loop, the controller and the plant model in one process, simulated clock."""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from logs.record import CycleRecord, Event
from plant_emulator.plant import Plant, choose_kernel
from plant_emulator.sensors import SensorModel
from rig import build
from rig.clock import SimulatedClock
from rig.config import RigConfig
from rig.estimation import SensorEstimation, StateEstimation, TruthEstimation
from rig.loop import LoopResult, RigLoop
from rig.safety import SafetySupervisor
from rig.sim_io import SimulatedRig

_FIELDS = [f.name for f in fields(CycleRecord)]


@dataclass
class RunOutcome:
    summary: dict[str, Any]
    trip: str | None
    result: LoopResult
    log_path: Path | None


def simulate(config: RigConfig, log_path: str | Path | None = None, write_log: bool = False) -> RunOutcome:
    """Run the configured case on the model; the returned summary has the keys of `rig run --json`."""
    trajectory = build.trajectory(config)
    controller = build.controller(config)
    rig = simulated_rig(config)
    loop = RigLoop(
        io=rig,
        clock=SimulatedClock(),
        controller=controller,
        trajectory=trajectory,
        estimation=estimation_for(config),
        safety=SafetySupervisor(build.safety_limits(config)),
        settings=build.loop_settings(config, trajectory),
    )
    wall_start = time.perf_counter()
    result = loop.run()
    wall_s = time.perf_counter() - wall_start
    summary = summarize_run(result.records, result.events, config)
    summary["wall_s"] = wall_s
    summary["real_time_factor"] = summary["simulated_s"] / wall_s if wall_s > 0 else float("inf")
    written = None
    if write_log or log_path is not None:
        written = _write_log(config, result, log_path)
        summary["log"] = str(written)
    return RunOutcome(summary=summary, trip=result.trip, result=result, log_path=written)


def simulated_rig(config: RigConfig, duration_s: float | None = None) -> SimulatedRig:
    true_plant = config.true_plant()
    params, initial = build.plant_params(true_plant), build.initial_state(true_plant)
    substep_s = config.simulate.substep_s
    kernel = choose_kernel(config.simulate.plant_kernel, expected_substeps(config, duration_s))
    if kernel == "numba":
        # A throwaway step loads numba's compiled integrator now, not inside the timed run.
        Plant(params, initial, substep_s=substep_s).advance(config.loop.period_s, (0.0,) * params.valve_count)
    plant = Plant(params, initial, substep_s=substep_s, kernel=kernel)
    sensors = None
    if config.simulate.sensors == "modelled":
        sensors = SensorModel(build.sensor_params(config.emulator.sensors))
    return SimulatedRig(
        plant, sensors,
        encoder_zero_counts=config.emulator.sensors.encoder_zero_counts,
        encoder_resolution_m=config.emulator.sensors.encoder_resolution_m,
    )


def expected_substeps(config: RigConfig, duration_s: float | None = None) -> int:
    """RK4 substeps a run of the configured case will take (the plant's share of its cost)."""
    period = config.loop.period_s
    seconds = duration_s if duration_s is not None else config.trajectory.duration_s + config.trajectory.hold_s
    return math.ceil(seconds / period + 10) * max(1, math.ceil(period / config.simulate.substep_s - 1e-9))


def estimation_for(config: RigConfig) -> StateEstimation:
    if config.simulate.sensors == "ideal":
        return TruthEstimation()
    return estimation_for_sensors(config)


def estimation_for_sensors(config: RigConfig) -> StateEstimation:
    """What real (or modelled) sensors allow: velocity and acceleration from the encoder."""
    return SensorEstimation(build.differentiator(config))


def records_to_columns(records: Sequence[CycleRecord]) -> dict[str, np.ndarray]:
    rows = [tuple(getattr(r, name) for name in _FIELDS) for r in records]
    if not rows:
        return {name: np.zeros(0) for name in _FIELDS}
    table = np.array(rows, dtype=float)
    return {name: table[:, i] for i, name in enumerate(_FIELDS)}


def summarize_run(records: Sequence[CycleRecord], events: Sequence[Event], config: RigConfig) -> dict[str, Any]:
    from logs.summary import summarize

    return summarize(records_to_columns(records), max_spool_m=config.plant.valve.max_spool_m, events=list(events))


def _write_log(config: RigConfig, result: LoopResult, log_path: str | Path | None) -> Path:
    from rig.run_log import write_simulation_log

    return write_simulation_log(config, result, log_path)
