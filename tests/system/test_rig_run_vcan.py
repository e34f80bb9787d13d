"""`rig run` against `rig emulate` over real SocketCAN vcan0 (inside User-mode Linux).

    ../shared/tools/uml-vcan/run -- .venv/bin/python -m pytest -m vcan tests/system

The guest has one slow CPU (system calls ~30x dearer), so this proves the SocketCAN
path — kernel filters, timestamps, NMT/heartbeat bring-up, the safe stop — at a
250 Hz loop with loose bounds; it is no timing measurement.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from logs.reader import read_run
from logs.record import LoopState
from rig.config import load_config
from tests.system.rig_processes import ROOT, HostProcesses, overrides, run_rig, start_emulator, stop

pytestmark = [pytest.mark.system, pytest.mark.vcan]

VCAN_CONFIG = ROOT / "configs" / "emulator-vcan.yaml"
SLOW_GUEST = ["loop.period_s=0.004", "loop.sensor_wait_s=0.003", "safety.stale_cycles=25",
              "safety.heartbeat_timeout_s=1.0", "emulator.heartbeat_timeout_s=1.0"]


def test_rig_run_over_vcan(tmp_path: Path) -> None:
    if not Path("/sys/class/net/vcan0").exists():
        pytest.skip("no vcan0 here (run inside ../shared/tools/uml-vcan/run)")
    host = HostProcesses()
    emulator = start_emulator(host, VCAN_CONFIG, *overrides(SLOW_GUEST), ready_timeout_s=120)
    try:
        log = tmp_path / "vcan.mcap"
        result = run_rig(host, log, *overrides(SLOW_GUEST), "--quiet", config=VCAN_CONFIG, timeout_s=300)
    finally:
        stop(emulator)
    assert result.returncode == 0, result.stderr
    assert result.summary["trips"] == []
    # The guest's timing is no measurement (it stalls 5-20 ms every few tens of ms; simulate gives
    # 1.7 mm at 250 Hz, runs here 1.7-3.4 mm): tracking only has to stay inside the following-error
    # limit, which no trip already implies.
    assert result.summary["max_abs_error_m"] < load_config(VCAN_CONFIG).safety.following_error_m
    run = read_run(log)
    tracking = run.cycles["state"] == int(LoopState.RUN)
    # Every cycle the run made is in the log, to the trajectory's end (the guest's stalls skip slots).
    assert run.complete and int(tracking.sum()) == result.summary["cycles"]
    assert run.cycles["t_s"][tracking][-1] > 1.99
    assert run.frames.to_can_frames(), "raw frames with kernel timestamps are logged"
