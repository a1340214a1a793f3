"""Build a session from captures made with other tools (Metavision, ROS 2, a frame grabber).

Events come from a Prophesee RAW file (EVT 3.0 words are kept as they are; EVT 2.0 / 2.1 are
decoded and re-encoded to EVT 3.0), a DAT file (re-encoded), or a ROS 2 bag (sqlite3 `.db3`, or
the bag's directory) of `event_camera_msgs/msg/EventPacket` messages in `evt3`. Frames are
image files in a directory, timed by a CSV with a header row and the columns `frame` (file name),
`exposure_start_us` (start of exposure of row 0, RS clock), `exposure_us` and `line_time_us`.

Imported files carry no host clock: log times are the sensors' own times (frames: RS clock,
events: event clock), which the `rig` metadata record says.
"""

from __future__ import annotations

import csv
import os
import sqlite3
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from drivers.errors import DecodeError, RigError, SessionError
from drivers.event_files import iter_events, read_raw_header
from drivers.interface import EventPacket, RSFrame
from drivers.session import messages
from drivers.session.writer import SessionWriter
from drivers.stream_decoder import StreamDecoder
from drivers.stream_encoder import StreamEncoder

__all__ = ["import_session"]

_PACKET_BYTES = 1 << 16
_CSV_COLUMNS = ("frame", "exposure_start_us", "exposure_us", "line_time_us")


class CaptureImportError(RigError):
    """A capture that cannot be imported."""


def _read_times(path: Path) -> list[dict]:
    try:
        with open(path, newline="") as f:
            reader = csv.DictReader(f)
            missing = [c for c in _CSV_COLUMNS if c not in (reader.fieldnames or [])]
            if missing:
                raise CaptureImportError(f"{path}: missing column(s) {', '.join(missing)} "
                                         f"(need {', '.join(_CSV_COLUMNS)})")
            rows = []
            for line, row in enumerate(reader, start=2):
                try:
                    rows.append({"frame": row["frame"], "start_us": int(row["exposure_start_us"]),
                                 "exposure_us": int(row["exposure_us"]), "line_us": float(row["line_time_us"])})
                except (TypeError, ValueError):
                    raise CaptureImportError(f"{path}:{line}: times must be numbers (integer us for exposure start "
                                       "and exposure)") from None
    except OSError as error:
        raise CaptureImportError(f"{path}: cannot read: {error.strerror}") from None
    if not rows:
        raise CaptureImportError(f"{path}: no frames listed")
    starts = [r["start_us"] for r in rows]
    if any(b <= a for a, b in zip(starts, starts[1:], strict=False)):
        bad = next(i for i in range(1, len(starts)) if starts[i] <= starts[i - 1])
        raise CaptureImportError(f"{path}:{bad + 2}: exposure_start_us must increase from row to row")
    return rows


def _frames(directory: Path, times_csv: Path) -> Iterator[RSFrame]:
    rows = _read_times(times_csv)
    shape = None
    for k, row in enumerate(rows):
        file = directory / row["frame"]
        if not file.is_file():
            raise CaptureImportError(f"{file}: listed in {times_csv} but missing")
        image = cv2.imread(str(file), cv2.IMREAD_UNCHANGED)
        if image is None:
            raise CaptureImportError(f"{file}: not a readable image")
        if image.ndim == 3:
            image = cv2.cvtColor(image[..., :3], cv2.COLOR_BGR2RGB)
        if shape is None:
            shape = image.shape
        elif image.shape != shape:
            raise CaptureImportError(f"{file}: size {image.shape} differs from the first frame's {shape}")
        if image.dtype == np.uint16:
            fmt, bits = "mono16", 16
        elif image.ndim == 3:
            fmt, bits = "rgb8", 8
        else:
            fmt, bits = "mono8", 8
        if image.ndim == 3 and image.dtype != np.uint8:
            raise CaptureImportError(f"{file}: 16-bit colour images are not supported; convert to mono16 or rgb8")
        start_ns = row["start_us"] * 1000
        yield RSFrame(image=image, pixel_format=fmt, bit_depth=bits, frame_id=k, exposure_start_ns=start_ns,
                      exposure_ns=row["exposure_us"] * 1000, line_time_ns=round(row["line_us"] * 1000),
                      host_time_ns=start_ns)


def _raw_or_dat_packets(path: Path) -> Iterator[EventPacket]:
    suffix = path.suffix.lower()
    if suffix != ".dat":
        header = read_raw_header(path)
        if header.encoding == "EVT3":
            # Keep the sensor's words untouched, cut at word boundaries.
            with open(path, "rb") as f:
                f.seek(header.data_offset)
                seq = 0
                tail = b""
                while chunk := f.read(_PACKET_BYTES):
                    data = tail + chunk
                    usable = len(data) - len(data) % 2
                    data, tail = data[:usable], data[usable:]
                    yield EventPacket(data=data, seq=seq, width=header.width, height=header.height)
                    seq += 1
            return
    encoder = None
    for seq, chunk in enumerate(iter_events(path, chunk_bytes=_PACKET_BYTES)):
        encoder = encoder or StreamEncoder("EVT3", width=chunk.width, height=chunk.height)
        try:
            data = encoder.encode(chunk.cd, chunk.triggers)
        except ValueError as error:
            raise CaptureImportError(f"{path}: cannot re-encode as EVT 3.0: {error}") from None
        yield EventPacket(data=data, seq=seq, width=chunk.width, height=chunk.height)


def _bag_packets(path: Path) -> Iterator[EventPacket]:
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    db = path if path.is_file() else next(iter(sorted(path.glob("*.db3"))), None)
    if db is None:
        raise CaptureImportError(f"{path}: no .db3 file in this bag directory")
    store = get_typestore(Stores.ROS2_HUMBLE)
    text = messages.MSGDEFS[messages.EVENTS_TYPE].split("=" * 80)[0]
    store.register(get_types_from_msg(text, messages.EVENTS_TYPE))
    try:
        con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
        topics = con.execute("select id, name from topics where type = ?", (messages.EVENTS_TYPE,)).fetchall()
    except sqlite3.Error as error:
        raise CaptureImportError(f"{db}: not a readable ROS 2 bag: {error}") from None
    if not topics:
        raise CaptureImportError(f"{db}: no {messages.EVENTS_TYPE} topic in this bag")
    topic_id = topics[0][0]
    try:
        rows = con.execute("select timestamp, data from messages where topic_id = ? order by timestamp, id",
                           (topic_id,))
        for seq, (stamp_ns, data) in enumerate(rows):
            try:
                msg = store.deserialize_cdr(data, messages.EVENTS_TYPE)
            except Exception as error:  # noqa: BLE001 - any undecodable message is the file's fault
                raise CaptureImportError(f"{db}: message {seq} is not a valid EventPacket ({error})") from None
            if msg.encoding != "evt3":
                raise CaptureImportError(f"{db}: packets are encoded {msg.encoding!r}; only evt3 can be imported")
            yield EventPacket(data=bytes(msg.events), seq=int(msg.seq), width=int(msg.width),
                              height=int(msg.height), host_time_ns=int(stamp_ns))
    except sqlite3.Error as error:
        raise CaptureImportError(f"{db}: cannot read messages: {error}") from None
    finally:
        con.close()


def _event_packets(path: Path) -> Iterator[EventPacket]:
    if not path.exists():
        raise CaptureImportError(f"{path}: no such file")
    if path.is_dir() or path.suffix.lower() == ".db3":
        yield from _bag_packets(path)
    else:
        yield from _raw_or_dat_packets(path)


def import_session(out: str | os.PathLike, *, events: str | os.PathLike | None = None,
                   frames: str | os.PathLike | None = None, frame_times: str | os.PathLike | None = None,
                   compression: str = "zstd") -> dict:
    """Write a session from an event recording and/or a directory of timed frames. Returns counts."""
    if frames is not None and frame_times is None:
        raise CaptureImportError("--frames needs --frame-times TIMES.csv")
    if events is None and frames is None:
        raise CaptureImportError("nothing to import: give --events and/or --frames with --frame-times")
    out = Path(out)
    # Validate the frame list before writing anything.
    if frame_times is not None:
        _read_times(Path(frame_times))
    writer = SessionWriter(out, compression=compression)
    counts = {"frames": 0, "event_packets": 0, "events": 0}
    try:
        writer.add_metadata("rig", {"kind": "imported", "events_from": str(events or ""),
                                    "frames_from": str(frames or ""),
                                    "clocks": "imported: log times are sensor times, not a host clock"})
        if frames is not None:
            for frame in _frames(Path(frames), Path(frame_times)):
                writer.write_frame(frame)
                counts["frames"] += 1
        if events is not None:
            decoder, last_us = None, 0
            for packet in _event_packets(Path(events)):
                # Decoding gives the exact count and, for files without host times, a log time.
                decoder = decoder or StreamDecoder("EVT3", packet.width, packet.height)
                cd, triggers = decoder.decode(packet.data)
                last_us = max([last_us, *cd["t"][-1:].tolist(), *triggers["t"][-1:].tolist()])
                counts["events"] += len(cd)
                writer.write_packet(packet, log_time_ns=packet.host_time_ns or last_us * 1000)
                counts["event_packets"] += 1
        writer.add_metadata("recording", {"imported": counts})
    except (RigError, DecodeError):
        writer.finish()
        out.unlink(missing_ok=True)
        raise
    except OSError as error:
        writer.finish()
        raise SessionError(f"{out}: cannot write: {error.strerror or error}") from None
    writer.finish()
    return counts
