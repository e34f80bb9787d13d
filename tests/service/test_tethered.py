"""A command the service starts (its health checks) ends when the service dies, instead of staying on the
bus as a second master at the next start."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

PARENT = """
import subprocess, sys, os
child = subprocess.Popen([sys.executable, "-m", "rig.service.tethered", str(os.getpid()), "emulate",
                          "configs/emulator-udp.yaml", "--set", "can.interface=virtual", "--set", "can.channel=t",
                          "--set", "loop.realtime.enabled=false"],
                         stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
print(child.pid, child.stdout.readline(), flush=True)     # its first line: it is up
os._exit(0)                      # the service dies without a word to its children
"""


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"


def test_a_tethered_command_ends_with_its_parent() -> None:
    parent = subprocess.run([sys.executable, "-c", PARENT], capture_output=True, text=True, cwd=ROOT, timeout=120)
    pid = int(parent.stdout.split()[0])
    assert "emulator ready" in parent.stdout, parent.stdout
    deadline = time.monotonic() + 30
    while alive(pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not alive(pid), "the command outlived the process that started it"


def test_a_tethered_command_whose_parent_is_gone_already_does_not_start() -> None:
    done = subprocess.run([sys.executable, "-m", "rig.service.tethered", "1", "--version"], capture_output=True,
                          text=True, cwd=ROOT, timeout=60)
    assert done.returncode != 0 and "rig " not in done.stdout
