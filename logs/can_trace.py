"""CAN traces for bus tools: a run log's frames into ASC, BLF, candump log, TRC, CSV or MF4.

Every format is written by python-can's own writer for it (can.Logger picks it by the file's
suffix; MF4 needs asammdf, the `mf4` extra). Frames keep their own timestamps (time.time()
seconds: the receive timestamp of a frame the rig heard, the send time of one it sent, the
clock of the log's start time), their direction (python-can's is_rx: False for what the rig
sent) and what they are (error and remote frames as such, where the format has them). Frames
are written in time order: the text writers clamp a timestamp older than the last one.

Precision per format, as python-can writes them: BLF 1 ns after a start time kept to the
millisecond; ASC 1 us relative to the first frame (the header's date carries milliseconds);
candump log 1 us absolute; TRC 1 us relative to its start time, which TRC stores as days
since 1899 in a double (about 1 us); CSV a float's full precision; MF4 asammdf's float64
seconds. TRC (python-can's writer) has no error or remote frames: they are counted as left out.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import can
import numpy as np

from logs.mcap_scan import Damage, LogError
from logs.reader import Frames, read_run
from logs.schema import FLAG_ERROR, FLAG_EXTENDED, FLAG_REMOTE, FLAG_RX

TRACE_FORMATS: dict[str, str] = {
    ".asc": "Vector ASC",
    ".blf": "Vector BLF",
    ".log": "candump log (can-utils)",
    ".trc": "PEAK TRC 2.1",
    ".csv": "python-can CSV",
    ".mf4": "ASAM MDF 4 (needs asammdf)",
}
# Formats whose python-can writer drops these frames (it logs a warning per frame instead).
_NO_ERROR_OR_REMOTE = frozenset({".trc"})
DEFAULT_CHANNEL = "can0"   # the interface name a candump log carries (canplayer maps it: vcan0=can0)


class TraceError(ValueError):
    """A trace file that cannot be written or read: unknown format, missing asammdf, an OS error (one line)."""


def trace_suffix(path: str | os.PathLike) -> str:
    suffix = Path(path).suffix.lower()
    if suffix not in TRACE_FORMATS:
        known = ", ".join(TRACE_FORMATS)
        raise TraceError(f"{os.fspath(path)}: unknown trace format {suffix or '(no suffix)'!r} "
                               f"(one of {known})")
    return suffix


def open_trace_writer(path: str | os.PathLike, channel: str = DEFAULT_CHANNEL) -> can.io.generic.MessageWriter:
    """python-can's writer for the path's format (TraceError for an unknown one)."""
    suffix = trace_suffix(path)
    kwargs = {"channel": channel} if suffix == ".log" else {}   # ASC and TRC number their channels (1)
    try:
        return can.Logger(os.fspath(path), **kwargs)
    except (ImportError, NotImplementedError) as exc:   # MF4 without asammdf
        raise TraceError(f"{os.fspath(path)}: writing {TRACE_FORMATS[suffix]} needs asammdf "
                         f"(pip install 'pneumatic-hil-rig[mf4]'): {exc}") from None
    except OSError as exc:
        raise TraceError(f"{os.fspath(path)}: cannot write: {exc.strerror or exc}") from None


def read_trace(path: str | os.PathLike) -> Iterator[can.Message]:
    """The frames of a trace file, through python-can's reader for its format."""
    suffix = trace_suffix(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"{os.fspath(path)}: no such trace file")
    try:
        reader = can.LogReader(os.fspath(path))
    except (ImportError, NotImplementedError) as exc:
        raise TraceError(f"{os.fspath(path)}: reading {TRACE_FORMATS[suffix]} needs asammdf "
                         f"(pip install 'pneumatic-hil-rig[mf4]'): {exc}") from None
    with reader:
        yield from reader


@dataclass
class ExportResult:
    path: str
    frames: int                          # written
    left_out: int = 0                    # error/remote frames the format cannot hold
    first_s: float | None = None         # timestamps of the first and last frame written
    last_s: float | None = None
    damage: list[Damage] = field(default_factory=list)
    damage_line: str | None = None       # what of the log was lost, in one line (as rig report says it)

    def line(self) -> str:
        span = f", {self.last_s - self.first_s:.3f} s" if self.first_s is not None and self.last_s is not None else ""
        left = (f"; {self.left_out} error/remote frame(s) left out ({Path(self.path).suffix} has none)"
                if self.left_out else "")
        return f"wrote {self.frames} frames{span} to {self.path}{left}"


def selected(frames: Frames, t_from: float | None = None, t_to: float | None = None) -> np.ndarray:
    """Indices of the frames of cycles with t_from <= t_s <= t_to, in time order (stable)."""
    keep = np.ones(len(frames), dtype=bool)
    if t_from is not None:
        keep &= frames.cycle_t_s >= t_from
    if t_to is not None:
        keep &= frames.cycle_t_s <= t_to
    index = np.flatnonzero(keep)
    return index[np.argsort(frames.timestamp_s[index], kind="stable")]


def messages(frames: Frames, index: Iterable[int], channel: str | None = None) -> Iterator[can.Message]:
    """One can.Message per frame, reused: python-can's writers copy what they need before the next."""
    raw = frames.data.tobytes()
    stamps, ids, flags = frames.timestamp_s.tolist(), frames.arbitration_id.tolist(), frames.flags.tolist()
    dlcs, offsets = frames.dlc.tolist(), frames.offset.tolist()
    msg = can.Message(channel=channel, check=False)
    for i in index:
        flag, n, start = flags[i], dlcs[i], offsets[i]
        msg.timestamp = stamps[i]
        msg.arbitration_id = ids[i]
        msg.is_extended_id = bool(flag & FLAG_EXTENDED)
        msg.is_error_frame = bool(flag & FLAG_ERROR)
        msg.is_remote_frame = bool(flag & FLAG_REMOTE)
        msg.is_rx = bool(flag & FLAG_RX)
        msg.data = bytearray(raw[start : start + n])
        msg.dlc = n
        yield msg


def export_frames(frames: Frames, out: str | os.PathLike, t_from: float | None = None,
                  t_to: float | None = None, channel: str = DEFAULT_CHANNEL) -> ExportResult:
    suffix = trace_suffix(out)
    index = selected(frames, t_from, t_to)
    if suffix in _NO_ERROR_OR_REMOTE:
        special = (frames.flags[index] & (FLAG_ERROR | FLAG_REMOTE)) != 0
        left_out = int(np.count_nonzero(special))
        index = index[~special]
    else:
        left_out = 0
    writer = open_trace_writer(out, channel)
    try:
        try:
            if not _mf4_in_blocks(writer, frames, index):
                write = writer.on_message_received
                for msg in messages(frames, index.tolist()):
                    write(msg)
        finally:
            writer.stop()
    except OSError as exc:   # a full disk: the file holds what was written before
        raise TraceError(f"{os.fspath(out)}: cannot write: {exc.strerror or exc}") from None
    stamps = frames.timestamp_s[index]
    return ExportResult(os.fspath(out), len(index), left_out,
                        float(stamps[0]) if len(stamps) else None, float(stamps[-1]) if len(stamps) else None)


# python-can's MF4Writer rows, per group: (group index, row dtype's prefix, whether it has data bytes)
_MF4_GROUPS = ((0, "CAN_DataFrame", True), (1, "CAN_ErrorFrame", True), (2, "CAN_RemoteFrame", False))


def _mf4_in_blocks(writer: object, frames: Frames, index: np.ndarray) -> bool:
    """Fill python-can's MF4Writer with one block per frame kind instead of one row at a time.

    Its on_message_received extends the file by one row per call (17 s of CPU for a minute at
    1 kHz); here the same rows, in the same groups, columns and time base, go in three calls.
    False (write frame by frame) for any other writer, or a python-can whose MF4Writer differs.
    """
    try:
        from can.io.mf4 import ERR_DTYPE, RTR_DTYPE, STD_DTYPE, MF4Writer
    except ImportError:
        return False
    if not isinstance(writer, MF4Writer) or not hasattr(writer, "_mdf") or not hasattr(writer, "_start_time"):
        return False
    flags = frames.flags[index]
    kinds = [(flags & (FLAG_ERROR | FLAG_REMOTE)) == 0, (flags & FLAG_ERROR) != 0,
             ((flags & FLAG_REMOTE) != 0) & ((flags & FLAG_ERROR) == 0)]
    for (group, name, with_data), dtype, kind in zip(_MF4_GROUPS, (STD_DTYPE, ERR_DTYPE, RTR_DTYPE), kinds, strict=True):
        rows = index[kind]
        if not len(rows):
            continue
        block = np.zeros(len(rows), dtype=dtype)
        block[f"{name}.ID"] = frames.arbitration_id[rows]
        block[f"{name}.IDE"] = (frames.flags[rows] & FLAG_EXTENDED) != 0
        block[f"{name}.Dir"] = np.where(frames.flags[rows] & FLAG_RX, 0, 1)
        block[f"{name}.DLC"] = frames.dlc[rows]
        if with_data:
            block[f"{name}.DataLength"] = frames.dlc[rows]
            data, dlc, offset = block[f"{name}.DataBytes"], frames.dlc[rows], frames.offset[rows]
            for byte in range(int(dlc.max(initial=0))):
                has = dlc > byte
                data[has, byte] = frames.data[offset[has] + byte]
        stamps = frames.timestamp_s[rows] - writer._start_time
        writer._mdf.extend(group, [(stamps, None), (block, None)])
    return True


def export_can(log: str | os.PathLike, out: str | os.PathLike, t_from: float | None = None,
               t_to: float | None = None, channel: str = DEFAULT_CHANNEL) -> ExportResult:
    """Every frame of a run log (of cycles within [t_from, t_to] s of run time) into a trace file.

    A damaged log gives every frame of its intact chunks; the result names what was lost.
    """
    trace_suffix(out)   # a wrong suffix stops before the log is read
    if t_from is not None and t_to is not None and t_to < t_from:
        raise TraceError(f"--to {t_to:g} s is before --from {t_from:g} s")
    run = read_run(log)
    if not len(run.frames):
        raise LogError(f"{os.fspath(log)}: the log holds no CAN frames (a simulated run has none)")
    result = export_frames(run.frames, out, t_from, t_to, channel)
    result.damage, result.damage_line = run.damage, run.read_error
    return result
