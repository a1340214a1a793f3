"""A session's chunks, each checked against what the file says it holds before a message of it is used.

The mcap library's seeking reader jumps past a chunk's opcode and length and parses the rest, so 64 KiB of
zeros over a chunk reads as a valid empty chunk (its CRC of 0 means "not checked"), and nothing compares
what was read with the summary. A damaged session then gives wrong answers with exit 0. Here every chunk
a reader touches is checked, in this order:

1. the record at the offset the summary's chunk index names is a chunk of the length it names;
2. it decompresses, and matches its CRC (a CRC of 0: the writer left it out, and the chunk is counted as
   unchecked, since damage inside it cannot be detected);
3. its records fill it exactly, and it holds as many messages per channel as its message indexes list;
4. once every chunk holding a channel has been read, the channel's total matches the summary's statistics.

The summary itself is CRC-checked when the session opens (`SessionReader`). A failure raises `ChunkDamage`
with the byte range; the reader turns it into one line naming the range and `rig recover`.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterator
from typing import BinaryIO

import lz4.frame
import zstandard
from mcap.records import ChunkIndex, Message
from mcap.summary import Summary

__all__ = ["MAX_CHUNK_BYTES", "ChunkDamage", "ChunkDataError", "ChunkWalker", "decompress_chunk"]

_CHUNK, _MESSAGE, _MESSAGE_INDEX = 0x06, 0x05, 0x07
_RECORD_HEAD = struct.Struct("<BQ")
_CHUNK_HEAD = struct.Struct("<QQQII")  # start time, end time, uncompressed size, CRC, compression name length
_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_INDEX_HEAD = struct.Struct("<HI")  # channel id, length of its (log time, offset) entries


class ChunkDamage(Exception):
    """One chunk (bytes `start`..`end`) is not what the summary says is there."""

    def __init__(self, start: int, end: int, reason: str, time_ns: tuple[int, int] | None = None) -> None:
        super().__init__(reason)
        self.start, self.end, self.reason, self.time_ns = start, end, reason, time_ns


class ChunkWalker:
    """Reads the chunks of an open MCAP file whose summary is `summary`, checking each (see the module doc).

    `verified` holds the offsets of the chunks checked so far and `unchecked` those of them without a CRC,
    so that a reader can check the rest once (`verify_remaining`) and say how many could not be checked.
    """

    def __init__(self, file: BinaryIO, summary: Summary) -> None:
        self._file = file
        self.summary = summary
        self.chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)  # file order
        self.verified: set[int] = set()
        self.unchecked: set[int] = set()
        self._counted: dict[int, int] = {}  # messages per channel in the verified chunks

    def messages(self, channel_ids: set[int], *, from_offset: int = 0, to_offset: int | None = None,
                 log_time_range: tuple[int, int] | None = None) -> Iterator[Message]:
        """The messages of `channel_ids` in file order, from checked chunks only: those of the chunks starting
        at byte `from_offset` or later (and before `to_offset`), and with `log_time_range` (start, end) only
        chunks whose times overlap it."""
        for chunk in self.holding(channel_ids):
            at = chunk.chunk_start_offset
            if at < from_offset or (to_offset is not None and at >= to_offset):
                continue
            if log_time_range is not None and (chunk.message_end_time < log_time_range[0]
                                               or chunk.message_start_time >= log_time_range[1]):
                continue
            yield from self._read(chunk, channel_ids)
        self._check_totals(channel_ids)

    def holding(self, channel_ids: set[int]) -> list[ChunkIndex]:
        """The chunks (file order) that hold messages of `channel_ids`, as their message indexes say."""
        return [c for c in self.chunks if not c.message_index_offsets or channel_ids & set(c.message_index_offsets)]

    def listed_counts(self, index: ChunkIndex) -> dict[int, int] | None:
        """Messages per channel in a chunk, from its message indexes (read, not decompressed); None: none."""
        end = index.chunk_start_offset + index.chunk_length
        return self._listed_counts(index, lambda reason: ChunkDamage(index.chunk_start_offset, end, reason))

    def verify_remaining(self) -> None:
        """Check every chunk not read yet (those of topics nobody decoded), then every channel's total."""
        for chunk in self.chunks:
            if chunk.chunk_start_offset not in self.verified:
                self._read(chunk, set())
        self._check_totals(set(self.summary.channels))

    # --- one chunk ------------------------------------------------------------------------------
    def _read(self, index: ChunkIndex, wanted: set[int]) -> list[Message]:
        """The messages of channels `wanted` in the chunk `index` names, once the whole chunk checks out."""
        start = index.chunk_start_offset
        end = start + index.chunk_length
        times = (index.message_start_time, index.message_end_time)

        def damage(reason: str) -> ChunkDamage:
            return ChunkDamage(start, end, reason, times)

        self._file.seek(start)
        raw = self._file.read(index.chunk_length)
        if len(raw) < index.chunk_length:
            raise damage("the file ends inside it")
        opcode, length = _RECORD_HEAD.unpack_from(raw)
        if opcode != _CHUNK or _RECORD_HEAD.size + length != index.chunk_length:
            raise damage(f"no chunk where the index puts one (record {opcode:#04x} of {length} bytes)")
        data, crc = _chunk_data(memoryview(raw)[_RECORD_HEAD.size:], damage)
        if crc == 0:
            self.unchecked.add(start)
        elif zlib.crc32(data) != crc:
            raise damage("its CRC does not match")
        records, counts = _messages(memoryview(data), wanted, damage)
        listed = self._listed_counts(index, damage)
        if listed is not None and listed != counts:
            raise damage(f"it holds {_describe(counts, self.summary)} messages, its index lists "
                         f"{_describe(listed, self.summary)}")
        if start not in self.verified:
            self.verified.add(start)
            for channel, n in counts.items():
                self._counted[channel] = self._counted.get(channel, 0) + n
        return records

    def _listed_counts(self, index: ChunkIndex, damage) -> dict[int, int] | None:
        """Messages per channel that the chunk's message indexes list (None: the writer wrote none)."""
        if not index.message_index_offsets:
            return None
        first = min(index.message_index_offsets.values())
        self._file.seek(first)
        block = self._file.read(index.message_index_length)
        counts: dict[int, int] = {}
        for channel, offset in index.message_index_offsets.items():
            at = offset - first
            if at < 0 or at + _RECORD_HEAD.size + _INDEX_HEAD.size > len(block):
                raise damage(f"its message index for channel {channel} lies outside the index block")
            opcode, length = _RECORD_HEAD.unpack_from(block, at)
            channel_id, entries = _INDEX_HEAD.unpack_from(block, at + _RECORD_HEAD.size)
            if opcode != _MESSAGE_INDEX or channel_id != channel or entries % 16 or \
                    length != _INDEX_HEAD.size + entries:
                raise damage(f"its message index for channel {channel} is unreadable")
            if entries:
                counts[channel] = entries // 16
        return counts

    def _check_totals(self, channel_ids: set[int]) -> None:
        """Once every chunk is verified, each channel's count must match the summary's statistics."""
        stats = self.summary.statistics
        if stats is None or len(self.verified) < len(self.chunks):
            return
        for channel in channel_ids:
            listed, read = stats.channel_message_counts.get(channel, 0), self._counted.get(channel, 0)
            if listed != read:
                topic = self.summary.channels[channel].topic if channel in self.summary.channels else channel
                first, last = self.chunks[0], self.chunks[-1]
                raise ChunkDamage(first.chunk_start_offset, last.chunk_start_offset + last.chunk_length,
                                  f"its chunks hold {read} {topic} messages, its statistics list {listed}")


def _chunk_data(body: memoryview, damage) -> tuple[bytes, int]:
    """The chunk's decompressed records and its CRC. The size field is only a hint: zstd and lz4 frames
    carry their own lengths, and the CRC (when there is one) is what says the bytes are right."""
    try:
        _, _, size, crc, name_length = _CHUNK_HEAD.unpack_from(body)
        at = _CHUNK_HEAD.size
        compression = bytes(body[at:at + name_length]).decode()
        at += name_length
        (data_length,) = struct.unpack_from("<Q", body, at)
        at += 8
    except (struct.error, UnicodeDecodeError):
        raise damage("its header is unreadable") from None
    if at + data_length != len(body):
        raise damage("its data does not fill the record")
    try:
        data = decompress_chunk(body[at:], compression)
    except ChunkDataError as error:
        raise damage(str(error)) from None
    if crc == 0 and len(data) != size:
        raise damage(f"it decompresses to {len(data)} bytes, its header says {size}")
    return data, crc


class ChunkDataError(ValueError):
    """A chunk's data does not decompress, or would decompress past `MAX_CHUNK_BYTES`."""


MAX_CHUNK_BYTES = 1 << 30  # a decompressed chunk larger than this is damage, not data (writers make MiBs)
DECOMPRESS_PIECE = 1 << 20  # frames that do not state their length are decompressed this much at a time


def decompress_chunk(data: bytes | memoryview, compression: str) -> bytes:
    """A chunk's bytes, decompressed without trusting its size field, bounded so that damage cannot exhaust
    memory. zstd and lz4 frames carry their own length: where the frame states it, one call decompresses
    exactly that much (the library fails on a frame of another length); where it does not, the frame is
    decompressed a bounded piece at a time. `rig recover` and the reader share this one path.

    Raises:
        ChunkDataError: unknown compression, a frame that does not decompress, or one past the bound.
    """
    if compression == "":
        return bytes(data)
    if compression not in ("zstd", "lz4"):
        raise ChunkDataError(f"unknown compression {compression[:16]!r}")
    try:
        declared = _frame_length(data, compression)
        if declared is not None and declared > MAX_CHUNK_BYTES:
            raise ChunkDataError(f"its {compression} frame claims {declared} bytes")
        if declared is None:
            return _decompressed_in_pieces(data, compression)
        if compression == "zstd":
            return zstandard.ZstdDecompressor().decompress(data)
        return lz4.frame.decompress(data)
    except (zstandard.ZstdError, RuntimeError, ValueError, OSError, EOFError, MemoryError) as error:
        if isinstance(error, ChunkDataError):
            raise
        raise ChunkDataError(f"it does not decompress ({compression}, {type(error).__name__})") from None


def _frame_length(data, compression: str) -> int | None:
    """The decompressed length the frame header states (None: it states none)."""
    if compression == "zstd":
        length = zstandard.frame_content_size(data)
        return None if length < 0 else length
    return lz4.frame.get_frame_info(data)["content_size"] or None  # 0: not stored


def _decompressed_in_pieces(data, compression: str) -> bytes:
    pieces, total = [], 0
    for piece in _decompressed_pieces(data, compression):
        total += len(piece)
        if total > MAX_CHUNK_BYTES:
            raise ChunkDataError(f"it decompresses to more than {MAX_CHUNK_BYTES >> 20} MiB")
        pieces.append(piece)
    return b"".join(pieces)


def _decompressed_pieces(data, compression: str) -> Iterator[bytes]:
    """The decompressed bytes of the (first) frame, a bounded piece at a time."""
    if compression == "zstd":
        yield from zstandard.ZstdDecompressor().read_to_iter(bytes(data), write_size=DECOMPRESS_PIECE)
        return
    decompressor = lz4.frame.LZ4FrameDecompressor()
    piece = decompressor.decompress(bytes(data), max_length=DECOMPRESS_PIECE)
    while True:
        yield piece
        if decompressor.eof or decompressor.needs_input:
            break
        piece = decompressor.decompress(b"", max_length=DECOMPRESS_PIECE)
    if not decompressor.eof:
        raise ChunkDataError("its lz4 frame is cut short")


def _messages(data: memoryview, wanted: set[int], damage) -> tuple[list[Message], dict[int, int]]:
    """The chunk's messages of channels `wanted`, and its message count per channel; every record must lie
    inside the chunk and a message's fields inside its record."""
    out, counts, at, n = [], {}, 0, len(data)
    while at < n:
        if at + _RECORD_HEAD.size > n:
            raise damage("its last record is cut")
        opcode, length = _RECORD_HEAD.unpack_from(data, at)
        body = at + _RECORD_HEAD.size
        at = body + length
        if at > n:
            raise damage(f"a record runs past its end ({opcode:#04x} of {length} bytes)")
        if opcode == _MESSAGE:
            if length < _MESSAGE_HEAD.size:
                raise damage("a message record is too short")
            channel, sequence, log_time, publish_time = _MESSAGE_HEAD.unpack_from(data, body)
            counts[channel] = counts.get(channel, 0) + 1
            if channel in wanted:
                out.append(Message(channel_id=channel, sequence=sequence, log_time=log_time,
                                   publish_time=publish_time, data=bytes(data[body + _MESSAGE_HEAD.size:at])))
    return out, counts


def _describe(counts: dict[int, int], summary: Summary) -> str:
    names = {cid: ch.topic for cid, ch in summary.channels.items()}
    return ", ".join(f"{names.get(cid, cid)} {n}" for cid, n in sorted(counts.items())) or "no"
