"""The MCAP file itself: header, schemas, channels, the run's metadata, messages.

Used in-process by InProcessLogWriter and inside the writer process by
LogWriter, so both produce the same file.
"""

from __future__ import annotations

import json
import os
import platform
import time
from dataclasses import dataclass, field
from typing import BinaryIO

from mcap.writer import CompressionType, Writer

from logs.schema import CHANNELS, MESSAGE_ENCODING, SCHEMA_ENCODING

PROFILE = "ros2"
RUN_METADATA_NAME = "rig_run"
USER_METADATA_NAME = "rig_metadata"
CALIBRATION_METADATA_NAME = "rig_calibration"
CONFIG_ATTACHMENT = "config.yaml"
CALIBRATION_ATTACHMENT = "calibration.json"

# Small chunks: a killed writer loses at most the chunk in progress, and the
# writer process's chunk-close stall stays short (bench/log_writer.py measures).
DEFAULT_CHUNK_SIZE = 256 * 1024
# A chunk is also closed after this long, so a killed writer loses at most ~1 s.
DEFAULT_FLUSH_INTERVAL_S = 1.0
# ... and at once when the disk's free space gets within this of what the open chunk holds.
ROOM_MARGIN_BYTES = 64 * 1024
_MESSAGE_OVERHEAD = 31       # MCAP message record framing


@dataclass(frozen=True, slots=True)
class RunHeader:
    """Everything written once at the start of the file."""

    path: str
    config_yaml: str
    calibration: dict
    version: str
    metadata: dict
    start_time_ns: int
    chunk_size: int = DEFAULT_CHUNK_SIZE
    flush_interval_s: float = DEFAULT_FLUSH_INTERVAL_S
    compression: str = "zstd"

    def to_json(self) -> bytes:
        return json.dumps(
            {
                "path": self.path,
                "config_yaml": self.config_yaml,
                "calibration": self.calibration,
                "version": self.version,
                "metadata": self.metadata,
                "start_time_ns": self.start_time_ns,
                "chunk_size": self.chunk_size,
                "flush_interval_s": self.flush_interval_s,
                "compression": self.compression,
            },
            default=str,
        ).encode()

    @staticmethod
    def from_json(raw: bytes) -> RunHeader:
        return RunHeader(**json.loads(raw))


_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


def check_header(header: RunHeader) -> None:
    """Raise ValueError for what a caller can get wrong, before any process starts."""
    if header.compression not in _COMPRESSION:
        raise ValueError(f"log compression must be one of {sorted(_COMPRESSION)}, got {header.compression!r}")
    if header.chunk_size < 1024:
        raise ValueError(f"log chunk_size must be at least 1024 bytes, got {header.chunk_size}")
    try:
        json.dumps(header.calibration, default=str)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"calibration is not JSON-serialisable: {exc}") from None


def _as_strings(mapping: dict) -> dict[str, str]:
    return {str(k): v if isinstance(v, str) else json.dumps(v, default=str) for k, v in mapping.items()}


@dataclass
class McapSink:
    """An open MCAP file with the rig's four channels registered."""

    header: RunHeader
    _stream: BinaryIO = field(init=False)
    _writer: Writer = field(init=False)
    channel_ids: list[int] = field(init=False, default_factory=list)
    _last_flush: float = field(init=False, default=0.0)
    _finished: bool = field(init=False, default=False)
    _pending: int = field(init=False, default=0)      # message bytes added since the last flush (upper bound)

    def __post_init__(self) -> None:
        h = self.header
        self._stream = open(h.path, "wb")
        try:
            self._writer = Writer(self._stream, chunk_size=h.chunk_size, compression=_COMPRESSION[h.compression])
            self._writer.start(profile=PROFILE, library="pneumatic-hil-rig logs")
            for spec in CHANNELS:
                schema_id = self._writer.register_schema(spec.schema_name, SCHEMA_ENCODING, spec.schema_text.encode())
                self.channel_ids.append(self._writer.register_channel(spec.topic, MESSAGE_ENCODING, schema_id))
            self._write_run_description()
        except OSError:
            self._discard_partial_file()   # a file cut inside its header holds nothing of the run
            raise
        self._last_flush = time.monotonic()

    def _discard_partial_file(self) -> None:
        try:
            self._stream.close()
        except OSError:
            pass
        try:
            os.unlink(self.header.path)
        except OSError:
            pass

    def _write_run_description(self) -> None:
        h = self.header
        run = {
            "version": h.version,
            "start_time_ns": str(h.start_time_ns),
            "start_time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(h.start_time_ns / 1e9)),
            "host": platform.node(),
            "python": platform.python_version(),
            "chunk_size": str(h.chunk_size),
            "compression": h.compression,
        }
        self._writer.add_metadata(RUN_METADATA_NAME, run)
        self._writer.add_metadata(USER_METADATA_NAME, _as_strings(h.metadata))
        self._writer.add_metadata(CALIBRATION_METADATA_NAME, _as_strings(h.calibration))
        t = h.start_time_ns
        self._writer.add_attachment(t, t, CONFIG_ATTACHMENT, "application/yaml", h.config_yaml.encode("utf-8"))
        calibration = json.dumps(h.calibration, indent=2, sort_keys=True, default=str).encode()
        self._writer.add_attachment(t, t, CALIBRATION_ATTACHMENT, "application/json", calibration)
        self._stream.flush()

    def add(self, channel_index: int, log_time_ns: int, payload: bytes) -> None:
        self._writer.add_message(self.channel_ids[channel_index], log_time_ns, payload, log_time_ns)
        self._pending += len(payload) + _MESSAGE_OVERHEAD

    def flush_if_due(self) -> None:
        """Close the chunk in progress if the flush interval has passed, or now if the disk is running out.

        The chunk in progress lives in memory until it is closed: on a disk that another
        program fills, waiting for the interval would learn of it up to a second late.
        Closing it early writes it while it may still fit, or fails now, which trips the
        loop at its next cycle.
        """
        now = time.monotonic()
        if now - self._last_flush >= self.header.flush_interval_s or self._short_of_room():
            self._writer.flush()
            self._last_flush = now
            self._pending = 0

    def _short_of_room(self) -> bool:
        if not self._pending:
            return False
        try:
            stat = os.fstatvfs(self._stream.fileno())
        except OSError:
            return False
        return stat.f_bavail * stat.f_frsize < self._pending + ROOM_MARGIN_BYTES

    def finish(self) -> None:
        if self._finished:
            return
        self._finished = True
        try:
            self._writer.finish()
        finally:
            self._stream.close()

    def abandon(self) -> None:
        """After a write error: close the file without a summary (what is on disk stays readable)."""
        self._finished = True
        try:
            self._stream.close()
        except OSError:
            pass
