"""Run log writers: the loop packs CDR, another process writes the MCAP file.

The mcap writer stalls for milliseconds each time it closes a chunk and holds
the GIL while doing so, so a thread would stall the loop too. `LogWriter`
packs each record (one struct.pack) and hands the bytes to a writer process
through a non-blocking pipe (enlarged to 1 MiB); if the pipe is full the bytes
wait in a local backlog and go with the next cycle, so the loop never blocks.

The writer process ignores SIGINT/SIGTERM: a Ctrl-C to the process group
reaches the rig, which closes the log; it ends on a close sentinel or on EOF of
its pipe (the rig died, even by SIGKILL) and then finalizes the file. Errors
(e.g. ENOSPC) come back through a shared status page that `failed` reads
without a system call.

`InProcessLogWriter` has the same interface (`logs.sink.Sink`) and writes directly, where
no deadline exists and a process start would cost more than the whole log. `DeferredLog`
(`rig simulate`) keeps what it is given and opens and writes the log when the run ends:
the loop stays as fast as the CPU allows, and a log that cannot be written leaves the run
and its summary whole.
"""

from __future__ import annotations

import errno
import fcntl
import mmap
import os
import struct
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Self

from logs.mcap_sink import DEFAULT_CHUNK_SIZE, DEFAULT_FLUSH_INTERVAL_S, McapSink, RunHeader, check_header
from logs.record import CanFrame, CycleRecord, Event, LoopStats
from logs.schema import pack_can, pack_cycle, pack_event, pack_stats

# Pipe frame: kind (channel index 0..3, or a control code), payload length, log time (ns).
FRAME = struct.Struct("<BIq")
KIND_CYCLE, KIND_CAN, KIND_EVENT, KIND_STATS = 0, 1, 2, 3
KIND_OPEN = 100
KIND_CLOSE = 101

# Status page shared with the writer process: state byte, message length, message; the last 8 bytes
# hold the CLOCK_MONOTONIC time (ns) of the write that failed.
STATUS_SIZE = 4096
_FAILED_AT = struct.Struct("<q")
_FAILED_AT_OFFSET = STATUS_SIZE - _FAILED_AT.size
STATE_STARTING, STATE_RUNNING, STATE_FAILED, STATE_CLOSED = 0, 1, 2, 3
_STATUS_LEN = struct.Struct("<I")
_STATUS_TEXT_AT = 8

PIPE_SIZE = 1 << 20
# Past this backlog the writer cannot keep up; the run should stop.
MAX_BACKLOG_BYTES = 64 << 20
# Wall-time bounds for a writer that hangs, not for a slow one: both waits end at once when the writer
# answers or dies. A starved machine is slow here (the writer's start took >30 s in a loaded UML guest in
# CI; its imports take 0.3 s on a quiet host), and a run refused for that is a verdict set by the machine.
CLOSE_TIMEOUT_S = 120.0
OPEN_TIMEOUT_S = 120.0      # the writer process's start (Python, imports)


class LogOpenError(ValueError):
    """The log file could not be created (disk full, no permission); the message is one line."""


def write_status(page: mmap.mmap, state: int, message: str = "") -> None:
    if state == STATE_FAILED:
        _FAILED_AT.pack_into(page, _FAILED_AT_OFFSET, time.monotonic_ns())
    raw = message.encode("utf-8", errors="replace")[: _FAILED_AT_OFFSET - _STATUS_TEXT_AT]
    page[_STATUS_TEXT_AT : _STATUS_TEXT_AT + len(raw)] = raw
    _STATUS_LEN.pack_into(page, 4, len(raw))
    page[0] = state  # last, so a reader that sees the state sees the message


def read_failed_at_s(page: mmap.mmap) -> float | None:
    (ns,) = _FAILED_AT.unpack_from(page, _FAILED_AT_OFFSET)
    return ns / 1e9 if ns else None


def read_status_message(page: mmap.mmap) -> str:
    (length,) = _STATUS_LEN.unpack_from(page, 4)
    return bytes(page[_STATUS_TEXT_AT : _STATUS_TEXT_AT + length]).decode("utf-8", errors="replace")


def _make_header(
    path: str | os.PathLike,
    config_yaml: str,
    calibration: dict,
    version: str,
    metadata: dict,
    chunk_size: int,
    flush_interval_s: float,
    compression: str,
) -> RunHeader:
    target = Path(path)
    if not target.parent.is_dir():
        raise ValueError(f"log directory does not exist: {target.parent}")
    header = RunHeader(
        path=str(target),
        config_yaml=config_yaml,
        calibration=dict(calibration),
        version=version,
        metadata=dict(metadata),
        start_time_ns=time.time_ns(),
        chunk_size=chunk_size,
        flush_interval_s=flush_interval_s,
        compression=compression,
    )
    check_header(header)
    return header


PUSH_EVERY_BYTES = 4096   # ~10 cycles of records and frames


class _WriterBase:
    """Shared: opening, time stamps and the context manager."""

    def __init__(self, header: RunHeader) -> None:
        self._t0_ns = header.start_time_ns

    def _log_time(self, t_s: float) -> int:
        return self._t0_ns + int(t_s * 1e9)

    def close(self) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    @classmethod
    def open(
        cls,
        path: str | os.PathLike,
        config_yaml: str,
        calibration: dict,
        version: str,
        metadata: dict,
        *,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        flush_interval_s: float = DEFAULT_FLUSH_INTERVAL_S,
        compression: str = "zstd",
    ) -> Self:
        return cls(_make_header(path, config_yaml, calibration, version, metadata, chunk_size, flush_interval_s, compression))

    def __enter__(self):
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()


class LogWriter(_WriterBase):
    """MCAP run log written by a separate process, fed through a pipe."""

    def __init__(self, header: RunHeader) -> None:
        super().__init__(header)
        self._path = header.path
        self._failed: str | None = None
        self._closed = False
        self._backlog = bytearray()
        self._status_fd = os.memfd_create("rig-log-status")
        os.ftruncate(self._status_fd, STATUS_SIZE)
        self._status = mmap.mmap(self._status_fd, STATUS_SIZE)
        read_fd, self._fd = os.pipe()
        try:
            fcntl.fcntl(self._fd, fcntl.F_SETPIPE_SZ, PIPE_SIZE)
        except OSError:
            pass  # an unprivileged user above pipe-max-size keeps the default; the backlog absorbs it
        package_root = str(Path(__file__).resolve().parents[1])
        env = dict(os.environ)
        env["PYTHONPATH"] = package_root + os.pathsep + env.get("PYTHONPATH", "")
        self._process = subprocess.Popen(
            [sys.executable, "-m", "logs.writer_process", str(read_fd), str(self._status_fd), str(os.getpid())],
            pass_fds=(read_fd, self._status_fd),
            env=env,
            stdin=subprocess.DEVNULL,
            # its own process group: a Ctrl-C or killpg aimed at the rig cannot reach the writer while
            # it is still starting (before it ignores signals); it ends when the rig closes the pipe or dies
            process_group=0,
        )
        os.close(read_fd)
        self.failed_at_s: float | None = None     # CLOCK_MONOTONIC of the failed write, once known
        self.noticed_at_s: float | None = None    # when `failed` first said so (the loop asks every cycle)
        self._send_blocking(FRAME.pack(KIND_OPEN, len(raw := header.to_json()), 0) + raw)
        os.set_blocking(self._fd, False)
        self._await_open()

    def _await_open(self) -> None:
        """Return once the writer process has created the file; LogOpenError if it could not.

        Before this the rig arms nothing: a log that cannot even be created (disk full,
        no permission) stops the run here, and the writer ignores SIGINT from here on.
        """
        deadline = time.monotonic() + OPEN_TIMEOUT_S
        while self._status[0] == STATE_STARTING and self._process.poll() is None and time.monotonic() < deadline:
            time.sleep(0.002)
        if self._status[0] == STATE_RUNNING:
            return
        message = (read_status_message(self._status) if self._status[0] == STATE_FAILED
                   else f"log writer process did not start within {OPEN_TIMEOUT_S:g} s ({self._path})")
        self._closed = True
        os.close(self._fd)
        if self._process.poll() is None:
            self._process.kill()
        self._process.wait()
        self._status.close()
        os.close(self._status_fd)
        raise LogOpenError(f"cannot create log: {message}")

    @property
    def failed(self) -> str | None:
        """None while all is well, else why the log is not being written."""
        if self._failed is None and not self._closed and self._status[0] == STATE_FAILED:
            self._failed = read_status_message(self._status)
            self.failed_at_s = read_failed_at_s(self._status)
            self.noticed_at_s = time.monotonic()
        return self._failed

    @property
    def pid(self) -> int:
        return self._process.pid

    def write_cycle(self, record: CycleRecord, frames: Sequence[CanFrame] = ()) -> None:
        payload = pack_cycle(record)
        t_ns = self._t0_ns + int(record.t_s * 1e9)
        backlog = self._backlog
        backlog += FRAME.pack(KIND_CYCLE, len(payload), t_ns)
        backlog += payload
        if frames:
            can = pack_can(record.t_s, record.cycle, frames)
            backlog += FRAME.pack(KIND_CAN, len(can), t_ns)
            backlog += can
        # One pipe write per PUSH_EVERY_BYTES, not per cycle: a syscall that wakes the writer
        # process each cycle costs more than packing the record. Kept small, so a SIGKILL
        # of the rig loses only the last few milliseconds.
        if len(backlog) >= PUSH_EVERY_BYTES:
            self._push()

    def write_event(self, event: Event) -> None:
        self._queue(KIND_EVENT, self._log_time(event.t_s), pack_event(event))

    def write_stats(self, stats: LoopStats) -> None:
        self._queue(KIND_STATS, self._log_time(stats.t_s), pack_stats(stats))

    def _queue(self, kind: int, t_ns: int, payload: bytes) -> None:
        self._backlog += FRAME.pack(kind, len(payload), t_ns)
        self._backlog += payload
        self._push()

    def _push(self) -> None:
        """Write what the pipe takes now; keep the rest for the next call."""
        if self._closed or self._failed is not None:
            self._backlog.clear()
            return
        try:
            written = os.write(self._fd, self._backlog)
        except BlockingIOError:
            written = 0
        except BrokenPipeError:
            self._backlog.clear()
            self._failed = self._died_message()
            return
        del self._backlog[:written]
        if len(self._backlog) > MAX_BACKLOG_BYTES:
            self._backlog.clear()
            self._failed = f"log writer cannot keep up: more than {MAX_BACKLOG_BYTES >> 20} MiB waiting ({self._path})"

    def _died_message(self) -> str:
        if self._status[0] == STATE_FAILED:
            return read_status_message(self._status)
        code = self._process.poll()
        return f"log writer process died (exit code {code}); {self._path} is recoverable with `rig recover`"

    def _send_blocking(self, data: bytes | bytearray) -> None:
        view = memoryview(data)
        while view:
            try:
                written = os.write(self._fd, view)
            except BlockingIOError:
                time.sleep(0.001)
                continue
            view = view[written:]

    def close(self) -> None:
        """Send what is queued, let the writer process finalize the file, wait for it. Idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            self._send_blocking(self._backlog + FRAME.pack(KIND_CLOSE, 0, 0))
        except BrokenPipeError:
            if self._failed is None:
                self._failed = self._died_message()
        finally:
            self._backlog.clear()
            os.close(self._fd)
        try:
            self._process.wait(timeout=CLOSE_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self._process.kill()
            self._process.wait()
            if self._failed is None:
                self._failed = f"log writer did not finish within {CLOSE_TIMEOUT_S:.0f} s and was killed ({self._path})"
        if self._failed is None and self._status[0] == STATE_FAILED:
            self._failed = read_status_message(self._status)
        elif self._failed is None and self._process.returncode != 0:
            self._failed = self._died_message()
        self._status.close()
        os.close(self._status_fd)


class InProcessLogWriter(_WriterBase):
    """The same log written in the caller's process (rig simulate: no deadlines)."""

    def __init__(self, header: RunHeader) -> None:
        super().__init__(header)
        self._path = header.path
        self._failed: str | None = None
        self._closed = False
        try:
            self._sink = McapSink(header)
        except OSError as exc:
            raise LogOpenError(f"cannot create log: {describe_write_error(exc, header.path)}") from None
        self._add = self._sink.add

    @property
    def failed(self) -> str | None:
        return self._failed

    def write_cycle(self, record: CycleRecord, frames: Sequence[CanFrame] = ()) -> None:
        if self._failed is not None or self._closed:
            return
        t_ns = self._t0_ns + int(record.t_s * 1e9)
        try:
            self._add(KIND_CYCLE, t_ns, pack_cycle(record))
            if frames:
                self._add(KIND_CAN, t_ns, pack_can(record.t_s, record.cycle, frames))
        except OSError as exc:
            self._fail(exc)

    def write_event(self, event: Event) -> None:
        self._write(KIND_EVENT, self._log_time(event.t_s), pack_event(event))

    def write_stats(self, stats: LoopStats) -> None:
        self._write(KIND_STATS, self._log_time(stats.t_s), pack_stats(stats))

    def _write(self, kind: int, t_ns: int, payload: bytes) -> None:
        if self._failed is not None or self._closed:
            return
        try:
            self._add(kind, t_ns, payload)
        except OSError as exc:
            self._fail(exc)

    def _fail(self, exc: OSError) -> None:
        self._failed = describe_write_error(exc, self._path)
        self._sink.abandon()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._failed is not None:
            return
        try:
            self._sink.finish()
        except OSError as exc:
            self._fail(exc)


class DeferredLog:
    """A log written when the run ends: cycles, events and statistics kept in order until `close`,
    then handed to the writer `open_writer` makes. `failed` is None until then (nothing to trip on),
    afterwards one line if the log could not be opened or written."""

    def __init__(self, open_writer: Callable[[], InProcessLogWriter | LogWriter]) -> None:
        self._open = open_writer
        self._items: list[tuple[CycleRecord | Event | LoopStats, Sequence[CanFrame]]] = []
        self._failed: str | None = None
        self._closed = False

    @property
    def failed(self) -> str | None:
        return self._failed

    def write_cycle(self, record: CycleRecord, frames: Sequence[CanFrame] = ()) -> None:
        self._items.append((record, frames))

    def write_event(self, event: Event) -> None:
        self._items.append((event, ()))

    def write_stats(self, stats: LoopStats) -> None:
        self._items.append((stats, ()))

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        items, self._items = self._items, []
        try:
            writer = self._open()
        except (OSError, LogOpenError) as exc:
            self._failed = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            return
        try:
            for item, frames in items:
                if isinstance(item, CycleRecord):
                    writer.write_cycle(item, frames)
                elif isinstance(item, Event):
                    writer.write_event(item)
                else:
                    writer.write_stats(item)
        finally:
            writer.close()
        self._failed = writer.failed


def describe_write_error(exc: OSError, path: str) -> str:
    """Why a write failed; what the file still holds is said after the run, when it has been read back."""
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return f"log disk full ({exc.strerror}): {path}"
    if exc.errno == errno.EFBIG:
        return f"log file size limit reached ({exc.strerror}): {path}"
    return f"log write failed ({exc.strerror or exc}): {path}"


def open_log_writer(
    path: str | os.PathLike,
    config_yaml: str,
    calibration: dict,
    version: str,
    metadata: dict,
    *,
    in_process: bool = False,
    chunk_size: int = DEFAULT_CHUNK_SIZE,
    flush_interval_s: float = DEFAULT_FLUSH_INTERVAL_S,
    compression: str = "zstd",
) -> LogWriter | InProcessLogWriter:
    """The process writer for real-time runs, the in-process one for simulation."""
    cls = InProcessLogWriter if in_process else LogWriter
    return cls.open(
        path, config_yaml, calibration, version, metadata,
        chunk_size=chunk_size, flush_interval_s=flush_interval_s, compression=compression,
    )
