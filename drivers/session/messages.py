"""Session topics and their ROS 2 message definitions (written as CDR, no ROS install needed).

| topic | type | what |
|---|---|---|
| /rs/image | sensor_msgs/msg/Image | RS frames; header.stamp = exposure start of the first row, RS clock |
| /rs/readout | hybrid_rig_msgs/msg/RSReadout | each frame's timing (ours) |
| /events | event_camera_msgs/msg/EventPacket | raw EVT 3.0 bytes as the sensor sent them, triggers included |
| /truth/gs_image | sensor_msgs/msg/Image | simulated only: sharp GS image (mono16, or rgb16; linear) at the stamp |
| /gs/image | sensor_msgs/msg/Image | `rig correct` output (its own file): GS frame at header.stamp, RS clock |
| /sync/markers | hybrid_rig_msgs/msg/SyncMarker | sync-box pulses (start, stop): host clock, RS camera's stamp |

The two hot messages (Image, EventPacket) are a small header plus one byte array: `image_cdr` and
`packet_cdr` serialize them with a few struct packs and one copy of the payload, byte for byte what
a generic encoder makes (a test checks). The small ones (RSReadout, SyncMarker) go through
`message_cdr`: rosbags' public CDR serializer, driven by the definitions below.
"""

from __future__ import annotations

import functools
import struct

import numpy as np
from mcap.writer import MCAP0_MAGIC
from rosbags.interfaces import Nodetype
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from drivers.interface import EventPacket, ReadoutDirection, RSFrame

__all__ = [
    "MCAP_MAGIC",
    "EVENTS_TOPIC",
    "GS_IMAGE_TOPIC",
    "IMAGE_TOPIC",
    "MARKER_TOPIC",
    "MSGDEFS",
    "READOUT_TOPIC",
    "SEEK_FORMAT",
    "SEEK_RECORD",
    "TRUTH_IMAGE_TOPIC",
    "frame_from_messages",
    "frame_messages",
    "image_cdr",
    "lane",
    "marker_message",
    "packet_cdr",
    "packet_from_message",
    "packet_message",
    "readout_message",
]

# The 8 bytes an MCAP file starts and ends with (the mcap library's own constant).
MCAP_MAGIC = MCAP0_MAGIC

IMAGE_TOPIC = "/rs/image"
READOUT_TOPIC = "/rs/readout"
EVENTS_TOPIC = "/events"
TRUTH_IMAGE_TOPIC = "/truth/gs_image"
GS_IMAGE_TOPIC = "/gs/image"  # written by `rig correct` into its own corrected.mcap
MARKER_TOPIC = "/sync/markers"

# The metadata record that says a session can be read from the middle (drivers/session/stream.py):
# each /events packet's `time_base` holds the time high in effect where it starts (drivers/time_base.py),
# and frames fill chunks apart from events. Sessions without it are read from their start.
SEEK_RECORD = "seek"
SEEK_FORMAT = {"time_base": "evt-time-high-us", "lanes": "frames,events"}


def lane(topic: str) -> str:
    """The chunk lane a topic is written in: events apart, so frames are found without decompressing them."""
    return "events" if topic == EVENTS_TOPIC else "frames"

_SEPARATOR = "=" * 80
_HEADER = """std_msgs/Header header"""
_DEPS = f"""{_SEPARATOR}
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
{_SEPARATOR}
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec"""

MSGDEFS = {
    "sensor_msgs/msg/Image": f"""{_HEADER}
uint32 height
uint32 width
string encoding
uint8 is_bigendian
uint32 step
uint8[] data
{_DEPS}""",
    "event_camera_msgs/msg/EventPacket": f"""{_HEADER}
uint32 height
uint32 width
uint64 seq
uint64 time_base
string encoding
bool is_bigendian
uint8[] events
{_DEPS}""",
    "hybrid_rig_msgs/msg/RSReadout": """# Timing of one rolling-shutter frame (all times in ns).
uint64 frame_id
int64 exposure_start_ns    # start of exposure of the first row read out, RS camera clock
int64 exposure_ns          # exposure of each row
int64 line_time_ns         # delay between consecutive rows' exposure starts
uint32 rows
string readout             # top_to_bottom or bottom_to_top
uint8 bit_depth
int64 camera_timestamp_ns  # the camera's own frame timestamp
int64 host_time_ns         # host clock when the frame arrived""",
    "hybrid_rig_msgs/msg/SyncMarker": f"""# A sync-box pulse into both trigger inputs (header.stamp = host_time_ns).
{_HEADER}
string label               # start or stop
int64 host_time_ns         # host clock (time.time_ns, as frames and packets) just before the pulse
int64 rs_time_ns           # the RS camera's time of the edge on its input line (its clock); 0: not stamped
{_DEPS}""",
}
IMAGE_TYPE = "sensor_msgs/msg/Image"
EVENTS_TYPE = "event_camera_msgs/msg/EventPacket"
READOUT_TYPE = "hybrid_rig_msgs/msg/RSReadout"
MARKER_TYPE = "hybrid_rig_msgs/msg/SyncMarker"

_CHANNELS = {"mono8": 1, "mono16": 1, "rgb8": 3, "rgb16": 3, "32FC1": 1}
_BYTES = {"mono8": 1, "mono16": 2, "rgb8": 1, "rgb16": 2, "32FC1": 4}
_DTYPES = {"mono8": np.uint8, "mono16": np.dtype("<u2"), "rgb8": np.uint8, "rgb16": np.dtype("<u2"),
           "32FC1": np.dtype("<f4")}


def stamp(ns: int) -> dict:
    return {"sec": int(ns // 1_000_000_000), "nanosec": int(ns % 1_000_000_000)}


def stamp_ns(msg_stamp) -> int:
    return int(msg_stamp.sec) * 1_000_000_000 + int(msg_stamp.nanosec)


def _image_fields(image: np.ndarray, encoding: str) -> tuple[int, np.ndarray]:
    """The row step in bytes and the pixels as a little-endian contiguous array."""
    channels = 1 if image.ndim == 2 else image.shape[2]
    if encoding.startswith("bayer_"):
        channels, width_bytes = 1, (2 if encoding.endswith("16") else 1)
    else:
        width_bytes = _BYTES[encoding]
    data = np.ascontiguousarray(image.astype(image.dtype.newbyteorder("<"), copy=False))
    return image.shape[1] * channels * width_bytes, data


def image_message(image: np.ndarray, encoding: str, stamp_time_ns: int, frame_id: str) -> dict:
    step, data = _image_fields(image, encoding)
    return {"header": {"stamp": stamp(stamp_time_ns), "frame_id": frame_id}, "height": image.shape[0],
            "width": image.shape[1], "encoding": encoding, "is_bigendian": 0, "step": step, "data": data.tobytes()}


def image_from_message(msg) -> np.ndarray:
    """The pixel array of a decoded sensor_msgs/Image (mono8/16, rgb8/16, bayer_*8/16, 32FC1)."""
    encoding = msg.encoding
    if encoding.startswith("bayer_"):
        dtype, channels = (np.dtype("<u2") if encoding.endswith("16") else np.uint8), 1
    elif encoding in _DTYPES:
        dtype, channels = _DTYPES[encoding], _CHANNELS[encoding]
    else:
        raise ValueError(f"unsupported image encoding {encoding!r}")
    if msg.is_bigendian:
        dtype = np.dtype(dtype).newbyteorder(">")
    shape = (msg.height, msg.width) if channels == 1 else (msg.height, msg.width, channels)
    row = msg.width * channels * np.dtype(dtype).itemsize
    raw = np.frombuffer(bytes(msg.data), np.uint8).reshape(msg.height, msg.step)[:, :row]
    return np.ascontiguousarray(raw).view(dtype).reshape(shape)


def readout_message(frame: RSFrame) -> dict:
    """The /rs/readout message of one frame: its timing."""
    return {"frame_id": frame.frame_id, "exposure_start_ns": frame.exposure_start_ns,
            "exposure_ns": frame.exposure_ns, "line_time_ns": frame.line_time_ns, "rows": frame.height,
            "readout": frame.readout.value, "bit_depth": frame.bit_depth,
            "camera_timestamp_ns": frame.exposure_start_ns, "host_time_ns": frame.host_time_ns}


def frame_messages(frame: RSFrame) -> tuple[dict, dict]:
    """The /rs/image and /rs/readout messages of one frame."""
    return image_message(frame.image, frame.pixel_format, frame.exposure_start_ns, "rs"), readout_message(frame)


def frame_from_messages(image_msg, readout_msg) -> RSFrame:
    return RSFrame(image=image_from_message(image_msg), pixel_format=image_msg.encoding,
                   bit_depth=int(readout_msg.bit_depth), frame_id=int(readout_msg.frame_id),
                   exposure_start_ns=int(readout_msg.exposure_start_ns), exposure_ns=int(readout_msg.exposure_ns),
                   line_time_ns=int(readout_msg.line_time_ns), readout=ReadoutDirection(readout_msg.readout),
                   host_time_ns=int(readout_msg.host_time_ns))


def packet_message(packet: EventPacket, time_base: int = 0) -> dict:
    """`time_base`: the EVT time high in effect where the packet starts (`drivers.time_base`), 0 unknown."""
    return {"header": {"stamp": stamp(packet.host_time_ns), "frame_id": "events"}, "height": packet.height,
            "width": packet.width, "seq": packet.seq, "time_base": time_base, "encoding": packet.encoding,
            "is_bigendian": False, "events": packet.data}


def packet_from_message(msg) -> EventPacket:
    return EventPacket(data=bytes(msg.events), seq=int(msg.seq), width=int(msg.width), height=int(msg.height),
                       host_time_ns=stamp_ns(msg.header.stamp), encoding=msg.encoding)


def marker_message(label: str, host_time_ns: int, rs_time_ns: int = 0) -> dict:
    return {"header": {"stamp": stamp(host_time_ns), "frame_id": "sync_box"}, "label": label,
            "host_time_ns": host_time_ns, "rs_time_ns": rs_time_ns}


# --- CDR without a per-field walk, for the two messages that carry the bulk of the bytes ----------------
_CDR_LE = b"\x00\x01\x00\x00"  # encapsulation: plain CDR, little endian


@functools.cache
def _typestore():
    """A rosbags type store holding exactly our definitions (no ROS distribution's types)."""
    store = get_typestore(Stores.EMPTY)
    for name, text in MSGDEFS.items():
        store.register(get_types_from_msg(text, name))
    return store


def message_cdr(type_name: str, fields: dict) -> bytes:
    """A message of one of `MSGDEFS`' types, given as a dict (nested dicts for nested messages), as CDR."""
    store = _typestore()
    return bytes(store.serialize_cdr(_message(store, type_name, fields), type_name))


def _message(store, type_name: str, fields: dict):
    """The rosbags message object for a dict of its fields."""
    values = {}
    for name, (node, detail) in store.fielddefs[type_name][1]:
        value = fields[name]
        if node == Nodetype.NAME:
            value = _message(store, detail, value)
        elif node == Nodetype.SEQUENCE and isinstance(value, bytes | bytearray | memoryview):
            value = np.frombuffer(value, np.uint8)  # rosbags takes primitive sequences as arrays
        values[name] = value
    return store.types[type_name](**values)


class _CdrHead:
    """The fields before a message's trailing byte array, aligned as CDR aligns them
    (each primitive on a multiple of its size, counted from after the encapsulation header)."""

    def __init__(self) -> None:
        self.parts = [_CDR_LE]
        self.size = 0

    def _put(self, fmt: str, value, align: int) -> None:
        pad = -self.size % align
        if pad:
            self.parts.append(bytes(pad))
        packed = struct.pack(fmt, value)
        self.parts.append(packed)
        self.size += pad + len(packed)

    def u8(self, value: int) -> None:
        self._put("<B", value, 1)

    def u32(self, value: int) -> None:
        self._put("<I", value, 4)

    def i32(self, value: int) -> None:
        self._put("<i", value, 4)

    def u64(self, value: int) -> None:
        self._put("<Q", value, 8)

    def string(self, text: str) -> None:
        raw = text.encode() + b"\x00"
        self.u32(len(raw))
        self.parts.append(raw)
        self.size += len(raw)

    def header(self, stamp_ns: int, frame_id: str) -> None:
        self.i32(int(stamp_ns // 1_000_000_000))
        self.u32(int(stamp_ns % 1_000_000_000))
        self.string(frame_id)

    def with_bytes(self, payload) -> bytes:
        """The message: these fields, then `payload` as a uint8[] sequence (length, then the bytes)."""
        view = memoryview(payload).cast("B")
        self.u32(view.nbytes)
        return b"".join((*self.parts, view))


def image_cdr(image: np.ndarray, encoding: str, stamp_time_ns: int, frame_id: str) -> bytes:
    """`image_message(...)` serialized as CDR."""
    step, data = _image_fields(image, encoding)
    head = _CdrHead()
    head.header(stamp_time_ns, frame_id)
    head.u32(image.shape[0])
    head.u32(image.shape[1])
    head.string(encoding)
    head.u8(0)
    head.u32(step)
    return head.with_bytes(data)


def packet_cdr(packet: EventPacket, time_base: int = 0) -> bytes:
    """`packet_message(packet, time_base)` serialized as CDR."""
    head = _CdrHead()
    head.header(packet.host_time_ns, "events")
    head.u32(packet.height)
    head.u32(packet.width)
    head.u64(packet.seq)
    head.u64(time_base)
    head.string(str(packet.encoding))
    head.u8(0)  # is_bigendian
    return head.with_bytes(packet.data)


class _CdrFields:
    """Reads fields back in the order `_CdrHead` writes them (little-endian CDR only)."""

    def __init__(self, data: bytes | memoryview) -> None:
        self.view = memoryview(data).cast("B")
        if bytes(self.view[:4]) != _CDR_LE:
            raise ValueError("not little-endian CDR")
        self.at = 0  # counted from after the encapsulation header, as alignment is

    def _get(self, fmt: str, size: int):
        self.at += -self.at % size
        try:
            (value,) = struct.unpack_from(fmt, self.view, 4 + self.at)
        except struct.error:
            raise ValueError("the message ends inside a field") from None
        self.at += size
        return value

    def u8(self) -> int:
        return self._get("<B", 1)

    def u32(self) -> int:
        return self._get("<I", 4)

    def i32(self) -> int:
        return self._get("<i", 4)

    def u64(self) -> int:
        return self._get("<Q", 8)

    def raw(self) -> memoryview:
        n = self.u32()
        start = 4 + self.at
        if start + n > len(self.view):
            raise ValueError("a field runs past the message")
        self.at += n
        return self.view[start:start + n]

    def string(self) -> str:
        return bytes(self.raw()).rstrip(b"\x00").decode()


def packet_from_cdr(data: bytes | memoryview) -> tuple[EventPacket, int]:
    """An /events message's CDR bytes as (EventPacket, stored time base), without a generic decoder's field walk
    (the reader's hot path: one copy of the payload). The inverse of `packet_cdr`; any CDR writer's bytes read."""
    fields = _CdrFields(data)
    sec, nanosec = fields.i32(), fields.u32()
    fields.string()  # frame_id
    height, width, seq, time_base = fields.u32(), fields.u32(), fields.u64(), fields.u64()
    encoding = fields.string()
    fields.u8()  # is_bigendian
    events = bytes(fields.raw())
    packet = EventPacket(data=events, seq=seq, width=width, height=height, host_time_ns=sec * 1_000_000_000 + nanosec,
                         encoding=encoding)
    return packet, time_base
