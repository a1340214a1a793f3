"""Seek in a session: frames by index and events by time, reading only the chunks that hold them.

    stream = SessionStream(reader)
    for frame in stream.frames(start=230): ...            # from the chunk holding frame 230
    for decoded in stream.packets_from(t_event_us): ...   # every event at or after t_event_us, decoded

A session reader walks a file from its start; a shard of a long capture should not. Two things make
a session seekable, both written by `SessionWriter` (its `seek` metadata record says so):
- frames fill chunks apart from events, so finding frame K reads the message indexes (uncompressed,
  a few bytes per chunk) and decompresses only the frames' chunk;
- each event packet stores the EVT time high in effect where it starts (`drivers.time_base`), so the
  decoder can start at any packet. The packet to start at is found by bisecting the event chunks on
  their first packet's time base: about log2(chunks) chunk reads.

A session without the record (written before it, or by another program) still reads: frames seek the
same way (one chunk then holds events too), and events are decoded from the stream's start, the
nearest earlier state such a file has. Every chunk read is checked as `SessionReader` checks it.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator

from drivers.codecs import CODECS
from drivers.interface import DecodedPacket, RSFrame
from drivers.session import messages
from drivers.session.reader import SessionReader
from drivers.time_base import UNKNOWN

__all__ = ["SessionStream"]


class SessionStream:
    """Seeking reads of one open `SessionReader` (which stays open while the stream is used)."""

    def __init__(self, reader: SessionReader) -> None:
        self.reader = reader
        record = reader.metadata().get(messages.SEEK_RECORD)
        self.seekable = isinstance(record, dict) and record.get("time_base") == messages.SEEK_FORMAT["time_base"]

    # --- frames ------------------------------------------------------------------------------------
    def frame_count(self) -> int:
        """RS frames in the session, from its statistics (nothing is decompressed)."""
        counts = self.reader.topic_counts()
        return min(counts.get(messages.IMAGE_TOPIC, 0), counts.get(messages.READOUT_TOPIC, 0))

    def frames(self, start: int = 0) -> Iterator[RSFrame]:
        """Frames `start`, `start` + 1, ... in recording order, reading from the chunk that holds frame `start`.

        Frame K is the K-th image (each image is written just before its readout). A session whose image
        and readout counts differ (salvaged by `rig recover`) is read from its start, as `frames()` reads it.
        """
        offset, skip = self._frame_chunk(start)
        return itertools.islice(self.reader.frames(from_offset=offset), skip, None)

    def _frame_chunk(self, start: int) -> tuple[int, int]:
        """(byte offset of the chunk holding image `start`, frames before it in that chunk and later ones)."""
        counts = self.reader.topic_counts()
        chunks = self.reader.chunks
        images = self.reader.channel_ids(messages.IMAGE_TOPIC)
        if start <= 0 or not chunks.chunks or counts.get(messages.IMAGE_TOPIC) != counts.get(messages.READOUT_TOPIC):
            return 0, max(start, 0)
        before = 0
        for chunk in chunks.holding(images):
            listed = chunks.listed_counts(chunk)
            if listed is None:  # a writer without message indexes: nothing to seek with
                return 0, start
            here = sum(listed.get(cid, 0) for cid in images)
            if before + here > start:
                return chunk.chunk_start_offset, start - before
            before += here
        return 0, start  # past the end: the plain read says so by yielding nothing

    def truth_images(self, near_frame: int) -> Iterator[tuple[int, object]]:
        """Truth images from the frames' chunk before the one holding frame `near_frame` (truth is written
        beside its frames, in their lane)."""
        offset, _ = self._frame_chunk(near_frame)
        earlier = [c.chunk_start_offset for c in self.reader.chunks.holding(
            self.reader.channel_ids(messages.TRUTH_IMAGE_TOPIC)) if c.chunk_start_offset < offset]
        return self.reader.truth_images(from_offset=earlier[-1] if earlier else 0)

    # --- events ------------------------------------------------------------------------------------
    def packets_from(self, event_time_us: float, *, cd: bool = True) -> Iterator[DecodedPacket]:
        """Decoded packets, starting at one such that every event at or after `event_time_us` (event clock,
        wraps included) is in what follows, decoded exactly as a decode from the stream's start gives it.
        Earlier events in the first packets may be missing or partly decoded: callers cut at their time.

        `cd=False` decodes triggers only (no CD array is built: several times faster); each packet's
        `stream_time_us` still says when it ends.
        """
        start = self._packet_start(event_time_us) if self.seekable and event_time_us > -math.inf else None
        if start is None:
            yield from _decode(self.reader.packets_with_time_base(), None, cd)
            return
        offset, time_base = start
        packets = self.reader.packets_with_time_base(from_offset=offset)
        yield from _decode(itertools.dropwhile(lambda item: item[1] != time_base, packets), time_base, cd)

    def packets_from_log_time(self, log_time_ns: int, *, cd: bool = True) -> Iterator[DecodedPacket]:
        """Decoded packets from the event chunk holding log time `log_time_ns` (host time) to the end; earlier
        packets of that chunk may come too. For a time on no clock a caller knows yet (a re-sync's tail)."""
        if not self.seekable:
            yield from _decode(self.reader.packets_with_time_base(), None, cd)
            return
        chunks = self.reader.chunks.holding(self.reader.channel_ids(messages.EVENTS_TOPIC))
        earlier = [c for c in chunks if c.message_start_time <= log_time_ns]
        offset = earlier[-1].chunk_start_offset if earlier else 0
        packets = itertools.dropwhile(lambda item: item[1] == UNKNOWN, self.reader.packets_with_time_base(
            from_offset=offset))
        first = next(packets, None)
        if first is None:
            return
        yield from _decode(itertools.chain([first], packets), first[1], cd)

    def _packet_start(self, event_time_us: float) -> tuple[int, int] | None:
        """(chunk offset, time base) of the packet to start decoding at; None: at the stream's start."""
        events = self.reader.channel_ids(messages.EVENTS_TOPIC)
        chunks = self.reader.chunks.holding(events)
        if not self.reader.chunks.chunks or not chunks:
            return None
        keys: dict[int, tuple[int, int] | None] = {}

        def first_base(i: int) -> tuple[int, int] | None:
            """The chunk's first packet with a known time base: (time base, its period), or None."""
            if i not in keys:
                keys[i] = None
                start = chunks[i].chunk_start_offset
                for packet, time_base in self.reader.packets_with_time_base(from_offset=start, to_offset=start + 1):
                    if time_base != UNKNOWN:
                        keys[i] = (time_base, CODECS[packet.encoding].time_high_us)
                        break
            return keys[i]

        def starts_early_enough(i: int) -> bool:
            key = first_base(i)
            return key is not None and key[0] + key[1] <= event_time_us

        # The time base never decreases along the stream: bisect for the last chunk that starts early enough.
        lo, hi = 0, len(chunks)  # chunks[:lo] start early enough (or are the start), chunks[hi:] do not
        while lo < hi:
            mid = (lo + hi) // 2
            if starts_early_enough(mid):
                lo = mid + 1
            else:
                hi = mid
        if lo == 0:
            return None
        return chunks[lo - 1].chunk_start_offset, keys[lo - 1][0]


def _decode(items, time_base: int | None, keep_cd: bool) -> Iterator[DecodedPacket]:
    """Decode (packet, time base) items in order, resuming at `time_base` (None: from the stream's start)."""
    decoder = None  # the codec's decoder imports numba: only here, where events are decoded
    for packet, _ in items:
        if decoder is None:
            # A sensor of no pixels keeps no CD event (each is dropped as outside it): triggers only.
            size = (packet.width, packet.height) if keep_cd else (0, 0)
            decoder = CODECS[packet.encoding].decoder(*size)
            if time_base is not None:
                decoder.resume_at(time_base)
        cd, triggers = decoder.decode(packet.data)
        yield DecodedPacket(packet, cd, triggers, decoder.time_us)
