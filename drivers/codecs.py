"""The event codecs, one entry per `EventEncoding`: the one list of what each encoding is and which code handles it.

In the manner of mcap's `well_known`: every module that needs an encoding's name, word size, decoder,
encoder or counter looks it up here instead of keeping its own table. RAW headers name encodings "EVT3",
"EVT2", "EVT21" (`name`, also what `StreamDecoder` and `StreamEncoder` take), older headers by version
(`evt`: "3.0"), and messages say "EVT 3.0" (`label`). The decoder, encoder and counter are numba kernels:
they are imported when first used, so this module stays cheap for `rig --help`.

    codec(packet.encoding).count(packet.data)          # CD events in a packet, without decoding it
    codec("EVT2").decoder(640, 480).decode(data)       # the stream's CD and trigger arrays
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from drivers.interface import EventEncoding

if TYPE_CHECKING:
    from drivers.stream_decoder import StreamDecoder
    from drivers.stream_encoder import StreamEncoder

__all__ = ["CODECS", "NAMES", "WRITABLE", "Codec", "codec", "codec_named"]


@dataclass(frozen=True)
class Codec:
    """One event encoding.

    Attributes:
        encoding: the key; its value ("evt3") is what sessions store with each packet.
        name: the RAW header's `format` name ("EVT3"), and the codec classes' argument.
        evt: the legacy RAW header's `evt` version ("3.0").
        word_bytes: bytes of one whole word: a stream is cut only at multiples of it (EVT 2.1: 8, two halves).
        word_dtype: the unit the kernels read (EVT 2.1 words are read as two little-endian 32-bit halves).
        events_per_word: a decoder's first guess at the CD events one word gives (EVT 2.1 vectors hold 32).
        time_high_us: what one step of a TIME_HIGH word is worth (the span its time low bits cover).
        max_trigger_id: the highest external-trigger channel id a word can carry.
        writable: whether `StreamEncoder` can write it (and `format_raw_header` a header for it).
    """

    encoding: EventEncoding
    name: str
    evt: str
    word_bytes: int
    word_dtype: np.dtype
    events_per_word: int
    time_high_us: int
    max_trigger_id: int
    writable: bool

    @property
    def label(self) -> str:
        """How messages name it: "EVT 3.0"."""
        return f"EVT {self.evt}"

    def decoder(self, width: int, height: int, endianness: str = "little") -> StreamDecoder:
        """A `StreamDecoder` for one stream of this encoding (endianness: EVT 2.1 only, "little" or "legacy")."""
        from drivers.stream_decoder import StreamDecoder  # numba: loaded where events are decoded

        return StreamDecoder(self.name, width, height, endianness)

    def encoder(self, width: int, height: int) -> StreamEncoder:
        """A `StreamEncoder` writing this encoding.

        Raises:
            ValueError: the encoding is not writable, or the geometry is outside 1..2048.
        """
        from drivers.stream_encoder import StreamEncoder  # numba: loaded where events are encoded

        return StreamEncoder(self.name, width=width, height=height)

    def count(self, data: bytes | memoryview, endianness: str = "little") -> int:
        """CD events in a run of whole words, counted without decoding (`stream_decoder.count_events`)."""
        from drivers.stream_decoder import count_events  # numba: loaded where events are counted

        return count_events(data, self.name, endianness)


# In the order messages list them: IMX636's EVT 3.0 first.
CODECS: dict[EventEncoding, Codec] = {c.encoding: c for c in (
    Codec(EventEncoding.EVT3, "EVT3", "3.0", 2, np.dtype("<u2"), 1, 1 << 12, 15, writable=True),
    Codec(EventEncoding.EVT2, "EVT2", "2.0", 4, np.dtype("<u4"), 1, 1 << 6, 31, writable=True),
    Codec(EventEncoding.EVT21, "EVT21", "2.1", 8, np.dtype("<u4"), 4, 1 << 6, 31, writable=False),
)}
NAMES = tuple(c.name for c in CODECS.values())  # ("EVT3", "EVT2", "EVT21"): the RAW header names
WRITABLE = tuple(c.name for c in CODECS.values() if c.writable)
_BY_NAME = {c.name: c for c in CODECS.values()}


def codec(encoding: EventEncoding | str) -> Codec:
    """The entry of an encoding: the enum, or any spelling `EventEncoding.parse` reads ("evt3", "EVT 3.0").

    Raises:
        ValueError: an unknown encoding (the message lists the known ones).
    """
    return CODECS[encoding if isinstance(encoding, EventEncoding) else EventEncoding.parse(encoding)]


def codec_named(name: str) -> Codec | None:
    """The entry whose RAW header name is exactly `name` ("EVT3", "EVT2", "EVT21"); None for any other."""
    return _BY_NAME.get(name)
