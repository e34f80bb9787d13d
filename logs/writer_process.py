"""The writer process behind logs.writer.LogWriter (started as `python -m logs.writer_process`).

argv: the pipe's read fd, the status page fd (memfd), the rig's pid.
It ends on the close sentinel, on EOF of the pipe, or when the rig's pid is
no longer its parent (the rig died while a forked child still holds the
pipe), and finalizes the file in every case. After a write error it reports
through the status page and keeps draining the pipe so the rig never blocks.
"""

from __future__ import annotations

import mmap
import os
import select
import signal
import sys

from logs.mcap_sink import McapSink, RunHeader
from logs.writer import (
    FRAME,
    KIND_CLOSE,
    KIND_OPEN,
    STATE_CLOSED,
    STATE_FAILED,
    STATE_RUNNING,
    STATUS_SIZE,
    describe_write_error,
    write_status,
)

_READ_SIZE = 1 << 20
_POLL_S = 0.5


class _Session:
    def __init__(self, status: mmap.mmap) -> None:
        self.status = status
        self.sink: McapSink | None = None
        self.path = "?"
        self.failed = False
        self.done = False

    def handle(self, kind: int, t_ns: int, payload: bytes) -> None:
        if kind == KIND_CLOSE:
            self.done = True
        elif kind == KIND_OPEN:
            header = RunHeader.from_json(payload)
            self.path = header.path
            self.sink = McapSink(header)
            write_status(self.status, STATE_RUNNING)
        elif not self.failed and self.sink is not None:
            self.sink.add(kind, t_ns, payload)

    def fail(self, exc: OSError) -> None:
        self.failed = True
        write_status(self.status, STATE_FAILED, describe_write_error(exc, self.path))
        if self.sink is not None:
            self.sink.abandon()


def _parse(buffer: bytearray, session: _Session) -> int:
    """Handle every complete frame in buffer; return the bytes consumed."""
    pos = 0
    size = FRAME.size
    end = len(buffer)
    while end - pos >= size and not session.done:
        kind, length, t_ns = FRAME.unpack_from(buffer, pos)
        if end - pos - size < length:
            break
        start = pos + size
        payload = bytes(buffer[start : start + length])
        pos = start + length
        try:
            session.handle(kind, t_ns, payload)
        except OSError as exc:
            if session.sink is None:
                raise
            session.fail(exc)
    return pos


def _step_aside() -> None:
    """Give up any real-time standing inherited from the loop: the loop comes first, the pipe absorbs our delays.

    A child inherits SCHED_FIFO and CPU affinity; at the loop's own priority on its CPU this
    process would hold the CPU through a chunk's compression while the loop waits to wake.
    """
    for step_aside in (
        lambda: os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0)),
        lambda: os.sched_setaffinity(0, range(os.cpu_count() or 1)),
        lambda: os.nice(10),
    ):
        try:
            step_aside()
        except (OSError, AttributeError, ValueError):
            pass  # not granted: the writer still works, only less politely


def run(read_fd: int, status_fd: int, parent_pid: int) -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    _step_aside()
    status = mmap.mmap(status_fd, STATUS_SIZE)
    session = _Session(status)
    buffer = bytearray()
    try:
        while not session.done:
            ready, _, _ = select.select([read_fd], [], [], _POLL_S)
            if not ready:
                if os.getppid() != parent_pid:
                    break
                _flush(session)
                continue
            chunk = os.read(read_fd, _READ_SIZE)
            if not chunk:
                break
            buffer += chunk
            del buffer[: _parse(buffer, session)]
            _flush(session)
    except OSError as exc:  # the file could not even be created
        write_status(status, STATE_FAILED, describe_write_error(exc, session.path))
        return 1
    return _finish(session)


def _flush(session: _Session) -> None:
    if session.sink is None or session.failed:
        return
    try:
        session.sink.flush_if_due()
    except OSError as exc:
        session.fail(exc)


def _finish(session: _Session) -> int:
    if session.failed:
        return 2
    if session.sink is not None:
        try:
            session.sink.finish()
        except OSError as exc:
            session.fail(exc)
            return 2
    write_status(session.status, STATE_CLOSED)
    return 0


def main(argv: list[str]) -> int:
    read_fd, status_fd, parent_pid = (int(a) for a in argv[1:4])
    return run(read_fd, status_fd, parent_pid)


if __name__ == "__main__":
    sys.exit(main(sys.argv))
