"""Before a run: is there a directory to log into, may we write there, and is there room for the whole run?

The estimate is an upper bound from what every cycle writes (the /cycle record,
its CAN frames, the MCAP framing and index entries), without counting on
compression, times a margin; a run the disk cannot hold is refused before the
valve is armed instead of tripping part-way.
"""

from __future__ import annotations

import errno
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

from logs.schema import CHANNELS, CYCLE_TOPIC, dtype_from_schema_text

# MCAP framing per message: record header 9 + channel 2 + sequence 4 + two times 16; message index entry 16.
MESSAGE_OVERHEAD_BYTES = 9 + 2 + 4 + 16 + 16
# One CAN frame in a /can message: time 8, id 4, flags 1, dlc 1, up to 8 data bytes.
FRAME_BYTES = 22
CAN_MESSAGE_HEADER_BYTES = 16
FIXED_BYTES = 256 << 10         # header, schemas, config and calibration attachments, summary
MARGIN = 1.5


class LogTargetError(ValueError):
    """The log cannot go where it is asked to; the message is one line."""


@dataclass(frozen=True, slots=True)
class LogEstimate:
    cycles: int
    frames_per_cycle: float
    bytes: int                      # with the margin

    def line(self, period_s: float) -> str:
        return (f"about {_size(self.bytes)} for {self.cycles} cycles ({self.cycles * period_s:g} s at "
                f"{1 / period_s:g} Hz, {self.frames_per_cycle:g} CAN frames a cycle, x{MARGIN:g} margin)")


def cycle_record_bytes() -> int:
    spec = next(c for c in CHANNELS if c.topic == CYCLE_TOPIC)
    return dtype_from_schema_text(spec.schema_text).itemsize


def estimate_log_bytes(duration_s: float, period_s: float, frames_per_cycle: float) -> LogEstimate:
    """An upper bound of the log's size (uncompressed, with margin) for a run of duration_s."""
    cycles = int(duration_s / period_s) + 1
    per_cycle: float = cycle_record_bytes() + MESSAGE_OVERHEAD_BYTES
    if frames_per_cycle > 0:
        per_cycle += MESSAGE_OVERHEAD_BYTES + CAN_MESSAGE_HEADER_BYTES + frames_per_cycle * FRAME_BYTES
    total = FIXED_BYTES + cycles * per_cycle
    return LogEstimate(cycles=cycles, frames_per_cycle=frames_per_cycle, bytes=int(total * MARGIN))


def prepare_directory(directory: str | os.PathLike) -> Path:
    """Create the log directory if needed and prove it writable; LogTargetError otherwise."""
    path = Path(directory)
    if path.exists() and not path.is_dir():
        raise LogTargetError(f"{path} is a file, not a directory")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise LogTargetError(f"{path}: a part of the path is a file, not a directory") from None
    except OSError as exc:
        raise LogTargetError(f"{path}: cannot create the log directory ({exc.strerror or exc})") from None
    try:
        with tempfile.NamedTemporaryFile(dir=path, prefix=".rig-write-test-"):
            pass
    except OSError as exc:
        raise LogTargetError(f"{path}: cannot write there ({describe_errno(exc)})") from None
    return path


def check_room(directory: str | os.PathLike, estimate: LogEstimate, period_s: float) -> None:
    """LogTargetError when the file system of directory has less free space than the estimate."""
    free = shutil.disk_usage(directory).free
    if free < estimate.bytes:
        raise LogTargetError(f"{directory}: {_size(free)} free, the run's log needs {estimate.line(period_s)}; "
                             "free some space, log elsewhere or shorten the run")


def check_target_file(path: str | os.PathLike) -> None:
    """An explicit --log path: not a directory, its folder writable."""
    target = Path(path)
    if target.is_dir():
        raise LogTargetError(f"{target} is a directory; name the log file, e.g. {target / 'run.mcap'}")
    prepare_directory(target.parent if str(target.parent) else ".")


def describe_errno(exc: OSError) -> str:
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return "disk full"
    return exc.strerror or str(exc)


def _size(n: float) -> str:
    for unit in ("bytes", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "bytes" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} GiB"
