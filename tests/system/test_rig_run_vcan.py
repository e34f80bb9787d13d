"""`rig run` against `rig emulate` over real SocketCAN vcan0 (inside User-mode Linux).

    ../shared/tools/uml-vcan/run -- .venv/bin/python -m pytest -m vcan tests/system

The guest has one slow CPU (system calls ~30x dearer), so this proves the SocketCAN
path — kernel filters, timestamps, NMT/heartbeat bring-up, the safe stop — at a
250 Hz loop with loose bounds; it is no timing measurement.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from logs.reader import read_run
from logs.record import LoopState
from rig.config import load_config
from tests.system.guest_gate import skip_unless_the_guest_can_run_a_loop
from tests.system.rig_processes import (
    ROOT,
    HostProcesses,
    emulator_fell_behind,
    overrides,
    run_rig,
    start_emulator,
    stop,
    timing_stall,
)

pytestmark = [pytest.mark.system, pytest.mark.vcan]

VCAN_CONFIG = ROOT / "configs" / "emulator-vcan.yaml"
# The guest stalls its one CPU for 65-230 ms at times (more while the host rations this VM's CPU after heavy
# work: a CI run tripped all three attempts on 50 stale cycles = 0.2 s after 217-228 ms stalls): 125 cycles =
# 0.5 s of staleness is allowed here (past its ordinary 0.2 s: widened; the valves' RPDO deadline follows it),
# and nothing is locked in memory (mlockall buys a guest no timing, and it costs its RAM). Tracking is still
# bounded by the following error.
SLOW_GUEST = ["loop.period_s=0.004", "loop.sensor_wait_s=0.003",
              "safety.widen=[stale_cycles]", "safety.stale_cycles=125",
              "loop.realtime.lock_memory=false", "trajectory.amplitude_m=0.45",   # 0.5 m ends on the soft limit
              "safety.heartbeat_timeout_s=1.0", "emulator.heartbeat_timeout_s=1.0"]


GUEST_STALL_S = 0.05   # an encoder frame this old: the guest held the emulator (seen: up to 180 ms)
ATTEMPTS = 3


def run_once(log: Path):
    """The run's result and the emulator's output (its summary says whether it fell behind)."""
    host = HostProcesses()
    emulator = start_emulator(host, VCAN_CONFIG, *overrides(SLOW_GUEST), ready_timeout_s=120)
    try:
        result = run_rig(host, log, *overrides(SLOW_GUEST), "--quiet", config=VCAN_CONFIG, timeout_s=300)
    finally:
        out, _ = stop(emulator)
    return result, out


def test_rig_run_over_vcan(tmp_path: Path) -> None:
    """The SocketCAN path end to end; a trip is excused (and the run repeated) only after a guest stall.

    The guest's timing is no measurement (it stalls 5-20 ms every few tens of ms, now and then
    over 100 ms; simulate gives 1.7 mm at 250 Hz, runs here 1.3-7.8 mm): tracking only has to
    stay inside the following-error limit, which no trip already implies.
    """
    if not Path("/sys/class/net/vcan0").exists():
        pytest.skip("no vcan0 here (run inside ../shared/tools/uml-vcan/run)")
    skip_unless_the_guest_can_run_a_loop(0.004)
    stalled = []
    for attempt in range(ATTEMPTS):
        log = tmp_path / f"vcan{attempt}.mcap"
        result, emulator_output = run_once(log)
        if result.returncode == 0:
            break
        assert log.exists(), f"rig run wrote no log (exit {result.returncode}): {result.stderr}"
        stall = (timing_stall(log, max_age_s=GUEST_STALL_S, period_s=0.004, count_skips=False)
                 or emulator_fell_behind(emulator_output))
        assert stall is not None, result.stderr
        stalled.append(f"{result.stderr.strip().splitlines()[-1]} after {stall}")
    else:
        # Every attempt ran over vcan0 until a guest stall (seen up to 630 ms after the suite's heavy part)
        # tripped it: the SocketCAN path still has to be whole in the last one (brought up, armed, the valve
        # driven in closed loop (the approach or the trajectory), kernel-stamped frames logged, the valve left
        # safe); the tracking figures of a full run are not this guest's to give.
        print(f"tripped in all {ATTEMPTS} attempts, each after a guest stall: " + "; ".join(stalled))
        run = read_run(log)
        controlled = np.isin(run.cycles["state"], [int(LoopState.APPROACH), int(LoopState.RUN)])
        assert run.complete and int(controlled.sum()) > 0, "never armed: the valve was never driven"
        assert int(run.cycles["state"][-1]) == int(LoopState.FAULT), "the trip's safe stop is the last record"
        assert run.frames.to_can_frames(), "raw frames with kernel timestamps are logged"
        return
    assert result.summary["trips"] == []
    assert result.summary["max_abs_error_m"] < load_config(VCAN_CONFIG).safety.following_error_m
    run = read_run(log)
    tracking = run.cycles["state"] == int(LoopState.RUN)
    # Every cycle the run made is in the log, to the trajectory's end (the guest's stalls skip slots).
    assert run.complete and int(tracking.sum()) == result.summary["cycles"]
    assert run.cycles["t_s"][tracking][-1] > 1.99
    assert run.frames.to_can_frames(), "raw frames with kernel timestamps are logged"
