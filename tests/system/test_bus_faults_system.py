"""Bus faults between processes (udp_multicast in a private network namespace): a second master is
refused while a run goes on, and a device that went bus-off is back for the next run.
"""

from __future__ import annotations

import selectors
import subprocess
import time
from pathlib import Path

import pytest

from logs.reader import read_run
from tests.system.netns import NetNs
from tests.system.rig_processes import ROOT, UDP_CONFIG, overrides, rig_argv, run_rig, start_emulator, stop

pytestmark = [pytest.mark.system, pytest.mark.netns, pytest.mark.slow, pytest.mark.realtime]

def _second_masters(netns: NetNs, commands: dict[str, list[str]], timeout_s: float = 60.0) -> dict[str, tuple[int, str]]:
    """Each command started at once (side by side), then waited for: name -> (exit code, stderr)."""
    procs = {name: netns.popen(rig_argv(*argv), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=ROOT)
             for name, argv in commands.items()}
    done = {}
    for name, proc in procs.items():
        _, err = proc.communicate(timeout=timeout_s)
        done[name] = (proc.returncode, err)
    return done


def _wait_for_tracking(proc: subprocess.Popen, timeout_s: float = 60.0) -> list[str]:
    """Until the run's first progress line (a second of cycles: its SYNCs are on the bus); the lines read."""
    selector = selectors.DefaultSelector()
    selector.register(proc.stderr, selectors.EVENT_READ)
    lines: list[str] = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and selector.select(max(0.0, deadline - time.monotonic())):
        line = proc.stderr.readline()
        if not line:
            break
        lines.append(line)
        if line.startswith("t "):
            return lines
    raise AssertionError(f"the first run never reported a tracking second: {''.join(lines)[-600:]}")


# Lockstep, as rig test runs its cases (rig.testplan.targets): a run's figures then depend on nothing but
# its config, so "untouched" can be asserted as equal figures, not as figures within a spread.
LOCKSTEP = ["loop.lockstep=true", "loop.realtime.enabled=false", "safety.widen=[heartbeat_timeout_s]",
            "safety.heartbeat_timeout_s=3", "emulator.heartbeat_timeout_s=3", "devices.consumer_heartbeat_s=3"]
RUN_S = "20"      # long enough for three more rig processes to start and listen on a loaded machine
FIGURES = ("max_abs_error_m", "rms_error_m", "cycles")


def _lockstep_run(netns: NetNs, log: Path) -> subprocess.Popen:
    return netns.popen(rig_argv("run", str(UDP_CONFIG), "--log", str(log), "--duration", RUN_S, *overrides(LOCKSTEP)),
                       stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)


def _figures(log: Path) -> dict[str, float]:
    from logs.report import report

    figures = report(str(log))
    return {name: figures[name] for name in FIGURES}


def test_a_second_master_is_refused_and_the_run_going_on_is_untouched(netns: NetNs, tmp_path: Path) -> None:
    alone_log, first_log = tmp_path / "alone.mcap", tmp_path / "first.mcap"
    emulator = start_emulator(netns, UDP_CONFIG, *overrides(LOCKSTEP))
    try:
        alone = _lockstep_run(netns, alone_log)
        alone.communicate(timeout=300)
    finally:
        stop(emulator)
    assert alone.returncode == 0
    emulator = start_emulator(netns, UDP_CONFIG, *overrides(LOCKSTEP))
    try:
        first = _lockstep_run(netns, first_log)
        early = _wait_for_tracking(first)
        refused = _second_masters(netns, {
            "run": ["run", str(UDP_CONFIG), "--no-log", "--quiet", *overrides(LOCKSTEP)],
            "commission bus": ["commission", str(UDP_CONFIG), "bus", "--yes", "--calibration",
                               str(tmp_path / "calibration.yaml"), *overrides(LOCKSTEP)],
            "bus scan": ["bus", "scan", str(UDP_CONFIG)],
        })
        still_running = first.poll() is None
        _, err = first.communicate(timeout=300)
        err = "".join(early) + err
    finally:
        stop(emulator)
    assert still_running, "the first run ended before the others had listened: make it longer"
    for name, (code, stderr) in refused.items():
        lines = [line for line in stderr.splitlines() if "another master" in line]
        assert code == 1, f"rig {name}: exit {code}: {stderr[-1400:]}"
        assert len(lines) == 1 and "SYNC (0x080)" in lines[0] and "Hz" in lines[0], f"rig {name}: {stderr}"
    assert not (tmp_path / "calibration.yaml").exists()
    assert first.returncode == 0, err[-600:]
    run = read_run(first_log)
    assert run.complete and not [e for e in run.events if e.kind == "trip"]
    assert _figures(first_log) == pytest.approx(_figures(alone_log), rel=1e-9, abs=1e-12)


def test_after_a_bus_off_and_the_fault_reset_the_next_run_completes(netns: NetNs, tmp_path: Path) -> None:
    emulator = start_emulator(netns, UDP_CONFIG, "--fault", "bus_off_after_s=0.5", "--fault", "bus_off_for_s=1.0")
    try:
        tripped = run_rig(netns, tmp_path / "bus-off.mcap", "--quiet", "--duration", "3")
        time.sleep(1.0)   # the encoder comes back 1 s after it went: boot-up message, pre-operational
        again = run_rig(netns, tmp_path / "after.mcap", "--quiet", "--duration", "2")
    finally:
        stop(emulator)
        emulator_out = emulator.communicate(timeout=10)
    assert tripped.returncode == 1, tripped.stderr[-600:]
    trip_line = tripped.stderr.strip().splitlines()[-1]
    assert "encoder" in trip_line and ("sensor stale" in trip_line or "heartbeat" in trip_line), trip_line
    assert again.returncode == 0, f"{again.stderr[-600:]} / emulator: {emulator_out}"
    assert again.summary is not None and again.summary["trips"] == []
    resets = [e.message for e in read_run(tmp_path / "after.mcap").events if e.kind == "arm.fault_reset"]
    assert resets and "latched" in resets[0]     # the valve went safe when the tripped rig went quiet
