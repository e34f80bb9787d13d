"""Recover a damaged or cut-short run log: keep every intact chunk, write a proper file.

logs.mcap_scan reads every record whose CRC holds, before and after any
damage; schemas, channels, metadata, attachments and messages are written anew
with a summary, so every tool opens the result. What could not be kept is
named in `RecoveryResult.damage`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

from mcap.records import Attachment, Channel, Message, Metadata, Schema
from mcap.writer import CompressionType, Writer

from logs.mcap_scan import Damage, LogError, damage_line, scan_mcap
from logs.mcap_sink import DEFAULT_CHUNK_SIZE, PROFILE
from logs.schema import CYCLE_TOPIC


@dataclass(frozen=True, slots=True)
class RecoveryResult:
    messages: int
    cycles: int
    complete_source: bool  # the source already had its footer and no damage
    damage: list[Damage] = field(default_factory=list)

    @property
    def stopped_because(self) -> str | None:
        """The damage in one line (None for an intact source)."""
        return damage_line(self.damage)

    def line(self) -> str:
        state = "intact source" if self.complete_source else (self.stopped_because or "source had no footer")
        return f"{self.messages} messages ({self.cycles} cycles); {state}"


def recover(src: str | os.PathLike, dst: str | os.PathLike) -> RecoveryResult:
    """Copy what is intact in `src` into a new, finalized MCAP file `dst`."""
    src, dst = os.fspath(src), os.fspath(dst)
    if not os.path.exists(src):
        raise LogError(f"{src}: no such log file")
    if os.path.exists(dst) and os.path.samefile(src, dst):
        raise LogError(f"{dst}: recover writes a new file; choose an output other than the source")
    if os.path.isdir(dst):
        raise LogError(f"{dst}: is a directory; name the recovered file, e.g. {os.path.join(dst, 'recovered.mcap')}")
    scan = scan_mcap(src, cycle_topic=CYCLE_TOPIC)
    channels = {r.id: r for r in scan.records if isinstance(r, Channel)}
    if not channels:
        raise LogError(f"{src}: nothing recoverable (no intact channel; {damage_line(scan.damage) or 'no data'})")
    try:
        target = open(dst, "wb")
    except OSError as exc:
        raise LogError(f"{dst}: cannot write the recovered log ({exc.strerror or exc})") from None
    with target:
        note = {"source": src, "damage": damage_line(scan.damage) or "none",
                "source_complete": str(scan.complete).lower()}
        messages, cycles = _write(scan.records, target, channels, note)
    return RecoveryResult(messages=messages, cycles=cycles, complete_source=scan.complete, damage=scan.damage)


RECOVERY_METADATA_NAME = "rig_recovery"


def _write(records: list, target, channels: dict[int, Channel], note: dict[str, str]) -> tuple[int, int]:
    writer = Writer(target, chunk_size=DEFAULT_CHUNK_SIZE, compression=CompressionType.ZSTD)
    writer.start(profile=PROFILE, library="pneumatic-hil-rig logs.recover")
    schema_map: dict[int, int] = {}
    channel_map: dict[int, int] = {}
    messages = cycles = 0
    for record in records:
        if isinstance(record, Schema) and record.id not in schema_map:
            schema_map[record.id] = writer.register_schema(record.name, record.encoding, record.data)
        elif isinstance(record, Channel) and record.id not in channel_map:
            channel_map[record.id] = writer.register_channel(
                record.topic, record.message_encoding, schema_map.get(record.schema_id, 0), dict(record.metadata))
        elif isinstance(record, Message) and record.channel_id in channel_map:
            writer.add_message(channel_map[record.channel_id], record.log_time, record.data, record.publish_time,
                               record.sequence)
            messages += 1
            cycles += channels[record.channel_id].topic == CYCLE_TOPIC
        elif isinstance(record, Metadata):
            writer.add_metadata(record.name, dict(record.metadata))
        elif isinstance(record, Attachment):
            writer.add_attachment(record.create_time, record.log_time, record.name, record.media_type, record.data)
    writer.add_metadata(RECOVERY_METADATA_NAME, note)
    writer.finish()
    return messages, cycles
