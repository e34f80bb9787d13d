"""The emulator's timers in lockstep: watchdogs count SYNCs, never the machine's speed.

The node runs on the fake clock of test_node; "wall time" below is that clock, moved by the test,
so a fast machine (many SYNCs, little wall time) and a slow one (the reverse) are both exact here.
"""

from __future__ import annotations

import pytest

from drivers import NmtState
from plant_emulator.node import EMCY_HEARTBEAT_ERROR
from plant_emulator.node_time import TimerClock
from tests.plant_emulator.test_node import Setup, make_setup, started


@pytest.fixture
def lockstep():
    made: list[Setup] = []

    def factory(**kwargs) -> Setup:
        s = started(make_setup(lockstep=True, **kwargs))
        made.append(s)
        return s

    yield factory
    for s in made:
        for bus in s.buses:
            bus.shutdown()


def heartbeats(s: Setup, frames) -> int:
    ids = {s.rig.protocol.ids.heartbeat[role] for role in ("encoder", "pressures", "valve_a")}
    return sum(m.arbitration_id in ids for m in frames)


def test_the_valves_rig_heartbeat_watch_counts_syncs_not_wall_time(lockstep) -> None:
    s = lockstep(rig_heartbeat_timeout_s=0.3, period_s=1e-3)
    s.rig.heartbeat()
    s.cycle(spool_m=(0.5e-3,), dt_s=0.0)
    s.step(5.0)                                     # a slow machine: seconds of wall time, no SYNC
    assert s.node.commands() == pytest.approx((0.5e-3,), abs=1e-7) and s.node.stats.heartbeat_trips == 0
    for _ in range(290):                            # a fast one: 0.29 s of SYNCs in no wall time at all
        s.cycle(spool_m=(0.5e-3,), dt_s=0.0)
    assert s.node.stats.heartbeat_trips == 0
    for _ in range(20):                             # past 0.3 s of SYNCs without the rig's heartbeat
        s.cycle(spool_m=(0.5e-3,), dt_s=0.0)
    assert s.node.stats.heartbeat_trips == 1 and s.node.commands() == (0.0,)
    assert s.rig.emcy.active["valve_a"].error_code == EMCY_HEARTBEAT_ERROR


def test_the_rpdo_deadline_counts_syncs_not_wall_time(lockstep) -> None:
    s = lockstep(rpdo_deadline_s=0.01, period_s=1e-3)
    s.cycle(spool_m=(0.5e-3,), dt_s=0.0)
    s.step(3.0)                                      # the rig held up between its set-point and the next SYNC
    s.cycle(spool_m=(0.5e-3,), dt_s=0.0)
    assert s.node.stats.deadline_trips == 0
    for _ in range(12):                              # SYNCs without a set-point: 12 ms of loop time
        s.cycle(dt_s=0.0)
    assert s.node.stats.deadline_trips == 1 and s.node.commands() == (0.0,)


def test_heartbeats_go_every_period_of_syncs_and_of_wall_time_alike(lockstep) -> None:
    s = lockstep(heartbeat_period_s=0.1, period_s=1e-3)
    idle = [m for _ in range(10) for m in s.step(0.05)]          # bring-up: no SYNC, wall time only
    assert heartbeats(s, idle) >= 3 * 4
    s.cycle(spool_m=(0.0,), dt_s=0.0)
    running = [m for _ in range(1000) for m in s.cycle(spool_m=(0.0,), dt_s=0.0)[1]]   # 1 s of SYNCs, no wall time
    s.step()
    running += s.rig.receive()
    assert 3 * 9 <= heartbeats(s, running) <= 3 * 11               # ten per device: one per 0.1 s of SYNCs
    slow = [m for _ in range(20) for m in s.cycle(spool_m=(0.0,), dt_s=0.05)[1]]     # 20 SYNCs over 1 s of wall
    assert heartbeats(s, slow) >= 3 * 9                            # never fewer than the wall clock asks


def test_a_rig_silent_for_the_wall_guard_loses_its_valves(lockstep) -> None:
    s = lockstep(lockstep_silence_s=5.0)
    s.rig.heartbeat()
    s.cycle(spool_m=(0.5e-3,), dt_s=0.0)
    s.step(4.9)
    assert s.node.commands() == pytest.approx((0.5e-3,), abs=1e-7)
    s.step(0.2)                                        # 5.1 s of wall time without a frame from the rig
    assert s.node.commands() == (0.0,) and s.node.stats.silence_trips == 1
    assert s.rig.emcy.active["valve_a"].error_code == EMCY_HEARTBEAT_ERROR
    assert s.node.nmt_state["valve_a"] == NmtState.PRE_OPERATIONAL
    assert "without a frame from the rig" in s.node.summary()


def test_a_disabled_valve_is_no_business_of_the_wall_guard(lockstep) -> None:
    s = lockstep(lockstep_silence_s=1.0)
    s.cycle(spool_m=(0.5e-3,), dt_s=0.0)
    s.rig.valves[0].disable()                          # the run ended: the rig disabled the valve
    s.step()
    s.step(10.0)
    assert s.node.stats.silence_trips == 0 and s.node.nmt_state["valve_a"] == NmtState.OPERATIONAL


def test_real_time_timers_are_the_wall_clock() -> None:
    timers = TimerClock(1e-3, lockstep=False)
    timers.on_sync()
    assert timers.watchdog_s(12.5) == timers.producer_s(12.5) == 12.5
    assert timers.silent_s(99.0) == 0.0 and not timers.ticks_on_sync


def test_lockstep_producer_time_never_runs_slower_than_either_clock() -> None:
    timers = TimerClock(1e-3, lockstep=True)
    assert timers.producer_s(100.0) == 100.0
    for _ in range(500):
        timers.on_sync()
    assert timers.producer_s(100.1) == pytest.approx(100.5)       # SYNCs ran ahead of the wall clock
    assert timers.producer_s(101.1) == pytest.approx(101.5)       # then the wall clock, with no SYNC
    assert timers.producer_s(101.0) == pytest.approx(101.5)       # a clock read late never steps it back
    assert timers.watchdog_s(500.0) == pytest.approx(0.5)
    assert timers.wall_until(101.6, 101.1) == pytest.approx(101.2)
