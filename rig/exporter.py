"""Export a session as a rosbag2 directory (metadata.yaml + one MCAP file) for `ros2 bag info` / `ros2 bag play`.

A session is already a ROS 2-profile MCAP file of CDR messages, so every message is copied byte
for byte, with its log time, on a topic of the same name and type; the message definitions go
with them. What only our tools read (metadata records, the calibration attachment) stays in the
session. Players read in log-time order while EVT words must be decoded in the order the sensor
sent them, so within a topic a log time never goes back: one that would (host-clock jitter
between two packets) gets the time of the message before it.

`ros2 bag play` publishes a topic only when its message package is installed: sensor_msgs always,
event_camera_msgs with the ROS 2 event camera driver; /rs/readout (hybrid_rig_msgs, ours) is
skipped by a plain ROS install, with a warning.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

from drivers.errors import RigError
from drivers.session.reader import SessionReader

__all__ = ["BAG_VERSION", "export_rosbag"]

BAG_VERSION = 8  # rosbag2's metadata version of Jazzy; rosbags writes 8 or 9
_INFINITE = (9223372036, 854775807)  # how rosbag2 writes an unset QoS duration


class ExportError(RigError):
    """A session that cannot be exported."""


def _qos(depth: int):
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    forever = QosTime(*_INFINITE)
    return Qos(history=QosHistory.KEEP_LAST, depth=depth, reliability=QosReliability.RELIABLE,
               durability=QosDurability.VOLATILE, deadline=forever, lifespan=forever,
               liveliness=QosLiveliness.AUTOMATIC, liveliness_lease_duration=forever,
               avoid_ros_namespace_conventions=False)


def export_rosbag(session: str | os.PathLike, out_dir: str | os.PathLike) -> dict[str, int]:
    """Write `out_dir` (which must not exist) from `session`. Returns message counts per topic."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    session, out_dir = Path(session), Path(out_dir)
    if out_dir.exists():
        raise ExportError(f"{out_dir}: exists already; rosbag2 bags go into a new directory")
    with SessionReader(session):  # checks the file is a complete session, with one-line errors
        pass
    # Built in a hidden directory beside the target (rosbags names the storage file after the bag
    # directory, so the bag itself has the final name) and moved at the end: a failure leaves nothing.
    try:
        out_dir.parent.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", dir=out_dir.parent))
    except OSError as error:
        raise ExportError(f"{out_dir}: cannot create: {error.strerror or error}") from None
    partial = staging / out_dir.name
    writer = Writer(partial, version=BAG_VERSION, storage_plugin=StoragePlugin.MCAP)
    writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    counts: dict[str, int] = {}
    try:
        writer.open()
        connections: dict[int, object] = {}
        last: dict[int, int] = {}
        store = get_typestore(Stores.ROS2_HUMBLE)
        with SessionReader(session) as reader:  # every chunk checked as it is read: damage stops the export
            for schema, channel, message in reader.raw_messages():
                conn = connections.get(channel.id)
                if conn is None:
                    text = schema.data.decode()
                    store.register(get_types_from_msg(text, schema.name))
                    # Image topics at a frame rate, event packets at a kHz: depths as their drivers offer.
                    depth = 1000 if schema.name.startswith("event_camera_msgs/") else 10
                    conn = writer.add_connection(channel.topic, schema.name, msgdef=text,
                                                 rihs01=store.hash_rihs01(schema.name),
                                                 offered_qos_profiles=[_qos(depth)])
                    connections[channel.id] = conn
                    last[channel.id] = message.log_time
                # Players publish in log-time order, and an event stream must go out in the order it was
                # sent: a packet logged a little earlier than the one before it (host jitter) takes its time.
                last[channel.id] = max(last[channel.id], message.log_time)
                writer.write(conn, last[channel.id], message.data)
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
        writer.close()
    except BaseException as error:  # Ctrl-C too: the staging directory never outlives the export
        writer.abort() if writer.storage is not None else None
        shutil.rmtree(staging, ignore_errors=True)
        if isinstance(error, RigError) or not isinstance(error, Exception):
            raise
        if isinstance(error, OSError):
            raise ExportError(f"{out_dir}: cannot write: {error.strerror or error}") from None
        raise ExportError(f"{session}: cannot export ({type(error).__name__}: {error})") from None
    if not counts:
        shutil.rmtree(staging, ignore_errors=True)
        raise ExportError(f"{session}: the session has no messages to export")
    partial.rename(out_dir)
    staging.rmdir()
    return counts
