"""A full log disk (a tiny tmpfs mounted here): rig simulate and rig run end cleanly and say what the file holds.

- simulate on a disk that fills, and on one already full: one line, the summary still printed;
- run on a full disk: refused before the bus is even opened (no frame on the bus, valve never armed);
- run on a disk that fills part-way (another writer fills it): the trip comes at the loop's next cycle
  after the writer process's failed write, the valve ends disabled, the message says what the file holds.

Needs root (mount); skipped otherwise.
"""

from __future__ import annotations

import contextlib
import errno
import itertools
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from drivers.device_side import DeviceSide, SetpointFrame
from drivers.protocol import CanProtocol
from logs.reader import read_run
from rig.cli import EXIT_TRIP, EXIT_USER_ERROR, main
from rig.config import load_config
from rig.emulate import build_node, node_params, open_port

ROOT = Path(__file__).resolve().parents[2]
PAPER = str(ROOT / "configs" / "paper.yaml")
_channels = itertools.count()


@contextlib.contextmanager
def tmpfs(size: str) -> Iterator[Path]:
    where = Path(tempfile.mkdtemp(prefix="rig-hardening-disk-"))
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)],
                          capture_output=True, text=True)
    if done.returncode != 0:
        where.rmdir()
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.strip()}")
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], check=False)
        where.rmdir()


def fill(directory: Path, name: str = "filler") -> int:
    """Write into directory until the disk is full; the bytes written."""
    written = 0
    with open(directory / name, "wb", buffering=0) as out:
        block = b"\0" * 4096
        try:
            while True:
                written += out.write(block)
        except OSError as exc:
            assert exc.errno == errno.ENOSPC
    return written


def _one_line(err: str, command: str) -> str:
    assert "Traceback" not in err, err
    lines = [line for line in err.splitlines() if line.startswith(f"rig {command}: ")]
    assert len(lines) == 1, err
    return lines[0]


pytestmark = pytest.mark.skipif(os.geteuid() != 0, reason="mounting a tmpfs needs root")


def test_simulate_on_a_disk_that_fills_prints_the_summary_and_one_line(capsys) -> None:
    with tmpfs("200k") as disk:
        code = main(["simulate", PAPER, "--set", f"logging.directory={disk}", "--set", "trajectory.hold_s=8"])
        out, err = capsys.readouterr()
        line = _one_line(err, "simulate")
        logs = list(disk.glob("*.mcap"))
        holds = read_run(logs[0]).n_cycles if logs else 0
    assert code == EXIT_USER_ERROR
    assert "max |position error|" in out           # the summary is still printed
    assert "log disk full" in line
    assert (f"holds {holds} cycles" in line) if holds else ("nothing" in line or "not kept" in line), line


def test_simulate_on_a_full_disk_prints_the_summary_and_one_line(capsys) -> None:
    with tmpfs("200k") as disk:
        fill(disk)
        code = main(["simulate", PAPER, "--set", f"logging.directory={disk}", "--json"])
        out, err = capsys.readouterr()
    line = _one_line(err, "simulate")
    summary = json.loads(out)
    assert code == EXIT_USER_ERROR
    assert "max_abs_error_m" in summary and "log disk full" in summary["log_error"]
    assert "log disk full" in line and "was not kept" in line, line


class Bystander:
    """Another node on the bus: records every frame the rig sends."""

    def __init__(self, bus_kwargs: dict) -> None:
        self.bus = can.Bus(**bus_kwargs)
        self.side = DeviceSide(CanProtocol())

    def frames(self) -> list[can.Message]:
        seen = []
        while (msg := self.bus.recv(0.0)) is not None:
            seen.append(msg)
        return seen

    def setpoints(self, frames: list[can.Message]) -> list[SetpointFrame]:
        parsed = [self.side.parse(msg) for msg in frames]
        return [f for f in parsed if isinstance(f, SetpointFrame)]


def _virtual(*sets: str) -> list[str]:
    channel = f"hardening-disk-{os.getpid()}-{next(_channels)}"
    return ["--set", "can.interface=virtual", "--set", f"can.channel={channel}", "--set", "can.bitrate=1000000",
            *[a for s in sets for a in ("--set", s)]]


def test_run_on_a_full_disk_is_refused_before_the_bus_is_opened(capsys) -> None:
    args = _virtual()
    config = load_config(PAPER, args[1::2])
    bystander = Bystander(config.can.bus_kwargs())
    try:
        with tmpfs("200k") as disk:
            fill(disk)
            code = main(["run", PAPER, *args, "--set", f"logging.directory={disk}", "--quiet"])
            _, err = capsys.readouterr()
            left = list(disk.glob("*.mcap"))
        frames = bystander.frames()
    finally:
        bystander.bus.shutdown()
    line = _one_line(err, "run")
    assert code == EXIT_USER_ERROR and "log disk" in line and "free" in line, line
    assert frames == [], "the rig sent frames although its log had no room"
    assert left == []


class Emulator:
    """The emulator's node serving in a background thread."""

    def __init__(self, config) -> None:
        self.node = build_node(config, open_port(config, node_params(config)))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self.node.run, args=(self._stop.is_set,), daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self.node.port.close()


def fill_once_logging(disk: Path, stop: threading.Event) -> None:
    """Fill the disk once the run's log holds a chunk or two (however long the start took on a loaded machine)."""
    while not stop.wait(0.05):
        logs = list(disk.glob("*.mcap"))
        if logs and logs[0].stat().st_size > 32 * 1024:
            # A process of its own, like the program that fills a real disk (a thread here would hold the GIL).
            subprocess.run(["dd", "if=/dev/zero", f"of={disk / 'filler'}", "bs=64k"], capture_output=True, check=False)
            return


def _run_until_the_disk_fills(capsys) -> tuple[int, str, dict, int, list[SetpointFrame]]:
    # 4 ms period: the emulator shares this interpreter (a thread), as in tests/rig/test_can_io.py. A stall of
    # this process (its thread holding the GIL, preempted on a loaded machine) stops the loop too: the loop skips
    # the slots, while the valves' watchdogs count that wall time against the rig (EMCY 0x8250 at 100 ms, seen
    # beside two CPU hogs). They get 1 s, the ordinary maximum: this test is about the log's trip, not theirs.
    sets = ("loop.period_s=0.004", "loop.sensor_wait_s=0.003", "safety.following_error_m=0.5",
            "safety.heartbeat_timeout_s=1.0", "safety.stale_cycles=25", "loop.realtime.sched_fifo=false",
            "loop.realtime.lock_memory=false", "devices.rpdo_deadline_s=1.0", "devices.consumer_heartbeat_s=1.0",
            "emulator.heartbeat_timeout_s=1.0")
    args = _virtual(*sets)
    config = load_config(PAPER, args[1::2])
    emulator, bystander = Emulator(config), Bystander(config.can.bus_kwargs())
    try:
        with tmpfs("2m") as disk:
            stop = threading.Event()
            filler = threading.Thread(target=fill_once_logging, args=(disk, stop))   # another program fills the disk
            filler.start()
            try:
                code = main(["run", PAPER, *args, "--set", f"logging.directory={disk}", "--duration", "6", "--json"])
            finally:
                stop.set()
                filler.join()
            out, err = capsys.readouterr()
            logs = list(disk.glob("*.mcap"))
            held = read_run(logs[0]).n_cycles if logs else -1
        time.sleep(0.05)
        setpoints = bystander.setpoints(bystander.frames())
    finally:
        emulator.stop()
        bystander.bus.shutdown()
    return code, err, json.loads(out) if out.strip() else {}, held, setpoints


def test_run_trips_at_the_next_cycle_after_the_failed_write_and_says_what_the_file_holds(capsys) -> None:
    code, err, summary, held, setpoints = _run_until_the_disk_fills(capsys)
    if code == EXIT_TRIP and "TRIP: sensor stale" in err:
        # The emulator is a thread of this loaded test process: one repeat when it fell silent first.
        code, err, summary, held, setpoints = _run_until_the_disk_fills(capsys)
    assert code == EXIT_TRIP, err
    assert "TRIP: log: log disk full" in err and "Traceback" not in err
    assert f"holds {held} cycles" in summary["log_error"], summary["log_error"]
    assert 0 < held < summary["cycles"]
    # The loop asks the writer's status every cycle: it knows at the next one. A VM stall of the loop's
    # vCPU (1-10 ms, about once a second here) holds that cycle too: it shows as the run's worst lateness.
    period_s = 0.004
    allowed_s = 2 * period_s + max(summary["lateness_max_s"], summary["slots_skipped"] * period_s)
    assert summary["log_failure_noticed_after_s"] <= allowed_s, summary
    assert setpoints and setpoints[-1].setpoint_m == 0.0 and not setpoints[-1].enable


def test_the_real_command_on_a_full_disk() -> None:
    with tmpfs("200k") as disk:
        fill(disk)
        for command in (["run", PAPER, *_virtual(), "--quiet"], ["simulate", PAPER]):
            done = subprocess.run([sys.executable, "-m", "rig.cli", *command, "--set", f"logging.directory={disk}"],
                                  capture_output=True, text=True, cwd=ROOT, timeout=120)
            line = _one_line(done.stderr, command[0])
            assert done.returncode == EXIT_USER_ERROR and ("full" in line or "free" in line), done.stderr
            if command[0] == "simulate":
                assert "max |position error|" in done.stdout
