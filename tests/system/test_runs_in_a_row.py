"""Plain `rig run`s, one after the other, against one `rig emulate` left running (udp_multicast, netns).

Each run starts where the last one left the piston: the first (fresh emulator, piston at the
trajectory's start) tracks at once; every later one first approaches from where the last ended,
after resetting the valve's fault latched when the last rig's heartbeat stopped.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from logs.reader import read_run
from logs.record import LoopState
from tests.system.netns import NetNs
from tests.system.rig_processes import STALL_SIGNS, run_rig, skipped_share, start_emulator, stop, timing_stall

pytestmark = [pytest.mark.system, pytest.mark.netns, pytest.mark.slow, pytest.mark.realtime]

RUNS = 10
TRAJECTORY_START_M = -0.5        # the paper's cosine in configs/emulator-udp.yaml
# A run silenced by a stalled CPU (the shared VM, or another process at SCHED_FIFO on the
# emulator's or the loop's CPU) trips on staleness or a late heartbeat; it is repeated, at most this often in the sequence, and
# the repeat approaches from wherever the tripped run stopped.
STALL_REPEATS = 2


def last_tracked_position(log: Path) -> float:
    cycles = read_run(log).cycles
    tracking = cycles["state"] == int(LoopState.RUN)
    return float(cycles["position_m"][tracking][-1])


def test_ten_runs_in_a_row_each_approach_from_where_the_last_ended(netns: NetNs, tmp_path: Path) -> None:
    emulator = start_emulator(netns)
    try:
        ended_at = None
        repeats: list[str] = []
        i = 0
        while i < RUNS:
            log = tmp_path / f"run{i + 1}-{len(repeats)}.mcap"
            result = run_rig(netns, log, "--quiet")
            last_line = result.stderr.strip().splitlines()[-1:]
            stalled = any(sign in result.stderr for sign in STALL_SIGNS)
            if result.returncode == 1 and stalled and len(repeats) < STALL_REPEATS:
                repeats.append(f"run {i + 1}: {last_line}")
                ended_at = math.nan      # the trip stopped the piston wherever it was: next, approach from there
                continue
            assert result.returncode == 0, f"run {i + 1} of {RUNS}: {last_line} (repeated: {repeats})"
            summary, run = result.summary, read_run(log)
            assert run.complete and summary["trips"] == []
            resets = [e.message for e in run.events if e.kind == "arm.fault_reset"]
            assert len(resets) == 1
            approach = summary["approach"]
            if ended_at is None:
                assert approach is None                       # a fresh emulator rests at the start
                assert "latched" not in resets[0]
            elif not math.isnan(ended_at):
                assert approach is not None, f"run {i + 1} did not approach from {ended_at:+.4f} m"
                assert approach["from_m"] == pytest.approx(ended_at, abs=5e-3)
                assert approach["to_m"] == pytest.approx(TRAJECTORY_START_M)
                # The last rig's heartbeat stopped: its valve latched a fault, this run cleared it.
                assert "valve A had latched a fault" in resets[0]
                states = run.cycles["state"]
                first_run = int(np.argmax(states == int(LoopState.RUN)))
                assert (states[:first_run] == int(LoopState.APPROACH)).all()
            ended_at = last_tracked_position(log)
            if summary["max_abs_error_m"] < 5e-3:                 # tracking as good as from rest
                i += 1
                continue
            # Beyond it only when the loop skipped slots (a stalled machine, as a stalled trip is): then
            # the run is repeated, from where it ended.
            stall = timing_stall(log)
            what = f"run {i + 1} of {RUNS}: {summary['max_abs_error_m'] * 1e3:.2f} mm, beyond 5 mm"
            if stall is None:
                pytest.fail(f"{what} with its loop on time")
            if len(repeats) >= STALL_REPEATS:
                pytest.skip(f"the machine could not give real time while it ran: {what} after {stall} "
                            f"({skipped_share(log):.1%} of its slots); repeated before: {repeats}")
            repeats.append(f"{what} after {stall}")
    finally:
        stop(emulator)
