"""The time base at the start of each event packet: what a decoder needs to start mid-stream.

EVT words carry only the low bits of their time; the high bits come from the last TIME_HIGH word
before them, and the wraps of the sensor's counter from every TIME_HIGH since the stream began.
So a decoder can only start at the stream's first byte, unless someone wrote down, per packet,
the time high in effect where the packet starts. `TimeBaseTracker` does that for the session
writer without decoding: per packet it looks at the packet's first and last TIME_HIGH words only
(a packet spans milliseconds, far less than half the counter's range, so its two ends tell the
wraps inside it the way the decoder's word-by-word rule does). The value is stored in the
EventPacket message's `time_base` field (for evt3 its content is undefined by event_camera_msgs,
so only a session whose `seek` record says so is read this way), and
`StreamDecoder.resume_at(time_base)` starts there. Resuming drops the events of the first words
until the stream sets a row (EVT 3.0) or a vector base, and times them from the time high alone
until it sets a time low: a sensor sets both every few words, well inside the TIME_HIGH period
(4096 us) that a reader seeking to a time starts before it (tests check it on real recordings).

Values are microseconds, wraps included, exactly as the decoders build event times:
EVT 3.0 `(loops << 24) | (high << 12)`, EVT 2.0 and 2.1 `(loops << 34) + (high << 6)`.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from drivers import evt2, evt3
from drivers.codecs import CODECS, codec_named

__all__ = ["TIME_BASE_PERIOD_US", "TimeBaseTracker", "UNKNOWN"]

UNKNOWN = 0  # no TIME_HIGH yet, or the packet starts mid-word: a reader starts at an earlier packet
# How far past its time base a packet's first events can lie: one TIME_HIGH step (4096 us in EVT 3.0).
TIME_BASE_PERIOD_US = {c.name: c.time_high_us for c in CODECS.values()}

# The decoders' own wrap rules' constants: the tracker must count wraps exactly as they do.
_EVT3_HALF_RANGE = evt3._HALF_RANGE
_EVT2_HIGH_MASK = evt2._HIGH_MASK
_EVT2_MAX_TIMESTAMP = evt2._MAX_TIMESTAMP
_EVT2_LOOP_MARGIN_US = evt2._EVT2_LOOP_MARGIN_US


@nb.njit(cache=True, nogil=True)
def _ends_evt3(words):
    """(first, last) TIME_HIGH payloads of EVT 3.0 words, -1 where there is none."""
    first = -1
    for i in range(words.shape[0]):
        if (words[i] >> 12) == 0x8:
            first = np.int64(words[i]) & 0xFFF
            break
    if first < 0:
        return -1, -1
    for i in range(words.shape[0] - 1, -1, -1):
        if (words[i] >> 12) == 0x8:
            return first, np.int64(words[i]) & 0xFFF
    return first, first


@nb.njit(cache=True, nogil=True)
def _ends_evt2(words, step, hi_index):
    """(first, last) TIME_HIGH payloads of EVT 2.0 (step 1) or 2.1 (step 2, high half at `hi_index`) words."""
    n = words.shape[0] // step
    first = -1
    for i in range(n):
        w = np.int64(words[step * i + hi_index])
        if (w >> 28) == 0x8:
            first = w & _EVT2_HIGH_MASK
            break
    if first < 0:
        return -1, -1
    for i in range(n - 1, -1, -1):
        w = np.int64(words[step * i + hi_index])
        if (w >> 28) == 0x8:
            return first, w & _EVT2_HIGH_MASK
    return first, first


class TimeBaseTracker:
    """Follows one EVT stream packet by packet; `advance(data)` gives the time base where `data` starts.

    The same wrap rules as the decoders (drivers/evt3.py, drivers/evt2.py), applied to each packet's
    two ends. Partial words at a packet's end are carried to the next, as the decoder carries them.
    """

    def __init__(self, encoding: str, endianness: str = "little") -> None:
        entry = codec_named(encoding)
        if entry is None:
            raise ValueError(f"TimeBaseTracker: unknown encoding {encoding!r}")
        self.encoding = encoding
        self._word = entry.word_bytes
        self._hi_index = 0 if endianness == "legacy" else 1  # EVT 2.1: which 32-bit half holds the type
        self._started = False
        self._loops = 0
        self._high = 0
        self._tail = b""

    @property
    def time_base(self) -> int:
        """The time base in effect now (UNKNOWN before the first TIME_HIGH)."""
        if not self._started:
            return UNKNOWN
        shift = 12 if self.encoding == "EVT3" else 6
        return (self._loops << (24 if self.encoding == "EVT3" else 34)) + (self._high << shift)

    def advance(self, data: bytes | memoryview) -> int:
        """The time base at the start of `data` (the next bytes of the stream); then moves past them."""
        # A packet that starts inside a word (the last one ended mid-word) is no place to start decoding.
        at_start = UNKNOWN if self._tail else self.time_base
        data = bytes(self._tail) + bytes(data) if self._tail else data
        usable = len(data) - len(data) % self._word
        self._tail = bytes(data[usable:])
        if self.encoding == "EVT3":
            first, last = _ends_evt3(np.frombuffer(data, "<u2", count=usable // 2))
        else:
            step = 2 if self.encoding == "EVT21" else 1
            first, last = _ends_evt2(np.frombuffer(data, "<u4", count=usable // 4), step,
                                     self._hi_index if step == 2 else 0)
        if first >= 0:
            self._step(first)
            self._step(last)
        return at_start

    def _step(self, new_high: int) -> None:
        if not self._started:
            self._started, self._high = True, new_high
            return
        high = self._high
        if self.encoding == "EVT3":
            wrapped = high >= _EVT3_HALF_RANGE + new_high
        elif self.encoding == "EVT2":
            wrapped = new_high < high and ((high - new_high) << 6) >= _EVT2_MAX_TIMESTAMP - _EVT2_LOOP_MARGIN_US
        else:
            wrapped = high - new_high >= _EVT2_HIGH_MASK
        self._loops += int(wrapped)
        self._high = new_high
