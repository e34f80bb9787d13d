"""A job's child process: started, fed commands, read, stopped (rig/service/child.py is the other end)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

MAX_LINE = 1 << 20


@dataclass
class ChildJob:
    job_id: int
    kind: str
    moves_rig: bool
    process: subprocess.Popen
    live_fd: int
    control_fd: int
    realtime: bool = False             # runs SCHED_FIFO processes (a rig job, or real-time cases on the emulator)
    owner: str | None = None           # who submitted it: who may cancel it besides an operator
    started: float = field(default_factory=time.monotonic)
    safe: threading.Event = field(default_factory=threading.Event)
    result: dict[str, Any] | None = None
    question: str | None = None
    asked_at: float | None = None
    log_path: str | None = None
    stop_reason: str | None = None     # why the service stopped it (cancel, e-stop, time limit)
    signalled_at: float | None = None  # wall clock of the first e-stop signal, and of the child's `safe`
    safe_at: float | None = None
    events: list[dict[str, Any]] = field(default_factory=list)   # heard, not yet stored
    events_kept: int = 0
    events_not_kept: int = 0
    _buffers: dict[int, bytes] = field(default_factory=dict)

    @property
    def pid(self) -> int:
        return self.process.pid

    def read(self, fd: int) -> list[dict[str, Any]]:
        """The whole lines waiting on fd (non-blocking); [] at end of file too (see `closed`)."""
        try:
            chunk = os.read(fd, 65536)
        except BlockingIOError:
            return []
        except OSError:
            chunk = b""
        if not chunk:
            return [{"type": "eof", "fd": fd}]
        data = self._buffers.get(fd, b"") + chunk
        *lines, rest = data.split(b"\n")
        self._buffers[fd] = rest[-MAX_LINE:]
        messages = []
        for line in lines:
            try:
                messages.append(json.loads(line))
            except ValueError:
                continue
        return messages

    def estop(self, reason: str) -> None:
        """The commands' own e-stop: SIGTERM (to the group: a plan's case processes too), once."""
        if self.stop_reason is None:
            self.stop_reason = reason
        if self.signalled_at is not None:
            return      # once: a stop that comes after another (an e-stop after a cancel) is already under way
        try:
            os.killpg(self.process.pid, signal.SIGTERM)
            self.signalled_at = time.time()
        except ProcessLookupError:
            pass

    def is_safe(self) -> bool:
        """The child said its safe command is on the bus, or it has ended (then its valve is safe too)."""
        return self.safe.is_set() or self.process.poll() is not None

    def answer(self, yes: bool) -> None:
        try:
            assert self.process.stdin is not None
            self.process.stdin.write(b"yes\n" if yes else b"no\n")
            self.process.stdin.flush()
        except (OSError, ValueError):
            pass
        self.question = None
        self.asked_at = None

    def kill(self) -> None:
        try:
            os.killpg(self.process.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass

    def close(self) -> None:
        for fd in (self.live_fd, self.control_fd):
            try:
                os.close(fd)
            except OSError:
                pass
        if self.process.stdin is not None:
            try:
                self.process.stdin.close()
            except OSError:
                pass


def service_cpus(realtime, allowed: set[int]) -> set[int]:
    """The CPUs of the service's own threads: every one but the rig loop's (loop.realtime, as `rig run`
    pins it), so that a request, an e-stop first, is never queued behind the SCHED_FIFO loop."""
    from rig.clock import realtime_request

    request = realtime_request(realtime, "loop", allowed)
    if request.cpu is None or request.priority is None or request.cpu not in allowed or len(allowed) < 2:
        return set(allowed)
    return set(allowed) - {request.cpu}


def start_child(job_id: int, kind: str, moves_rig: bool, job_dir: Path, cwd: Path,
                cpus: set[int] | None = None) -> ChildJob:
    """`python -m rig.service.child JOB_DIR` with its live (non-blocking) and control pipes; its output
    (the commands' own lines) goes to JOB_DIR/output.txt. cpus: the child's (the service keeps off the
    loop's CPU; the child's loop picks it again as `rig run` does)."""
    live_r, live_w = os.pipe()
    control_r, control_w = os.pipe()
    os.set_blocking(live_w, False)
    os.set_blocking(live_r, False)
    os.set_blocking(control_r, False)
    output = open(job_dir / "output.txt", "ab")
    try:
        process = subprocess.Popen(
            [sys.executable, "-m", "rig.service.child", str(job_dir), "--parent", str(os.getpid()),
             "--live-fd", str(live_w), "--control-fd", str(control_w),
             *(["--cpus", ",".join(map(str, sorted(cpus)))] if cpus else [])],
            stdin=subprocess.PIPE, stdout=output, stderr=subprocess.STDOUT, pass_fds=(live_w, control_w),
            cwd=cwd, start_new_session=True,
        )
    finally:
        output.close()
        os.close(live_w)
        os.close(control_w)
    return ChildJob(job_id, kind, moves_rig, process, live_r, control_r)


def wait_gone(pid: int, timeout_s: float) -> bool:
    """Whether process pid (a job of a service that was killed) is gone within timeout_s."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        except PermissionError:
            return False
        if _zombie(pid):
            return True
        time.sleep(0.05)
    return False


def _zombie(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(") ")[1].startswith("Z")
    except (OSError, IndexError):
        return True
