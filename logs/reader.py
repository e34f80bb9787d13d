"""Fast, column-wise reading of a run log.

Reads the file with logs.mcap_scan: every chunk's CRC is checked and every
intact chunk is read, before and after any damage, so a log without a summary
(writer killed, disk full) or with a damaged chunk reads like a finished one
less what is named in `Run.damage`. /cycle payloads have one fixed size, so they are joined
and viewed with one numpy structured dtype: every field becomes a column
without a per-record Python loop.
"""

from __future__ import annotations

import dataclasses
import json
import os
import struct
from dataclasses import dataclass, field

import numpy as np
from mcap.records import Attachment, Channel, Message, Metadata, Schema

from logs.mcap_scan import Damage, LogError, damage_line, scan_mcap
from logs.mcap_sink import CALIBRATION_ATTACHMENT, CONFIG_ATTACHMENT, RUN_METADATA_NAME, USER_METADATA_NAME
from logs.record import CanFrame, Event, LoopStats
from logs.schema import (
    CAN_TOPIC,
    CYCLE_TOPIC,
    EVENTS_TOPIC,
    FLAG_ERROR,
    FLAG_EXTENDED,
    FLAG_REMOTE,
    FLAG_RX,
    STATS_TOPIC,
    dtype_from_schema_text,
    unpack_can_payloads,
    unpack_event,
    unpack_stats,
)


@dataclass
class Frames:
    """All CAN frames of a run, column-wise; data of frame i is data[offset[i]:offset[i]+dlc[i]].

    cycle_t_s: the run time (t_s) of the cycle that logged the frame, as its /can message says.
    """

    cycle: np.ndarray
    timestamp_s: np.ndarray
    arbitration_id: np.ndarray
    flags: np.ndarray
    dlc: np.ndarray
    offset: np.ndarray
    data: np.ndarray
    cycle_t_s: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __len__(self) -> int:
        return len(self.cycle)

    def payload_matrix(self, rows: np.ndarray, width: int) -> np.ndarray:
        """The data of the frames `rows`, one row each of `width` bytes: zero-padded, cut at width."""
        matrix = np.zeros((len(rows), width), dtype=np.uint8)
        dlc, offset = self.dlc[rows], self.offset[rows]
        for byte in range(min(int(dlc.max(initial=0)), width)):
            has = dlc > byte
            matrix[has, byte] = self.data[offset[has] + byte]
        return matrix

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
                is_remote_frame=bool(f & FLAG_REMOTE),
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
    complete: bool  # the file had its footer (closed properly) and no damage
    read_error: str | None = None  # the damage in one line, if any
    damage: list[Damage] = field(default_factory=list)
    cycles_expected: int | None = None  # /cycle messages the file's summary counts, when it survived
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
    damage: list[Damage] = field(default_factory=list)
    cycles_expected: int | None = None


def _scan(path: str) -> _Raw:
    raw = _Raw()
    scan = scan_mcap(path, cycle_topic=CYCLE_TOPIC)
    topics, payloads, log_times = raw.topics, raw.payloads, raw.log_times
    for record in scan.records:
        if isinstance(record, Message):
            topic = topics.get(record.channel_id)
            if topic is not None:
                payloads[topic].append(record.data)
                log_times[topic].append(record.log_time)
        elif isinstance(record, Channel) and record.id not in raw.topics:
            raw.topics[record.id] = record.topic
            raw.channel_schema[record.id] = record.schema_id
            raw.payloads.setdefault(record.topic, [])
            raw.log_times.setdefault(record.topic, [])
        elif isinstance(record, Schema):
            raw.schemas.setdefault(record.id, record)
        elif isinstance(record, Metadata):
            raw.metadata[record.name] = dict(record.metadata)
        elif isinstance(record, Attachment):
            raw.attachments[record.name] = bytes(record.data)
    raw.complete = scan.complete
    raw.damage = scan.damage
    raw.error = damage_line(scan.damage)
    raw.cycles_expected = scan.cycles_expected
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
    return {name: np.ascontiguousarray(table[name]) for name in dtype.names or ()}, times


def _share_unknown_losses(damage: list[Damage], expected: int | None, read: int) -> list[Damage]:
    """The summary counts the cycles written: what is missing belongs to the one damage whose count is unknown."""
    unknown = [d for d in damage if d.cycles_lost is None]
    if expected is None or len(unknown) != 1:
        return damage
    rest = expected - read - sum(d.cycles_lost or 0 for d in damage)
    return [dataclasses.replace(d, cycles_lost=max(rest, 0)) if d is unknown[0] else d for d in damage]


def _frames(payloads: list[bytes]) -> Frames:
    columns = unpack_can_payloads(payloads)
    offset = np.zeros(len(columns.dlc), dtype=np.int64)
    offset[1:] = np.cumsum(columns.dlc, dtype=np.int64)[:-1]
    return Frames(cycle=columns.cycle, timestamp_s=columns.timestamp_s, arbitration_id=columns.arbitration_id,
                  flags=columns.flags, dlc=columns.dlc, offset=offset, data=columns.data, cycle_t_s=columns.t_s)


def read_run(path: str | os.PathLike) -> Run:
    """Read a run log (finished, truncated or damaged) into column arrays; LogError if nothing is readable."""
    path = os.fspath(path)
    try:
        return _read_run(path)
    except LogError:
        raise
    except (ValueError, KeyError, struct.error, UnicodeDecodeError) as exc:
        raise LogError(f"{path}: intact records that do not decode as a rig run log ({exc})") from None


def _read_run(path: str) -> Run:
    path = os.fspath(path)
    if not os.path.exists(path):
        raise LogError(f"{path}: no such log file")
    raw = _scan(path)
    if not raw.topics and raw.error:
        raise LogError(f"{path}: no channel survives; not a readable run log ({raw.error})")
    schemas = {
        topic: raw.schemas[raw.channel_schema[cid]].data.decode() for cid, topic in raw.topics.items()
        if raw.channel_schema[cid] in raw.schemas
    }
    if CYCLE_TOPIC not in schemas:
        raise LogError(f"{path}: has no {CYCLE_TOPIC} channel, not a rig run log")
    cycles, cycle_times = _cycle_columns(raw, schemas[CYCLE_TOPIC])
    damage = _share_unknown_losses(raw.damage, raw.cycles_expected, len(cycle_times))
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
        read_error=damage_line(damage),
        damage=damage,
        cycles_expected=raw.cycles_expected,
        schemas=schemas,
    )


def user_metadata(run: Run) -> dict[str, str]:
    return run.metadata.get(USER_METADATA_NAME, {})
