"""Salvage a damaged session: copy every intact record to a new, indexed file and say what was lost.

Disks, cards and copies damage files in the middle as well as at the end. The file is read record
by record without trusting the library's reader: a chunk is kept only if it decompresses, matches
its CRC and every record inside parses. Its size field is only a hint (zstd and lz4 frames carry
their own length): bytes that match the CRC are kept whatever the field says, and the report notes
the repaired header. A chunk whose CRC is 0 (a writer may leave it out) cannot be checked: it is
kept, and the report counts such chunks. Where the intact summary indexes a chunk, anything else
found there (a zeroed chunk, another opcode or length) is damage, never an empty chunk. A record
that fails is skipped and reading resumes at the next record that checks out: the next offset the
summary's indexes name, when the summary is intact (its own CRC matches), else the next position
whose opcode, length and contents parse (a chunk must also decompress and match its CRC). Every
record must fill its length exactly, so a damaged length cannot swallow the records after it.
Schemas and channels come from whichever copy survives, a CRC-checked one (inside a chunk, or an
intact summary) first; metadata and attachments (CRC-checked) are copied.

What was lost (byte ranges, the chunks and time ranges they held, messages per topic) is printed
and written into the new file's `recording` metadata under "recovered", so `rig info` says the
session is incomplete and where. `survey_session` does the same reading without writing, so the
session reader can name the damaged range when it fails.
"""

from __future__ import annotations

import io
import json
import mmap
import os
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Message,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.writer import CompressionType, Writer
from mcap_ros2.decoder import DecoderFactory

from drivers.errors import SessionError
from drivers.session import messages
from drivers.session.chunks import ChunkDataError, decompress_chunk

__all__ = ["Damage", "RecoveryReport", "recover_session", "survey_session"]

MAGIC = messages.MCAP_MAGIC
_FOOTER_BYTES = 1 + 8 + 8 + 8 + 4
_READERS = {Opcode.ATTACHMENT: Attachment, Opcode.ATTACHMENT_INDEX: AttachmentIndex, Opcode.CHANNEL: Channel,
            Opcode.CHUNK: Chunk, Opcode.CHUNK_INDEX: ChunkIndex, Opcode.DATA_END: DataEnd, Opcode.FOOTER: Footer,
            Opcode.HEADER: Header, Opcode.MESSAGE_INDEX: MessageIndex, Opcode.METADATA: Metadata,
            Opcode.METADATA_INDEX: MetadataIndex, Opcode.SCHEMA: Schema, Opcode.STATISTICS: Statistics,
            Opcode.SUMMARY_OFFSET: SummaryOffset}
# Records a resynchronizing scan may land on. Not Message: inside a damaged uncompressed chunk, a
# message that parses may still hold damaged bytes; not Header, which only starts a file.
_RESYNC_OPCODES = np.array(sorted(set(_READERS) - {Opcode.HEADER}), np.uint8)
_SCAN_BLOCK = 4 << 20
# Decompressed chunks beyond this are refused as damage (or a decompression bomb): the size field is not
# trusted, so this bounds memory. Writers use chunks of a few MiB; the mcap reader refuses records over 4 GiB.


@dataclass
class _Item:
    """An intact data record: a chunk or top-level message (its message counts and log times; a chunk is
    decompressed again when written, so memory stays bounded), or a metadata record or attachment (kept)."""

    offset: int
    record: object = None
    chunk: bool = False
    counts: dict[int, int] = field(default_factory=dict)
    t0: int | None = None
    t1: int | None = None

    @classmethod
    def of(cls, offset: int, records: list, *, chunk: bool) -> _Item:
        item = cls(offset, chunk=chunk, record=None if chunk else records[0])
        for r in records:
            if isinstance(r, Message):
                item.counts[r.channel_id] = item.counts.get(r.channel_id, 0) + 1
                item.t0 = r.log_time if item.t0 is None else min(item.t0, r.log_time)
                item.t1 = r.log_time if item.t1 is None else max(item.t1, r.log_time)
        return item


@dataclass
class _ChunkContents:
    """The records of a chunk that checked out, and what checking them found."""

    records: list
    crc_checked: bool  # False: the chunk carries no CRC, so damage inside it cannot be detected
    size_field: int    # what its header says it decompresses to
    size: int          # what it does (differs only where the CRC matched: the field was damaged)


class _Bad(Exception):
    """A record that does not check out (the message says why)."""


class _Strict(ReadDataStream):
    """A record body reader that refuses to read past the body's end (mcap's returns short reads)."""

    def read(self, length: int) -> bytes:
        data = super().read(length)
        if len(data) != length:
            raise EndOfFile()
        return data


@dataclass
class Damage:
    """One unreadable byte range and what it held, as far as the indexes that survived tell."""

    start: int
    end: int
    reason: str
    chunks: int = 0                     # chunks the range touched (known from an index or a chunk header)
    time_ns: list[int] | None = None    # log-time range of the messages lost (None: unknown)
    lost: dict[str, int] | None = None  # messages lost per topic (None: unknown)

    def to_dict(self) -> dict:
        return {"bytes": [self.start, self.end], "reason": self.reason, "chunks": self.chunks,
                "time_ns": self.time_ns, "lost": self.lost}


@dataclass
class RecoveryReport:
    file: str = ""
    messages: dict[str, int] = field(default_factory=dict)
    metadata: int = 0
    attachments: int = 0
    chunks_kept: int = 0
    bytes_total: int = 0
    damage: list[Damage] = field(default_factory=list)
    lost: dict[str, int] | None = None  # messages lost per topic; None where no count survived
    lost_records: list[str] = field(default_factory=list)  # metadata/attachments lost, by name where known
    index_used: bool = False  # the summary was intact and guided the reading
    unchecked_chunks: int = 0  # chunks kept that carry no CRC (and no data-section CRC covers them)
    repaired: list[str] = field(default_factory=list)  # damaged chunk headers whose contents checked out
    start_ns: int | None = None
    end_ns: int | None = None  # the last log time of the messages kept

    @property
    def bytes_lost(self) -> int:
        return sum(d.end - d.start for d in self.damage)

    @property
    def chunks_skipped(self) -> int:
        return sum(d.chunks for d in self.damage)

    def describe_range(self, damage: Damage) -> str:
        where = f"bytes {damage.start}..{damage.end}"
        if damage.time_ns and self.start_ns is not None:
            t0, t1 = ((t - self.start_ns) / 1e9 for t in damage.time_ns)
            where += f" ({t0:.3f}..{t1:.3f} s into the session)" if damage.chunks else f" (after {t0:.3f} s)"
        return where

    def summary(self) -> str:
        counts = ", ".join(f"{topic} {n}" for topic, n in sorted(self.messages.items())) or "no messages"
        text = (f"recovered {sum(self.messages.values())} messages ({counts}) in {self.chunks_kept} chunks, "
                f"{self.metadata} metadata records, {self.attachments} attachments")
        if not self.damage and not self.lost_records:
            return text + (self._unchecked_note() or "; nothing lost") + self._repaired_note()
        ranges = "; ".join(f"{self.describe_range(d)}: {d.reason}" for d in self.damage)
        text += f"; skipped {len(self.damage)} damaged ranges ({self.bytes_lost} bytes, {self.chunks_skipped} chunks)"
        if ranges:
            text += f": {ranges}"
        if self.lost:
            text += "; lost " + ", ".join(f"{topic} {n}" for topic, n in sorted(self.lost.items()) if n)
        elif self.damage:
            text += "; messages lost: unknown (no index survived)"
        if self.lost_records:
            text += "; lost records: " + ", ".join(self.lost_records)
        return text + self._unchecked_note() + self._repaired_note()

    def _unchecked_note(self) -> str:
        """Said instead of (or after) what was lost: no CRC, so "nothing lost" cannot be known."""
        if not self.unchecked_chunks:
            return ""
        return (f"; {self.unchecked_chunks} of {self.chunks_kept} chunks carry no CRC: "
                f"damage inside them cannot be detected")

    def _repaired_note(self) -> str:
        if not self.repaired:
            return ""
        return f"; chunk headers repaired ({len(self.repaired)}): " + "; ".join(self.repaired)

    def to_dict(self) -> dict:
        """What goes into the recovered file's `recording` metadata under "recovered"."""
        return {"source": self.file, "complete": not self.damage and not self.lost_records,
                "chunks_kept": self.chunks_kept, "chunks_skipped": self.chunks_skipped,
                "bytes_lost": self.bytes_lost, "start_ns": self.start_ns, "lost": self.lost,
                "lost_records": self.lost_records, "damage": [d.to_dict() for d in self.damage],
                # "complete" says nothing was found lost; this says how much could not be checked at all.
                "unchecked_chunks": self.unchecked_chunks, "repaired": self.repaired}


def recover_session(src: str | os.PathLike, dst: str | os.PathLike, *, compression: str = "zstd") -> RecoveryReport:
    """Copy every intact record of `src` into a new indexed session `dst`; the report says what was lost."""
    src, dst = Path(src), Path(dst)
    if src.resolve() == dst.resolve():
        raise SessionError(f"{dst}: the output must be a new file, not the damaged one")
    comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[compression]
    with _mapped(src) as buf:
        salvage = _Salvage(src, buf)
        salvage.read()  # everything is checked before anything is written
        try:
            out = open(dst, "wb")  # noqa: SIM115 - closed below
        except OSError as error:
            raise SessionError(f"{dst}: cannot create: {error.strerror}") from None
        with out:
            salvage.write(Writer(out, compression=comp))
    return salvage.report


def survey_session(src: str | os.PathLike) -> RecoveryReport:
    """Read `src` as `recover_session` does, writing nothing: what is damaged, and what it held."""
    src = Path(src)
    with _mapped(src) as buf:
        salvage = _Salvage(src, buf)
        salvage.read()
    return salvage.report


class _mapped:
    """The file as a read-only memory map (an empty file as empty bytes), with one-line errors."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def __enter__(self):
        try:
            self._file = open(self.path, "rb")  # noqa: SIM115 - closed in __exit__
        except OSError as error:
            raise SessionError(f"{self.path}: cannot open: {error.strerror}") from None
        size = os.fstat(self._file.fileno()).st_size
        self._map = mmap.mmap(self._file.fileno(), 0, access=mmap.ACCESS_READ) if size else None
        return self._map if self._map is not None else b""

    def __exit__(self, *exc: object) -> None:
        if self._map is not None:
            self._map.close()
        self._file.close()


class _Salvage:
    """One reading of a damaged file: the intact records in file order, and the damage between them."""

    def __init__(self, path: Path, buf) -> None:
        self.path, self.buf, self.size = path, buf, len(buf)
        self.report = RecoveryReport(file=str(path), bytes_total=self.size)
        self.profile = "ros2"
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.items: list[_Item] = []  # intact data records in file order
        self.chunk_indexes: list[ChunkIndex] = []
        self.message_indexes: dict[int, list[MessageIndex]] = {}  # by offset of the chunk they follow
        self.statistics: Statistics | None = None
        self.metadata_names: dict[int, str] = {}    # offset -> name, from the summary
        self.attachment_names: dict[int, str] = {}
        self.known_offsets: list[int] = []  # where records start, by the intact summary
        self.indexed_chunks: dict[int, ChunkIndex] = {}  # by offset, from the intact summary
        self.data_end: tuple[int, DataEnd] | None = None  # where the data section ends, and its CRC
        self.verified: set[tuple[type, int]] = set()  # definitions from a CRC-checked chunk or summary
        self.loose_channels: set[int] = set()  # channels defined outside chunks, before the summary
        self.data_ended = False

    # --- reading --------------------------------------------------------------------------------
    def read(self) -> None:
        self._read_summary()
        header_ok = self.buf[:8] == MAGIC
        if not header_ok and not self.report.index_used:
            start = self._resync(0)
            if start >= self.size:
                raise SessionError(f"{self.path}: not an MCAP session (no MCAP magic and no record that checks out)")
            self.report.damage.append(Damage(0, start, "file start damaged (no MCAP magic)"))
        else:
            if not header_ok:  # the summary is intact: it says where everything is
                self.report.damage.append(Damage(0, 8, "file start damaged (no MCAP magic)"))
            start = 8
        self._scan(start)
        if self.report.unchecked_chunks and self._data_section_crc_matches():
            self.report.unchecked_chunks = 0  # the data section's CRC covers every chunk
        self._drop_unreadable_schemas()
        self._account()

    def _data_section_crc_matches(self) -> bool:
        """The data end record's CRC (over the file up to it) is there and matches: nothing before it is damaged."""
        if self.data_end is None or not self.data_end[1].data_section_crc:
            return False
        at, record = self.data_end
        return zlib.crc32(self.buf[:at]) == record.data_section_crc

    def _read_summary(self) -> None:
        """The summary section, if the footer and the summary's CRC check out; else nothing from it."""
        if self.size < 8 + _FOOTER_BYTES + 8 or self.buf[-8:] != MAGIC:
            return
        at = self.size - 8 - _FOOTER_BYTES
        try:
            _, _, footer = self._parse(at)
        except _Bad:
            return
        start = footer.summary_start
        if not 8 <= start <= at:
            return
        if footer.summary_crc and zlib.crc32(self.buf[start:at + _FOOTER_BYTES - 4]) != footer.summary_crc:
            return  # damaged: find everything by scanning instead
        records, pos = [], start
        try:
            while pos < at:
                opcode, length, record = self._parse(pos)
                records.append(record)
                pos += 9 + length
        except _Bad:
            return
        if not footer.summary_crc and not all(  # no CRC (some writers): trust it only if its chunks are there
                self.buf[ci.chunk_start_offset:ci.chunk_start_offset + 9]
                == bytes([Opcode.CHUNK]) + (ci.chunk_length - 9).to_bytes(8, "little")
                for ci in records if isinstance(ci, ChunkIndex)):
            return
        for record in records:
            if isinstance(record, (Schema, Channel)):
                self._keep_definition(record, verified=bool(footer.summary_crc))
            elif isinstance(record, ChunkIndex):
                self.chunk_indexes.append(record)
                self.indexed_chunks[record.chunk_start_offset] = record
                self.known_offsets.extend([record.chunk_start_offset, *record.message_index_offsets.values()])
            elif isinstance(record, Statistics):
                self.statistics = record
            elif isinstance(record, MetadataIndex):
                self.metadata_names[record.offset] = record.name
                self.known_offsets.append(record.offset)
            elif isinstance(record, AttachmentIndex):
                self.attachment_names[record.offset] = record.name
                self.known_offsets.append(record.offset)
        self.known_offsets.append(start)
        self.known_offsets.sort()
        self.report.index_used = True

    def _drop_unreadable_schemas(self) -> None:
        """A ROS 2 schema known only from an unchecked copy: one of this software's own types that reads
        otherwise than we define it is damaged (a flipped field name still parses) and is replaced by our
        definition; any other must parse, else it is dropped with its channels, whose messages are then
        reported lost rather than written undecodable."""
        for sid, schema in list(self.schemas.items()):
            if (Schema, sid) in self.verified or schema.encoding != "ros2msg":
                continue
            ours = messages.MSGDEFS.get(schema.name)
            if ours is not None and schema.data != ours.encode():
                self.schemas[sid] = Schema(id=sid, data=ours.encode(), encoding=schema.encoding, name=schema.name)
                self.report.lost_records.append(f"schema {schema.name!r}: its only copy was damaged, "
                                                f"replaced by this software's definition")
                continue
            try:
                DecoderFactory().decoder_for("cdr", schema)  # parses the definition: raises when damaged
            except Exception:  # noqa: BLE001 - a damaged definition makes the parser raise anything
                del self.schemas[sid]
                self.report.lost_records.append(f"schema {schema.name[:60]!r} (damaged in every copy)")
        for cid, channel in list(self.channels.items()):
            if channel.schema_id and channel.schema_id not in self.schemas:
                del self.channels[cid]

    def _keep_definition(self, record: Schema | Channel, *, verified: bool) -> None:
        """Keep the first copy of a schema or channel, but a CRC-checked copy over an unchecked one."""
        table = self.schemas if isinstance(record, Schema) else self.channels
        key = (type(record), record.id)
        if record.id not in table or (verified and key not in self.verified):
            table[record.id] = record
        if verified:
            self.verified.add(key)

    def _scan(self, pos: int) -> None:
        last_chunk = None
        while pos < self.size:
            try:
                opcode, length, record = self._parse(pos, checked=True)
                if isinstance(record, Message) and record.channel_id not in self.loose_channels:
                    # Unchunked files define each channel before its messages; in a chunked file a
                    # "message" outside chunks is a damaged record whose opcode now reads 0x05.
                    raise _Bad("message outside any chunk, with no channel record before it")
            except _Bad as bad:
                end = self._resync(pos + 1)
                self.report.damage.append(self._damage(pos, end, str(bad)))
                last_chunk = pos  # message indexes right after a damaged chunk tell what it held
                pos = end
                continue
            if isinstance(record, _ChunkContents):
                self._keep_chunk(pos, record)
                last_chunk = pos
            elif isinstance(record, Message):
                self.items.append(_Item.of(pos, [record], chunk=False))
            elif isinstance(record, (Metadata, Attachment)):
                self.items.append(_Item(pos, record=record))
            elif isinstance(record, Header):
                self.profile = record.profile
            elif isinstance(record, (Schema, Channel)):
                self._keep_definition(record, verified=False)  # outside chunks nothing checks it
                if isinstance(record, Channel) and not self.data_ended:
                    self.loose_channels.add(record.id)
            elif isinstance(record, DataEnd):
                self.data_ended = True
                self.data_end = (pos, record)
            elif isinstance(record, MessageIndex) and last_chunk is not None:
                self.message_indexes.setdefault(last_chunk, []).append(record)
            elif isinstance(record, Statistics) and self.statistics is None:
                self.statistics = record
            elif isinstance(record, ChunkIndex) and not self.report.index_used:
                self.chunk_indexes.append(record)
            pos += 9 + length
            if isinstance(record, Footer):
                break

    def _keep_chunk(self, pos: int, contents: _ChunkContents) -> None:
        self.items.append(_Item.of(pos, contents.records, chunk=True))
        for inner in contents.records:
            if isinstance(inner, (Schema, Channel)):
                self._keep_definition(inner, verified=contents.crc_checked)  # checked only by the chunk's CRC
        self.report.chunks_kept += 1
        if not contents.crc_checked:
            self.report.unchecked_chunks += 1
        if contents.size != contents.size_field:
            self.report.repaired.append(f"chunk at byte {pos} said it holds {contents.size_field} bytes, "
                                        f"its CRC-checked contents are {contents.size}")

    def _parse(self, pos: int, *, checked: bool = False):
        """(opcode, length, record) of the record at `pos`, or _Bad. `checked`: a chunk comes back as
        its _ChunkContents (decompressed, CRC checked, and where the intact summary indexes a chunk, the
        one it indexes); an attachment's CRC is checked."""
        buf = self.buf
        if pos + 9 > self.size:
            raise _Bad("record header cut short (file ends)")
        opcode = buf[pos]
        length = int.from_bytes(buf[pos + 1:pos + 9], "little")
        if opcode not in _READERS and opcode != Opcode.MESSAGE:
            raise _Bad(f"not a record (opcode 0x{opcode:02x})")
        if length > self.size - pos - 9:
            raise _Bad(f"{Opcode(opcode).name.lower()} record runs past the end of the file")
        if checked:
            self._check_indexed_chunk(pos, opcode, length)
        body = buf[pos + 9:pos + 9 + length]
        record = _read_body(opcode, body)
        if record._parsed_bytes != length:
            # Every writer we know fills records exactly. Taking the rest as padding (as the spec lets
            # newer fields be skipped) would let a damaged length jump over intact chunks unreported,
            # and a zeroed chunk header parse as an empty chunk.
            raise _Bad(f"{Opcode(opcode).name.lower()} record fields do not fill its length")
        if checked and isinstance(record, Chunk):
            return opcode, length, _chunk_records(record)
        if checked and isinstance(record, Attachment) and zlib.crc32(body[:-4]) != int.from_bytes(body[-4:], "little"):
            raise _Bad(f"attachment {record.name!r} fails its CRC")
        return opcode, length, record

    def _check_indexed_chunk(self, pos: int, opcode: int, length: int) -> None:
        """Where the intact summary says a chunk starts, anything but that chunk's opcode and length is damage:
        a chunk with its header zeroed would otherwise read as an empty one, its CRC field 0 meaning "unchecked"."""
        index = self.indexed_chunks.get(pos)
        if index is not None and (opcode != Opcode.CHUNK or 9 + length != index.chunk_length):
            raise _Bad(f"not the chunk the summary indexes here (opcode 0x{opcode:02x}, {9 + length} bytes; "
                       f"indexed: a chunk of {index.chunk_length} bytes)")

    def _resync(self, pos: int) -> int:
        """The next position at or after `pos` where a record checks out, or the file's end."""
        if self.report.index_used:
            for known in self.known_offsets:
                if known >= pos and self._checks_out(known):
                    return known
        arr = np.frombuffer(self.buf, np.uint8) if self.size else np.zeros(0, np.uint8)
        for block in range(pos, self.size - 9, _SCAN_BLOCK):
            stop = min(block + _SCAN_BLOCK, self.size - 9)
            ops = arr[block:stop]
            # Plausible record starts: a known opcode followed by a length below 2^40 (top bytes zero).
            mask = np.isin(ops, _RESYNC_OPCODES) & (arr[block + 6:stop + 6] == 0) & (arr[block + 7:stop + 7] == 0) \
                & (arr[block + 8:stop + 8] == 0)
            for candidate in np.flatnonzero(mask) + block:
                if self._checks_out(int(candidate)):
                    return int(candidate)
        return self.size

    def _checks_out(self, pos: int) -> bool:
        """A record parses exactly at `pos` (a chunk fully checked) and the next one starts plausibly."""
        try:
            opcode, length, record = self._parse(pos, checked=True)
        except _Bad:
            return False
        nxt = pos + 9 + length
        if opcode == Opcode.FOOTER:
            return self.buf[nxt:nxt + 8] == MAGIC
        if nxt == self.size:  # a file cut right after this record
            return True
        try:  # two records in a row that parse: chance alone rarely does that
            self._parse(nxt)
        except _Bad:
            return self.buf[nxt:nxt + 8] == MAGIC
        return True

    def _damage(self, start: int, end: int, reason: str) -> Damage:
        if end >= self.size:
            reason += "; nothing after it reads (the file is cut short here?)"
        return Damage(start, end, reason)

    # --- accounting -----------------------------------------------------------------------------
    def _account(self) -> None:
        """Per damaged range: which chunks, log times and messages it held; per topic: messages lost."""
        report = self.report
        kept_offsets = {item.offset for item in self.items if item.chunk}
        topic = {cid: ch.topic for cid, ch in self.channels.items()}
        for damage in report.damage:
            lost: dict[str, int] = {}
            times: list[int] = []
            chunks = [ci for ci in self.chunk_indexes if ci.chunk_start_offset not in kept_offsets
                      and ci.chunk_start_offset < damage.end
                      and ci.chunk_start_offset + ci.chunk_length > damage.start]
            for ci in chunks:
                times += [ci.message_start_time, ci.message_end_time]
                for cid, offset in ci.message_index_offsets.items():
                    index = self._message_index_at(offset)
                    if index is not None:
                        name = topic.get(cid, f"channel {cid}")
                        lost[name] = lost.get(name, 0) + len(index.records)
            if not chunks:
                header = self._chunk_header(damage.start)
                if header is not None:
                    chunks = [header]
                    times += [header.message_start_time, header.message_end_time]
                for index in self.message_indexes.get(damage.start, []):
                    name = topic.get(index.channel_id, f"channel {index.channel_id}")
                    lost[name] = lost.get(name, 0) + len(index.records)
                    times += [t for t, _ in index.records]
            damage.chunks = len(chunks)
            if times:
                damage.time_ns = [min(times), max(times)]
            elif damage.end >= self.size and damage.start > 8:  # a cut: say after which time
                damage.time_ns = self._neighbour_times(damage)
            damage.lost = lost or None
        self._count_lost()
        names = {**self.metadata_names, **self.attachment_names}
        kept = {item.offset for item in self.items if isinstance(item.record, (Metadata, Attachment))}
        report.lost_records += [f"{'metadata' if o in self.metadata_names else 'attachment'} {names[o]!r}"
                               for o in sorted(names) if o not in kept]

    def _count_lost(self) -> None:
        report = self.report
        kept: dict[int, int] = {}
        first = None
        for item in self.items:
            for cid, n in item.counts.items():
                kept[cid] = kept.get(cid, 0) + n
            if item.t0 is not None:
                first = item.t0 if first is None else min(first, item.t0)
            if item.t1 is not None:
                report.end_ns = item.t1 if report.end_ns is None else max(report.end_ns, item.t1)
        for cid, n in kept.items():
            if cid in self.channels:
                report.messages[self.channels[cid].topic] = report.messages.get(self.channels[cid].topic, 0) + n
        orphans = sum(n for cid, n in kept.items() if cid not in self.channels)
        kept = {cid: n for cid, n in kept.items() if cid in self.channels}  # orphans are not kept
        if orphans:
            report.lost_records.append(f"{orphans} messages whose channel or schema was lost")
        stats = self.statistics
        report.start_ns = stats.message_start_time if stats and stats.message_count else first
        if stats is not None:
            lost = {self.channels[cid].topic if cid in self.channels else f"channel {cid}": n - kept.get(cid, 0)
                    for cid, n in stats.channel_message_counts.items()}
            report.lost = {t: n for t, n in lost.items() if n > 0} if report.damage else None
        elif report.damage and all(d.lost is not None for d in report.damage):
            report.lost = {}
            for d in report.damage:
                for t, n in d.lost.items():
                    report.lost[t] = report.lost.get(t, 0) + n

    def _message_index_at(self, offset: int) -> MessageIndex | None:
        try:
            _, _, record = self._parse(offset)
        except _Bad:
            return None
        return record if isinstance(record, MessageIndex) else None

    def _chunk_header(self, pos: int) -> Chunk | None:
        """A damaged chunk's own header (its times come before the compressed bytes), if it reads."""
        if pos + 9 + 28 > self.size or self.buf[pos] != Opcode.CHUNK:
            return None
        start, end = (int.from_bytes(self.buf[pos + 9 + i:pos + 17 + i], "little") for i in (0, 8))
        bounds = self._neighbour_times(Damage(pos, pos, ""))
        if start > end or bounds is None or not bounds[0] <= start <= end <= bounds[1]:
            return None
        return Chunk(compression="", data=b"", message_start_time=start, message_end_time=end,
                     uncompressed_crc=0, uncompressed_size=0)

    def _neighbour_times(self, damage: Damage) -> list[int] | None:
        """Log times bracketing a damaged range: the last message before it and the first after it."""
        before = after = None
        for item in self.items:
            if item.t0 is None:
                continue
            if item.offset < damage.start:
                before = item.t1 if before is None else max(before, item.t1)
            elif after is None:
                after = item.t0
        if before is None and after is None:
            return None
        return [before if before is not None else after, after if after is not None else before]

    # --- writing --------------------------------------------------------------------------------
    def write(self, writer: Writer) -> None:
        report = self.report
        writer.start(profile=self.profile, library="hybrid-rig recover")
        schema_ids = {sid: writer.register_schema(s.name, s.encoding, s.data) for sid, s in self.schemas.items()}
        channel_ids = {cid: writer.register_channel(c.topic, c.message_encoding, schema_ids.get(c.schema_id, 0),
                                                    c.metadata) for cid, c in self.channels.items()}
        recording: dict | None = None
        for item in self.items:
            record = item.record
            if isinstance(record, Metadata):
                if record.name == "recording":
                    recording = dict(record.metadata)
                else:
                    writer.add_metadata(record.name, record.metadata)
                report.metadata += 1
            elif isinstance(record, Attachment):
                writer.add_attachment(record.create_time, record.log_time, record.name, record.media_type,
                                      record.data)
                report.attachments += 1
            else:
                for message in (self._parse(item.offset, checked=True)[2].records if item.chunk else [record]):
                    if isinstance(message, Message) and message.channel_id in channel_ids:
                        writer.add_message(channel_ids[message.channel_id], message.log_time, message.data,
                                           message.publish_time, message.sequence)
        recording = recording or {}
        recording["recovered"] = json.dumps(report.to_dict())
        writer.add_metadata("recording", recording)
        writer.finish()


def _read_body(opcode: int, body) -> object:
    stream = _Strict(io.BytesIO(body))
    try:
        if opcode == Opcode.MESSAGE:
            if len(body) < 22:
                raise _Bad("message record too short")
            record = Message.read(stream, len(body))
        else:
            record = _READERS[opcode].read(stream)
    except _Bad:
        raise
    except (EndOfFile, UnicodeDecodeError, ValueError, OverflowError, MemoryError) as error:
        raise _Bad(f"{Opcode(opcode).name.lower()} record does not parse ({type(error).__name__})") from None
    if stream.count > len(body):
        raise _Bad(f"{Opcode(opcode).name.lower()} record overruns its length")
    record._parsed_bytes = stream.count  # compared with the record's length
    return record


def _chunk_records(chunk: Chunk) -> _ChunkContents:
    """The records inside a chunk, after checking its decompressed bytes against its CRC (or, where it carries
    none, against its size field: the only check left)."""
    data = _decompressed(chunk)
    size = len(data)
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise _Bad("chunk fails its CRC")
    if not chunk.uncompressed_crc and size != chunk.uncompressed_size:
        raise _Bad(f"chunk decompresses to {size} bytes, not {chunk.uncompressed_size} (and has no CRC)")
    records, pos = [], 0
    while pos < size:
        if pos + 9 > size:
            raise _Bad("chunk ends inside a record header")
        opcode = data[pos]
        length = int.from_bytes(data[pos + 1:pos + 9], "little")
        if length > size - pos - 9:
            raise _Bad("record inside a chunk runs past the chunk")
        if opcode in (Opcode.MESSAGE, Opcode.SCHEMA, Opcode.CHANNEL):
            records.append(_read_body(opcode, memoryview(data)[pos + 9:pos + 9 + length]))
        pos += 9 + length
    return _ChunkContents(records, bool(chunk.uncompressed_crc), chunk.uncompressed_size, size)


def _decompressed(chunk: Chunk) -> bytes:
    """A chunk's bytes by the reader's own bounded path (`chunks.decompress_chunk`), whatever its size field."""
    try:
        return decompress_chunk(chunk.data, chunk.compression)
    except ChunkDataError as error:
        raise _Bad(f"chunk: {error}") from None
