"""The log's message schemas (ros2msg text) and their CDR packers, from one field list.

Rerun's MCAP importer (ros2_reflection layer) and Foxglove both decode channels
whose schema encoding is `ros2msg` and message encoding `cdr`; JSON is not
decoded by Rerun. The CycleRecord and LoopStats layouts are derived from the
dataclasses in logs.record, so the schema text, the packer and the numpy dtype
the reader uses cannot disagree.

CDR (XCDR1, little endian): a 4-byte encapsulation header, then each primitive
aligned to its own size counted from the end of the header; a sequence is a
uint32 count followed by its elements; a string is a uint32 length that counts
a trailing NUL, then the bytes and the NUL.
"""

from __future__ import annotations

import dataclasses
import operator
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from logs.record import CanFrame, CycleRecord, Event, EventLevel, LoopStats

SCHEMA_ENCODING = "ros2msg"
MESSAGE_ENCODING = "cdr"
CDR_HEADER = b"\x00\x01\x00\x00"  # CDR_LE, options 0
_HEADER_SIZE = len(CDR_HEADER)

CYCLE_TOPIC = "/cycle"
CAN_TOPIC = "/can"
EVENTS_TOPIC = "/events"
STATS_TOPIC = "/stats"

CYCLE_SCHEMA_NAME = "rig_msgs/msg/CycleRecord"
CAN_SCHEMA_NAME = "rig_msgs/msg/CanFrames"
EVENT_SCHEMA_NAME = "rig_msgs/msg/Event"
STATS_SCHEMA_NAME = "rig_msgs/msg/LoopStats"

# python annotation -> (ros2msg type, struct code)
_SCALAR_TYPES: dict[str, tuple[str, str]] = {
    "float": ("float64", "d"),
    "int": ("int64", "q"),
    "bool": ("bool", "?"),
}


@dataclass(frozen=True, slots=True)
class ScalarField:
    name: str
    ros_type: str
    code: str
    offset: int  # after the CDR header


def _scalar_fields(cls: type, skip: Sequence[str] = ()) -> tuple[ScalarField, ...]:
    """The dataclass's scalar fields in declaration order with their CDR offsets."""
    fields: list[ScalarField] = []
    offset = 0
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        type_name = f.type if isinstance(f.type, str) else f.type.__name__
        if type_name not in _SCALAR_TYPES:
            raise TypeError(f"{cls.__name__}.{f.name}: type {type_name!r} has no CDR mapping in logs.schema")
        ros_type, code = _SCALAR_TYPES[type_name]
        size = struct.calcsize(code)
        offset = _align(offset, size)
        fields.append(ScalarField(f.name, ros_type, code, offset))
        offset += size
    return tuple(fields)


def _align(offset: int, size: int) -> int:
    return (offset + size - 1) // size * size


def _struct_format(fields: Sequence[ScalarField], start: int = 0) -> tuple[str, int]:
    """A '<' struct format with explicit padding bytes; returns (format, end offset)."""
    parts = []
    offset = start
    for f in fields:
        if f.offset > offset:
            parts.append(f"{f.offset - offset}x")
        parts.append(f.code)
        offset = f.offset + struct.calcsize(f.code)
    return "".join(parts), offset


def _msg_text(fields: Sequence[ScalarField], extra_lines: Sequence[str] = ()) -> str:
    return "\n".join([f"{f.ros_type} {f.name}" for f in fields] + list(extra_lines)) + "\n"


# ---------------------------------------------------------------- /cycle

CYCLE_FIELDS: tuple[ScalarField, ...] = _scalar_fields(CycleRecord)
CYCLE_FIELD_NAMES: tuple[str, ...] = tuple(f.name for f in CYCLE_FIELDS)
CYCLE_SCHEMA_TEXT = _msg_text(CYCLE_FIELDS)
_cycle_format, _cycle_end = _struct_format(CYCLE_FIELDS)
_CYCLE_STRUCT = struct.Struct("<4s" + _cycle_format)
CYCLE_PAYLOAD_SIZE = _CYCLE_STRUCT.size
_cycle_values: Callable[[CycleRecord], tuple] = operator.attrgetter(*CYCLE_FIELD_NAMES)

_NUMPY_CODES = {"d": "<f8", "q": "<i8", "?": "?"}
# The dtype of one /cycle payload including its CDR header: a block of payloads
# read with np.frombuffer gives every field as a column.
CYCLE_DTYPE = np.dtype(
    {
        "names": list(CYCLE_FIELD_NAMES),
        "formats": [_NUMPY_CODES[f.code] for f in CYCLE_FIELDS],
        "offsets": [f.offset + _HEADER_SIZE for f in CYCLE_FIELDS],
        "itemsize": CYCLE_PAYLOAD_SIZE,
    }
)


def pack_cycle(record: CycleRecord) -> bytes:
    """The CDR payload of one CycleRecord (one struct.pack call)."""
    return _CYCLE_STRUCT.pack(CDR_HEADER, *_cycle_values(record))


def unpack_cycle(payload: bytes) -> CycleRecord:
    values = _CYCLE_STRUCT.unpack(payload)[1:]
    return CycleRecord(**dict(zip(CYCLE_FIELD_NAMES, values, strict=True)))


# ---------------------------------------------------------------- variable-size CDR

class CdrWriter:
    """Appends CDR primitives with alignment; for the rare messages (events, stats)."""

    def __init__(self) -> None:
        self._parts: list[bytes] = [CDR_HEADER]
        self._offset = 0

    def _put(self, code: str, value: object) -> None:
        size = struct.calcsize(code)
        pad = _align(self._offset, size) - self._offset
        if pad:
            self._parts.append(b"\x00" * pad)
        self._parts.append(struct.pack("<" + code, value))
        self._offset += pad + size

    def scalar(self, code: str, value: object) -> None:
        self._put(code, value)

    def string(self, text: str) -> None:
        raw = text.encode("utf-8") + b"\x00"
        self._put("I", len(raw))
        self._parts.append(raw)
        self._offset += len(raw)

    def sequence(self, code: str, values: Sequence[object]) -> None:
        self._put("I", len(values))
        if values:
            size = struct.calcsize(code)
            pad = _align(self._offset, size) - self._offset
            if pad:
                self._parts.append(b"\x00" * pad)
            self._parts.append(struct.pack(f"<{len(values)}{code}", *values))
            self._offset += pad + size * len(values)

    def string_sequence(self, texts: Sequence[str]) -> None:
        self._put("I", len(texts))
        for text in texts:
            self.string(text)

    def payload(self) -> bytes:
        return b"".join(self._parts)


class CdrReader:
    """Reads what CdrWriter wrote, in the same order."""

    def __init__(self, payload: bytes) -> None:
        if payload[:2] != CDR_HEADER[:2]:
            raise ValueError(f"not a little-endian CDR payload (header {payload[:4]!r})")
        self._data = memoryview(payload)[_HEADER_SIZE:]
        self._offset = 0

    def scalar(self, code: str) -> Any:   # what struct unpacks for `code`
        size = struct.calcsize(code)
        self._offset = _align(self._offset, size)
        (value,) = struct.unpack_from("<" + code, self._data, self._offset)
        self._offset += size
        return value

    def string(self) -> str:
        length = int(self.scalar("I"))
        raw = bytes(self._data[self._offset : self._offset + length])
        self._offset += length
        return raw.rstrip(b"\x00").decode("utf-8", errors="replace")

    def sequence(self, code: str) -> tuple:
        count = int(self.scalar("I"))
        if count == 0:
            return ()
        size = struct.calcsize(code)
        self._offset = _align(self._offset, size)
        values = struct.unpack_from(f"<{count}{code}", self._data, self._offset)
        self._offset += size * count
        return values

    def string_sequence(self) -> list[str]:
        return [self.string() for _ in range(int(self.scalar("I")))]


# ---------------------------------------------------------------- /events

EVENT_SCHEMA_TEXT = "float64 t_s\nuint8 level\nstring kind\nstring message\n"


def pack_event(event: Event) -> bytes:
    w = CdrWriter()
    w.scalar("d", event.t_s)
    w.scalar("B", int(event.level))
    w.string(event.kind)
    w.string(event.message)
    return w.payload()


def unpack_event(payload: bytes) -> Event:
    r = CdrReader(payload)
    t_s = float(r.scalar("d"))
    level = EventLevel(int(r.scalar("B")))
    return Event(t_s=t_s, level=level, kind=r.string(), message=r.string())


# ---------------------------------------------------------------- /stats

STATS_FIELDS: tuple[ScalarField, ...] = _scalar_fields(LoopStats, skip=("extra",))
STATS_SCHEMA_TEXT = _msg_text(STATS_FIELDS, ["string[] extra_keys", "float64[] extra_values"])


def pack_stats(stats: LoopStats) -> bytes:
    w = CdrWriter()
    for f in STATS_FIELDS:
        w.scalar(f.code, getattr(stats, f.name))
    keys = list(stats.extra)
    w.string_sequence(keys)
    w.sequence("d", [float(stats.extra[k]) for k in keys])
    return w.payload()


def unpack_stats(payload: bytes) -> LoopStats:
    r = CdrReader(payload)
    values = {f.name: r.scalar(f.code) for f in STATS_FIELDS}
    keys = r.string_sequence()
    extra = dict(zip(keys, (float(v) for v in r.sequence("d")), strict=True))
    return LoopStats(**values, extra=extra)


# ---------------------------------------------------------------- /can

# Column-wise frames of one cycle: one struct.pack per cycle instead of one CDR
# struct per frame. flags: bit 0 extended id, bit 1 error frame, bit 2 received, bit 3 remote frame.
CAN_SCHEMA_TEXT = (
    "float64 t_s\n"
    "int64 cycle\n"
    "float64[] timestamp_s\n"
    "uint32[] arbitration_id\n"
    "uint8[] flags\n"
    "uint8[] dlc\n"
    "uint8[] data\n"
)
FLAG_EXTENDED = 1
FLAG_ERROR = 2
FLAG_RX = 4
FLAG_REMOTE = 8

_can_structs: dict[tuple[int, int], struct.Struct] = {}


def _pad(count: int) -> str:
    return f"{count}x" if count else ""


def _can_struct(count: int, data_len: int) -> struct.Struct:
    """The struct for `count` frames holding `data_len` data bytes in all (cached)."""
    key = (count, data_len)
    cached = _can_structs.get(key)
    if cached is not None:
        return cached
    fmt = ["<4sdqI"]
    offset = 20
    if count:
        pad = _align(offset, 8) - offset
        fmt.append(f"{_pad(pad)}{count}d")
        offset += pad + 8 * count
    fmt.append(f"I{count}I")  # offset is a multiple of 4 here
    offset += 4 + 4 * count
    fmt.append(f"I{count}B")
    offset += 4 + count
    pad = _align(offset, 4) - offset
    fmt.append(f"{_pad(pad)}I{count}B")
    offset += pad + 4 + count
    pad = _align(offset, 4) - offset
    fmt.append(f"{_pad(pad)}I{data_len}s")
    built = struct.Struct("".join(fmt))
    if len(_can_structs) < 4096:
        _can_structs[key] = built
    return built


def pack_can(t_s: float, cycle: int, frames: Sequence[CanFrame]) -> bytes:
    count = len(frames)
    stamps = [f.timestamp_s for f in frames]
    ids = [f.arbitration_id for f in frames]
    flags = [
        (FLAG_EXTENDED if f.is_extended_id else 0) | (FLAG_ERROR if f.is_error_frame else 0) | (FLAG_RX if f.is_rx else 0)
        | (FLAG_REMOTE if f.is_remote_frame else 0)
        for f in frames
    ]
    dlcs = [len(f.data) for f in frames]
    data = b"".join([f.data for f in frames])
    s = _can_struct(count, len(data))
    return s.pack(CDR_HEADER, t_s, cycle, count, *stamps, count, *ids, count, *flags, count, *dlcs, len(data), data)


def unpack_can(payload: bytes) -> tuple[float, int, list[CanFrame]]:
    r = CdrReader(payload)
    t_s = float(r.scalar("d"))
    cycle = int(r.scalar("q"))
    stamps = r.sequence("d")
    ids = r.sequence("I")
    flags = r.sequence("B")
    dlcs = r.sequence("B")
    data = bytes(r.sequence("B"))
    frames = []
    start = 0
    for stamp, ident, flag, dlc in zip(stamps, ids, flags, dlcs, strict=True):
        frames.append(
            CanFrame(
                timestamp_s=stamp,
                arbitration_id=ident,
                data=data[start : start + dlc],
                is_extended_id=bool(flag & FLAG_EXTENDED),
                is_error_frame=bool(flag & FLAG_ERROR),
                is_rx=bool(flag & FLAG_RX),
                is_remote_frame=bool(flag & FLAG_REMOTE),
            )
        )
        start += dlc
    return t_s, cycle, frames


@dataclass(frozen=True, slots=True)
class ChannelSpec:
    topic: str
    schema_name: str
    schema_text: str


CHANNELS: tuple[ChannelSpec, ...] = (
    ChannelSpec(CYCLE_TOPIC, CYCLE_SCHEMA_NAME, CYCLE_SCHEMA_TEXT),
    ChannelSpec(CAN_TOPIC, CAN_SCHEMA_NAME, CAN_SCHEMA_TEXT),
    ChannelSpec(EVENTS_TOPIC, EVENT_SCHEMA_NAME, EVENT_SCHEMA_TEXT),
    ChannelSpec(STATS_TOPIC, STATS_SCHEMA_NAME, STATS_SCHEMA_TEXT),
)


_MIN_FRAME_BYTES = 8 + 4 + 1 + 1   # a frame's timestamp, id, flags and dlc


def _can_offsets(count: int) -> tuple[int, int, int, int, int]:
    """Where, in a /can payload of `count` frames, its stamps, ids, flags, dlcs and data bytes begin.

    The layout _can_struct packs, in bytes from the payload's start: after the header t_s, cycle
    and the count, each column is a uint32 count and its items (aligned to their size).
    """
    offset = 20   # from the end of the CDR header: t_s, cycle, count
    stamps = _align(offset, 8) if count else offset
    ids = stamps + 8 * count + 4
    flags = ids + 4 * count + 4
    dlcs = _align(flags + count, 4) + 4
    data = _align(dlcs + count, 4) + 4
    return stamps + _HEADER_SIZE, ids + _HEADER_SIZE, flags + _HEADER_SIZE, dlcs + _HEADER_SIZE, data + _HEADER_SIZE


@dataclass(frozen=True, slots=True)
class CanColumns:
    """The frames of many /can payloads, one array per column, in payload order."""

    t_s: np.ndarray            # the payload's (cycle's) run time, per frame
    cycle: np.ndarray
    timestamp_s: np.ndarray
    arbitration_id: np.ndarray
    flags: np.ndarray
    dlc: np.ndarray
    data: np.ndarray           # uint8, every payload's data bytes back to back


def _gather(blob: np.ndarray, at: np.ndarray, dtype: str) -> np.ndarray:
    """The values of dtype at byte offsets `at` of blob (any alignment)."""
    kind = np.dtype(dtype)
    if not len(at):
        return np.zeros(0, dtype=kind)
    windows = np.lib.stride_tricks.sliding_window_view(blob, kind.itemsize)
    return windows[at].view(kind).reshape(len(at))


def unpack_can_payloads(payloads: Sequence[bytes]) -> CanColumns:
    """The frames of /can payloads, decoded together: numpy gathers, no Python work per frame.

    ValueError for a payload too short for the frames it counts.
    """
    sizes = np.fromiter(map(len, payloads), dtype=np.int64, count=len(payloads))
    if np.any(sizes < _can_offsets(0)[0]):
        raise ValueError("a /can payload is shorter than its header")
    blob = np.frombuffer(b"".join(payloads), dtype=np.uint8)
    starts = np.cumsum(sizes) - sizes
    counts = _gather(blob, starts + 20, "<u4").astype(np.int64)
    if np.any(counts * _MIN_FRAME_BYTES > sizes):
        raise ValueError("a /can payload counts more frames than it holds")
    layouts = np.array([_can_offsets(c) for c in range(int(counts.max(initial=0)) + 1)], dtype=np.int64)
    stamps_at, ids_at, flags_at, dlcs_at, data_at = (starts + layouts[counts, column] for column in range(5))
    data_sizes = starts + sizes - data_at
    if np.any(data_sizes < 0):
        raise ValueError("a /can payload is shorter than the frames it counts")
    payload = np.repeat(np.arange(len(sizes)), counts)                     # of each frame
    item = np.arange(len(payload)) - np.repeat(np.cumsum(counts) - counts, counts)   # its place in the payload
    data_ends = np.cumsum(data_sizes)
    data_from = np.repeat(data_at - (data_ends - data_sizes), data_sizes)
    return CanColumns(
        t_s=_gather(blob, starts + 4, "<f8")[payload],
        cycle=_gather(blob, starts + 12, "<i8")[payload],
        timestamp_s=_gather(blob, stamps_at[payload] + 8 * item, "<f8"),
        arbitration_id=_gather(blob, ids_at[payload] + 4 * item, "<u4"),
        flags=blob[flags_at[payload] + item],
        dlc=blob[dlcs_at[payload] + item],
        data=blob[data_from + np.arange(int(data_ends[-1]) if len(data_ends) else 0)],
    )


_ROS_SCALARS = {
    "float64": "<f8", "float32": "<f4", "int64": "<i8", "uint64": "<u8", "int32": "<i4", "uint32": "<u4",
    "int16": "<i2", "uint16": "<u2", "int8": "i1", "uint8": "u1", "byte": "u1", "char": "u1", "bool": "?",
}


def dtype_from_schema_text(text: str) -> np.dtype:
    """The numpy dtype (CDR header included) of a flat ros2msg of fixed-size scalars.

    Lets the reader decode /cycle of a log written by an older or newer version
    whose CycleRecord had other fields.
    """
    names, formats, offsets = [], [], []
    offset = 0
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line or "=" in line:
            continue
        ros_type, name = line.split()[:2]
        if ros_type not in _ROS_SCALARS:
            raise ValueError(f"/cycle field {name!r} has type {ros_type!r}, not a fixed-size scalar")
        fmt = np.dtype(_ROS_SCALARS[ros_type])
        offset = _align(offset, fmt.itemsize)
        names.append(name)
        formats.append(fmt)
        offsets.append(offset + _HEADER_SIZE)
        offset += fmt.itemsize
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": offset + _HEADER_SIZE})
