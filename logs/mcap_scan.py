"""Read every intact record of an MCAP file, whatever happened to the rest of it.

mcap's StreamReader stops at the first damaged record and checks no CRC by
default, so a few overwritten bytes in chunk 20 of 40 lose chunks 21-40, and
random bytes inside a chunk can come back as data. Here:

- every chunk's CRC (and every attachment's) is checked; a chunk that fails is
  named as damage and its contents never reach the caller;
- after a damaged record the scan resynchronises on the next record that is
  whole (a chunk whose header is consistent and whose CRC matches), so every
  intact chunk after the damage is read too;
- when the file's summary survived, its chunk index names every chunk the
  forward scan could not read, and each is tried at its indexed offset.

`Damage` says where (byte offset, chunk number), what and how many /cycle
messages went with it (from the chunk's message index when that survived).
"""

from __future__ import annotations

import mmap
import os
import struct
import zlib
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from io import BytesIO

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    Channel,
    Chunk,
    ChunkIndex,
    Footer,
    McapRecord,
    Message,
    MessageIndex,
    Metadata,
    Schema,
    Statistics,
)

MAGIC = b"\x89MCAP0\r\n"
_RECORD_HEAD = struct.Struct("<BQ")
_FOOTER_SIZE = 9 + 20 + len(MAGIC)
_KNOWN_OPCODES = {int(op) for op in Opcode}
_COMPRESSIONS = ("", "zstd", "lz4")
_CHUNK_FIXED = 8 + 8 + 8 + 4 + 4          # start, end, uncompressed size, crc, compression length


class LogError(ValueError):
    """A log cannot be read at all; the message is one line naming the file and why."""


@dataclass(frozen=True, slots=True)
class Damage:
    """One damaged stretch of the file."""

    offset: int                  # first byte that could not be read
    length: int                  # bytes skipped (to the next intact record or the end of the file)
    what: str                    # e.g. "chunk CRC mismatch", "file ends inside a record"
    chunk: int | None = None     # 1-based number of the (first) chunk in the file, when known
    chunk_last: int | None = None    # the last chunk number when the damage spans several
    chunks_total: int | None = None
    cycles_lost: int | None = None   # /cycle messages that were in it, when the index says so

    def line(self) -> str:
        where = f"byte {self.offset}"
        if self.chunk is not None:
            numbers = f"{self.chunk}-{self.chunk_last}" if self.chunk_last else f"{self.chunk}"
            where = f"chunk{'s' if self.chunk_last else ''} {numbers}" + (f" of {self.chunks_total}" if self.chunks_total else "") + f" at {where}"
        lost = "cycles lost unknown" if self.cycles_lost is None else f"{self.cycles_lost} cycles lost"
        return f"{where}: {self.what} ({self.length} bytes skipped; {lost})"

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass
class ScanResult:
    records: list[McapRecord] = field(default_factory=list)   # in file order; chunks opened into their records
    damage: list[Damage] = field(default_factory=list)
    complete: bool = False        # footer reached after a clean scan
    chunks_read: int = 0
    chunks_total: int | None = None      # from the summary, when it survived
    cycles_expected: int | None = None   # /cycle messages the summary's statistics count


@dataclass
class _Chunk:
    offset: int
    records: list[McapRecord]


def scan_mcap(path: str | os.PathLike, cycle_topic: str | None = None) -> ScanResult:
    """Every intact record of the file at path; raises LogError when nothing of it is an MCAP log."""
    path = os.fspath(path)
    if os.path.isdir(path):
        raise LogError(f"{path}: is a directory, not a log file")
    try:
        size = os.path.getsize(path)
        stream = open(path, "rb")
    except OSError as exc:
        raise LogError(f"{path}: cannot open log ({exc.strerror or exc})") from None
    with stream:
        if size == 0:
            raise LogError(f"{path}: empty file (0 bytes), not an MCAP log")
        if size < len(MAGIC):
            raise LogError(f"{path}: {size} bytes, too short for an MCAP log")
        data = mmap.mmap(stream.fileno(), 0, access=mmap.ACCESS_READ)
        try:
            if data[: len(MAGIC)] != MAGIC:
                raise LogError(f"{path}: not an MCAP file (starts with {bytes(data[:8])!r})")
            return _Scanner(data, cycle_topic).run()
        finally:
            data.close()


class _Scanner:
    def __init__(self, data: mmap.mmap, cycle_topic: str | None) -> None:
        self.data = data
        self.size = len(data)
        self.cycle_topic = cycle_topic
        self.result = ScanResult()
        self.chunk_offsets_read: set[int] = set()
        self.chunk_order: list[int] = []            # offsets of every chunk seen (good or bad), file order
        self.bad_chunks: dict[int, int] = {}        # offset -> index into result.damage
        self.cycle_channels: set[int] = set()
        self.index_counts: dict[int, int | None] = {}   # chunk offset -> /cycle messages per its MessageIndex

    def run(self) -> ScanResult:
        self._forward(len(MAGIC))
        self._from_summary()
        self._name_chunks()
        return self.result

    # ---------------------------------------------------------------- forward scan

    def _forward(self, pos: int) -> None:
        last_chunk: int | None = None
        while pos < self.size:
            head = self._head(pos)
            if head is None:
                resync = self._resync(pos + 1)
                if resync is None:
                    self._damage(pos, self.size - pos, "file ends inside a record (cut short)")
                    return
                self._damage(pos, resync - pos, "record length runs past the end of the file (overwritten)")
                pos, last_chunk = resync, None
                continue
            opcode, end = head
            body = self.data[pos + 9 : end]
            try:
                record = self._parse(opcode, body, pos)
            except _Damaged as why:
                is_chunk = opcode == Opcode.CHUNK
                if self._whole_record_at(end):      # only this record's content is bad: its length held
                    self._damage(pos, end - pos, str(why), chunk_offset=pos if is_chunk else None)
                    if is_chunk:
                        self.chunk_order.append(pos)
                        last_chunk = pos
                    pos = end
                    continue
                resync = self._resync(pos + 1)
                self._damage(pos, (resync or self.size) - pos, str(why), chunk_offset=pos if is_chunk else None)
                if resync is None:
                    return
                pos, last_chunk = resync, None
                continue
            if isinstance(record, _Chunk):
                last_chunk = pos
                self.chunk_order.append(pos)
                self.chunk_offsets_read.add(pos)
                self.result.chunks_read += 1
                self._keep_all(record.records)
            elif isinstance(record, _IndexEntries):
                if last_chunk is not None and record.channel_id in self.cycle_channels:
                    self.index_counts[last_chunk] = record.count
            elif isinstance(record, Footer):
                self.result.complete = not self.result.damage and self.data[end : end + len(MAGIC)] == MAGIC
                return
            elif record is not None:
                self._keep(record)
            pos = end

    def _whole_record_at(self, pos: int) -> bool:
        """The end of the file, or a record of a known type whose length fits."""
        if pos == self.size:
            return True
        head = self._head(pos)
        return head is not None and head[0] in _KNOWN_OPCODES and head[0] != 0

    def _head(self, pos: int) -> tuple[int, int] | None:
        """The opcode and end offset of a record at pos whose length fits in the file, else None."""
        if pos + 9 > self.size:
            return None
        opcode, length = _RECORD_HEAD.unpack_from(self.data, pos)
        end = pos + 9 + length
        if end > self.size:
            return None
        return opcode, end

    def _parse(self, opcode: int, body: bytes, pos: int) -> McapRecord | _Chunk | _IndexEntries | None:
        if opcode not in _KNOWN_OPCODES:
            raise _Damaged(f"unknown record type {opcode:#04x}")
        try:
            if opcode == Opcode.CHUNK:
                return _Chunk(pos, _open_chunk(body))
            if opcode == Opcode.MESSAGE_INDEX:
                return _index_entries(body)
            if opcode == Opcode.ATTACHMENT:
                (crc,) = struct.unpack_from("<I", body, len(body) - 4)
                if crc and zlib.crc32(body[:-4]) != crc:
                    raise _Damaged("attachment CRC mismatch")
            reader = _READERS.get(opcode)
            if reader is None:
                return None
            return reader(ReadDataStream(BytesIO(body)), len(body))
        except _Damaged:
            raise
        except Exception as exc:  # any malformed field: this record is damage, the rest may not be
            raise _Damaged(f"unreadable {Opcode(opcode).name.lower()} record ({type(exc).__name__})") from None

    def _resync(self, start: int) -> int | None:
        """Offset of the next record after damage that is whole: a chunk that checks out, or the summary."""
        pos = start
        while True:
            pos = self.data.find(bytes([Opcode.CHUNK]), pos)
            if pos < 0:
                return self._summary_after(start)
            if self._plausible_chunk(pos):
                return pos
            pos += 1

    def _plausible_chunk(self, pos: int) -> bool:
        head = self._head(pos)
        if head is None or head[1] - pos - 9 < _CHUNK_FIXED + 8:
            return False
        end = head[1]
        (name_length,) = struct.unpack_from("<I", self.data, pos + 9 + _CHUNK_FIXED - 4)
        if name_length > 4:
            return False
        name_at = pos + 9 + _CHUNK_FIXED
        if bytes(self.data[name_at : name_at + name_length]).decode("latin-1") not in _COMPRESSIONS:
            return False
        (records_length,) = struct.unpack_from("<Q", self.data, name_at + name_length)
        if name_at + name_length + 8 + records_length != end:
            return False
        try:
            _open_chunk(self.data[pos + 9 : end])
        except Exception:
            return False
        return True

    def _summary_after(self, start: int) -> int | None:
        footer = self._footer()
        if footer is not None and footer.summary_start >= start:
            return footer.summary_start
        return None

    # ---------------------------------------------------------------- summary

    def _footer(self) -> Footer | None:
        if self.size < len(MAGIC) + _FOOTER_SIZE or self.data[self.size - len(MAGIC) :] != MAGIC:
            return None
        at = self.size - _FOOTER_SIZE
        if self.data[at] != Opcode.FOOTER:
            return None
        try:
            return Footer.read(ReadDataStream(BytesIO(self.data[at + 9 : at + 9 + 20])))
        except Exception:
            return None

    def _summary_records(self) -> list[McapRecord]:
        footer = self._footer()
        if footer is None or not footer.summary_start:
            return []
        records: list[McapRecord] = []
        pos, stop = footer.summary_start, self.size - _FOOTER_SIZE
        while pos < stop:
            head = self._head(pos)
            if head is None or head[1] > stop:
                break
            try:
                record = self._parse(head[0], self.data[pos + 9 : head[1]], pos)
            except _Damaged:
                break
            if isinstance(record, McapRecord):
                records.append(record)
            pos = head[1]
        return records

    def _from_summary(self) -> None:
        """Chunks the summary knows and the scan did not read: try each at its offset; count what is missing."""
        summary = self._summary_records()
        index = [r for r in summary if isinstance(r, ChunkIndex)]
        for record in summary:
            if isinstance(record, Channel) and record.topic == self.cycle_topic:
                self.cycle_channels.add(record.id)
            if isinstance(record, Statistics) and self.cycle_channels:
                self.result.cycles_expected = sum(record.channel_message_counts.get(c, 0) for c in self.cycle_channels)
        if not index:
            return
        self.result.chunks_total = len(index)
        self.chunk_order = sorted({*self.chunk_order, *(c.chunk_start_offset for c in index)})
        for entry in index:
            offset = entry.chunk_start_offset
            if offset in self.chunk_offsets_read:
                continue
            head = self._head(offset)
            chunk = None
            if head is not None and head[0] == Opcode.CHUNK:
                try:
                    chunk = _open_chunk(self.data[offset + 9 : head[1]])
                except Exception:
                    chunk = None
            if chunk is not None:
                self.chunk_offsets_read.add(offset)
                self.result.chunks_read += 1
                self._keep_all(chunk)
                self._drop_damage_at(offset)
            elif not any(d.offset <= offset < d.offset + max(d.length, 1) for d in self.result.damage):
                self._damage(offset, entry.chunk_length, "chunk listed in the summary is unreadable", chunk_offset=offset)
            else:
                self.bad_chunks.setdefault(offset, self._damage_covering(offset))
            for channel, at in entry.message_index_offsets.items():
                if channel in self.cycle_channels:
                    self.index_counts.setdefault(offset, self._index_count(at))

    def _index_count(self, at: int) -> int | None:
        head = self._head(at)
        if head is None or head[0] != Opcode.MESSAGE_INDEX:
            return None
        try:
            return _index_entries(self.data[at + 9 : head[1]]).count
        except _Damaged:
            return None

    # ---------------------------------------------------------------- bookkeeping

    def _keep_all(self, records: list[McapRecord]) -> None:
        self.cycle_channels.update(r.id for r in records if isinstance(r, Channel) and r.topic == self.cycle_topic)
        self.result.records.extend(records)

    def _keep(self, record: McapRecord) -> None:
        if isinstance(record, Channel) and record.topic == self.cycle_topic:
            self.cycle_channels.add(record.id)
        self.result.records.append(record)

    def _damage(self, offset: int, length: int, what: str, chunk_offset: int | None = None) -> None:
        self.result.damage.append(Damage(offset=offset, length=length, what=what))
        if chunk_offset is not None:
            self.bad_chunks[chunk_offset] = len(self.result.damage) - 1

    def _damage_covering(self, offset: int) -> int:
        return next(i for i, d in enumerate(self.result.damage) if d.offset <= offset < d.offset + max(d.length, 1))

    def _drop_damage_at(self, offset: int) -> None:
        """A chunk read through the summary after all: its damage entry (if it began there) goes."""
        index = self.bad_chunks.pop(offset, None)
        if index is not None and self.result.damage[index].offset == offset:
            self.result.damage[index] = Damage(offset=offset, length=0, what="")

    def _name_chunks(self) -> None:
        """Give each damage its chunk number and the /cycle messages it held, where the indexes say."""
        number = {offset: i + 1 for i, offset in enumerate(self.chunk_order)}
        named: list[Damage] = []
        for damage in self.result.damage:
            if not damage.what:
                continue
            inside = [o for o in self.chunk_order if damage.offset <= o < damage.offset + max(damage.length, 1)
                      and o not in self.chunk_offsets_read]
            chunk = number.get(inside[0]) if inside else None
            chunk_last = number.get(inside[-1]) if len(inside) > 1 else None
            counts = [self.index_counts.get(o) for o in inside]
            lost = sum(counts) if inside and all(c is not None for c in counts) else None   # type: ignore[arg-type]
            named.append(Damage(offset=damage.offset, length=damage.length, what=damage.what, chunk=chunk, chunk_last=chunk_last,
                                chunks_total=self.result.chunks_total, cycles_lost=lost))
        self.result.damage = named


class _Damaged(Exception):
    """A record that cannot be trusted; the message says why."""


@dataclass(frozen=True, slots=True)
class _IndexEntries:
    """What the scan needs of a MessageIndex record: its channel and how many messages it indexes."""

    channel_id: int
    count: int


def _index_entries(body: bytes) -> _IndexEntries:
    """A MessageIndex's channel and entry count (16 bytes an entry), without reading every entry."""
    if len(body) < 6:
        raise _Damaged("unreadable message_index record")
    channel_id, size = struct.unpack_from("<HI", body, 0)
    if size % 16 or 6 + size > len(body):
        raise _Damaged("unreadable message_index record")
    return _IndexEntries(channel_id, size // 16)


def _open_chunk(body: bytes) -> list[McapRecord]:
    """The records of a chunk, after its CRC matched; raises _Damaged otherwise."""
    chunk = Chunk.read(ReadDataStream(BytesIO(body)))
    if chunk.compression not in _COMPRESSIONS:
        raise _Damaged(f"chunk with unknown compression {chunk.compression!r}")
    if chunk.uncompressed_size > 1 << 31:
        raise _Damaged("chunk claims more than 2 GiB")
    try:
        if chunk.compression == "zstd":
            import zstandard

            raw = zstandard.ZstdDecompressor().decompress(chunk.data, max_output_size=chunk.uncompressed_size)
        elif chunk.compression == "lz4":
            import lz4.frame

            raw = lz4.frame.decompress(chunk.data)
        else:
            raw = chunk.data
    except Exception:
        raise _Damaged("chunk does not decompress") from None
    if len(raw) != chunk.uncompressed_size:
        raise _Damaged("chunk size mismatch")
    if chunk.uncompressed_crc and zlib.crc32(raw) != chunk.uncompressed_crc:
        raise _Damaged("chunk CRC mismatch")
    return list(_chunk_records(raw))


def _chunk_records(raw: bytes) -> Iterator[McapRecord]:
    pos, size = 0, len(raw)
    head, message_head, message_head_size = _RECORD_HEAD.unpack_from, _MESSAGE_HEAD.unpack_from, _MESSAGE_HEAD.size
    while pos < size:
        if pos + 9 > size:
            raise _Damaged("chunk ends inside a record")
        opcode, length = head(raw, pos)
        end = pos + 9 + length
        if end > size:
            raise _Damaged("chunk ends inside a record")
        if opcode == _MESSAGE:   # the bulk of a log: unpacked here, not through mcap's stream reader (3x)
            if length < message_head_size:
                raise _Damaged("unreadable record inside a chunk")
            channel_id, sequence, log_time, publish_time = message_head(raw, pos + 9)
            yield Message(channel_id, log_time, raw[pos + 9 + message_head_size : end], publish_time, sequence)
            pos = end
            continue
        reader = _READERS.get(opcode) if opcode in (Opcode.SCHEMA, Opcode.CHANNEL) else None
        if reader is not None:
            try:
                yield reader(ReadDataStream(BytesIO(raw[pos + 9 : end])), length)
            except Exception:
                raise _Damaged("unreadable record inside a chunk") from None
        pos = end


_MESSAGE_HEAD = struct.Struct("<HIQQ")   # channel id, sequence, log time, publish time; then the data
_MESSAGE = int(Opcode.MESSAGE)   # a plain int: the enum's comparison costs per message

_READERS: dict[int, Callable[..., McapRecord]] = {
    Opcode.SCHEMA: lambda s, n: Schema.read(s),
    Opcode.CHANNEL: lambda s, n: Channel.read(s),
    Opcode.MESSAGE: lambda s, n: Message.read(s, n),
    Opcode.METADATA: lambda s, n: Metadata.read(s),
    Opcode.ATTACHMENT: lambda s, n: Attachment.read(s),
    Opcode.MESSAGE_INDEX: lambda s, n: MessageIndex.read(s),
    Opcode.FOOTER: lambda s, n: Footer.read(s),
    Opcode.CHUNK_INDEX: lambda s, n: ChunkIndex.read(s),
    Opcode.STATISTICS: lambda s, n: Statistics.read(s),
}


def damage_line(damage: list[Damage]) -> str | None:
    """All the damage in one line, or None for an intact file."""
    if not damage:
        return None
    parts = "; ".join(d.line() for d in damage)
    return f"log damaged: {parts}"
