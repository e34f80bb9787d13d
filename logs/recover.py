"""Recover a run log whose writer was killed: keep every complete chunk, write a proper file.

The stream reader reads records front to back and stops at the first record
that is cut off; schemas, channels, metadata, attachments and messages before
that point are written anew with a summary, so every tool opens the result.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from mcap.records import Attachment, Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from logs.mcap_sink import DEFAULT_CHUNK_SIZE, PROFILE


@dataclass(frozen=True, slots=True)
class RecoveryResult:
    messages: int
    complete_source: bool  # the source already had its footer
    stopped_because: str | None  # why reading stopped before the end, if it did


def recover(src: str | os.PathLike, dst: str | os.PathLike) -> RecoveryResult:
    """Copy what is readable from `src` into a new, finalized MCAP file `dst`."""
    src, dst = os.fspath(src), os.fspath(dst)
    if not os.path.isfile(src):
        raise ValueError(f"no such log file: {src}")
    if os.path.abspath(src) == os.path.abspath(dst):
        raise ValueError("recover writes a new file: dst must differ from src")
    schema_map: dict[int, int] = {}
    channel_map: dict[int, int] = {}
    messages = 0
    complete = False
    stopped: str | None = None
    with open(src, "rb") as source, open(dst, "wb") as target:
        writer = Writer(target, chunk_size=DEFAULT_CHUNK_SIZE, compression=CompressionType.ZSTD)
        writer.start(profile=PROFILE, library="pneumatic-hil-rig logs.recover")
        try:
            for record in StreamReader(source, record_size_limit=1 << 30).records:
                if isinstance(record, Message):
                    if record.channel_id in channel_map:
                        writer.add_message(
                            channel_map[record.channel_id], record.log_time, record.data, record.publish_time, record.sequence
                        )
                        messages += 1
                elif isinstance(record, Schema) and record.id not in schema_map:
                    schema_map[record.id] = writer.register_schema(record.name, record.encoding, record.data)
                elif isinstance(record, Channel) and record.id not in channel_map:
                    channel_map[record.id] = writer.register_channel(
                        record.topic, record.message_encoding, schema_map.get(record.schema_id, 0), dict(record.metadata)
                    )
                elif isinstance(record, Metadata):
                    writer.add_metadata(record.name, dict(record.metadata))
                elif isinstance(record, Attachment):
                    writer.add_attachment(record.create_time, record.log_time, record.name, record.media_type, record.data)
                elif isinstance(record, Footer):
                    complete = True
        except Exception as exc:  # the cut-off tail
            stopped = f"{type(exc).__name__}: {exc}"
        writer.finish()
    if not channel_map:
        raise ValueError(f"{src}: nothing recoverable (no channel before the file ends: {stopped})")
    return RecoveryResult(messages=messages, complete_source=complete, stopped_because=stopped)
