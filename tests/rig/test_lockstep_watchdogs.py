"""Lockstep over CAN: the rig's and the valves' watchdogs count loop periods, not wall time.

The loop (SimulatedClock, as `rig run` in lockstep) drives the emulator's node in a thread on
python-can's `virtual` bus. A sink that sleeps stands for a slow or stalled machine: the verdict
must be the same as when nothing sleeps.
"""

from __future__ import annotations

import time
from dataclasses import replace
from typing import Any

from logs.record import CycleRecord
from logs.sink import MemorySink
from rig import build
from rig.clock import SimulatedClock
from rig.loop import LoopResult, StopRequest
from tests.rig.test_can_io import Emulator, virtual_config

# The plant rests at mid-stroke and the reference is the paper's cosine: 0.2 s of it moves nothing far.
LOCKSTEP = ("loop.lockstep=true", "safety.heartbeat_timeout_s=0.2", "emulator.heartbeat_timeout_s=0.2",
            "devices.consumer_heartbeat_s=0.2", "devices.rpdo_deadline_s=null", "safety.following_error_m=0.5")


class Stalls(MemorySink):
    """Sleeps wall time at the given cycles: the machine held the rig up there."""

    def __init__(self, stalls_s: dict[int, float]) -> None:
        super().__init__()
        self.stalls_s = stalls_s

    def write_cycle(self, record: CycleRecord, frames: Any = ()) -> None:
        super().write_cycle(record, frames)
        pause = self.stalls_s.pop(record.cycle, 0.0)
        if pause:
            time.sleep(pause)


def run_lockstep(*sets: str, duration_s: float, stalls_s: dict[int, float] | None = None,
                 wait_s: float | None = None, stop_emulator_at: int | None = None) -> tuple[LoopResult, Emulator]:
    config = virtual_config(*LOCKSTEP, *sets)
    emulator = Emulator(config)
    clock = SimulatedClock()
    io = build.can_rig(config, clock)
    if wait_s is not None:
        io.settings = replace(io.settings, lockstep_wait_s=wait_s)
    sink = Stalls(stalls_s or {})
    if stop_emulator_at is not None:
        sink.stalls_s[stop_emulator_at] = 0.0
        original = sink.write_cycle

        def stop_then_write(record: CycleRecord, frames: Any = ()) -> None:
            original(record, frames)
            if record.cycle == stop_emulator_at:
                emulator.stop()

        sink.write_cycle = stop_then_write  # type: ignore[method-assign]
    loop = build.rig_loop(config, io, clock, sinks=[sink], stop=StopRequest(), duration_s=duration_s)
    try:
        return loop.run(), emulator
    finally:
        io.close()
        emulator.stop()


def test_a_stalled_rig_trips_no_heartbeat_watchdog() -> None:
    # 0.5 s of wall time in one cycle, 2.5 heartbeat timeouts: on wall-time watchdogs the valve went safe
    # (EMCY 0x8130) and the rig found the devices' heartbeats late. Counted in loop periods, nothing happened.
    result, emulator = run_lockstep(duration_s=0.3, stalls_s={50: 0.5, 150: 0.5})
    assert result.trip is None, result.trip
    assert emulator.node.stats.heartbeat_trips == 0 and emulator.node.stats.deadline_trips == 0


def test_heartbeat_silence_trips_however_fast_the_loop_runs() -> None:
    # The whole run takes well under the 0.2 s heartbeat timeout of wall time on any machine fast enough
    # to run this suite: a wall-time watchdog never saw the silence, the loop-period one always does.
    result, _ = run_lockstep("emulator.faults.heartbeat_silence_after_s=0.1", duration_s=1.0)
    assert result.trip is not None and result.trip.startswith("heartbeat of "), result.trip
    # One timeout past the last heartbeat, which went within a heartbeat period (0.1 s) before the silence
    # (its phase follows the wall clock at bring-up); the margin is the arming's and the SYNCs' few periods.
    tripped_at = result.records[-1].t_s
    assert 0.1 - 0.1 + 0.2 - 0.05 <= tripped_at <= 0.1 + 0.2 + 0.05, tripped_at


def test_a_silent_peer_ends_a_lockstep_run_with_one_line() -> None:
    started = time.perf_counter()
    result, _ = run_lockstep(duration_s=5.0, wait_s=0.5, stop_emulator_at=100)
    assert result.trip is not None and result.trip.startswith("devices: peer silent: no answer from "), result.trip
    assert "0.5 s of wall time" in result.trip and "\n" not in result.trip
    assert time.perf_counter() - started < 60.0      # a guard against a hang, not a timing


def test_a_slow_sdo_answer_fails_no_lockstep_bring_up() -> None:
    # devices.sdo_timeout_s (0.3 s) is a real-time figure; in lockstep bring-up waits as long as a cycle does.
    config = virtual_config(*LOCKSTEP)
    emulator = Emulator(config)
    rx = emulator.node.devices["encoder"].sdo.rx_id
    answer = emulator.node._handlers[rx]

    def slowly(msg):
        time.sleep(0.5)
        return answer(msg)

    emulator.node._handlers[rx] = slowly
    io = build.can_rig(config, SimulatedClock())
    try:
        io.configure(0.0)
        assert io.bringup is not None and "encoder" in io.bringup.identities
    finally:
        io.close()
        emulator.stop()
