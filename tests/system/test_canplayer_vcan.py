"""A candump-format export played by can-utils' `canplayer` on vcan0 is answered by `rig emulate`.

    ../shared/tools/uml-vcan/run -- .venv/bin/python -m pytest -m vcan tests/system/test_canplayer_vcan.py

The trace is a logged run of the rig (in process, on python-can's virtual bus, lockstep: bring-up,
NMT start, SYNCs, setpoints, heartbeats); canplayer sends every frame of it at its recorded pace,
devices' frames included (the emulator listens only to the rig's ids). The emulator is lockstep:
the guest's slow system calls delay its answers, and with a queue deep enough none is skipped.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

from logs.can_trace import export_can
from logs.reader import read_run
from tests.system.rig_processes import ROOT, HostProcesses, overrides, start_emulator, stop
from tests.traces.logged_run import logged_run

pytestmark = [pytest.mark.system, pytest.mark.vcan]

VCAN_CONFIG = ROOT / "configs" / "emulator-vcan.yaml"
EMULATOR = ["loop.realtime.enabled=false", "emulator.heartbeat_timeout_s=3"]
# The guest's default socket queue (208 KiB, ~270 CAN frames) overflows when a guest stall of 100-200 ms
# meets the recorded 4 frames a millisecond: 17 of 402 SYNCs were lost so (candump lost half the frames).
RECEIVE_QUEUE_BYTES = 8 << 20
RMEM_DEFAULT = Path("/proc/sys/net/core/rmem_default")


@contextmanager
def socket_queues(size: int) -> Iterator[None]:
    """Sockets opened inside get receive queues of at least `size` bytes (restored afterwards)."""
    before = RMEM_DEFAULT.read_text().strip()
    if int(before) < size:
        RMEM_DEFAULT.write_text(str(size))
    try:
        yield
    finally:
        RMEM_DEFAULT.write_text(before)


def test_canplayer_replays_an_export_that_rig_emulate_answers(tmp_path: Path) -> None:
    if not Path("/sys/class/net/vcan0").exists():
        pytest.skip("no vcan0 here (run inside ../shared/tools/uml-vcan/run)")
    if shutil.which("canplayer") is None:
        if os.environ.get("CI"):
            pytest.fail("canplayer (Debian's can-utils) is missing: tools/install-system-deps installs it")
        pytest.skip("canplayer (can-utils) is not installed")
    log, trace = tmp_path / "run.mcap", tmp_path / "run.log"
    logged_run(log, remote_frame=False)
    result = export_can(log, trace)          # candump log, interface can0
    syncs = int(np.count_nonzero(read_run(log).frames.arbitration_id == 0x080))

    with socket_queues(RECEIVE_QUEUE_BYTES):
        emulator = start_emulator(HostProcesses(), VCAN_CONFIG, "--lockstep", *overrides(EMULATOR),
                                  ready_timeout_s=120)
        try:
            played = subprocess.run(["canplayer", "-I", str(trace), "vcan0=can0"], capture_output=True, text=True,
                                    timeout=300)
        finally:
            out, err = stop(emulator)
    assert played.returncode == 0, played.stderr
    served = re.search(r"(\d+) SYNCs served", out)
    assert served, out + err
    assert result.frames > 1500 and syncs > 350
    assert int(served.group(1)) == syncs, out
