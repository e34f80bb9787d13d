"""Real-time options: what is asked for by default, the CPU rule, refusals as one warning each."""

from __future__ import annotations

import gc
import os

import pytest

from logs.summary import format_summary
from rig.clock import RealtimeRequest, apply_realtime, auto_cpu, outside_realtime, realtime_request, release_realtime
from rig.config import load_config


def realtime(*sets: str):
    return load_config(None, [f"loop.realtime.{item}" for item in sets]).loop.realtime


def test_auto_cpus_put_the_emulator_first_and_the_loop_last():
    assert auto_cpu("loop", {0, 1}) == 1 and auto_cpu("emulator", {0, 1}) == 0
    assert auto_cpu("loop", {2, 5, 7}) == 7 and auto_cpu("emulator", {2, 5, 7}) == 2
    assert auto_cpu("loop", {3}) is None and auto_cpu("emulator", {3}) is None   # one CPU: no pinning


def test_real_time_is_asked_for_by_default_rig_above_emulator():
    loop = realtime_request(realtime(), "loop", allowed={0, 1})
    emulator = realtime_request(realtime(), "emulator", allowed={0, 1})
    assert (loop.priority, loop.cpu, loop.lock_memory, loop.gc_mode) == (50, 1, True, "frozen")
    assert (emulator.priority, emulator.cpu) == (40, 0)
    assert loop.priority > emulator.priority
    assert loop.describe() == "SCHED_FIFO 50, CPU 1 (auto: last of 2), locked memory, gc frozen"


def test_opting_out_whole_or_per_option():
    assert realtime_request(realtime("enabled=false"), "loop", {0, 1}) == RealtimeRequest(gc_mode="enabled")
    partial = realtime_request(realtime("sched_fifo=false", "cpu=null", "lock_memory=false"), "loop", {0, 1})
    assert (partial.priority, partial.cpu, partial.lock_memory, partial.gc_mode) == (None, None, False, "frozen")
    chosen = realtime_request(realtime("cpu=0", "emulator_cpu=1"), "loop", {0, 1})
    assert (chosen.cpu, chosen.cpu_rule) == (0, "configured")
    assert realtime_request(realtime("cpu=0", "emulator_cpu=1"), "emulator", {0, 1}).cpu == 1


def test_lockstep_asks_for_no_scheduling():
    """Lockstep never sleeps a period: at SCHED_FIFO it would hold its CPU from every real-time process."""
    request = realtime_request(realtime(), "emulator", allowed={0, 1}, lockstep=True)
    assert (request.priority, request.cpu, request.lock_memory, request.gc_mode) == (None, None, False, "frozen")
    assert "lockstep" in request.describe()


def test_bad_real_time_values_are_config_errors():
    from rig.config import ConfigError

    with pytest.raises(ConfigError, match="loop.realtime.cpu"):
        realtime("cpu=-1")
    with pytest.raises(ConfigError, match="loop.realtime.emulator_cpu"):
        realtime("emulator_cpu=first")


def test_each_refused_option_is_one_warning_and_the_process_goes_on():
    policy, cpus = os.sched_getscheduler(0), os.sched_getaffinity(0)
    # Priority 0 is invalid for SCHED_FIFO and CPU 4095 does not exist: both are refused, wherever this runs.
    report = apply_realtime(RealtimeRequest(priority=0, cpu=4095, gc_mode="frozen"))
    try:
        assert report.sched_fifo is False and report.cpu_affinity is False and report.memory_locked is None
        assert len(report.notes) == 2 and all("\n" not in note and "refused" in note for note in report.notes)
        assert report.granted() == "gc frozen; REFUSED: SCHED_FIFO, CPU affinity"
        assert os.sched_getscheduler(0) == policy and os.sched_getaffinity(0) == cpus
    finally:
        release_realtime(report)
    assert gc.get_freeze_count() == 0


@pytest.mark.skipif(os.geteuid() != 0, reason="SCHED_FIFO needs root or CAP_SYS_NICE")
def test_granted_options_are_undone_by_release():
    policy, cpus = os.sched_getscheduler(0), os.sched_getaffinity(0)
    # Not mlockall: faulting in all of pytest's mappings would hold a CPU at SCHED_FIFO for seconds.
    report = apply_realtime(realtime_request(realtime("lock_memory=false"), "loop"))
    try:
        assert report.sched_fifo and os.sched_getscheduler(0) == os.SCHED_FIFO
        if len(cpus) > 1:
            assert os.sched_getaffinity(0) == {max(cpus)}
    finally:
        release_realtime(report)
    assert os.sched_getscheduler(0) == policy and os.sched_getaffinity(0) == cpus


@pytest.mark.skipif(os.geteuid() != 0, reason="SCHED_FIFO needs root or CAP_SYS_NICE")
def test_work_outside_the_cycle_runs_at_the_policy_from_before_and_the_loop_gets_fifo_back():
    policy, cpus = os.sched_getscheduler(0), os.sched_getaffinity(0)
    report = apply_realtime(realtime_request(realtime("lock_memory=false"), "loop"))
    try:
        with outside_realtime(report):
            assert os.sched_getscheduler(0) == policy
            assert len(cpus) < 2 or os.sched_getaffinity(0) == {max(cpus)}   # the CPU stays the loop's
        assert os.sched_getscheduler(0) == os.SCHED_FIFO
        assert os.sched_getparam(0).sched_priority == report.request.priority
    finally:
        release_realtime(report)
    assert os.sched_getscheduler(0) == policy
    refused = apply_realtime(RealtimeRequest(priority=None, gc_mode="enabled"))
    with outside_realtime(refused):   # nothing was granted: nothing to lower
        assert os.sched_getscheduler(0) == policy


def test_the_summary_table_says_what_was_asked_and_what_was_granted():
    report = apply_realtime(RealtimeRequest(priority=0, gc_mode="enabled"))
    table = format_summary({"cycles": 3, "realtime": report.summary()})
    assert "realtime asked    SCHED_FIFO 0, gc enabled" in table
    assert "realtime granted  gc enabled; REFUSED: SCHED_FIFO" in table
