"""./demo's orchestration: `rig run` starts only once `rig emulate` says it is ready, and the demo's exit
code is rig run's. A stand-in `rig` (RIG=...) makes the emulator slow to start, as a cold one is."""

from __future__ import annotations

import os
import signal
import subprocess
from pathlib import Path

import pytest

from tests.system.netns import unavailable_reason

ROOT = Path(__file__).resolve().parents[2]

# emulate: ready only after 3 s (a cold start's imports), then serves until SIGTERM (exit 0 as rig emulate);
# run: fails like a bring-up with no answer unless the emulator is ready, else exits with $RUN_EXIT.
FAKE_RIG = """#!/usr/bin/env bash
case "$1" in
  simulate) echo "simulated" ;;
  emulate) sleep 3; touch "$MARK"; echo "emulator ready on fake"; trap 'echo "emulator stopped"; exit 0' TERM
           while :; do sleep 0.1; done ;;
  run) [ -f "$MARK" ] || { echo "rig run: TRIP: no SDO answer" >&2; exit 1; }; exit "$RUN_EXIT" ;;
esac
"""


def _default_signals() -> None:
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_DFL)


@pytest.mark.slow
@pytest.mark.parametrize("run_exit", [0, 1])
def test_demo_waits_for_the_emulator_and_exits_as_rig_run(tmp_path: Path, run_exit: int) -> None:
    reason = unavailable_reason()
    if reason:
        pytest.skip(reason)
    fake = tmp_path / "rig"
    fake.write_text(FAKE_RIG)
    fake.chmod(0o755)
    env = {**os.environ, "RIG": str(fake), "MARK": str(tmp_path / "ready"), "RUN_EXIT": str(run_exit)}
    done = subprocess.run([str(ROOT / "demo")], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300,
                          preexec_fn=_default_signals)   # the stand-in is bash: it cannot trap a signal ignored on entry
    assert "no SDO answer" not in done.stderr, done.stdout + done.stderr
    assert done.returncode == run_exit, done.stdout + done.stderr
    assert "emulator ready" in done.stdout and "emulator stopped" in done.stdout
