"""Start `rig emulate` and `rig run` as separate processes inside a private network namespace."""

from __future__ import annotations

import json
import re
import selectors
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rig.process import stop_process as stop  # noqa: F401  (the system tests stop their children with it)
from tests.system.netns import NetNs

ROOT = Path(__file__).resolve().parents[2]
UDP_CONFIG = ROOT / "configs" / "emulator-udp.yaml"


def rig_argv(*args: str) -> list[str]:
    return [sys.executable, "-m", "rig.cli", *args]


def start_emulator(ns: NetNs, config: Path = UDP_CONFIG, *args: str, ready_timeout_s: float = 30.0,
                   prefix: Sequence[str] = ()) -> subprocess.Popen:
    """The emulator, once it has said it is ready (its first line of output); prefix: a wrapper command."""
    proc = ns.popen([*prefix, *rig_argv("emulate", str(config), *args)], stdout=subprocess.PIPE,
                    stderr=subprocess.PIPE, text=True, cwd=ROOT)
    line = _read_line(proc, ready_timeout_s)
    if "ready" not in line:
        proc.kill()
        out, err = proc.communicate(timeout=5)
        raise RuntimeError(f"emulator did not get ready: {line!r} {out} {err}")
    return proc


@dataclass
class RunResult:
    returncode: int
    summary: dict | None
    stderr: str


def run_rig(ns: NetNs, log: Path, *args: str, config: Path = UDP_CONFIG, timeout_s: float = 120.0) -> RunResult:
    done = ns.run(rig_argv("run", str(config), "--json", "--log", str(log), *args), timeout=timeout_s,
                  capture_output=True, text=True, cwd=ROOT)
    summary = json.loads(done.stdout) if done.stdout.strip().startswith("{") else None
    return RunResult(done.returncode, summary, done.stderr)


def start_rig(ns: NetNs, log: Path, *args: str, config: Path = UDP_CONFIG) -> subprocess.Popen:
    return ns.popen(rig_argv("run", str(config), "--json", "--log", str(log), *args),
                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)


def last_valve_setpoint(log: Path) -> tuple[int, float, float]:
    """Control word, setpoint and send time (wall clock, s) of the last valve setpoint frame the rig sent."""
    from drivers.protocol import CanProtocol
    from logs.reader import read_run

    protocol = CanProtocol()
    setpoint_id = protocol.ids.valve_setpoint[0]
    sent = [f for f in read_run(log).frames.to_can_frames() if f.arbitration_id == setpoint_id and not f.is_rx]
    assert sent, "no valve setpoint in the log"
    codec = protocol.codec_for_id(setpoint_id)
    values = codec.decode(sent[-1].data)
    return int(values[codec.index("ControlWord")]), float(values[codec.index("Setpoint")]), sent[-1].timestamp_s


def wait_for_log_growth(log: Path, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if log.exists() and log.stat().st_size > 0:
            return
        time.sleep(0.05)
    raise TimeoutError(f"{log} not created")




def _read_line(proc: subprocess.Popen, timeout_s: float) -> str:
    selector = selectors.DefaultSelector()
    selector.register(proc.stdout, selectors.EVENT_READ)
    if not selector.select(timeout_s):
        return ""
    return proc.stdout.readline()


def overrides(items: Sequence[str]) -> list[str]:
    out: list[str] = []
    for item in items:
        out += ["--set", item]
    return out


class HostProcesses:
    """The NetNs interface without a namespace: for SocketCAN, where the kernel bus is shared."""

    def popen(self, argv: Sequence[str], **kwargs) -> subprocess.Popen:
        return subprocess.Popen(list(argv), **kwargs)

    def run(self, argv: Sequence[str], timeout: float = 60.0, **kwargs) -> subprocess.CompletedProcess:
        kwargs.setdefault("capture_output", True)
        kwargs.setdefault("text", True)
        return subprocess.run(list(argv), timeout=timeout, **kwargs)


STALL_AGE_S = 5e-3       # an encoder frame older than this when a cycle used it: the emulator or the loop was held up


def timing_stall(log: Path, max_age_s: float = STALL_AGE_S, period_s: float = 1e-3,
                 count_skips: bool = True) -> str | None:
    """Why a run's timing was not the loop's own (a stalled CPU), or None when it ran on time.

    Stalled: a slot skipped after a late wake-up (when count_skips), or an encoder frame
    older than max_age_s when a cycle used it (the emulator or the loop was held up). Every cycle
    that commanded the valve counts, the approach move's too: a run can trip before tracking starts.
    """
    cycles = _commanded_cycles(log)
    t, age = cycles["t_s"], cycles["age_encoder_s"]
    skipped = int(np.sum(_skipped_after(t, period_s)))
    if count_skips and skipped:
        return f"{skipped} slot(s) skipped after late wake-ups"
    if age.size and np.nanmax(age) > max_age_s:
        return f"encoder frame {np.nanmax(age) * 1e3:.1f} ms old at t = {t[np.nanargmax(age)]:.3f} s"
    return None


# A run silenced by a stalled CPU (the shared VM, or another process at SCHED_FIFO on the emulator's or the
# loop's CPU) trips with one of these: silence, not a wrong answer.
STALL_SIGNS = ("sensor stale", "late for", "no operational heartbeat",
               "error code 0x8250")   # the valve saw no setpoint within its RPDO deadline: the rig was stalled


def skipped_share(log: Path, period_s: float = 1e-3) -> float:
    """The share of a run's slots (approach and tracking) its loop woke too late for and skipped."""
    skipped = _skipped_after(_commanded_cycles(log)["t_s"], period_s)
    return float(skipped.sum() / (skipped.size + 1 + skipped.sum())) if skipped.size else 0.0


def longest_stall_at(log: Path, period_s: float = 1e-3) -> float | None:
    """When (t_s) the run's longest run of skipped slots began; None: none skipped."""
    t = _commanded_cycles(log)["t_s"]
    skipped = _skipped_after(t, period_s)
    if not skipped.size or skipped.max() <= 0:
        return None
    return float(t[int(np.argmax(skipped))])


def _commanded_cycles(log: Path) -> dict[str, np.ndarray]:
    """The log's cycles that commanded the valve (approach and tracking)."""
    from logs.reader import read_run
    from logs.record import LoopState

    cycles = read_run(log).cycles
    commanded = np.isin(cycles["state"], (int(LoopState.APPROACH), int(LoopState.RUN)))
    return {name: values[commanded] for name, values in cycles.items()}


def _skipped_after(t: np.ndarray, period_s: float) -> np.ndarray:
    """How many slots were skipped after each cycle."""
    return np.round(np.diff(t) / period_s) - 1 if t.size > 1 else np.zeros(0)


def emulator_fell_behind(emulator_output: str) -> str | None:
    """The emulator's own word that it was held up: SYNCs it found too old to answer (its summary line).

    Before tracking (arming waits 2 s for fresh sensors) the run's log holds no cycle to judge by."""
    match = re.search(r"(\d+) too stale to answer", emulator_output)
    if match and int(match.group(1)) > 0:
        return f"the emulator skipped {match.group(1)} SYNCs that waited too long (held up)"
    return None
