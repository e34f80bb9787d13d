"""Runs start from where the piston is: the approach move, its refusal, the fault reset at arming."""

from __future__ import annotations

from itertools import pairwise
from pathlib import Path

import pytest

from controllers.trajectories import ApproachLimits
from logs.record import EventLevel, LoopState
from logs.sink import MemorySink
from rig.clock import SimulatedClock
from rig.config import load_config
from rig.estimation import TruthEstimation
from rig.loop import LoopSettings, RigLoop
from rig.safety import SafetyLimits, SafetySupervisor
from rig.simulate import simulate
from tests.rig.fakes import FakeIO, ProportionalLaw, RampTrajectory

PAPER = Path(__file__).resolve().parents[2] / "configs" / "paper.yaml"
LIMITS = SafetyLimits(soft_limits_m=(-0.5, 0.5), braking_mps2=50.0, following_error_m=0.05, stale_cycles=5,
                      pressure_range_pa=(0.3e5, 8e5), max_spool_m=1e-3)
APPROACH = ApproachLimits(max_velocity_mps=0.2, max_acceleration_mps2=2.0, max_jerk_mps3=50.0, settle_s=0.05)


class FaultedIO(FakeIO):
    """A fake whose piston rests at `position` and whose valve has latched a fault."""

    def __init__(self, clock, position: float, faulted: bool = False) -> None:
        super().__init__(clock)
        self.position = position
        self.faulted = faulted
        self.resets = 0

    def reset_faults(self) -> list[str]:
        self.resets += 1
        self.log.append(("reset", self.clock.now()))
        return ["A"] if self.faulted else []


def run_from(position: float, enabled: bool = True, faulted: bool = False):
    clock = SimulatedClock()
    io, sink = FaultedIO(clock, position, faulted), MemorySink()
    settings = LoopSettings(period_s=1e-3, duration_s=0.1, sensor_wait_s=5e-4, overrun_trip_after=0,
                            arm_fresh_cycles=3, approach=APPROACH, approach_enabled=enabled)
    loop = RigLoop(io, clock, ProportionalLaw(), RampTrajectory(), TruthEstimation(), SafetySupervisor(LIMITS),
                   settings, sinks=[sink])
    return loop.run(), io, sink


def states(sink: MemorySink) -> list[str]:
    return [e.message.split(":")[0] for e in sink.events if e.kind == "state"]


def test_away_from_the_start_the_loop_approaches_then_tracks() -> None:
    result, io, sink = run_from(0.2)
    assert result.trip is None and states(sink) == ["ARM", "APPROACH", "RUN", "STOP"]
    approach = [r for r in result.records if r.state == int(LoopState.APPROACH)]
    tracking = [r for r in result.records if r.state == int(LoopState.RUN)]
    assert approach and len(tracking) == 101
    assert approach[0].theta1_m == pytest.approx(0.2) and approach[-1].theta1_m == pytest.approx(0.0)
    assert approach[-1].t_s == pytest.approx(-1e-3) and tracking[0].t_s == 0.0     # tracking time starts at 0
    assert all(b.t_s - a.t_s == pytest.approx(1e-3) for a, b in pairwise(approach + tracking[:1]))
    assert max(abs(r.theta2_mps) for r in approach) <= 0.2 + 1e-12
    assert abs(tracking[0].position_m) < 0.01     # it got there (the fake P law lags 20 mm at 0.2 m/s)
    message = next(e.message for e in sink.events if e.message.startswith("APPROACH"))
    assert "+0.2000 m" in message and "+0.0000 m" in message


def test_at_the_start_tracking_begins_at_once() -> None:
    result, _, sink = run_from(0.0005)                                   # inside the 1 mm tolerance
    assert result.trip is None and states(sink) == ["ARM", "RUN", "STOP"]
    assert all(r.state == int(LoopState.RUN) for r in result.records)


def test_no_approach_refuses_with_both_positions_and_never_commands() -> None:
    result, io, _ = run_from(0.2, enabled=False)
    assert result.final_state is LoopState.FAULT and result.records == []
    assert result.trip.startswith("refused before start") and "+0.2000 m" in result.trip and "+0.0000 m" in result.trip
    assert "\n" not in result.trip and not [entry for entry in io.log if entry[0] == "send"]


@pytest.mark.parametrize("faulted", [False, True])
def test_arming_resets_latched_valve_faults_and_says_so(faulted: bool) -> None:
    result, io, sink = run_from(0.0, faulted=faulted)
    assert result.trip is None and io.resets == 1
    order = [entry[0] for entry in io.log]
    assert order.index("reset") < order.index("arm") < order.index("send")
    event = next(e for e in sink.events if e.kind == "arm.fault_reset")
    assert ("valve A had latched a fault" in event.message) is faulted
    assert event.level is (EventLevel.WARNING if faulted else EventLevel.INFO)


def test_simulate_approaches_from_an_initial_state_away_from_the_start() -> None:
    outcome = simulate(load_config(PAPER, ["plant.initial.position_m=0.1"]))
    assert outcome.trip is None
    summary = outcome.summary
    assert summary["approach"]["from_m"] == pytest.approx(0.1, abs=1e-6)
    assert summary["approach"]["to_m"] == pytest.approx(-0.5)
    assert summary["cycles"] == 2001 and summary["max_abs_error_m"] < 6e-3   # tracking as from rest at -0.5 m
    at_start = simulate(load_config(PAPER)).summary
    assert at_start["approach"] is None


def test_a_piston_resting_on_its_end_stop_beyond_the_soft_limits_approaches() -> None:
    # Commissioned soft limits keep a margin to the stops; the paper's piston starts on its -0.5 m stop.
    outcome = simulate(load_config(PAPER, ["safety.soft_limits_m=[-0.47,0.47]", "trajectory.amplitude_m=0.4"]))
    assert outcome.trip is None, outcome.trip
    assert outcome.summary["approach"]["from_m"] == pytest.approx(-0.5)
    assert outcome.summary["approach"]["to_m"] == pytest.approx(-0.4)
