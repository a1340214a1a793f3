"""Record an RS camera and an event camera into one session, without ever blocking a camera on disk.

Each source runs on its own thread and hands its items to the writer thread through a bounded
queue. The writer thread serializes and fills chunks; the session writer compresses them on worker
threads and writes them from its disk thread. When a live camera's queue fills anyway (a busy
host), the next chunks get cheaper compression (zstd, then lz4, then none) and go back once the
queues are empty again; the `recording` metadata says when and for how long. Only a live camera
whose queue is still full drops the item, and the drop is counted (and stored in the file); a
simulated or replayed source, which has no sensor to overrun, waits instead. A source that fails or
stalls ends or pauses only its own stream: the gap is recorded and the other stream goes on. A disk
error stops the recording, and the file is closed as far as it can be (what was written stays
recoverable with `rig recover`). A live view (`view`, rig/live_view.py) is handed each item once it is
written and samples and drops on its own side: the writer thread never waits on it.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field

import numpy as np

from drivers.codecs import codec
from drivers.interface import EventPacket, EventSource, FrameSource, RSFrame
from drivers.session.header import SessionHeader
from drivers.session.writer import COMPRESSIONS, SessionWriter

__all__ = ["RecordingResult", "RecordingStatus", "StreamStats", "record"]

STALL_S = 2.0  # a stream silent this long is a gap in the session
# Falling behind: a live queue this full (a second of the worst-case rig) makes the next chunks
# cheaper, at most one step per DEGRADE_EVERY_S; below RECOVER_FILL for RECOVER_S they go one step back.
DEGRADE_FILL, DEGRADE_EVERY_S = 0.25, 1.0
RECOVER_FILL, RECOVER_S = 0.05, 3.0


@dataclass
class StreamStats:
    """What one stream delivered."""

    items: int = 0
    bytes: int = 0
    events: int = 0
    dropped: int = 0
    error: str | None = None
    gaps: list[dict] = field(default_factory=list)
    last_host_ns: int = 0
    queue_high_water: int = 0  # most items ever waiting in this stream's queue
    queue_capacity: int = 0


@dataclass
class RecordingResult:
    frames: StreamStats
    events: StreamStats
    truth_images: int
    wall_s: float
    stopped_by: str  # "end", "duration", "interrupt", "disk"
    error: str | None = None
    # Chunk compression over time: [{"compression", "from_s", "seconds", "chunks"}], one entry unless degraded.
    compression: list[dict] = field(default_factory=list)
    markers: list[dict] = field(default_factory=list)  # sync-box pulses: {"label", "host_time_ns", "rs_time_ns"}

    def to_dict(self) -> dict:
        return asdict(self)

    def summary(self) -> str:
        f, e = self.frames, self.events
        lines = [f"recorded {self.wall_s:.1f} s: {f.items} frames, {e.items} event packets "
                 f"({e.events / 1e6:.2f} M events, {e.bytes / 1e6:.1f} MB); "
                 f"drops: frames {f.dropped}, event packets {e.dropped}"]
        if len(self.compression) > 1:  # the details, period by period, are in the `recording` metadata
            first = self.compression[0]["compression"]
            spent: dict[str, list[float]] = {}
            for period in self.compression[1:]:
                if period["compression"] != first:
                    spent.setdefault(period["compression"], []).append(period["seconds"])
            lines.append(f"falling behind from {self.compression[1]['from_s']:.1f} s: chunks got " + ", ".join(
                f"{name} for {sum(times):.1f} s ({len(times)} time{'s' if len(times) > 1 else ''})"
                for name, times in spent.items()) + f" instead of {first}")
        for name, s in (("frames", f), ("events", e)):
            if s.error:
                lines.append(f"{name} stream failed: {s.error}")
            for gap in s.gaps:
                lines.append(f"{name} stream gap of {gap['seconds']:.1f} s")
        if self.error:
            lines.append(f"recording stopped: {self.error}")
        return "\n".join(lines)


@dataclass(frozen=True)
class RecordingStatus:
    """Where a recording stands, for a progress display; `str()` is a one-line status."""

    elapsed_s: float
    frames: int | None  # None: no frame stream
    events: int | None  # None: no event stream
    drops: tuple[int, ...]

    @property
    def events_per_s(self) -> float:
        return (self.events or 0) / max(self.elapsed_s, 1e-9)

    def postfix(self) -> str:
        """What a bar shows beside its count: the event rate and the drops."""
        parts = [] if self.events is None else [f"{self.events_per_s / 1e6:.2f} Mev/s"]
        return ", ".join([*parts, "drops " + "/".join(map(str, self.drops))])

    def __str__(self) -> str:
        parts = [f"{self.elapsed_s:6.1f} s", *([] if self.frames is None else [f"{self.frames} frames"])]
        return " | ".join([*parts, *self.postfix().split(", ")])


class _Stream:
    def __init__(self, name: str, items: Iterator, *, live: bool, capacity: int) -> None:
        self.name = name
        self.items = items
        self.live = live
        self.queue: queue.Queue = queue.Queue(maxsize=capacity)
        self.stats = StreamStats(queue_capacity=capacity)
        self.done = threading.Event()
        self.last_item = time.monotonic()

    def produce(self, stop: threading.Event) -> None:
        produced = 0
        try:
            for item in self.items:
                now = time.monotonic()
                # Between items only: a camera slow to deliver its first item is starting, not stalled.
                if produced and now - self.last_item > STALL_S:
                    self.stats.gaps.append({"seconds": now - self.last_item, "after_item": produced})
                self.last_item = now
                produced += 1
                if stop.is_set():
                    break
                if self.live:
                    try:
                        self.queue.put_nowait(item)
                    except queue.Full:
                        self.stats.dropped += 1
                    self.stats.queue_high_water = max(self.stats.queue_high_water, self.queue.qsize())
                else:
                    while not stop.is_set():
                        try:
                            self.queue.put(item, timeout=0.1)
                            self.stats.queue_high_water = max(self.stats.queue_high_water, self.queue.qsize())
                            break
                        except queue.Full:
                            continue
        except Exception as error:  # noqa: BLE001 - a failing camera ends its own stream, not the recording
            self.stats.error = f"{type(error).__name__}: {error}"
        finally:
            self.done.set()


class _Degrader:
    """Cheaper chunk compression while live queues fill, back again once they have emptied."""

    def __init__(self, writer: SessionWriter, start: float) -> None:
        self.writer = writer
        self.ladder = COMPRESSIONS[COMPRESSIONS.index(writer.current_compression):]
        self.level = 0
        self.changed = self.calm_since = start
        self.periods = [{"compression": self.ladder[0], "from_s": 0.0, "first_chunk": 0}]
        self.start = start

    def update(self, fill: float, now: float) -> None:
        if fill >= DEGRADE_FILL:
            self.calm_since = now
            if self.level + 1 < len(self.ladder) and now - self.changed >= DEGRADE_EVERY_S:
                self._set(self.level + 1, now)
        elif fill > RECOVER_FILL:
            self.calm_since = now
        elif self.level > 0 and now - self.calm_since >= RECOVER_S and now - self.changed >= RECOVER_S:
            self._set(self.level - 1, now)

    def _set(self, level: int, now: float) -> None:
        self.level, self.changed = level, now
        self.writer.set_compression(self.ladder[level])
        self.periods.append({"compression": self.ladder[level], "from_s": round(now - self.start, 3),
                             "first_chunk": sum(self.writer.chunks_by_compression().values())})

    def report(self, end: float) -> list[dict]:
        """The periods with their length and chunk count (chunks are counted when they are started)."""
        total = sum(self.writer.chunks_by_compression().values())
        out = []
        for k, period in enumerate(self.periods):
            until = self.periods[k + 1] if k + 1 < len(self.periods) else {"from_s": end - self.start,
                                                                           "first_chunk": total}
            out.append({"compression": period["compression"], "from_s": period["from_s"],
                        "seconds": round(until["from_s"] - period["from_s"], 3),
                        "chunks": until["first_chunk"] - period["first_chunk"]})
        return out


def record(writer: SessionWriter, frames: FrameSource | None, events: EventSource | None, *,
           duration_s: float | None = None, truth: Iterator[tuple[np.ndarray, int, int]] | None = None,
           stop: threading.Event | None = None, progress: Callable[[RecordingStatus], None] | None = None,
           markers: Callable[[str], int | tuple[int, int] | None] | None = None, frame_queue: int = 80,
           packet_queue: int = 2000, view: Callable[[object], None] | None = None) -> RecordingResult:
    """Record until the sources end, `duration_s` of wall time passes, or `stop` is set.

    Args:
        writer: the open session; it is finished (summary written, file closed) before returning.
        frames, events: opened sources (either may be None).
        truth: simulated sessions: (gs_image, rs_time_ns, log_time_ns) to store as ground truth.
        progress: called about twice a second with a `RecordingStatus` (`str()` of it is one line).
        markers: called with "start" once the cameras stream and "stop" before they are stopped
            (a sync box pulses both trigger inputs there); the host time it returns (time.time_ns,
            the clock of frames and packets), or (host time, the RS camera's stamp of the pulse), is
            stored in the session's /sync/markers topic.
        frame_queue, packet_queue: items each camera may have waiting before a live camera drops:
            4 s of the worst-case rig (2880x1860 Bayer8 at 20 fps: 430 MB; EVT3 at 50 Mev/s in 2 ms
            packets: 520 MB), to ride out a busy host while cheaper compression catches up.
        view: a live view (`rig.live_view.LiveView.offer`): the writer thread calls it with each item
            (RSFrame, EventPacket, truth tuple) just after writing it, so it must return at once (O(1),
            never waiting: sample and drop on its own side); the queues and drops above never see it.
    """
    stop = stop or threading.Event()
    streams = _streams(frames, events, truth, frame_queue, packet_queue)
    by_name = {s.name: s for s in streams}
    threads = [threading.Thread(target=s.produce, args=(stop,), name=f"rig-{s.name}", daemon=True) for s in streams]
    live = [s for s in streams if s.live]
    marks: list[dict] = []
    start = time.monotonic()
    degrader = _Degrader(writer, start)
    for t in threads:
        t.start()
    stopped_by, error = "end", None
    last_progress = 0.0
    truth_count = 0
    merge = _TimeOrderedMerge(streams) if streams and not live else None
    try:
        if markers:
            _mark(writer, markers, "start", marks)
        while True:
            wrote, truths = _write_ready(writer, streams, merge, view)
            truth_count += truths
            now = time.monotonic()
            elapsed = now - start
            if live:
                degrader.update(max(s.queue.qsize() / s.queue.maxsize for s in live), now)
            if duration_s is not None and elapsed >= duration_s and not stop.is_set():
                stopped_by = "duration"
                if markers:
                    _mark(writer, markers, "stop", marks)
                stop.set()
            if not wrote:
                if all(s.done.is_set() and s.queue.empty() for s in streams) and not (merge and merge.heads):
                    break
                time.sleep(0.002)
            if progress and elapsed - last_progress >= 0.5:
                last_progress = elapsed
                progress(_status(elapsed, by_name))
    except KeyboardInterrupt:
        stopped_by = "interrupt"
    except OSError as err:
        stopped_by, error = "disk", f"cannot write {writer.path}: {err.strerror or err}"
    finally:
        _wind_down(writer, stop, threads, streams, merge, keep_queued=stopped_by == "interrupt")
    result = RecordingResult(frames=by_name["frames"].stats if "frames" in by_name else StreamStats(),
                             events=by_name["events"].stats if "events" in by_name else StreamStats(),
                             truth_images=truth_count, wall_s=time.monotonic() - start, stopped_by=stopped_by,
                             error=error, markers=marks)
    _finish_file(writer, result, degrader)
    return result


def _write_ready(writer: SessionWriter, streams: list[_Stream], merge: _TimeOrderedMerge | None,
                 view: Callable[[object], None] | None = None) -> tuple[bool, int]:
    """Write what the cameras have ready, handing each written item to `view`; returns whether anything was
    written, and how many truth images."""
    if merge is not None:
        # Replayed and simulated sources: write in host-time order, as live cameras would arrive,
        # so frames and events share chunks and one damaged chunk costs a slice of time rather
        # than most of one stream.
        picked = merge.next_item()
        if picked is None:
            return False, 0
        truths = _write(writer, *picked)
        if view is not None:
            view(picked[1])
        return True, truths
    wrote, truths = False, 0
    for s in streams:
        try:
            item = s.queue.get_nowait()
        except queue.Empty:
            continue
        wrote = True
        truths += _write(writer, s, item)
        if view is not None:
            view(item)
    return wrote, truths


def _wind_down(writer: SessionWriter, stop: threading.Event, threads: list[threading.Thread], streams: list[_Stream],
               merge: _TimeOrderedMerge | None, *, keep_queued: bool) -> None:
    """Stop the camera threads; after Ctrl-C, also write what was already queued (it was recorded)."""
    stop.set()
    for t in threads:
        t.join(timeout=5)
    if keep_queued:
        for held in merge.drain() if merge is not None else ():
            _write(writer, *held)
        _drain(writer, streams)
    _note_silent_ends(streams, time.monotonic())


def _streams(frames, events, truth, frame_queue: int, packet_queue: int) -> list[_Stream]:
    streams = []
    if frames is not None:
        streams.append(_Stream("frames", frames.frames(), live=_is_live(frames), capacity=frame_queue))
    if events is not None:
        streams.append(_Stream("events", events.packets(), live=_is_live(events), capacity=packet_queue))
    if truth is not None:
        streams.append(_Stream("truth", truth, live=False, capacity=8))
    return streams


def _note_silent_ends(streams: list[_Stream], end: float) -> None:
    for s in streams:
        # A stream still running but silent at the end is a gap; one that ended is not.
        if end - s.last_item > STALL_S and s.name != "truth" and not s.done.is_set():
            s.stats.gaps.append({"seconds": end - s.last_item, "after_item": s.stats.items, "until_end": True})


def _finish_file(writer: SessionWriter, result: RecordingResult, degrader: _Degrader) -> None:
    """Summary, the `recording` record and the footer; a disk error here is reported, not raised."""
    try:
        writer.flush()  # the last chunk counts in the compression report
        result.compression = degrader.report(time.monotonic())
        SessionHeader(recording=result.to_dict()).write(writer)  # the header's last record: known only now
        writer.finish()
    except OSError as err:
        result.error = result.error or f"cannot finish {writer.path}: {err.strerror or err}"
        result.stopped_by = "disk"


class _TimeOrderedMerge:
    """Takes the earliest (host time) of the streams' next items, once every unfinished stream has one."""

    def __init__(self, streams: list[_Stream]) -> None:
        self.streams = streams
        self.heads: dict[str, tuple[_Stream, object]] = {}

    def next_item(self) -> tuple[_Stream, object] | None:
        for s in self.streams:
            if s.name not in self.heads:
                try:
                    self.heads[s.name] = (s, s.queue.get_nowait())
                except queue.Empty:
                    pass
        # A stream that is done sets `done` only after its last put, so done + empty means no more items.
        if not self.heads or any(s.name not in self.heads and not (s.done.is_set() and s.queue.empty())
                                 for s in self.streams):
            return None
        name = min(self.heads, key=lambda n: _host_ns(self.heads[n][1]))
        return self.heads.pop(name)

    def drain(self) -> list[tuple[_Stream, object]]:
        held = list(self.heads.values())
        self.heads.clear()
        return held


def _host_ns(item: object) -> int:
    # The log time the writer gives each item: frames without a host time fall back to exposure start.
    if isinstance(item, RSFrame):
        return item.host_time_ns or item.exposure_start_ns
    return item.host_time_ns if isinstance(item, EventPacket) else item[2]  # truth: (image, rs_ns, host_ns)


def _is_live(source: object) -> bool:
    return bool(getattr(getattr(source, "info", None), "live", False))


def _mark(writer: SessionWriter, markers: Callable[[str], int | tuple[int, int] | None], label: str,
          marks: list[dict]) -> None:
    stamped = markers(label)
    if stamped is None:
        return
    host_time_ns, rs_time_ns = stamped if isinstance(stamped, tuple) else (stamped, 0)
    writer.write_marker(label, host_time_ns, rs_time_ns)
    marks.append({"label": label, "host_time_ns": host_time_ns, "rs_time_ns": rs_time_ns})


def _write(writer: SessionWriter, stream: _Stream, item: object) -> int:
    if isinstance(item, RSFrame):
        writer.write_frame(item)
        stream.stats.bytes += item.image.nbytes
        stream.stats.last_host_ns = item.host_time_ns
    elif isinstance(item, EventPacket):
        writer.write_packet(item)
        stream.stats.bytes += len(item.data)
        stream.stats.events += codec(item.encoding).count(item.data)  # each packet by its own encoding
        stream.stats.last_host_ns = item.host_time_ns
    else:
        image, rs_time_ns, log_time_ns = item
        writer.write_truth_image(image, rs_time_ns, log_time_ns)
        stream.stats.items += 1
        return 1
    stream.stats.items += 1
    return 0


def _drain(writer: SessionWriter, streams: list[_Stream]) -> None:
    """After Ctrl-C: write what the cameras already delivered, so nothing captured is lost."""
    for s in streams:
        while True:
            try:
                _write(writer, s, s.queue.get_nowait())
            except queue.Empty:
                break


def _status(elapsed: float, streams: dict[str, _Stream]) -> RecordingStatus:
    f, e = streams.get("frames"), streams.get("events")
    return RecordingStatus(elapsed_s=elapsed, frames=f.stats.items if f else None,
                           events=e.stats.events if e else None,
                           drops=tuple(s.stats.dropped for s in (f, e) if s))
