"""A live view of a recording in rerun (`rig record/simulate --view`) that never slows the recording.

Threads and queues: the recorder's writer thread offers each item after writing it (`LiveView.offer`)
and each progress status (`LiveView.status`); both return at once. The samples are picked on the
offering side, on the wall clock (what bounds the view's work, also for a simulated rig recorded faster
than real time): at most `frame_hz` RS frames and `event_hz` event windows a second; the rest is never
looked at. A sample is a reference (frames are the recorder's own arrays, packets immutable bytes:
nothing is copied) put on a queue of QUEUE_SIZE per kind without waiting; when the view thread is
behind, the queue is full and the new sample is dropped and counted in `LiveView.dropped`. The view
drops; the recording's queues, counts and timing never see it.

One view thread decodes, downscales and logs. An event window is the consecutive packets covering
`window_us` plus RESYNC_US of host time (at most MAX_WINDOW_PACKETS, MAX_WINDOW_BYTES). The packets
between windows are never decoded, so each window gets a fresh `StreamDecoder`, which resyncs as at a
stream's start. EVT 3.0 is stateful: it skips all words before the first TIME_HIGH (the time base, sent
at least every 4096 us of a busy stream), X words before the first ADDR_Y (the row) and vectors before
a VECT_BASE_X; hence the margin in front of each window. Skipping to the time base is a cheap scan;
decoding stops after `window_us` or MAX_WINDOW_EVENTS (what bounds the view's CPU at high rates: 100k
events already fill a 640-pixel image). A fresh decoder knows event times only modulo the 24-bit wrap
(16.8 s), so the view puts everything on `host_time`, mapping window time to host time at the last
packet it decoded.
"""

from __future__ import annotations

import queue
import threading
import time
from typing import TYPE_CHECKING

import numpy as np

from drivers.errors import RigError
from drivers.events import event_image
from drivers.interface import EventPacket, RSFrame
from rig.viewer_target import ViewerTarget, viewer_target

if TYPE_CHECKING:
    from rig.recorder import RecordingStatus

__all__ = ["SPAWN", "LiveView", "live_blueprint", "live_view_target"]

SPAWN = "spawn"  # `--view` without a target: start a viewer here
FRAME_HZ = EVENT_HZ = 5.0
WINDOW_US = 10_000  # events accumulated per event image
RESYNC_US = 4_096 + 2_000  # one TIME_HIGH period, plus a packet, in front of each window
MAX_WIDTH = 640  # images are downscaled to at most this width
QUEUE_SIZE = 2  # samples of each kind waiting for the view thread
MAX_WINDOW_PACKETS, MAX_WINDOW_BYTES = 64, 8 << 20  # a window stops here (packets without host time, bursts)
MAX_WINDOW_EVENTS = 100_000  # decoding a window stops here (2 ms at 50 Mev/s)
JOIN_S = 10.0  # at the end, how long the view thread may take to show what it holds


def live_view_target(text: str) -> ViewerTarget:
    """`--view` (SPAWN), `--view FILE.rrd` or `--view HOST:PORT | rerun+http://...`, checked now.

    Raises:
        RigError: in one line, as `rig.viewer_target.viewer_target`, naming --view's forms.
    """
    options = {"rrd_option": "--view FILE.rrd", "connect_option": "--view HOST:PORT"}
    if text == SPAWN:
        return viewer_target(**options)
    if text.lower().endswith(".rrd"):
        return viewer_target(rrd=text, **options)
    return viewer_target(connect=text, **options)


def live_blueprint():
    """RS frames | event image above; event rate, drops and trigger edges below, on `host_time`."""
    import rerun.blueprint as rrb

    images = rrb.Horizontal(rrb.Spatial2DView(origin="rs", name=f"RS (at most {FRAME_HZ:g} per s)"),
                            rrb.Spatial2DView(origin="events", contents="events/frame",
                                              name="events (ON red, OFF blue)"))
    plots = rrb.Horizontal(rrb.TimeSeriesView(origin="events/rate", name="event rate (Mev/s)"),
                           rrb.TimeSeriesView(origin="drops", name="drops (per camera; live_view: skipped samples)"),
                           rrb.TimeSeriesView(origin="triggers", name="trigger edges"))
    return rrb.Blueprint(rrb.Vertical(images, plots, row_shares=[3, 1]),
                         rrb.TimePanel(timeline="host_time", state="collapsed"),
                         rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"))


def frame_preview(frame: RSFrame, max_width: int = MAX_WIDTH) -> np.ndarray:
    """The frame at most `max_width` wide, uint8, by striding (no filtering: it is a preview)."""
    step = -(-frame.width // max_width)
    if frame.pixel_format.startswith("bayer") and step > 1 and step % 2:
        step += 1  # an even step keeps one colour of the mosaic: a clean mono picture, not a checkerboard
    small = frame.image[::step, ::step]
    if small.dtype != np.uint8:
        return (small >> max(frame.bit_depth - 8, 0)).astype(np.uint8)
    return np.ascontiguousarray(small)


def event_preview(cd: np.ndarray, width: int, height: int, max_width: int = MAX_WIDTH) -> np.ndarray:
    """`drivers.events.event_image` of `cd` (ON red, OFF blue) at most `max_width` wide, pixels binned."""
    return event_image(cd, width, height, step=-(-width // max_width))


class LiveView:
    """Shows samples of a recording in rerun on its own thread; `offer` and `status` never wait.

    Use: `view.start()` (connects, before the recording), `record(..., view=view.offer)` with a
    progress callback that also calls `view.status`, then `view.close(final_status)`.
    `dropped` counts the samples the view skipped while busy, by kind ("frames", "events", "status").
    """

    def __init__(self, target: ViewerTarget, *, name: str = "live", frame_hz: float = FRAME_HZ,
                 event_hz: float = EVENT_HZ, window_us: int = WINDOW_US, max_width: int = MAX_WIDTH) -> None:
        self.target = target
        self.name = name
        self.window_us = window_us
        self.max_width = max_width
        self.dropped = {"frames": 0, "events": 0, "status": 0}
        self.shown = {"frames": 0, "events": 0, "status": 0}
        self.error: str | None = None
        self.thread_cpu_s = 0.0  # CPU time of the view thread (decoding, downscaling; rerun's own threads aside)
        self._frame_period_ns = round(1e9 / frame_hz)
        self._window_period_ns = round(1e9 / event_hz)
        self._collect_ns = (window_us + RESYNC_US) * 1000
        self._queues = {kind: queue.Queue(maxsize=QUEUE_SIZE) for kind in self.dropped}
        self._wake = threading.Event()
        self._closing = threading.Event()
        self._thread = threading.Thread(target=self._run, name="rig-live-view", daemon=True)
        # The offering thread's own state: when the next samples are due (wall clock), the window being collected.
        self._next_frame_ns = self._next_window_ns = 0
        self._window: list[EventPacket] = []
        self._window_start_ns = self._window_bytes = 0
        self._last_host_ns = 0
        self._rec = None

    # --- the offering side: O(1), never waits --------------------------------------------------------

    def offer(self, item: object) -> None:
        """An item the recorder has written: an RSFrame or an EventPacket (anything else is ignored)."""
        if self.error is not None:
            return
        if isinstance(item, EventPacket):
            self._offer_packet(item)
        elif isinstance(item, RSFrame):
            self._offer_frame(item)

    def status(self, status: RecordingStatus) -> None:
        """A progress status of the recorder: its drops per camera become time series."""
        if self.error is None and self._last_host_ns:  # on the items' host clock: after the first item
            self._put("status", (status, self._last_host_ns, sum(self.dropped.values())))

    def _offer_frame(self, frame: RSFrame) -> None:
        self._last_host_ns = frame.host_time_ns
        now = time.monotonic_ns()
        if now < self._next_frame_ns:
            return
        self._next_frame_ns = now + self._frame_period_ns
        self._put("frames", (frame,))

    def _offer_packet(self, packet: EventPacket) -> None:
        self._last_host_ns = packet.host_time_ns
        if not self._window:
            now = time.monotonic_ns()
            if now < self._next_window_ns:
                return
            self._next_window_ns = now + self._window_period_ns
            self._window_start_ns, self._window_bytes = packet.host_time_ns, 0
        self._window.append(packet)
        self._window_bytes += len(packet.data)
        if (packet.host_time_ns - self._window_start_ns >= self._collect_ns or len(self._window) >= MAX_WINDOW_PACKETS
                or self._window_bytes >= MAX_WINDOW_BYTES):
            self._send_window()

    def _send_window(self) -> None:
        packets, self._window = tuple(self._window), []
        self._put("events", (packets,))

    def _put(self, kind: str, sample: tuple) -> None:
        try:
            self._queues[kind].put_nowait(sample)
        except queue.Full:
            self.dropped[kind] += 1
            return
        self._wake.set()

    # --- lifetime -------------------------------------------------------------------------------------

    def start(self) -> LiveView:
        """Connect to the target (a viewer spawned here starts now) and start the view thread."""
        import rerun as rr

        _warm_decoders()  # compiled now, not on the view thread while the recording runs
        rr.Image(np.zeros((1, 1), np.uint8))  # and rerun's lazy imports
        rr.Scalars([0.0])
        self._rec = rr.RecordingStream("hybrid_rig", recording_id=f"{self.name} (live)")
        self.target.attach(self._rec, live_blueprint())
        self._thread.start()
        return self

    def close(self, final_status: RecordingStatus | None = None) -> None:
        """Show what is queued (and `final_status`), then flush; a lost viewer is `error`, not raised."""
        if self._window:
            self._send_window()
        if final_status is not None:
            self._put_final(final_status)
        self._closing.set()
        self._wake.set()
        if self._thread.is_alive():
            self._thread.join(timeout=JOIN_S)
        if self._thread.is_alive():
            self.error = self.error or f"the live view was still busy {JOIN_S:.0f} s after the recording ended"
        if self._rec is None:
            return
        try:
            self.target.finish(self._rec)
        except RigError as error:
            self.error = self.error or str(error)

    def _put_final(self, final_status: RecordingStatus) -> None:
        """The last status is what the drops end at: make room for it rather than skip it."""
        statuses = self._queues["status"]
        try:
            statuses.get_nowait()
            self.dropped["status"] += 1
        except queue.Empty:
            pass
        self.status(final_status)

    def summary(self) -> str:
        """One line: what the view showed and skipped, and its error if any."""
        line = (f"live view {self.target.describe()}: {self.shown['frames']} frames and {self.shown['events']} "
                f"event images shown, {sum(self.dropped.values())} samples skipped while it was busy "
                "(the recording never waits on it)")
        return line if self.error is None else f"{line}; {self.error}"

    # --- the view thread ------------------------------------------------------------------------------

    def _run(self) -> None:
        while True:
            self._wake.clear()  # before looking: a sample put after this sets it again
            showed = False
            for kind, samples in self._queues.items():
                try:
                    sample = samples.get_nowait()
                except queue.Empty:
                    continue
                showed = True
                self._show(kind, sample)
            if not showed:
                if self._closing.is_set():
                    self.thread_cpu_s = time.thread_time()
                    return
                self._wake.wait(0.1)

    def _show(self, kind: str, sample: tuple) -> None:
        if self.error is not None:
            return
        try:
            {"frames": self._show_frame, "events": self._show_window, "status": self._show_status}[kind](*sample)
            self.shown[kind] += 1
        except Exception as error:  # noqa: BLE001 - a failing view stops showing; the recording goes on
            self.error = f"the live view stopped: {type(error).__name__}: {error}"

    def _show_frame(self, frame: RSFrame) -> None:
        import rerun as rr

        self._at(frame.host_time_ns)
        self._rec.set_time("rs_time", timestamp=np.datetime64(int(frame.exposure_start_ns), "ns"))
        self._log("rs/image", rr.Image(frame_preview(frame, self.max_width)))

    def _show_window(self, packets: tuple[EventPacket, ...]) -> None:
        import rerun as rr

        cd, triggers, last = _decode_window(packets, self.window_us)
        host_end_ns = last.host_time_ns
        t_start, t_end = _time_range(cd, triggers)
        if t_end - t_start > self.window_us:
            cd, t_start = cd[cd["t"] > t_end - self.window_us], t_end - self.window_us
        self._at(host_end_ns)
        self._log("events/frame", rr.Image(event_preview(cd, last.width, last.height, self.max_width)))
        span_us = t_end - t_start
        self._log("events/rate", rr.Scalars([len(cd) / span_us if span_us > 0 else 0.0]))  # events/us = Mev/s
        for edge in triggers:
            self._at(host_end_ns - (t_end - int(edge["t"])) * 1000)
            self._log(f"triggers/channel_{int(edge['id'])}", rr.Scalars([float(edge["p"])]))

    def _show_status(self, status: RecordingStatus, host_ns: int, view_dropped: int) -> None:
        import rerun as rr

        self._at(host_ns)
        cameras = [name for name, count in (("frames", status.frames), ("events", status.events)) if count is not None]
        for name, drops in zip(cameras, status.drops, strict=False):
            self._log(f"drops/{name}", rr.Scalars([float(drops)]))
        self._log("drops/live_view", rr.Scalars([float(view_dropped)]))

    def _at(self, host_ns: int) -> None:
        self._rec.reset_time()
        self._rec.set_time("host_time", timestamp=np.datetime64(int(host_ns), "ns"))

    def _log(self, entity: str, archetype) -> None:
        self._rec.log(entity, archetype)


def _decode_window(packets: tuple[EventPacket, ...], window_us: int,
                   max_events: int = MAX_WINDOW_EVENTS) -> tuple[np.ndarray, np.ndarray, EventPacket]:
    """CD events and triggers of consecutive packets by a fresh decoder (it resyncs at the first time base),
    packet by packet until they span `window_us` or reach `max_events`; and the last packet decoded."""
    from drivers.stream_decoder import StreamDecoder

    first = packets[0]
    decoder = StreamDecoder(first.encoding.upper(), first.width, first.height)
    cds, triggers, events, t_first = [], [], 0, None
    for packet in packets:
        cd, tr = decoder.decode(packet.data)
        cds.append(cd)
        triggers.append(tr)
        events += len(cd)
        if len(cd):
            t_first = int(cd["t"][0]) if t_first is None else t_first
            if events >= max_events or int(cd["t"][-1]) - t_first >= window_us:
                break
    return np.concatenate(cds), np.concatenate(triggers), packet


def _time_range(cd: np.ndarray, triggers: np.ndarray) -> tuple[int, int]:
    """First and last event time (us) of a window, triggers included; (0, 0) for none."""
    ends = [(int(a["t"].min()), int(a["t"].max())) for a in (cd, triggers) if len(a)]
    return (min(e[0] for e in ends), max(e[1] for e in ends)) if ends else (0, 0)


def _warm_decoders() -> None:
    """Load the numba decoders of every encoding (a compile holds the GIL the writer thread needs)."""
    from drivers.codecs import CODECS

    for entry in CODECS.values():
        entry.decoder(1, 1).decode(bytes(8))
