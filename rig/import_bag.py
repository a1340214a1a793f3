"""RS frames and event packets from a ROS 2 bag, as the ROS 2 camera drivers publish them.

Events: `event_camera_msgs/msg/EventPacket` (ros-event-camera's metavision_driver). Its `events`
bytes are the sensor's raw stream cut at SDK-buffer boundaries, so the packets are decoded in
order as one stream. For the evt3, evt2 and evt21 encodings the driver leaves `time_base` at 0
and the message definition calls it undefined: event times come from decoding (the sensor's
clock, us, triggers included), and `header.stamp` is the host time the driver received the
packet's first buffer. evt3 bytes are kept as they are; evt2 / evt21 (little-endian words, as
OpenEB delivers them) are decoded and re-encoded to EVT 3.0, the session's encoding. Other
encodings (libcaer, libcaer_cmp, mono, trigger) are refused, naming the encoding.

Frames: `sensor_msgs/msg/Image` (mono8, mono16, bayer_*8/16, rgb8, bgr8, rgba8, bgra8) and
`sensor_msgs/msg/CompressedImage` (jpeg/png, as image_transport writes them). A frame's timing
is not in those messages: exposure and line time come from a CSV, flags or rig.toml, and the
header stamp marks the exposure start, middle or end (`FrameTiming.stamp`).

Host times (what the calibration's host-clock estimate pairs across the two cameras): an event
packet's is its header stamp, the driver's host time, unless that is more than a second from when
the bag recorded the packet (a bag re-recorded from playback keeps the original stamps), and then
the bag's time. A frame's is the bag's time: what camera drivers stamp varies (host or camera
clock, exposure or arrival).
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np

from drivers.codecs import CODECS
from drivers.errors import RigError
from drivers.interface import EventEncoding, EventPacket, ReadoutDirection, RSFrame
from drivers.session import messages
from rig.bag_reader import Bag

__all__ = ["EVENT_TYPES", "IMAGE_TYPES", "READOUT_TYPE", "STAMPS", "FrameTiming", "bag_frames", "bag_packets"]

EVENT_TYPES = ("event_camera_msgs/msg/EventPacket",)
RAW_IMAGE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
IMAGE_TYPES = (RAW_IMAGE, COMPRESSED_IMAGE)
READOUT_TYPE = messages.READOUT_TYPE
# What an image's header.stamp marks: the first row's exposure start (what our own sessions
# write), the middle of the frame's exposure span, or its end (the last row's exposure end).
STAMPS = ("start", "middle", "end")

# event_camera_msgs names encodings as sessions do ("evt3"): exactly the `EventEncoding` values.
_EVENT_ENCODINGS = {c.encoding.value: c for c in CODECS.values()}
_EVT3 = CODECS[EventEncoding.EVT3]
_ALIASES = {"8UC1": "mono8", "16UC1": "mono16", "bgr8": "rgb8", "rgba8": "rgb8", "bgra8": "rgb8"}
_RAW_ENCODINGS = ("mono8", "mono16", "rgb8", "bgr8", "rgba8", "bgra8", "8UC1", "16UC1")
_RGB_ORDER = {"bgr8": [2, 1, 0], "rgba8": [0, 1, 2], "bgra8": [2, 1, 0]}  # channels to keep, as R, G, B


class BagImportError(RigError):
    """A bag whose frames or events cannot be imported."""


@dataclass(frozen=True)
class FrameTiming:
    """How to time frames from a bag.

    `rows` (from a CSV: frame index on the topic -> exposure_start_us, exposure_us, line_time_us)
    wins over the header stamps and the fixed `exposure_us` / `line_time_us`.
    """

    exposure_us: float | None = None
    line_time_us: float | None = None
    stamp: str = "start"
    rows: dict[int, dict] | None = None
    bit_depth: int | None = None
    source: str = ""
    readout_topic: str | None = None  # a bag of ours (`rig export`): /rs/readout times every frame

    def check(self, bag: Path) -> None:
        if self.stamp not in STAMPS:
            raise BagImportError(f"frame stamp must be one of {', '.join(STAMPS)}, not {self.stamp!r}")
        if self.rows is not None or self.readout_topic is not None:
            return
        if self.exposure_us is None:
            raise BagImportError(f"{bag}: image messages carry no exposure time: give --exposure-us "
                                 "(and --line-time-us), a [lucid] table in --config rig.toml, or --frame-times CSV")
        if self.stamp != "start" and self.line_time_us is None:
            raise BagImportError(f"{bag}: --frame-stamp {self.stamp} needs the line time to find the exposure "
                                 "start: give --line-time-us")
        if self.line_time_us is None:
            warnings.warn(f"{bag}: no line time given (--line-time-us): frames record 0 until "
                          "`rig calibrate line-time` measures it", stacklevel=2)


def _raw_image(msg) -> tuple[np.ndarray, str]:
    encoding = msg.encoding
    if not (encoding in _RAW_ENCODINGS or encoding.startswith("bayer_")):
        raise ValueError(f"image encoding {encoding!r} is not supported (mono8, mono16, bayer_*8/16, rgb8, bgr8, "
                         "rgba8, bgra8)")
    if encoding in ("rgba8", "bgra8"):
        # Four bytes a pixel: read the rows (step may pad them), then keep the colour channels.
        row = msg.width * 4
        raw = np.frombuffer(bytes(msg.data), np.uint8).reshape(msg.height, msg.step)[:, :row]
        return np.ascontiguousarray(raw.reshape(msg.height, msg.width, 4)[..., _RGB_ORDER[encoding]]), "rgb8"
    as_read = "rgb8" if encoding == "bgr8" else _ALIASES.get(encoding, encoding)
    image = messages.image_from_message(SimpleNamespace(
        encoding=as_read, height=msg.height, width=msg.width, step=msg.step, data=msg.data,
        is_bigendian=msg.is_bigendian))
    if image.dtype.byteorder == ">":
        image = image.astype("<u2")
    if encoding == "bgr8":
        image = np.ascontiguousarray(image[..., _RGB_ORDER[encoding]])
    return image, _ALIASES.get(encoding, encoding)


def _compressed_image(msg) -> tuple[np.ndarray, str]:
    # image_transport writes format as "<encoding>; <jpeg|png> compressed <encoding>", older drivers "jpeg".
    fmt = msg.format.strip()
    if "compresseddepth" in fmt.lower().replace(" ", ""):
        raise ValueError(f"compressed depth images ({fmt!r}) are not camera frames")
    image = cv2.imdecode(np.frombuffer(bytes(msg.data), np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ValueError(f"compressed image ({fmt!r}) does not decode")
    original = fmt.split(";")[0].strip()
    if image.ndim == 3:
        if image.dtype != np.uint8:
            raise ValueError(f"compressed colour image ({fmt!r}) is {image.dtype}: only 8-bit colour is imported")
        image = cv2.cvtColor(image[..., :3], cv2.COLOR_BGR2RGB)
        return image, "rgb8"
    if original.startswith("bayer_") and (original.endswith("16") == (image.dtype == np.uint16)):
        return image, original
    return image, "mono16" if image.dtype == np.uint16 else "mono8"


def _first_row_start_ns(stamp_ns: int, timing: FrameTiming, exposure_ns: int, line_ns: int, rows: int) -> int:
    span = (rows - 1) * line_ns + exposure_ns  # first row's exposure start to the last row's exposure end
    return {"start": stamp_ns, "middle": stamp_ns - span // 2, "end": stamp_ns - span}[timing.stamp]


def bag_frames(bag: Bag, topic: str, timing: FrameTiming) -> Iterator[RSFrame]:
    """The image topic's messages as RS frames, in the bag's order."""
    msgtype = bag.topics()[topic].msgtype
    shape = None
    last_start = None
    readouts = bag.messages(timing.readout_topic) if timing.readout_topic else None
    for k, (log_ns, msg) in enumerate(bag.messages(topic)):
        try:
            image, fmt = _compressed_image(msg) if msgtype == COMPRESSED_IMAGE else _raw_image(msg)
        except ValueError as error:
            raise BagImportError(f"{bag.path}: {topic} message {k}: {error}") from None
        if shape is None:
            shape = image.shape
        elif image.shape != shape:
            raise BagImportError(f"{bag.path}: {topic} message {k} is {image.shape[1]}x{image.shape[0]}, "
                                 f"the first frame {shape[1]}x{shape[0]}")
        if readouts is not None:
            readout = next(readouts, (0, None))[1]
            if readout is None:
                raise BagImportError(f"{bag.path}: {timing.readout_topic} has fewer messages than {topic}")
            yield RSFrame(image=image, pixel_format=fmt, bit_depth=int(readout.bit_depth),
                          frame_id=int(readout.frame_id), exposure_start_ns=int(readout.exposure_start_ns),
                          exposure_ns=int(readout.exposure_ns), line_time_ns=int(readout.line_time_ns),
                          readout=ReadoutDirection(readout.readout), host_time_ns=int(readout.host_time_ns))
            continue
        if timing.rows is not None:
            row = timing.rows.get(k)
            if row is None:
                raise BagImportError(f"{timing.source}: no row for frame {k} of {topic} (frames are counted from 0)")
            start_ns, exposure_ns = row["start_us"] * 1000, row["exposure_us"] * 1000
            line_ns = round(row["line_us"] * 1000)
        else:
            exposure_ns = round(timing.exposure_us * 1000)
            line_ns = round((timing.line_time_us or 0.0) * 1000)
            start_ns = _first_row_start_ns(messages.stamp_ns(msg.header.stamp), timing, exposure_ns, line_ns,
                                           image.shape[0])
        if last_start is not None and start_ns <= last_start:
            raise BagImportError(f"{bag.path}: {topic} message {k} starts its exposure at {start_ns} ns, not after "
                                 f"the previous frame's {last_start} ns: are the stamps or times right?")
        last_start = start_ns
        bits = (timing.bit_depth or 16) if image.dtype == np.uint16 else 8
        yield RSFrame(image=image, pixel_format=fmt, bit_depth=bits, frame_id=k, exposure_start_ns=int(start_ns),
                      exposure_ns=int(exposure_ns), line_time_ns=int(line_ns), host_time_ns=log_ns)
    # Read to its end, so the bag checks its count of readouts too: one lost would time every frame after it wrongly.
    for _ in readouts or ():
        pass


_STAMP_TRUSTED_NS = 1_000_000_000


def _packet_host_ns(stamp_ns: int, log_ns: int) -> int:
    # The driver's stamp when it is on the recorder's clock (ms of latency), else the recorder's time,
    # so that event packets and frames (always the recorder's time) share one clock.
    return stamp_ns if abs(stamp_ns - log_ns) < _STAMP_TRUSTED_NS else log_ns


def bag_packets(bag: Bag, topic: str) -> Iterator[EventPacket]:
    """The event topic's packets as one EVT 3.0 stream, in the bag's order."""
    encoding = None
    decoder = encoder = None
    for k, (log_ns, msg) in enumerate(bag.messages(topic)):
        if msg.encoding not in _EVENT_ENCODINGS:
            raise BagImportError(f"{bag.path}: {topic} packets are encoded {msg.encoding!r}; only "
                                 f"{', '.join(_EVENT_ENCODINGS)} (Prophesee sensors) can be imported")
        if encoding is None:
            encoding = msg.encoding
            if not (0 < msg.width <= 2048 and 0 < msg.height <= 2048):
                raise BagImportError(f"{bag.path}: {topic} packets give a sensor size of {msg.width}x{msg.height}")
        elif msg.encoding != encoding:
            raise BagImportError(f"{bag.path}: {topic} message {k} is encoded {msg.encoding!r}, "
                                 f"the stream before it {encoding!r}")
        data = bytes(msg.events)
        if _EVENT_ENCODINGS[encoding] is not _EVT3:
            decoder = decoder or _EVENT_ENCODINGS[encoding].decoder(msg.width, msg.height)
            encoder = encoder or _EVT3.encoder(msg.width, msg.height)
            cd, triggers = decoder.decode(data)
            try:
                data = encoder.encode(cd, triggers)
            except ValueError as error:
                raise BagImportError(f"{bag.path}: {topic} message {k}: cannot re-encode {encoding} as "
                                     f"{_EVT3.label}: {error}") from None
        yield EventPacket(data=data, seq=int(msg.seq), width=int(msg.width), height=int(msg.height),
                          host_time_ns=_packet_host_ns(messages.stamp_ns(msg.header.stamp), log_ns),
                          encoding=_EVT3.encoding)
