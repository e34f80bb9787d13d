"""Tracking after an approach move tracks as well as a run started at the trajectory's start.

The approach (state APPROACH) follows its own move from its own t = 0; the controller must see one
time running on across the switch to RUN. It once saw the trajectory's t = 0 again: the force
observer then corrected without predicting and adapted its Coulomb level with a negative dt
(blowing up), the PID's integral froze for the approach's length, and `rig simulate
configs/paper.yaml` with the observer from 0 m tripped on a 50 mm following error.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

import numpy as np
import pytest

from logs.record import LoopState
from logs.sink import MemorySink
from rig.clock import SimulatedClock
from rig.config import load_config
from rig.estimation import TruthEstimation
from rig.loop import LoopSettings, RigLoop
from rig.outcome import records_to_columns
from rig.safety import SafetySupervisor
from rig.simulate import simulate
from tests.rig.fakes import ProportionalLaw, RampTrajectory
from tests.rig.test_approach import APPROACH, LIMITS, FaultedIO

PAPER = Path(__file__).resolve().parents[2] / "configs" / "paper.yaml"
OBSERVER = ("controller.friction_compensation=observer", "logging.enabled=false")
FS45_FC20 = ("plant.friction.static_n=45", "plant.friction.coulomb_n=20")
EQ17 = ("plant.valve.layout=two_three_port", "controller.name=eq17")
PID = ("controller.name=pid",)
TOLERANCE_M = 1e-3       # after an approach: within 1 mm of the run that starts at the start


@cache
def tracking(*overrides: str) -> dict:
    """Trip, max |error| of the tracking (RUN) cycles and the chamber pressures at the switch to RUN."""
    outcome = simulate(load_config(PAPER, [*OBSERVER, *overrides]))
    c = records_to_columns(outcome.result.records)
    run = c["state"] == int(LoopState.RUN)
    error = c["true_position_m"][run] - c["theta1_m"][run]
    first = int(np.argmax(run))
    return {"trip": outcome.trip, "approach": outcome.summary["approach"], "cycles": int(np.sum(run)),
            "max": float(np.max(np.abs(error))) if error.size else float("inf"),
            "pressures": (float(c["pressure_a_pa"][max(first - 1, 0)]), float(c["pressure_b_pa"][max(first - 1, 0)]))}


def assert_tracks_as_from_the_start(start_m: float, *overrides: str) -> None:
    """The reference run starts at rest at the trajectory's start with the chamber pressures the
    approach left: with static friction the seal then holds the approach's last force (the Coulomb
    force of its direction, ~-20 N here), and the tracking must break away against it in either run."""
    approached = tracking(*overrides, f"plant.initial.position_m={start_m}")
    pa, pb = approached["pressures"]
    reference = tracking(*overrides, f"plant.initial.pressure_a_pa={pa!r}", f"plant.initial.pressure_b_pa={pb!r}")
    assert reference["trip"] is None and reference["approach"] is None
    assert approached["trip"] is None, approached["trip"]
    assert approached["approach"] is not None
    assert approached["cycles"] == reference["cycles"]
    assert approached["max"] <= reference["max"] + TOLERANCE_M, (approached["max"], reference["max"])


def test_without_friction_an_approach_costs_under_a_mm_against_the_configured_start() -> None:
    at_start, approached = tracking(), tracking("plant.initial.position_m=0.0")
    assert at_start["approach"] is None and approached["trip"] is None
    assert approached["max"] <= at_start["max"] + TOLERANCE_M


@pytest.mark.parametrize("friction", [(), FS45_FC20], ids=["viscous", "fs45_fc20"])
@pytest.mark.parametrize("law", [(), EQ17], ids=["eq16", "eq17"])
def test_observer_after_an_approach_from_mid_stroke(law: tuple[str, ...], friction: tuple[str, ...]) -> None:
    assert_tracks_as_from_the_start(0.0, *law, *friction)


@pytest.mark.slow
@pytest.mark.parametrize("start_m", [-0.45, 0.25, 0.45])
@pytest.mark.parametrize("friction", [(), FS45_FC20], ids=["viscous", "fs45_fc20"])
@pytest.mark.parametrize("law", [(), EQ17], ids=["eq16", "eq17"])
def test_observer_after_an_approach_from_other_starts(law: tuple[str, ...], friction: tuple[str, ...],
                                                      start_m: float) -> None:
    assert_tracks_as_from_the_start(start_m, *law, *friction)


@pytest.mark.parametrize("friction", [(), FS45_FC20], ids=["viscous", "fs45_fc20"])
def test_pid_with_the_observer_after_an_approach(friction: tuple[str, ...]) -> None:
    assert_tracks_as_from_the_start(0.0, *PID, *friction)


class TimeRecordingLaw(ProportionalLaw):
    """The proportional law that remembers the times it was handed."""

    def __init__(self) -> None:
        super().__init__()
        self.times: list[float] = []

    def update(self, t, state, reference):
        self.times.append(t)
        return super().update(t, state, reference)


def test_the_controller_time_runs_on_across_the_approach_to_run_switch() -> None:
    clock, law, sink = SimulatedClock(), TimeRecordingLaw(), MemorySink()
    settings = LoopSettings(period_s=1e-3, duration_s=0.1, sensor_wait_s=5e-4, overrun_trip_after=0,
                            arm_fresh_cycles=3, approach=APPROACH)
    loop = RigLoop(FaultedIO(clock, 0.05), clock, law, RampTrajectory(), TruthEstimation(),
                   SafetySupervisor(LIMITS), settings, sinks=[sink])
    result = loop.run()
    assert result.trip is None
    states = [r.state for r in sink.cycles]
    assert int(LoopState.APPROACH) in states and int(LoopState.RUN) in states
    steps = np.diff(law.times)
    assert np.all(steps > 0.0)                                   # never back, never standing still
    assert np.allclose(steps, 1e-3)                              # one period apart, also at the switch
    assert law.times[-1] == pytest.approx(0.1)                   # tracking time: RUN ends at duration_s
    assert [r.t_s for r in sink.cycles if r.state == int(LoopState.RUN)][0] == 0.0
