"""The replayable interface: what every camera backend gives (simulated, recorded, live).

An RS camera is a `FrameSource` yielding `RSFrame`s; an event camera is an `EventSource`
yielding `EventPacket`s of raw EVT bytes exactly as the sensor sent them (labelled with the
encoding the source read from the device or file), so recording never decodes. `decode_packets`
gives the CD and trigger arrays on demand. Backends are context managers; `open()` on an absent
device raises `DeviceError` with what to check or install.
Sources are single-pass. RS times are integer nanoseconds on the RS camera clock; event times
are integer microseconds on the event clock.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Protocol, runtime_checkable

import numpy as np

__all__ = [
    "DecodedPacket",
    "DeviceInfo",
    "EventEncoding",
    "EventPacket",
    "EventSource",
    "FrameSource",
    "LUMA_WEIGHTS",
    "ReadoutDirection",
    "RSFrame",
    "decode_packets",
]


# Rec. 709 luma of linear RGB: how a mono sensor (the event camera) and our scores see a colour image.
LUMA_WEIGHTS = np.float32([0.2126, 0.7152, 0.0722])
LUMA_WEIGHTS.flags.writeable = False


class ReadoutDirection(StrEnum):
    """Order in which the RS sensor reads its rows."""

    TOP_TO_BOTTOM = "top_to_bottom"
    BOTTOM_TO_TOP = "bottom_to_top"


class EventEncoding(StrEnum):
    """Raw event stream formats; the values are what sessions store (`/events` encoding field).

    Each member's names, word size, decoder, encoder and counter: its entry in `drivers.codecs.CODECS`.
    """

    EVT2 = "evt2"
    EVT21 = "evt21"
    EVT3 = "evt3"

    @classmethod
    def parse(cls, text: str) -> EventEncoding:
        """'EVT3', 'evt3', 'EVT 3.0', 'EVT21', 'EVT 2.1' (HAL format names and RAW headers) -> the enum."""
        key = str(text).strip().lower().replace(" ", "").replace(".0", "").replace(".", "")
        try:
            return cls(key)
        except ValueError:
            raise ValueError(f"unknown event encoding {text!r}; known: {', '.join(e.value for e in cls)}") from None


@dataclass(frozen=True)
class DeviceInfo:
    """What a backend says about its device.

    `backend` is the registry name that opened it (`drivers.backends`); `live` says whether it is
    a real camera (recordings then run for a duration instead of until the source ends);
    `encoding` is an event camera's stream format (None for RS cameras).
    """

    model: str
    serial: str
    width: int
    height: int
    backend: str
    live: bool = False
    encoding: EventEncoding | None = None
    firmware: str = ""
    extra: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class RSFrame:
    """One rolling-shutter frame with its own timing.

    Row r (counted in readout order) is exposed over
    [exposure_start_ns + r * line_time_ns, ... + exposure_ns] on the RS camera clock.

    Attributes:
        image: (H, W) mono, (H, W, 3) RGB, or (H, W) Bayer mosaic; uint8, or uint16 holding
            `bit_depth` significant bits.
        pixel_format: "mono8", "mono16", "rgb8", "bayer_rggb8", ... (ROS sensor_msgs encodings).
        bit_depth: significant bits per sample (8 or 12).
        frame_id: camera frame counter (gaps mean dropped frames).
        exposure_start_ns: start of exposure of the first row read out, on the RS camera's clock. The
            live backends (genicam, lucid) set it to the camera's own frame timestamp (the buffer's
            timestamp, in ns), taken as that start; a camera that latches its stamp elsewhere (end of
            exposure or of readout) is off by a constant at a fixed exposure, which the trigger-edge
            clock fit (`calib`) absorbs. The simulator gives the true start. It is the only camera
            stamp a frame carries: a session's `/rs/readout` `camera_timestamp_ns` holds this value.
        exposure_ns, line_time_ns: exposure per row and row-to-row delay.
        readout: readout direction.
        host_time_ns: host clock when the frame arrived.
    """

    image: np.ndarray
    pixel_format: str
    bit_depth: int
    frame_id: int
    exposure_start_ns: int
    exposure_ns: int
    line_time_ns: int
    readout: ReadoutDirection = ReadoutDirection.TOP_TO_BOTTOM
    host_time_ns: int = 0

    @property
    def height(self) -> int:
        return int(self.image.shape[0])

    @property
    def width(self) -> int:
        return int(self.image.shape[1])

    def row_start_ns(self) -> np.ndarray:
        """(H,) exposure start of each image row (top row first), camera clock, ns."""
        order = np.arange(self.height, dtype=np.int64)
        if self.readout is ReadoutDirection.BOTTOM_TO_TOP:
            order = order[::-1]
        return self.exposure_start_ns + order * self.line_time_ns

    @property
    def readout_end_ns(self) -> int:
        """End of exposure of the last row read out."""
        return self.exposure_start_ns + (self.height - 1) * self.line_time_ns + self.exposure_ns


@dataclass(frozen=True)
class EventPacket:
    """A buffer of raw EVT words from an event camera, as the sensor sent it.

    Packets are slices of one continuous stream: decode them in order with one decoder
    (`decode_packets`), since EVT words depend on the words before them. `encoding` has no
    default: a source must say what its device streams (a string is read as `EventEncoding`).
    """

    data: bytes
    seq: int
    width: int
    height: int
    host_time_ns: int = 0
    encoding: EventEncoding = field(kw_only=True)

    def __post_init__(self) -> None:
        if not isinstance(self.encoding, EventEncoding):
            object.__setattr__(self, "encoding", EventEncoding.parse(self.encoding))


@dataclass(frozen=True)
class DecodedPacket:
    packet: EventPacket
    cd: np.ndarray
    triggers: np.ndarray
    # The stream's time after the packet (its last time word, event clock us; -1 unknown): what a
    # triggers-only decode (no CD kept) still knows of when the packet ends.
    stream_time_us: int = -1


def decode_packets(packets: Iterable[EventPacket]) -> Iterator[DecodedPacket]:
    """Decode a packet stream in order, yielding each packet with its CD and trigger arrays."""
    from drivers.codecs import CODECS  # its decoders are numba-compiled: imported where events are decoded

    decoder = None
    for packet in packets:
        if decoder is None:
            decoder = CODECS[packet.encoding].decoder(packet.width, packet.height)
        cd, triggers = decoder.decode(packet.data)
        yield DecodedPacket(packet, cd, triggers)


@runtime_checkable
class FrameSource(Protocol):
    """An RS camera: open, iterate frames once, close."""

    info: DeviceInfo

    def open(self) -> None: ...
    def close(self) -> None: ...
    def frames(self) -> Iterator[RSFrame]: ...


@runtime_checkable
class EventSource(Protocol):
    """An event camera: open, iterate raw EVT packets once, close."""

    info: DeviceInfo

    def open(self) -> None: ...
    def close(self) -> None: ...
    def packets(self) -> Iterator[EventPacket]: ...


class Backend:
    """Context-manager and single-pass plumbing shared by the backends."""

    _opened = False
    _iterated = False

    def open(self) -> None:
        self._opened = True

    def close(self) -> None:
        self._opened = False

    def __enter__(self):  # noqa: ANN204 - returns the concrete backend
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _start_pass(self, what: str) -> None:
        if not self._opened:
            raise RuntimeError(f"{type(self).__name__}.{what}(): call open() first (or use `with`)")
        if self._iterated:
            raise RuntimeError(f"{type(self).__name__}.{what}() is single-pass and was already iterated")
        self._iterated = True
