"""The loop with fake devices: states, trips, timing records, never a blind command."""

from __future__ import annotations

import statistics
import time
from itertools import pairwise

import pytest

from controllers.types import Command
from logs.record import LoopState
from logs.sink import MemorySink
from rig.clock import SimulatedClock
from rig.estimation import TruthEstimation
from rig.loop import LoopSettings, RigLoop, StopRequest, slots_missed
from rig.safety import SafetyLimits, SafetySupervisor
from tests.rig.fakes import FailingSink, FakeIO, ProportionalLaw, RampTrajectory

LIMITS = SafetyLimits(
    soft_limits_m=(-0.5, 0.5), braking_mps2=50.0, following_error_m=0.05, stale_cycles=5,
    pressure_range_pa=(0.3e5, 8e5), max_spool_m=1e-3,
)


def make_loop(io=None, clock=None, trajectory=None, sink=None, stop=None, overrun_trip_after=0):
    clock = clock or SimulatedClock()
    io = io or FakeIO(clock)
    settings = LoopSettings(period_s=1e-3, duration_s=0.1, sensor_wait_s=5e-4, overrun_trip_after=overrun_trip_after,
                            arm_fresh_cycles=3)
    loop = RigLoop(io, clock, ProportionalLaw(), trajectory or RampTrajectory(), TruthEstimation(),
                   SafetySupervisor(LIMITS), settings, sinks=[sink] if sink else [], stop=stop)
    return loop, io


def test_runs_to_completion_and_ends_safe() -> None:
    sink = MemorySink()
    loop, io = make_loop(sink=sink)
    result = loop.run()
    assert result.trip is None and result.final_state is LoopState.STOP
    assert result.cycles == 101 and len(sink.cycles) == 101
    assert io.safe_calls >= 1 and io.log[-1][0] == "safe"
    assert [e.message.split(":")[0] for e in sink.events if e.kind == "state"] == ["ARM", "RUN", "STOP"]
    assert sink.cycles[-1].t_s == pytest.approx(0.1)


def test_no_command_before_arming_and_fresh_sensors() -> None:
    clock = SimulatedClock()
    io = FakeIO(clock)
    loop, _ = make_loop(io=io, clock=clock)
    loop.run()
    kinds = [kind for kind, _ in io.log]
    assert kinds.index("arm") < kinds.index("send")


def test_a_sensor_missing_from_the_start_fails_arming_without_a_command() -> None:
    clock = SimulatedClock()
    io = FakeIO(clock, stale_after_cycle=0)          # the encoder never answers
    loop, _ = make_loop(io=io, clock=clock)
    result = loop.run()
    assert result.trip == "devices: sensors not fresh within 2 s of arming (last: encoder missing, pressure fresh)"
    assert result.final_state is LoopState.FAULT and result.records == []
    assert "send" not in [kind for kind, _ in io.log] and io.log[-1][0] == "safe"


def test_stale_encoder_trips_within_the_staleness_limit() -> None:
    clock = SimulatedClock()
    io = FakeIO(clock, stale_after_cycle=40)
    loop, _ = make_loop(io=io, clock=clock)
    result = loop.run()
    assert result.final_state is LoopState.FAULT
    assert "no fresh encoder frame" in result.trip
    stale_cycles = [r for r in result.records if r.frames_missing]
    assert len(stale_cycles) == LIMITS.stale_cycles
    assert io.log[-1][0] == "safe"


def test_device_fault_and_stop_request_trip() -> None:
    clock = SimulatedClock()
    result = make_loop(io=FakeIO(clock, fault_at_cycle=20), clock=clock)[0].run()
    assert result.trip == "valve EMCY 0x5000"
    stop = StopRequest()
    stop.request("e-stop: SIGINT")
    stop.request("e-stop: SIGINT again")     # a second Ctrl-C changes nothing
    result = make_loop(stop=stop)[0].run()
    assert result.final_state is LoopState.FAULT and "SIGINT" in result.trip


def test_trajectory_beyond_soft_limits_is_refused_before_start() -> None:
    loop, io = make_loop(trajectory=RampTrajectory(duration_s=1.0, speed_mps=1.0))
    result = loop.run()
    assert result.trip.startswith("refused before start")
    assert not any(kind == "send" for kind, _ in io.log)


def test_log_failure_trips_cleanly() -> None:
    sink = FailingSink(fail_after=30)
    result = make_loop(sink=sink)[0].run()
    assert "No space left" in result.trip and result.cycles == 30


class StallingClock(SimulatedClock):
    """Wakes 3.5 ms late once, as a stalled VM would."""

    def __init__(self) -> None:
        super().__init__()
        self.stalled = False

    def wait_until(self, deadline_s: float) -> float:
        woke = super().wait_until(deadline_s)
        if not self.stalled and deadline_s > 0.05:
            self.stalled = True
            self._t = deadline_s + 3.5e-3
            return self._t
        return woke


def test_late_wakeup_skips_missed_cycles_instead_of_bursting() -> None:
    clock = StallingClock()
    sink = MemorySink()
    loop, _ = make_loop(clock=clock, sink=sink)
    result = loop.run()
    cycles = [r.cycle for r in result.records]
    gaps = [b - a for a, b in pairwise(cycles)]
    assert max(gaps) == 4 and gaps.count(4) == 1
    assert result.overruns >= 3
    assert any(e.kind == "overrun.skip" for e in sink.events)
    late = [r for r in result.records if r.lateness_s > 0]
    assert len(late) == 1 and late[0].lateness_s == pytest.approx(0.5e-3)
    from logs.summary import summarize
    columns = {name: [getattr(r, name) for r in result.records] for name in ("cycle", "t_s", "state")}
    assert summarize(columns, None)["slots_skipped"] == 3


@pytest.mark.parametrize("late_s, expected", [
    (0.0, (0, 0.0)), (0.9e-3, (0, 0.9e-3)), (1.0e-3, (1, 0.0)), (3.5e-3, (3, 0.5e-3)),
])
def test_slots_missed_holds_instead_of_bursting(late_s: float, expected: tuple[int, float]) -> None:
    skipped, lateness = slots_missed(late_s, 0.0, 1e-3)
    assert skipped == expected[0] and lateness == pytest.approx(expected[1], abs=1e-9)


class SlowSendIO(FakeIO):
    """Its sending calls take a known minimum time (a slow transport)."""

    SEND_S = 2e-4

    def trigger(self, cycle: int, now_s: float) -> None:
        super().trigger(cycle, now_s)
        _busy(self.SEND_S)

    def send(self, spool_m: tuple[float, ...], now_s: float) -> None:
        super().send(spool_m, now_s)
        _busy(self.SEND_S)


def _busy(seconds: float) -> None:
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        pass


def test_compute_splits_out_the_time_of_the_sending_io_calls() -> None:
    clock = SimulatedClock()
    loop, _ = make_loop(io=SlowSendIO(clock), clock=clock)
    records = loop.run().records
    for record in records:
        assert record.io_out_s >= 2 * SlowSendIO.SEND_S        # SYNC trigger + setpoint send
        assert record.compute_s >= record.io_out_s              # part of the cycle's own work
    plain, _ = make_loop()
    # The median, not every cycle: a stalled vCPU can hold any one cycle of a fast fake for ms.
    assert statistics.median(r.io_out_s for r in plain.run().records) < 2 * SlowSendIO.SEND_S


class OverrunningIO(FakeIO):
    """Every cycle's collect takes longer than the period (a device that answers too slowly)."""

    def collect(self, cycle: int, wait_until_s: float):
        _busy(1.2e-3)
        return super().collect(cycle, wait_until_s)


def test_consecutive_overruns_trip_when_configured_and_are_counted_otherwise() -> None:
    clock = SimulatedClock()
    loop, io = make_loop(io=OverrunningIO(clock), clock=clock, overrun_trip_after=3)
    result = loop.run()
    assert result.trip == "3 consecutive overruns (loop.overrun_trip_after = 3)"
    assert result.final_state is LoopState.FAULT and len(result.records) == 3
    assert all(r.overrun for r in result.records) and io.log[-1][0] == "safe"
    clock = SimulatedClock()
    counting, _ = make_loop(io=OverrunningIO(clock), clock=clock)
    result = counting.run()
    assert result.trip is None and result.overruns == len(result.records) == 101


def test_every_sink_gets_every_cycle_and_event_in_order() -> None:
    first, second = MemorySink(), MemorySink()
    clock = SimulatedClock()
    loop = RigLoop(FakeIO(clock), clock, ProportionalLaw(), RampTrajectory(), TruthEstimation(), SafetySupervisor(LIMITS),
                   LoopSettings(period_s=1e-3, duration_s=0.05, sensor_wait_s=5e-4, overrun_trip_after=0,
                                arm_fresh_cycles=1), sinks=[first, second])
    result = loop.run()
    assert len(first.cycles) == result.cycles == 51
    assert first.cycles == second.cycles == result.records
    assert [e.message for e in first.events] == [e.message for e in second.events] == [e.message for e in result.events]


class _ClippingLaw(ProportionalLaw):
    """Asks for five times the valve's stroke; sends the stroke."""

    def update(self, t, state, reference):
        return Command((self.max_spool_m,), requested_m=(5 * self.max_spool_m,))


def test_the_log_holds_the_requested_command_next_to_the_one_sent() -> None:
    clock = SimulatedClock()
    sink = MemorySink()
    loop = RigLoop(FakeIO(clock), clock, _ClippingLaw(), RampTrajectory(), TruthEstimation(), SafetySupervisor(LIMITS),
                   LoopSettings(period_s=1e-3, duration_s=0.01, sensor_wait_s=5e-4, overrun_trip_after=0,
                                arm_fresh_cycles=1), sinks=[sink])
    loop.run()
    record = sink.cycles[0]
    assert record.command_a_m == pytest.approx(5e-3) and record.sent_a_m == pytest.approx(1e-3)
