"""Frame lines of the text trace formats (ASC, candump log, TRC, CSV), formatted in bulk.

python-can's text writers build a can.Message's line with several format calls per frame
(about 4 us a frame; a minute at 1 kHz has 250 000). Here the text of a line that depends on
the frame's kind only (id, flags and length: channel, id column, direction, type) is formatted
once per distinct kind, the data bytes of a block of frames are turned to hex in one call and
sliced, and each line is one `%` format of those pieces: the same format specifications
python-can's writers use, so the same text (tests/traces/test_bulk_writers.py compares them).

Every function takes the frames' rows in the order they are written (time order: the writers'
clamping of an older timestamp never applies) and returns their lines as one string.
"""

from __future__ import annotations

import binascii
from collections.abc import Callable

import numpy as np
from can.io.canutils import CAN_ERR_BUSERROR, CAN_ERR_FLAG

from logs.reader import Frames
from logs.schema import FLAG_ERROR, FLAG_EXTENDED, FLAG_REMOTE, FLAG_RX

NO_DATA = FLAG_ERROR | FLAG_REMOTE   # frames whose data python-can's ASC and TRC writers do not print


class _Kinds:
    """The distinct (id, flags, length) of some frames: all a line's fixed text depends on."""

    def __init__(self, frames: Frames, rows: np.ndarray) -> None:
        key = (frames.arbitration_id[rows].astype(np.uint64) << np.uint64(16)
               | frames.flags[rows].astype(np.uint64) << np.uint64(8) | frames.dlc[rows].astype(np.uint64))
        kinds, self._which = np.unique(key, return_inverse=True)
        self._kinds = [(k >> 16, (k >> 8) & 0xFF, k & 0xFF) for k in kinds.tolist()]

    def each(self, text: Callable[[int, int, int], str]) -> list[str]:
        """text(arbitration_id, flags, length) for every frame, computed once per kind."""
        table = [text(*kind) for kind in self._kinds]
        return [table[k] for k in self._which.tolist()]


class _Packed:
    """The data bytes of some frames back to back, in row order: frame k's are raw[starts[k]:ends[k]]."""

    def __init__(self, frames: Frames, rows: np.ndarray) -> None:
        self.lengths = frames.dlc[rows].astype(np.int64)
        self.ends = np.cumsum(self.lengths)
        self.starts = self.ends - self.lengths
        total = int(self.ends[-1]) if len(rows) else 0
        self.raw = frames.data[np.repeat(frames.offset[rows] - self.starts, self.lengths) + np.arange(total)].tobytes()

    def hex_fields(self, separator: str, shown: np.ndarray) -> list[str]:
        """Each frame's data as upper-case hex (separator between bytes), '' where not shown."""
        text = (self.raw.hex(separator) if separator else self.raw.hex()).upper()
        step = 2 + len(separator)
        first = step * self.starts
        last = np.where(shown & (self.lengths > 0), step * self.ends - len(separator), first)
        return [text[a:b] for a, b in zip(first.tolist(), last.tolist(), strict=True)]

    def base64_fields(self) -> list[str]:
        raw = self.raw
        return [binascii.b2a_base64(raw[a:b], newline=False).decode("ascii")
                for a, b in zip(self.starts.tolist(), self.ends.tolist(), strict=True)]


def _direction(flags: int) -> str:
    return "Rx" if flags & FLAG_RX else "Tx"


# ------------------------------------------------------------------ Vector ASC (can.io.asc.ASCWriter)

def asc_lines(frames: Frames, rows: np.ndarray, started: float, channel: int) -> str:
    """ASCWriter.on_message_received's lines: time since `started` (its first frame's), then the frame."""

    def head(ident: int, flags: int, length: int) -> str:
        if flags & FLAG_ERROR:
            return f"{channel}  ErrorFrame"
        arb_id = f"{ident:X}" + ("x" if flags & FLAG_EXTENDED else "")
        dtype = f"{'r' if flags & FLAG_REMOTE else 'd'} {length:x}"
        return f"{channel}  {arb_id:<15} {_direction(flags):<4} {dtype} "

    stamps = (frames.timestamp_s[rows] - started).tolist()
    data = _Packed(frames, rows).hex_fields(" ", (frames.flags[rows] & NO_DATA) == 0)
    return "".join(["% 9.6f %s%s\n" % line for line in zip(stamps, _Kinds(frames, rows).each(head), data, strict=True)])


# ------------------------------------------------------------------ candump -L (can.io.canutils.CanutilsLogWriter)

def candump_lines(frames: Frames, rows: np.ndarray, channel: str) -> str:
    """CanutilsLogWriter.on_message_received's lines: (absolute time) channel id#data direction."""

    def head(ident: int, flags: int, length: int) -> str:
        if flags & FLAG_ERROR:
            return f"{channel} {CAN_ERR_FLAG | CAN_ERR_BUSERROR:08X}#"
        return f"{channel} {ident:08X}#" if flags & FLAG_EXTENDED else f"{channel} {ident:03X}#"

    def tail(ident: int, flags: int, length: int) -> str:
        eol = "\n" if flags & FLAG_ERROR else " R\n" if flags & FLAG_RX else " T\n"
        return f"R{eol}" if flags & FLAG_REMOTE else eol

    kinds = _Kinds(frames, rows)
    stamps = frames.timestamp_s[rows].tolist()
    data = _Packed(frames, rows).hex_fields("", (frames.flags[rows] & FLAG_REMOTE) == 0)
    return "".join(["(%f) %s%s%s" % line for line in zip(stamps, kinds.each(head), data, kinds.each(tail), strict=True)])


# ------------------------------------------------------------------ PEAK TRC 2.1 (can.io.trc.TRCWriter)

def trc_lines(frames: Frames, rows: np.ndarray, first_timestamp: float, first_number: int, channel: int) -> str:
    """TRCWriter's version 2.1 lines: number, ms since its first frame, the frame (no error or remote frames)."""

    def head(ident: int, flags: int, length: int) -> str:
        arb_id = f"{ident:07X}" if flags & FLAG_EXTENDED else f"{ident:04X}"
        return f"DT {channel:>2} {arb_id:>8} {_direction(flags):>2} -  {length:<4} "

    numbers = range(first_number, first_number + len(rows))
    offsets_ms = ((frames.timestamp_s[rows] - first_timestamp) * 1000).tolist()
    data = _Packed(frames, rows).hex_fields(" ", np.ones(len(rows), dtype=bool))
    return "".join(["%7d %13.3f %s%s\n" % line
                    for line in zip(numbers, offsets_ms, _Kinds(frames, rows).each(head), data, strict=True)])


# ------------------------------------------------------------------ python-can CSV (can.io.csv.CSVWriter)

def csv_lines(frames: Frames, rows: np.ndarray) -> str:
    """CSVWriter's rows: repr of the time, hex id, extended, remote, error, length, base64 data."""

    def columns(ident: int, flags: int, length: int) -> str:
        bits = [int(bool(flags & flag)) for flag in (FLAG_EXTENDED, FLAG_REMOTE, FLAG_ERROR)]
        return ",".join([hex(ident), *map(str, bits), str(length), ""])

    stamps = frames.timestamp_s[rows].tolist()
    data = _Packed(frames, rows).base64_fields()
    return "".join(["%r,%s%s\n" % line for line in zip(stamps, _Kinds(frames, rows).each(columns), data, strict=True)])
