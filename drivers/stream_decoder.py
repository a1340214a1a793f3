"""Decode one continuous EVT byte stream fed in chunks cut anywhere.

`StreamDecoder` keeps the encoding's state (time base, wraps, current row, vector base) and any
partial word between calls, so decoding a stream in chunks of any size gives exactly the events
of decoding it whole. Output buffers are sized from the input, so memory stays proportional to
one chunk.
"""

from __future__ import annotations

import numpy as np

from drivers import evt2, evt3
from drivers.codecs import NAMES, Codec, codec_named
from drivers.events import EVENT_DTYPE, TRIGGER_DTYPE, empty_events, empty_triggers

__all__ = ["StreamDecoder", "count_events"]



def _entry(encoding: str, who: str) -> Codec:
    entry = codec_named(encoding)
    if entry is None:
        raise ValueError(f"{who}: unknown encoding {encoding!r} (known: {', '.join(NAMES)})")
    return entry


def count_events(data: bytes | memoryview, encoding: str, endianness: str = "little") -> int:
    """CD events in a run of whole words of `encoding` ("EVT3", "EVT2", "EVT21"), counted without decoding.

    For statistics and progress (the recorder counts every packet with it): a trailing partial word is
    ignored, and so are geometry and the start-at-time-high rule, so it can exceed the decoded count slightly.
    """
    entry = _entry(encoding, "count_events")
    whole = len(data) // entry.word_bytes * entry.word_bytes
    words = np.frombuffer(data, entry.word_dtype, count=whole // entry.word_dtype.itemsize)
    if encoding == "EVT3":
        return int(evt3.count_evt3_events(words))
    if encoding == "EVT2":
        return int(evt2.count_evt2_events(words))
    return int(evt2.count_evt21_events(words, endianness == "legacy"))


class StreamDecoder:
    """Stateful decoder for one stream of EVT 3.0, EVT 2.0 or EVT 2.1 words.

    Args:
        encoding: "EVT3", "EVT2" or "EVT21".
        width, height: sensor geometry; events outside it are dropped and counted.
        endianness: EVT 2.1 only: "little", or "legacy" (IMX636 swapped 32-bit halves).
    """

    def __init__(self, encoding: str, width: int, height: int, endianness: str = "little") -> None:
        self._codec = _entry(encoding, "StreamDecoder")
        if endianness not in ("little", "legacy"):
            raise ValueError(f"StreamDecoder: endianness must be 'little' or 'legacy', not {endianness!r}")
        self.encoding = encoding
        self.width = int(width)
        self.height = int(height)
        self.legacy = endianness == "legacy"
        self.word_bytes = self._codec.word_bytes
        self._state = evt3.new_state() if encoding == "EVT3" else evt2.new_state()
        self._tail = b""
        self.dropped = 0
        self.bytes_in = 0

    def resume_at(self, time_base_us: int) -> StreamDecoder:
        """Start mid-stream, where the time high in effect is `time_base_us` (`drivers.time_base`).

        No row, vector base or partial word is known there: words that need one are dropped until the
        stream sets it, as at the start of a stream. Call before the first `decode`.
        """
        if self.bytes_in:
            raise RuntimeError("StreamDecoder.resume_at: the decoder has already decoded bytes")
        base = int(time_base_us)
        if self.encoding == "EVT3":
            self._state[:] = evt3.new_state()
            self._state[[0, 1, 2]] = (1, base >> 24, (base >> 12) & 0xFFF)  # started, loops, high
        else:
            self._state[:] = (1, base >> 34, (base >> 6) & ((1 << 28) - 1))  # started, loops, high
        return self

    @property
    def time_us(self) -> int:
        """The stream's time now: its last TIME_HIGH (and EVT 3.0 TIME_LOW), wraps included; -1 before any."""
        state = self._state
        if not state[0]:
            return -1
        if self.encoding == "EVT3":
            return int((state[1] << 24) | (state[2] << 12) | state[3])  # loops, high, low
        return int((state[1] << 34) + (state[2] << 6))

    @property
    def pending_bytes(self) -> int:
        """Bytes of an incomplete word held back until the next chunk."""
        return len(self._tail)

    def decode(self, chunk: bytes | bytearray | memoryview) -> tuple[np.ndarray, np.ndarray]:
        """Decode the next bytes of the stream.

        Returns:
            (cd, triggers): arrays of `EVENT_DTYPE` and `TRIGGER_DTYPE`, in stream order.
        """
        data = memoryview(chunk).cast("B") if not isinstance(chunk, bytes) else chunk
        self.bytes_in += len(data)
        if self._tail:
            data = self._tail + bytes(data)
        usable = len(data) - len(data) % self.word_bytes
        self._tail = bytes(data[usable:])
        n_words = usable // self.word_bytes
        if n_words == 0:
            return empty_events(), empty_triggers()
        dtype = self._codec.word_dtype
        words = np.frombuffer(data, dtype, count=usable // dtype.itemsize)
        if not words.flags.aligned:
            words = words.copy()
        return self._run(words, n_words)

    def _run(self, words: np.ndarray, n_words: int) -> tuple[np.ndarray, np.ndarray]:
        cd_parts, tr_parts = [], []
        start = 0
        cap_cd = n_words * self._codec.events_per_word + 64
        cap_tr = n_words // 16 + 64
        while start < n_words:
            # Kernels write whole uint64 words into the record buffers (see evt3.decode_evt3_words).
            cd_raw = np.empty(cap_cd * 2, np.uint64)
            tr_raw = np.empty(cap_tr * 3, np.uint64)
            if self.encoding == "EVT3":
                start, n_cd, n_tr, dropped = evt3.decode_evt3_words(
                    words, start, self._state, cd_raw, tr_raw, self.width, self.height)
            elif self.encoding == "EVT2":
                start, n_cd, n_tr, dropped = evt2.decode_evt2_words(
                    words, start, self._state, cd_raw, tr_raw, self.width, self.height)
            else:
                start, n_cd, n_tr, dropped = evt2.decode_evt21_words(
                    words, start, self._state, cd_raw, tr_raw, self.width, self.height, self.legacy)
            self.dropped += dropped
            cd_parts.append(cd_raw.view(EVENT_DTYPE)[:n_cd])
            tr_parts.append(tr_raw.view(TRIGGER_DTYPE)[:n_tr])
            remaining = n_words - start
            cap_cd = remaining * self._codec.events_per_word * 3 + 64
            cap_tr = remaining + 64 if n_tr == cap_tr else cap_tr
        cd_out = cd_parts[0] if len(cd_parts) == 1 else np.concatenate(cd_parts)
        tr_out = tr_parts[0] if len(tr_parts) == 1 else np.concatenate(tr_parts)
        # Give back a large over-allocation; a small one is cheaper to keep than to copy.
        if cd_out.base is not None and len(cd_out) * 2 < cd_out.base.size // 2:
            cd_out = cd_out.copy()
        if tr_out.base is not None:
            tr_out = tr_out.copy()
        return cd_out, tr_out
