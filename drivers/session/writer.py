"""Write a session: one ROS 2-profile MCAP file (CDR messages, ros2msg schemas), chunked and compressed.

Only the recorder's writer thread calls a `SessionWriter`. Everything other tools need to read
the file without our code is in it: the schemas, the channels, the metadata records
(`rig`, `devices`, `software`, `recording`, and `truth` for simulated sessions) and, once known,
the calibration as an attachment.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import mcap.writer
import numpy as np
import zstandard
from mcap.writer import CompressionType
from mcap_ros2.writer import Writer as Ros2Writer

from drivers.errors import SessionError
from drivers.interface import EventPacket, RSFrame
from drivers.session import messages

__all__ = ["COMPRESSIONS", "SOFTWARE_VERSION", "SessionWriter"]

SOFTWARE_VERSION = "hybrid-rig 0.1.0"
COMPRESSIONS = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
DEFAULT_CHUNK_BYTES = 4 << 20
ZSTD_LEVEL = 1


class _Zstd:
    """What mcap's writer calls to compress a chunk (`zstandard.compress(data)`), at level 1.

    The library compresses at zstd's default level 3; level 1 is about 1.5x faster for 4% more
    bytes on rig data, and compression is the writer thread's main cost. The writer looks its
    `zstandard` module up when it compresses, so this stand-in is put there; readers are unaffected.
    """

    @staticmethod
    def compress(data: bytes) -> bytes:
        return zstandard.compress(data, level=ZSTD_LEVEL)


mcap.writer.zstandard = _Zstd


class SessionWriter:
    """An open session file.

    Args:
        path: the .mcap file to create (an existing file is replaced).
        compression: "zstd" (default), "lz4" or "none".
        chunk_bytes: uncompressed chunk size; a crash loses at most the chunk being filled.
    """

    def __init__(self, path: str | os.PathLike, *, compression: str = "zstd",
                 chunk_bytes: int = DEFAULT_CHUNK_BYTES) -> None:
        if compression not in COMPRESSIONS:
            raise ValueError(f"SessionWriter: compression must be one of {', '.join(COMPRESSIONS)}, "
                             f"not {compression!r}")
        self.path = Path(path)
        try:
            self._file = open(self.path, "wb")  # noqa: SIM115 - closed in finish()
        except OSError as error:
            raise SessionError(f"{self.path}: cannot create the session file: {error.strerror}") from None
        self._writer = Ros2Writer(self._file, chunk_size=chunk_bytes, compression=COMPRESSIONS[compression])
        self._schemas = {name: self._writer.register_msgdef(name, text) for name, text in messages.MSGDEFS.items()}
        created = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        self._writer.add_metadata("software", {"version": SOFTWARE_VERSION, "created": created})
        self.closed = False

    def write_frame(self, frame: RSFrame, *, log_time_ns: int | None = None) -> None:
        image, readout = messages.frame_messages(frame)
        # Log time is when the host got the data: one clock for every topic, so players interleave them.
        t = (frame.host_time_ns or frame.exposure_start_ns) if log_time_ns is None else log_time_ns
        self._writer.write_message(messages.IMAGE_TOPIC, self._schemas[messages.IMAGE_TYPE], image,
                                   log_time=t, publish_time=t, sequence=frame.frame_id & 0xFFFFFFFF)
        self._writer.write_message(messages.READOUT_TOPIC, self._schemas[messages.READOUT_TYPE], readout,
                                   log_time=t, publish_time=t, sequence=frame.frame_id & 0xFFFFFFFF)

    def write_packet(self, packet: EventPacket, *, log_time_ns: int | None = None) -> None:
        t = packet.host_time_ns if log_time_ns is None else log_time_ns
        self._writer.write_message(messages.EVENTS_TOPIC, self._schemas[messages.EVENTS_TYPE],
                                   messages.packet_message(packet), log_time=t, publish_time=t,
                                   sequence=packet.seq & 0xFFFFFFFF)

    def write_truth_image(self, image: np.ndarray, rs_time_ns: int, log_time_ns: int) -> None:
        """A simulated GS truth image (float linear intensity in [0, 1]) at a time on the RS clock."""
        counts = np.rint(np.clip(image, 0, 1) * 65535).astype(np.uint16)
        if counts.ndim == 3:
            counts = np.rint(counts @ np.array([0.2126, 0.7152, 0.0722])).astype(np.uint16)
        msg = messages.image_message(counts, "mono16", rs_time_ns, "truth")
        self._writer.write_message(messages.TRUTH_IMAGE_TOPIC, self._schemas[messages.IMAGE_TYPE], msg,
                                   log_time=log_time_ns, publish_time=log_time_ns)

    def add_metadata(self, name: str, values: dict) -> None:
        """A metadata record; values are stored as JSON text (MCAP metadata holds strings)."""
        self._writer.add_metadata(name, {k: v if isinstance(v, str) else json.dumps(v) for k, v in values.items()})

    def add_attachment(self, name: str, data: bytes, media_type: str = "application/json") -> None:
        now = time.time_ns()
        self._writer.add_attachment(create_time=now, log_time=now, name=name, media_type=media_type, data=data)

    def finish(self) -> None:
        """Write the summary and index, and close the file."""
        if self.closed:
            return
        self.closed = True
        try:
            self._writer.finish()
        finally:
            self._file.close()
