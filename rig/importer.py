"""Build a session from captures made with other tools (Metavision, ROS 2, a frame grabber).

Events come from a Prophesee RAW file (EVT 3.0 words are kept as they are; EVT 2.0 / 2.1 are
decoded and re-encoded to EVT 3.0), a DAT file (re-encoded), or a ROS 2 bag. Frames are image
files in a directory, timed by a CSV with a header row and the columns `frame` (file name),
`exposure_start_us` (start of exposure of row 0, RS clock), `exposure_us` and `line_time_us`,
or a ROS 2 bag's image topic (`rig.import_bag`: what the drivers' messages mean, and how they are
timed; `rig.bag_reader`: both storages, split bags, bags without metadata).

Imported files carry no host clock: log times are the sensors' own times (frames: RS clock,
events: event clock), which the `rig` metadata record says. Bags have one: the recorder's."""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import os
from collections.abc import Callable, Iterator
from pathlib import Path

import cv2
import numpy as np

from drivers.codecs import CODECS, codec
from drivers.errors import RigError, SessionError
from drivers.event_files import iter_events, read_raw_header
from drivers.interface import EventEncoding, EventPacket, RSFrame
from drivers.session import messages
from drivers.session.header import SessionHeader
from drivers.session.writer import SessionWriter
from rig.bag_reader import STORAGE_SUFFIXES, Bag
from rig.import_bag import EVENT_TYPES, IMAGE_TYPES, READOUT_TYPE, FrameTiming, bag_frames, bag_packets

__all__ = ["frame_timing", "import_session"]

# progress(done, total, what): items of `what` ("frames", "event packets") written; total None if not known.
Progress = Callable[[int, int | None, str], None]
_PACKET_BYTES = 1 << 16
_CSV_COLUMNS = ("frame", "exposure_start_us", "exposure_us", "line_time_us")
_EVT3 = CODECS[EventEncoding.EVT3]  # what sessions store: IMX636's own words, or others re-encoded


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
        if codec(header.encoding) is _EVT3:
            # Keep the sensor's words untouched, cut at word boundaries.
            with open(path, "rb") as f:
                f.seek(header.data_offset)
                seq = 0
                tail = b""
                while chunk := f.read(_PACKET_BYTES):
                    data = tail + chunk
                    usable = len(data) - len(data) % _EVT3.word_bytes
                    data, tail = data[:usable], data[usable:]
                    yield EventPacket(data=data, seq=seq, width=header.width, height=header.height,
                                      encoding=_EVT3.encoding)
                    seq += 1
            return
    encoder = None
    for seq, chunk in enumerate(iter_events(path, chunk_bytes=_PACKET_BYTES)):
        encoder = encoder or _EVT3.encoder(chunk.width, chunk.height)
        try:
            data = encoder.encode(chunk.cd, chunk.triggers)
        except ValueError as error:
            raise CaptureImportError(f"{path}: cannot re-encode as {_EVT3.label}: {error}") from None
        yield EventPacket(data=data, seq=seq, width=chunk.width, height=chunk.height,
                          encoding=_EVT3.encoding)


def _event_packets(path: Path, topic: str | None = None) -> Iterator[EventPacket]:
    if not path.exists():
        raise CaptureImportError(f"{path}: no such file")
    if path.is_dir() or path.suffix.lower() in STORAGE_SUFFIXES:
        with Bag(path) as bag:
            topic = bag.find_topic(EVENT_TYPES, topic, "event", "--events-topic")
            if topic is None:
                raise CaptureImportError(f"{path}: no {EVENT_TYPES[0]} topic in this bag "
                                         f"(topics: {_topic_list(bag)})")
            yield from bag_packets(bag, topic)
    else:
        yield from _raw_or_dat_packets(path)


def _event_total(path: Path, topic: str | None) -> int | None:
    """About how many packets `_event_packets` yields, for the progress bar (None: not known)."""
    if not path.exists():
        return None  # `_event_packets` says so
    if path.is_dir() or path.suffix.lower() in STORAGE_SUFFIXES:
        with Bag(path) as bag:
            found = bag.find_topic(EVENT_TYPES, topic, "event", "--events-topic")
            return bag.topics()[found].count if found else None
    return -(-path.stat().st_size // _PACKET_BYTES)  # RAW and DAT are cut into packets of that many bytes


def _topic_list(bag: Bag) -> str:
    return ", ".join(f"{t.name} ({t.msgtype})" for t in bag.topics().values()) or "none"


def frame_timing(*, exposure_us: float | None = None, line_time_us: float | None = None,
                 frame_times: str | os.PathLike | None = None, stamp: str = "start",
                 bit_depth: int | None = None, config: dict | None = None) -> FrameTiming:
    """How bag frames are timed: a CSV (per frame), else the flags, else rig.toml's camera table."""
    if frame_times is not None:
        rows = {}
        for line, row in enumerate(_read_times(Path(frame_times)), start=2):
            try:
                rows[int(row["frame"])] = row
            except ValueError:
                raise CaptureImportError(f"{frame_times}:{line}: for a bag, frame is the image's index on its "
                                         f"topic (0, 1, ...), not {row['frame']!r}") from None
        return FrameTiming(rows=rows, stamp=stamp, bit_depth=bit_depth, source=str(frame_times))
    table = {}
    for name in ("lucid", "genicam"):
        table = {**(config or {}).get(name, {}), **table}
    exposure = exposure_us if exposure_us is not None else table.get("exposure_us")
    line = line_time_us if line_time_us is not None else table.get("line_time_us")
    for key, value in (("exposure_us", exposure), ("line_time_us", line)):
        if value is not None and (not isinstance(value, int | float) or value <= 0):
            raise CaptureImportError(f"{key} must be a positive number of microseconds, not {value!r}")
    return FrameTiming(exposure_us=exposure, line_time_us=line, stamp=stamp, bit_depth=bit_depth)


def import_session(out: str | os.PathLike, *, events: str | os.PathLike | None = None,
                   frames: str | os.PathLike | None = None, frame_times: str | os.PathLike | None = None,
                   bag: str | os.PathLike | None = None, rs_topic: str | None = None,
                   events_topic: str | None = None, timing: FrameTiming | None = None,
                   compression: str = "zstd", progress: Progress | None = None) -> dict:
    """Write a session from an event recording, a directory of timed frames and/or a ROS 2 bag.

    `timing` times a bag's frames (`frame_timing`); with a bag, `frame_times` is left to it.
    `progress(done, total, what)` is called as items are written: what is "frames", then "event
    packets"; total is None where it is not known ahead. Nothing is left at `out` when anything
    fails. Returns counts.
    """
    if bag is not None and events is not None:
        raise CaptureImportError("give the events either in --bag or with --events, not both")
    if frames is not None and frame_times is None:
        raise CaptureImportError("--images needs --frame-times TIMES.csv")
    if events is None and frames is None and bag is None:
        raise CaptureImportError("nothing to import: give --bag, or --events and/or --images with --frame-times")
    out = Path(out)
    totals: dict[str, int | None] = {"frames": None, "event packets": None}
    # Validate what can be validated before writing anything.
    if frames is not None:
        totals["frames"] = len(_read_times(Path(frame_times)))
    if events is not None:
        totals["event packets"] = _event_total(Path(events), events_topic)
    with contextlib.ExitStack() as stack:
        frame_source: Iterator[RSFrame] | None = None
        packet_source: Iterator[EventPacket] | None = None
        clocks = "imported: log times are sensor times, not a host clock"
        if frames is not None:
            frame_source = _frames(Path(frames), Path(frame_times))
        if events is not None:
            packet_source = _event_packets(Path(events), events_topic)
        if bag is not None:
            opened = stack.enter_context(Bag(bag))
            topics = opened.topics()
            readouts = [t.name for t in topics.values() if t.msgtype == READOUT_TYPE]
            if rs_topic is None and len(readouts) == 1 and messages.IMAGE_TOPIC in topics:
                rs_topic = messages.IMAGE_TOPIC  # a bag of ours (`rig export`): /rs/image is the RS camera
            image_topic = opened.find_topic(IMAGE_TYPES, rs_topic, "image", "--rs-topic")
            event_topic = opened.find_topic(EVENT_TYPES, events_topic, "event", "--events-topic")
            if image_topic is None and event_topic is None:
                raise CaptureImportError(f"{bag}: no image ({', '.join(IMAGE_TYPES)}) or event ({EVENT_TYPES[0]}) "
                                         f"topic in this bag (topics: {_topic_list(opened)})")
            clocks = "ROS 2 bag: host times are the bag's receive times; event times the sensor's clock"
            if image_topic is not None:
                if frames is not None:
                    raise CaptureImportError(f"{bag} has frames on {image_topic}: leave out --images, or choose "
                                             "another bag")
                timing = timing or FrameTiming()
                if len(readouts) == 1 and timing.rows is None and timing.exposure_us is None:
                    timing = dataclasses.replace(timing, readout_topic=readouts[0],
                                                 source=f"{readouts[0]} (rig export)")
                timing.check(Path(bag))
                frame_source = bag_frames(opened, image_topic, timing)
                totals["frames"] = topics[image_topic].count
                clocks += f"; frame times from {timing.source or 'header stamps (' + timing.stamp + ' of exposure)'}"
            if event_topic is not None:
                packet_source = bag_packets(opened, event_topic)
                totals["event packets"] = topics[event_topic].count
        return _write(out, frame_source, packet_source, compression, {
            "kind": "imported", "events_from": str(events or (bag if packet_source else "") or ""),
            "frames_from": str(frames or (bag if frame_source else "") or ""), "clocks": clocks},
            lambda what, done: progress and progress(done, totals[what], what))


def _write(out: Path, frames: Iterator[RSFrame] | None, packets: Iterator[EventPacket] | None,
           compression: str, rig_record: dict, tell: Callable[[str, int], None]) -> dict:
    # Written beside the target and renamed at the end, so a failure leaves no file and an existing one intact.
    partial = out.with_name(out.name + ".partial")
    writer = SessionWriter(partial, compression=compression)
    counts = {"frames": 0, "event_packets": 0, "events": 0}
    try:
        SessionHeader(rig=rig_record).write(writer)
        for frame in frames or ():
            writer.write_frame(frame)
            counts["frames"] += 1
            tell("frames", counts["frames"])
        decoder, last_us = None, 0
        for packet in packets or ():
            # Decoding gives the exact count and, for files without host times, a log time.
            decoder = decoder or codec(packet.encoding).decoder(packet.width, packet.height)
            cd, triggers = decoder.decode(packet.data)
            last_us = max([last_us, *cd["t"][-1:].tolist(), *triggers["t"][-1:].tolist()])
            counts["events"] += len(cd)
            writer.write_packet(packet, log_time_ns=packet.host_time_ns or last_us * 1000)
            counts["event_packets"] += 1
            tell("event packets", counts["event_packets"])
        if counts["frames"] == 0 and counts["event_packets"] == 0:
            raise CaptureImportError(f"{rig_record['events_from'] or rig_record['frames_from']}: "
                                     "no frames and no event packets to import")
        SessionHeader(recording={"imported": counts}).write(writer)  # known only now: after the last message
        writer.finish()
        partial.replace(out)
    except BaseException as error:  # Ctrl-C and bugs too: a failed import leaves no OUT.partial behind
        writer.finish()
        partial.unlink(missing_ok=True)
        if isinstance(error, OSError):
            raise SessionError(f"{out}: cannot write: {error.strerror or error}") from None
        raise
    return counts
