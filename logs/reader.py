"""Fast, column-wise reading of a run log.

Reads the file front to back with mcap's stream reader, so a log without a
summary (writer killed, disk full) reads up to its last complete chunk just
like a finished one. /cycle payloads have one fixed size, so they are joined
and viewed with one numpy structured dtype: every field becomes a column
without a per-record Python loop.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field

import numpy as np
from mcap.records import Attachment, Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from logs.mcap_sink import CALIBRATION_ATTACHMENT, CONFIG_ATTACHMENT, RUN_METADATA_NAME, USER_METADATA_NAME
from logs.record import CanFrame, Event, LoopStats
from logs.schema import (
    CAN_TOPIC,
    CYCLE_TOPIC,
    EVENTS_TOPIC,
    FLAG_ERROR,
    FLAG_EXTENDED,
    FLAG_RX,
    STATS_TOPIC,
    dtype_from_schema_text,
    unpack_can_columns,
    unpack_event,
    unpack_stats,
)


@dataclass
class Frames:
    """All CAN frames of a run, column-wise; data of frame i is data[offset[i]:offset[i]+dlc[i]]."""

    cycle: np.ndarray
    timestamp_s: np.ndarray
    arbitration_id: np.ndarray
    flags: np.ndarray
    dlc: np.ndarray
    offset: np.ndarray
    data: np.ndarray

    def __len__(self) -> int:
        return len(self.cycle)

    def to_can_frames(self) -> list[CanFrame]:
        raw = self.data.tobytes()
        return [
            CanFrame(
                timestamp_s=float(t),
                arbitration_id=int(i),
                data=raw[o : o + n],
                is_extended_id=bool(f & FLAG_EXTENDED),
                is_error_frame=bool(f & FLAG_ERROR),
                is_rx=bool(f & FLAG_RX),
            )
            for t, i, f, n, o in zip(self.timestamp_s, self.arbitration_id, self.flags, self.dlc, self.offset, strict=True)
        ]


@dataclass
class Run:
    """A run log in memory."""

    path: str
    cycles: dict[str, np.ndarray]
    cycle_log_time_ns: np.ndarray
    frames: Frames
    events: list[Event]
    stats: list[LoopStats]
    config_yaml: str
    calibration: dict
    version: str
    metadata: dict[str, dict[str, str]]
    complete: bool  # the file had its footer (closed properly)
    read_error: str | None = None  # why reading stopped early, for a truncated file
    schemas: dict[str, str] = field(default_factory=dict)  # topic -> ros2msg text

    @property
    def n_cycles(self) -> int:
        return len(self.cycle_log_time_ns)


@dataclass
class _Raw:
    schemas: dict[int, Schema] = field(default_factory=dict)
    topics: dict[int, str] = field(default_factory=dict)
    channel_schema: dict[int, int] = field(default_factory=dict)
    payloads: dict[str, list[bytes]] = field(default_factory=dict)
    log_times: dict[str, list[int]] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)
    complete: bool = False
    error: str | None = None


def _scan(path: str) -> _Raw:
    raw = _Raw()
    with open(path, "rb") as stream:
        reader = StreamReader(stream, record_size_limit=1 << 30)
        try:
            for record in reader.records:
                if isinstance(record, Message):
                    topic = raw.topics.get(record.channel_id)
                    if topic is not None:
                        raw.payloads[topic].append(record.data)
                        raw.log_times[topic].append(record.log_time)
                elif isinstance(record, Channel):
                    raw.topics[record.id] = record.topic
                    raw.channel_schema[record.id] = record.schema_id
                    raw.payloads.setdefault(record.topic, [])
                    raw.log_times.setdefault(record.topic, [])
                elif isinstance(record, Schema):
                    raw.schemas[record.id] = record
                elif isinstance(record, Metadata):
                    raw.metadata[record.name] = dict(record.metadata)
                elif isinstance(record, Attachment):
                    raw.attachments[record.name] = bytes(record.data)
                elif isinstance(record, Footer):
                    raw.complete = True
        except Exception as exc:  # a truncated tail: keep everything before it
            raw.error = f"{type(exc).__name__}: {exc}"
    return raw


def _cycle_columns(raw: _Raw, schema_text: str) -> tuple[dict[str, np.ndarray], np.ndarray]:
    payloads = raw.payloads.get(CYCLE_TOPIC, [])
    times = np.asarray(raw.log_times.get(CYCLE_TOPIC, []), dtype=np.int64)
    dtype = dtype_from_schema_text(schema_text)
    if payloads and any(len(p) != dtype.itemsize for p in payloads):
        raise ValueError(f"/cycle payloads do not match their schema ({dtype.itemsize} bytes expected)")
    table = np.frombuffer(b"".join(payloads), dtype=dtype)
    order = np.argsort(times, kind="stable")
    table, times = table[order], times[order]
    return {name: np.ascontiguousarray(table[name]) for name in dtype.names}, times


def _frames(payloads: list[bytes]) -> Frames:
    cycles, stamps, ids, flags, dlcs, data = [], [], [], [], [], []
    for payload in payloads:
        _, cycle, s, i, f, d, blob = unpack_can_columns(payload)
        cycles.extend([cycle] * len(s))
        stamps.extend(s)
        ids.extend(i)
        flags.extend(f)
        dlcs.extend(d)
        data.append(blob)
    dlc = np.asarray(dlcs, dtype=np.uint8)
    offset = np.zeros(len(dlc), dtype=np.int64)
    if len(dlc):
        offset[1:] = np.cumsum(dlc, dtype=np.int64)[:-1]
    return Frames(
        cycle=np.asarray(cycles, dtype=np.int64),
        timestamp_s=np.asarray(stamps, dtype=np.float64),
        arbitration_id=np.asarray(ids, dtype=np.uint32),
        flags=np.asarray(flags, dtype=np.uint8),
        dlc=dlc,
        offset=offset,
        data=np.frombuffer(b"".join(data), dtype=np.uint8),
    )


def read_run(path: str | os.PathLike) -> Run:
    """Read a run log (finished or truncated) into column arrays."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ValueError(f"no such log file: {path}")
    raw = _scan(path)
    if not raw.topics and raw.error:
        raise ValueError(f"{path} is not a readable MCAP run log ({raw.error})")
    schemas = {
        topic: raw.schemas[raw.channel_schema[cid]].data.decode() for cid, topic in raw.topics.items()
        if raw.channel_schema[cid] in raw.schemas
    }
    if CYCLE_TOPIC not in schemas:
        raise ValueError(f"{path} has no {CYCLE_TOPIC} channel: not a rig run log")
    cycles, cycle_times = _cycle_columns(raw, schemas[CYCLE_TOPIC])
    run_meta = raw.metadata.get(RUN_METADATA_NAME, {})
    calibration_raw = raw.attachments.get(CALIBRATION_ATTACHMENT)
    return Run(
        path=path,
        cycles=cycles,
        cycle_log_time_ns=cycle_times,
        frames=_frames(raw.payloads.get(CAN_TOPIC, [])),
        events=sorted((unpack_event(p) for p in raw.payloads.get(EVENTS_TOPIC, [])), key=lambda e: e.t_s),
        stats=sorted((unpack_stats(p) for p in raw.payloads.get(STATS_TOPIC, [])), key=lambda s: s.t_s),
        config_yaml=raw.attachments.get(CONFIG_ATTACHMENT, b"").decode("utf-8", errors="replace"),
        calibration=json.loads(calibration_raw) if calibration_raw else {},
        version=run_meta.get("version", ""),
        metadata=raw.metadata,
        complete=raw.complete,
        read_error=raw.error,
        schemas=schemas,
    )


def user_metadata(run: Run) -> dict[str, str]:
    return run.metadata.get(USER_METADATA_NAME, {})
