"""CAN traces for bus tools: a run log's frames into ASC, BLF, candump log, TRC, CSV or MF4.

Every format is python-can's (can.Logger picks its writer by the file's suffix; MF4 needs
asammdf, the `mf4` extra). Frame by frame its writers take 2-5 us a frame, up to 1.3 s for a
minute at 1 kHz; so the frames go in bulk, in the same bytes: text lines formatted a block of
frames at a time (logs/trace_text.py) into the writer's file once the writer has written its
header and first frame, BLF's objects and containers as numpy blocks (logs/trace_blf.py),
MF4's rows one block per frame kind. Any other writer gets one can.Message at a time
(write_each). Frames keep their own timestamps (time.time() seconds: the receive timestamp of
a frame the rig heard, the send time of one it sent, the clock of the log's start time), their
direction (python-can's is_rx: False for what the rig sent) and what they are (error and
remote frames as such, where the format has them). Frames are written in time order: the text
writers clamp a timestamp older than the last one.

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
from can.io.asc import ASCWriter
from can.io.blf import BLFWriter
from can.io.canutils import CanutilsLogWriter
from can.io.csv import CSVWriter
from can.io.trc import TRCFileVersion, TRCWriter

from logs.mcap_scan import Damage, LogError
from logs.reader import Frames, read_run
from logs.schema import FLAG_ERROR, FLAG_EXTENDED, FLAG_REMOTE, FLAG_RX
from logs.trace_blf import BlfBulk
from logs.trace_blf import matches_python_can as blf_matches_python_can
from logs.trace_text import asc_lines, candump_lines, csv_lines, trc_lines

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
BLOCK_FRAMES = 1 << 16     # frames formatted at a time: the memory a long run's export needs stays bounded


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
    except (ImportError, NotImplementedError):   # MF4 without asammdf
        raise TraceError(f"{os.fspath(path)}: writing ASAM MDF 4 needs asammdf, which is not installed "
                         f"(pip install 'pneumatic-hil-rig[mf4]')") from None
    except OSError as exc:
        raise TraceError(f"{os.fspath(path)}: cannot write: {exc.strerror or exc}") from None


def read_trace(path: str | os.PathLike) -> Iterator[can.Message]:
    """The frames of a trace file, through python-can's reader for its format."""
    trace_suffix(path)   # an unknown format: TraceError before anything is opened
    if not os.path.exists(path):
        raise FileNotFoundError(f"{os.fspath(path)}: no such trace file")
    try:
        reader = can.LogReader(os.fspath(path))
    except (ImportError, NotImplementedError):
        raise TraceError(f"{os.fspath(path)}: reading ASAM MDF 4 needs asammdf, which is not installed "
                         f"(pip install 'pneumatic-hil-rig[mf4]')") from None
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
            write_frames(writer, frames, index)
        finally:
            writer.stop()
    except OSError as exc:   # a full disk: the file holds what was written before
        raise TraceError(f"{os.fspath(out)}: cannot write: {exc.strerror or exc}") from None
    stamps = frames.timestamp_s[index]
    return ExportResult(os.fspath(out), len(index), left_out,
                        float(stamps[0]) if len(stamps) else None, float(stamps[-1]) if len(stamps) else None)


def write_frames(writer: can.io.generic.MessageWriter, frames: Frames, index: np.ndarray) -> None:
    """The frames `index` (in time order) into a fresh writer: in bulk for the formats this module knows."""
    if not (_text_in_bulk(writer, frames, index) or _blf_in_bulk(writer, frames, index)
            or _mf4_in_blocks(writer, frames, index)):
        write_each(writer, frames, index)


def write_each(writer: can.io.generic.MessageWriter, frames: Frames, index: np.ndarray) -> None:
    """python-can's way: one can.Message at a time through the writer's on_message_received."""
    write = writer.on_message_received
    for msg in messages(frames, index.tolist()):
        write(msg)


def _blocks(index: np.ndarray) -> Iterator[np.ndarray]:
    for start in range(0, len(index), BLOCK_FRAMES):
        yield index[start : start + BLOCK_FRAMES]


def _text_in_bulk(writer: object, frames: Frames, index: np.ndarray) -> bool:
    """The first frame through python-can's text writer (its header, its start time), the rest here.

    False for any other writer, or a TRC writer of another file version.
    """
    if not len(index) or type(writer) not in (ASCWriter, CanutilsLogWriter, TRCWriter, CSVWriter):
        return False
    if isinstance(writer, TRCWriter) and writer.file_version != TRCFileVersion.V2_1:
        return False
    assert isinstance(writer, ASCWriter | CanutilsLogWriter | TRCWriter | CSVWriter)
    writer.on_message_received(next(messages(frames, index[:1].tolist())))
    for rows in _blocks(index[1:]):
        writer.file.write(_lines(writer, frames, rows))
    return True


def _lines(writer: ASCWriter | CanutilsLogWriter | TRCWriter | CSVWriter, frames: Frames, rows: np.ndarray) -> str:
    """The lines the writer would write for these frames, from its state after its first frame."""
    if isinstance(writer, ASCWriter):
        return asc_lines(frames, rows, writer.started, writer.channel)
    if isinstance(writer, CanutilsLogWriter):
        return candump_lines(frames, rows, _candump_channel(writer.channel))
    if isinstance(writer, TRCWriter):
        assert writer.first_timestamp is not None
        lines = trc_lines(frames, rows, writer.first_timestamp, writer.msgnr, writer.channel)
        writer.msgnr += len(rows)
        return lines
    return csv_lines(frames, rows)


def _candump_channel(channel: object) -> str:
    """CanutilsLogWriter's channel column: a number n is written canN."""
    return f"can{channel}" if isinstance(channel, int) or (isinstance(channel, str) and channel.isdigit()) else str(channel)


def _blf_in_bulk(writer: object, frames: Frames, index: np.ndarray) -> bool:
    if type(writer) is not BLFWriter or not len(index) or not blf_matches_python_can():
        return False
    bulk = BlfBulk(writer, float(frames.timestamp_s[index[0]]))
    for rows in _blocks(index):
        bulk.write(frames, rows)
    bulk.finish()
    return True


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
            block[f"{name}.DataBytes"] = frames.payload_matrix(rows, block[f"{name}.DataBytes"].shape[1])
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
