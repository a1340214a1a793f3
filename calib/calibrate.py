"""Calibrate a rig from a recorded session: time sync, line time, homography, and the file they go in.

`calibrate_rig` is the one call that does it all (`rig calibrate` and `rig demo` both use it): it
runs each step in the order the others need, calibrates whatever the session allows, and says
where each part came from. Each step reads what it needs from the session, returns its result with
residuals, and can save a plot a person judges at a glance. `update_calibration` merges results
into the calibration file, keeping what is already there for the other parts.
"""

from __future__ import annotations

import dataclasses
import itertools
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from calib.calibration import Calibration, load, save
from calib.errors import CalibrationError
from calib.homography import BoardSpec, HomographyResult, blink_views, detect_board, fit_homography
from calib.light_steps import split_bursts, sync_from_light_steps
from calib.line_time import LineTimeResult, band_edges_rs_us, line_time_from_led
from calib.markers import Marker, marker_report, match_markers, sync_from_markers
from calib.quality import BoardView, CalibrationQuality, HomographyTrust, assess_quality, square_px, trust_homography
from calib.time_sync import (
    SyncMethod,
    SyncResult,
    refine_sync_per_pixel,
    sync_from_bands,
    sync_from_content,
    sync_from_host_clock,
    sync_from_triggers,
)
from drivers.interface import RSFrame

__all__ = ["PARTS", "RigCalibration", "SessionData", "calibrate_homography", "calibrate_line_time", "calibrate_rig",
           "calibrate_sync", "existing_calibration", "fold_row0_offset", "line_time_from_readout", "load_session_data",
           "read_session_data", "split_bursts", "update_calibration"]

@dataclass
class SessionData:
    path: Path
    frames: list[RSFrame]
    cd: np.ndarray
    triggers: np.ndarray
    event_size: tuple[int, int]
    # Per event packet with events: host receive time and its last event's time (event clock), in us.
    packet_host_us: np.ndarray = field(default_factory=lambda: np.zeros(0))
    packet_end_us: np.ndarray = field(default_factory=lambda: np.zeros(0))
    # Sync-box pulses, their trigger edges matched (their edges are not in `triggers`).
    markers: list[Marker] = field(default_factory=list)
    # What the session is known to have lost (it was salvaged by `rig recover`); None when complete.
    losses: str | None = None

    @property
    def rs_size(self) -> tuple[int, int]:
        return (self.frames[0].width, self.frames[0].height)


def load_session_data(path: str | os.PathLike, *, progress=None) -> SessionData:
    """All frames and all decoded events of a (calibration-length) session.

    `progress(done, total)`, if given, is called as the event packets are decoded (the slow part).
    """
    from drivers.session.reader import SessionReader

    with SessionReader(path) as session:
        return read_session_data(session, progress=progress)


# A session's ends, for re-syncing a recording before it is corrected (calib/session_sync.py).
HEAD_FRAMES = 40
HEAD_EVENTS_AFTER_S = 0.2  # events arriving this long after the last head frame still belong to it
TAIL_EVENTS_BEFORE_S = 0.5  # and events this long before the first tail frame may carry its trigger edges
HEAD_MAX_PACKETS = 4000  # an imported capture has no host clock to stop at: this many packets
HEAD_TRIGGER_EDGES = 60  # rising edges enough for a trigger sync


def read_session_data(session, *, progress=None, head_frames: int | None = None, tail_frames: int = 0,
                      keep_cd: bool = True) -> SessionData:
    """The one loader of a session's sync data (calibration and correction both read through it).

    The whole session, or with `head_frames` only its first frames and the events of the same seconds
    (see the HEAD_ constants), and with `tail_frames` also its last frames and the events from a little
    before them to the end: a drift measured across the whole recording. Only a seekable session
    (drivers/session/stream.py) with a host clock reads its tail; only without `keep_cd`: the CD events
    a content sync needs are the head's. Sync-box pulses are matched to their trigger edges either way,
    so that `rig calibrate` and `rig correct` see the same edges. `keep_cd=False` keeps only the triggers
    and each packet's timing, for a trigger or host-clock sync.
    """
    from drivers.session import messages
    from drivers.session.header import SessionHeader
    from drivers.session.stream import SessionStream

    stream = SessionStream(session)
    frames = list(stream.frames(0) if head_frames is None else itertools.islice(stream.frames(0), head_frames))
    if not frames:
        raise CalibrationError(f"{session.path}: the session has no RS frames")
    # An imported capture's "host" times are sensor times (rig import says so in its metadata): no common clock.
    host_clock = SessionHeader.read(session).host_clock
    events = _EventsRead(keep_cd, timed=head_frames is None or host_clock)
    host_end = max(f.host_time_ns for f in frames) + int(HEAD_EVENTS_AFTER_S * 1e9)
    total = session.topic_counts().get(messages.EVENTS_TOPIC, 0)
    for k, d in enumerate(stream.packets_from(-np.inf, cd=keep_cd), 1):
        events.add(d, in_span=head_frames is None or (host_clock and 0 < d.packet.host_time_ns <= host_end))
        if progress is not None and (k % 20 == 0 or k == total):
            progress(k, total)
        if head_frames is not None and (k >= HEAD_MAX_PACKETS or events.rising >= HEAD_TRIGGER_EDGES
                                        or (host_clock and d.packet.host_time_ns > host_end)):
            break
    count = stream.frame_count()
    if tail_frames and head_frames is not None and not keep_cd and host_clock and stream.seekable \
            and count > head_frames + tail_frames:
        tail = list(stream.frames(count - tail_frames))
        tail_start = min(f.host_time_ns for f in tail) - int(TAIL_EVENTS_BEFORE_S * 1e9)
        for d in stream.packets_from_log_time(tail_start, cd=False):
            events.add(d, in_span=d.packet.host_time_ns >= tail_start)
        frames += tail
    if events.size is None:
        raise CalibrationError(f"{session.path}: the session has no events")
    cd, triggers, packet_host_us, packet_end_us = events.arrays()
    # The sync box pulses the same Trigger In as ExposureActive would: its edges are not frames.
    markers, edges = match_markers(session.sync_marker_records(), triggers, packet_host_us, packet_end_us)
    return SessionData(Path(session.path), frames, cd, edges, events.size, packet_host_us=packet_host_us,
                       packet_end_us=packet_end_us, markers=markers, losses=session.losses())


class _EventsRead:
    """What `read_session_data` keeps of the decoded packets: triggers always; CD events and each packet's
    (host time, end time) for the packets inside the span read (with `timed`: the session has those times)."""

    def __init__(self, keep_cd: bool, *, timed: bool) -> None:
        self.keep_cd, self.timed = keep_cd, timed
        self.cd, self.triggers, self.host, self.end = [], [], [], []
        self.size: tuple[int, int] | None = None
        self.rising = 0

    def add(self, d, *, in_span: bool) -> None:
        self.size = self.size or (d.packet.width, d.packet.height)
        if len(d.triggers):
            self.triggers.append(d.triggers)
            self.rising += int((d.triggers["p"] == 1).sum())
        # Without CD kept, a packet's end is the stream's time after it (its last time word, not its last event).
        has_events = len(d.cd) > 0 if self.keep_cd else len(d.packet.data) > 0 and d.stream_time_us >= 0
        if not (has_events and in_span and self.timed):
            return
        if self.keep_cd:
            self.cd.append(d.cd)
        if d.packet.host_time_ns > 0:
            self.host.append(d.packet.host_time_ns / 1e3)
            self.end.append(float(d.cd["t"].max()) if self.keep_cd else float(d.stream_time_us))

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(CD sorted by time, triggers, packet host times, packet end times)."""
        from drivers.events import EVENT_DTYPE, TRIGGER_DTYPE

        cd = np.concatenate(self.cd) if self.cd else np.zeros(0, EVENT_DTYPE)
        triggers = np.concatenate(self.triggers) if self.triggers else np.zeros(0, TRIGGER_DTYPE)
        return cd[np.argsort(cd["t"], kind="stable")], triggers, np.array(self.host), np.array(self.end)


def calibrate_sync(data: SessionData, *, channel: int | None = None,
                   homography_event_to_rs: np.ndarray | None = None) -> SyncResult:
    """From trigger edges when there are any, else from content.

    Without triggers: the host clock both streams arrived on (a few ms), frame change against event
    activity per row band around it, then the light steps of a calibration session (LED bands
    against event bursts, about a line time) or, with a homography from this rig's calibration, a
    pixel-by-pixel refinement (`refine_sync_per_pixel`, a few ms at worst).
    """
    starts = np.array([f.exposure_start_ns for f in data.frames])
    ids = np.array([f.frame_id for f in data.frames])
    if len(data.triggers) >= 6:
        return sync_from_triggers(starts, ids, data.triggers, channel=channel)
    # Sync-box pulses both cameras stamped: exact clock pairs, microseconds (with two, the drift too).
    markers = sync_from_markers(data.markers)
    if markers is not None:
        return markers
    host = sync_from_host_clock(data.frames, data.packet_host_us, data.packet_end_us)
    # The host clock both streams were received on gives the offset to a few milliseconds (USB and
    # driver latency): the content searches go around it, not across seconds of periodic blinking.
    coarse = sync_from_content(data.frames, data.cd["t"], data.cd["y"], event_height=data.event_size[1],
                               **({"center_us": host.offset_us, "search_us": 100_000.0} if host else {}))
    # A calibration session's blinking board and LED leave row bands in the frames and bursts in the
    # events: the most precise sync without a trigger wire (about a line time).
    # An LED's bands repeat every LED period, so the search stays within half a period of the host-clock
    # estimate (which needs the two cameras' latencies to differ by less: 2.5 ms at 200 Hz).
    band_times, band_polarity = band_edges_rs_us(data.frames)
    led_times, led_polarity = split_bursts(data.cd)["led"]
    if host is not None and len(band_times) >= 6 and len(led_times) >= 6:
        rising = np.sort(led_times[led_polarity == 1])
        period = float(np.median(np.diff(rising))) if len(rising) > 1 else 0.0
        try:
            # Never wider than the host clock's own error: a scene's chance flashes must not pull it further.
            bands = sync_from_bands(band_times, band_polarity, led_times, led_polarity, host,
                                    search_us=min(0.45 * period, 5000.0))
        except CalibrationError:
            bands = None
        if bands is not None and bands.pairs >= 6:
            return bands
    if homography_event_to_rs is None or len(data.frames) < 8:
        return coarse
    return refine_sync_per_pixel(data.frames, data.cd, homography_event_to_rs, data.event_size, coarse)


def fold_row0_offset(sync: SyncResult, line: LineTimeResult) -> tuple[SyncResult, LineTimeResult]:
    """Without triggers, the LED fit's row-0 offset is the rest of the sync error: move it into the clock.

    With a trigger wire the sync marks true exposure starts and the row-0 offset is the camera's own
    error; without one the two cannot be told apart, and what correction needs is events aligned with
    the frames as reported, so the whole offset goes into the clock model.
    """
    if sync.method == SyncMethod.TRIGGERS:
        return sync, line
    # The fit says the events land phi later than the bands they made (tau = start + E/2 + phi + L * row):
    # map them phi earlier, and the fitted points with them.
    phi = line.row0_offset_us
    return (dataclasses.replace(sync, offset_us=sync.offset_us - phi, row0_folded=True),
            dataclasses.replace(line, row0_offset_us=0.0, times_us=[t - phi for t in line.times_us]))


def calibrate_line_time(data: SessionData, sync: SyncResult) -> LineTimeResult:
    times, polarity = split_bursts(data.cd)["led"]
    if len(times) < 4:
        raise CalibrationError(f"{data.path}: no blinking LED found in the events (needs a few hundred Hz)")
    frames = data.frames
    lo, hi = times.min(), times.max()
    mapped = sync.scale * np.array([lo, hi]) + sync.offset_us
    frames = [f for f in frames if mapped[0] <= f.exposure_start_ns / 1e3 <= mapped[1]]
    return line_time_from_led(frames, sync.scale * times + sync.offset_us, polarity)


def calibrate_homography(data: SessionData, sync: SyncResult, *, board: BoardSpec | None = None,
                         method: str = "ransac") -> tuple[HomographyResult, list[BoardView]]:
    """Board corners in RS frames and event blink views at the same time, pooled into one homography."""
    spec = board or BoardSpec()
    w, h = data.event_size
    bursts = split_bursts(data.cd)
    edges, spans = bursts["board"], bursts["board_spans"]
    views = blink_views(data.cd, w, h, edges=edges, spans=spans)
    if not views:
        raise CalibrationError(f"{data.path}: no board blinks found in the events")
    starts = np.array([f.exposure_start_ns / 1e3 for f in data.frames])
    period = float(np.median(np.diff(starts))) if len(starts) > 1 else 0.0
    pairs, used = [], []
    for t_on, image in views:
        ids_e, corners_e, _ = detect_board(image, spec)
        if len(ids_e) < 4:
            continue
        t_rs = sync.scale * t_on + sync.offset_us
        # A frame exposed entirely after the board lit up (all of it: a monitor refreshes top to bottom,
        # the burst's span), within the same blink (before the next falling burst's span begins).
        readout = (data.frames[0].height - 1) * data.frames[0].line_time_ns / 1e3 + data.frames[0].exposure_ns / 1e3
        lit_from, lit_until = _board_lit_us(edges, spans, t_on)
        candidates = np.flatnonzero((starts > max(t_rs + 0.1 * period, sync.scale * lit_from + sync.offset_us))
                                    & (starts + readout < sync.scale * lit_until + sync.offset_us))
        # Every frame of this blink sees the same still board: average their corners (less noise).
        found: dict[int, list] = {}
        for k in candidates:
            ids_r, corners_r, _ = detect_board(data.frames[k].image, spec, mirrored=False)
            for i, c in zip(ids_r.tolist(), corners_r, strict=True):
                found.setdefault(i, []).append(c)
        ids_r = np.array(sorted(found), np.int32)
        corners_r = np.array([np.mean(found[i], axis=0) for i in ids_r]).reshape(-1, 2)
        common, ie, ir = np.intersect1d(ids_e, ids_r, return_indices=True)
        if len(common) >= 4:
            pairs.append((corners_e[ie], corners_r[ir]))
            used.append(BoardView(float(t_on), [int(data.frames[k].frame_id) for k in candidates], common,
                                  corners_e[ie], corners_r[ir]))
    return fit_homography(pairs, method=method), used


def _board_lit_us(edges: tuple[np.ndarray, np.ndarray], spans: tuple[np.ndarray, np.ndarray],
                  t_on: float) -> tuple[float, float]:
    """When the whole board is lit in the blink whose rising burst is at t_on (event clock, us).

    From the end of that burst's span until the next falling burst's span begins. Blinks by hand or
    by a slideshow are not regular, so each blink's own end counts; after the last falling burst,
    the median of the other blinks' lit times.
    """
    times, polarity = edges
    starts, ends = spans
    rising = np.flatnonzero(polarity == 1)
    k = int(rising[np.argmin(np.abs(times[rising] - t_on))])  # the rising burst at t_on
    later = np.flatnonzero((polarity == 0) & (times > t_on))
    if len(later):
        return float(ends[k]), float(starts[later[0]])
    # After the last falling burst: as long as the other blinks stayed lit (to their falling spans' starts).
    lit = [starts[f[0]] - times[r] for r in rising if len(f := np.flatnonzero((polarity == 0) & (times > times[r])))]
    return float(ends[k]), float(t_on + (np.median(lit) if lit else 100_000.0))


PARTS = ("sync", "line_time", "homography")


@dataclass
class RigCalibration:
    """What `calibrate_rig` found: each part (None where the session did not allow it), where it came from."""

    sync: SyncResult | None = None
    line: LineTimeResult | None = None
    homography: HomographyResult | None = None
    board_views: list[BoardView] = field(default_factory=list)  # the views the homography used
    sources: dict[str, str] = field(default_factory=dict)  # part -> where it came from, for the summary
    warnings: list[str] = field(default_factory=list)
    quality: CalibrationQuality | None = None  # coverage, residuals per pose, the verdict (calib.quality)
    trust: HomographyTrust | None = None  # what the board views support; why the homography was refused

    def save(self, out: str | os.PathLike, data: SessionData) -> Calibration:
        calibration = update_calibration(out, data, sync=self.sync, line=self.line, homography=self.homography)
        if self.sources or self.quality is not None:
            if self.sources:
                calibration.extra["sources"] = {**calibration.extra.get("sources", {}), **self.sources}
            if self.quality is not None:
                calibration.extra["quality"] = self.quality.to_dict()
            save(calibration, out)
        return calibration


def line_time_from_readout(data: SessionData) -> LineTimeResult | None:
    """The line time the session's readout records carry (as the camera reported it or as imported)."""
    reported = [f.line_time_ns / 1e3 for f in data.frames if f.line_time_ns > 0]
    if not reported:
        return None
    line = float(np.median(reported))
    return LineTimeResult(line_time_us=line, row0_offset_us=0.0, edges_used=0, residual_rms_rows=0.0,
                          reported_line_time_us=line)


def calibrate_rig(data: SessionData, *, parts: tuple[str, ...] = PARTS, board: BoardSpec | None = None,
                  method: str = "ransac", channel: int | None = None,
                  known_homography: np.ndarray | None = None, progress=None) -> RigCalibration:
    """Everything `rig calibrate all` does, in the order the steps need each other.

    1. Sync from trigger edges, else a coarse sync from content (host clock, LED bands: ms to 0.2 ms).
    2. Homography from the board views (a coarse sync is enough to pair them with frames); without
       LED bands, it refines the content sync pixel by pixel.
    3. Without triggers: offset and drift from every light step (board blinks, LED edges), and with
       an LED the line time in the same fit (`calib.light_steps`); else the LED fit's row-0 offset
       goes into the clock.
    4. With triggers: the line time from the LED; without an LED, the readout records' (with a warning).
    A part the session does not allow is left out with a warning (the rest is still calibrated);
    only a session that allows no sync at all raises. `progress(done, 4)`, if given, is called as
    each of the four steps starts and when all are done.
    """
    step = progress or (lambda done, total: None)
    result = RigCalibration()
    step(0, 4)
    sync = calibrate_sync(data, channel=channel, homography_event_to_rs=known_homography)
    step(1, 4)
    homography_matrix = known_homography
    tried = "homography" in parts or (sync.method != SyncMethod.TRIGGERS and known_homography is None)
    if tried:
        fitted = _homography_step(data, sync, board, method, result)
        homography_matrix = fitted if fitted is not None else known_homography
    if sync.method == SyncMethod.CONTENT and homography_matrix is not None:
        sync = calibrate_sync(data, homography_event_to_rs=homography_matrix)
    step(2, 4)
    led_times, _ = split_bursts(data.cd)["led"]
    has_led = len(led_times) >= 4
    line = None
    if sync.method != SyncMethod.TRIGGERS:
        sync, line = _light_step_sync(data, sync, has_led, homography_matrix, result)
    if line is None and has_led and ("line_time" in parts or sync.method != SyncMethod.TRIGGERS):
        try:
            line = calibrate_line_time(data, sync)
            if sync.method not in (SyncMethod.TRIGGERS, SyncMethod.LIGHT_STEPS, SyncMethod.MARKERS):  # no fold
                sync, line = fold_row0_offset(sync, line)
            result.sources["line_time"] = f"LED: {line.edges_used} band edges against LED edges"
        except CalibrationError as error:
            result.warnings.append(f"no line time from the LED ({error})")
    step(3, 4)
    if line is None and "line_time" in parts:
        line = line_time_from_readout(data)
        if line is None:
            result.warnings.append("no line time: no blinking LED in the session and no line time in its readout "
                                   "records; record a blinking LED and run `rig calibrate line-time`")
        else:
            result.sources["line_time"] = "readout records (not measured)"
            result.warnings.append(f"no blinking LED in {data.path.name}: the line time ({line.line_time_us:.4f} us) "
                                   "is the readout records' value; to measure it, record an LED blinking at a few "
                                   "hundred Hz with a short exposure (100 to 300 us) and run `rig calibrate "
                                   "line-time`")
    if data.markers:
        sync = dataclasses.replace(sync, markers=marker_report(sync, data.markers, data.frames))
    result.sync, result.line = sync, line
    result.sources["sync"] = _sync_source(sync)
    h = result.homography.homography_event_to_rs if result.homography is not None else known_homography
    bursts = split_bursts(data.cd)
    result.quality = assess_quality(
        result.board_views, h if result.trust is None or not result.trust.refused else result.trust.fitted,
        data.rs_size, data.event_size, sync=sync, line=line,
        sync_notes=tuple(w for w in result.warnings if "sync" in w), trust=result.trust,
        board_bursts={"times": bursts["board"][0], "spans": bursts["board_spans"]},
        rs_square_px=None if result.board_views or not tried else _rs_square_px(data, board or BoardSpec()),
        span_us=(float(data.cd["t"][0]), float(data.cd["t"][-1])) if len(data.cd) else None, homography_tried=tried)
    if data.losses:  # in the file's sources and on screen: every part rests on what survived
        result.sources["session"] = f"INCOMPLETE: {data.losses}"
        result.warnings.append(f"{data.path.name} is incomplete ({data.losses}): this calibration rests on "
                               "what survived")
    step(4, 4)
    return result


def _homography_step(data: SessionData, sync: SyncResult, board: BoardSpec | None, method: str,
                     result: RigCalibration) -> np.ndarray | None:
    """The board's homography, kept only where its views support it (`calib.quality.trust_homography`):
    a refused one is left out of the file and out of the sync, with its reason, never kept silently."""
    try:
        homography, result.board_views = calibrate_homography(data, sync, board=board, method=method)
    except CalibrationError as error:
        result.warnings.append(f"no homography from this session ({error})")
        return None
    spec = board or BoardSpec()
    result.trust = trust_homography(result.board_views, homography.homography_event_to_rs, data.rs_size,
                                    spec.squares)
    if result.trust.refused:
        result.trust.fitted = homography.homography_event_to_rs
        result.warnings.append(f"homography refused, not written: {result.trust.refused}")
        return None
    result.homography = homography
    result.sources["homography"] = f"board: {len(result.board_views)} views, {homography.inliers} corners"
    return homography.homography_event_to_rs


def _rs_square_px(data: SessionData, spec: BoardSpec, tries: int = 12) -> float | None:
    """The board's square in RS px, from a few frames (for a session whose events never showed the board)."""
    sides = []
    for k in np.linspace(0, len(data.frames) - 1, min(tries, len(data.frames))).astype(int):
        ids, corners, _ = detect_board(data.frames[k].image, spec, mirrored=False)
        if len(ids) >= 4:
            view = BoardView(0.0, [], ids, corners, corners)  # square_px measures a view's first corners: RS here
            sides.append(square_px([view], spec.squares[0] - 1))
        if len(sides) >= 3:
            break
    return float(np.median(sides)) if sides else None


def _light_step_sync(data: SessionData, sync: SyncResult, has_led: bool, homography: np.ndarray | None,
                     result: RigCalibration) -> tuple[SyncResult, LineTimeResult | None]:
    """Offset and drift (and line time) from every light step, with the markers both cameras stamped
    in the same fit; an alignment outside a host-time marker's bound is refused (`calib.markers`)."""
    stamped = [m for m in data.markers if m.stamped]
    anchors = (np.array([m.event_us for m in stamped]), np.array([m.rs_us for m in stamped])) if stamped else None
    try:
        steps_sync, line = sync_from_light_steps(data.frames, data.cd, sync, fit_line_time=has_led,
                                                 homography_event_to_rs=homography, anchors=anchors)
    except CalibrationError as error:
        result.warnings.append(f"no light-step sync ({error}); the clock is from {sync.method} only")
        return sync, None
    outside = [m["label"] for m in marker_report(steps_sync, data.markers, data.frames)
               if m.get("within_bound") is False]
    if outside:
        result.warnings.append(f"light-step sync refused: it puts the sync-box marker(s) {', '.join(outside)} outside "
                               f"their host-clock bound; the clock is from {sync.method} only")
        return sync, None
    if line is not None:
        result.sources["line_time"] = f"light steps: {line.edges_used} band edges against event bursts"
    return steps_sync, line


def _sync_source(sync: SyncResult) -> str:
    return _method_source(sync) + _markers_source(sync.markers)


def _method_source(sync: SyncResult) -> str:
    if sync.method == SyncMethod.TRIGGERS:
        return f"trigger edges: {sync.pairs} frames paired, residual RMS {sync.residual_rms_us:.2f} us"
    if sync.method == SyncMethod.LIGHT_STEPS:
        markers = f", {sync.steps['markers']} sync-box markers" if sync.steps.get("markers") else ""
        return (f"light steps: {sync.pairs} paired ({sync.steps.get('board', 0)} board blinks, "
                f"{sync.steps.get('led', 0)} LED edges{markers}), residual RMS {sync.residual_rms_us:.2f} us, "
                "offset and drift")
    if sync.method == SyncMethod.MARKERS:
        what = "offset and drift" if sync.pairs >= 2 and sync.scale != 1.0 else "offset only (drift taken as zero)"
        return (f"sync-box markers both cameras stamped: {sync.pairs}, residual RMS {sync.residual_rms_us:.2f} us, "
                f"{what}")
    folded = ", LED row-0 offset folded in" if sync.row0_folded else ""
    return f"{sync.method}: {sync.pairs} pairs, offset only (drift taken as zero){folded}"


def _markers_source(report: list[dict]) -> str:
    """The markers against the final clock: residuals of stamped ones, bound checks of host-time ones."""
    parts = []
    for m in report:
        if "residual_us" in m:
            parts.append(f"{m['label']} {m['residual_us']:+.1f} us")
        elif "within_bound" in m:
            width_ms = (m["rs_bound_us"][1] - m["rs_bound_us"][0]) / 1e3
            parts.append(f"{m['label']} {'within' if m['within_bound'] else 'OUTSIDE'} its {width_ms:.0f} ms "
                         "host-clock bound (event side only)")
        else:
            parts.append(f"{m['label']}: {m.get('status', 'unused')}")
    return f"; sync-box markers: {', '.join(parts)}" if parts else ""


def existing_calibration(out: str | os.PathLike, data: SessionData) -> Calibration | None:
    """The calibration file being updated (None if absent), refused if it is for another rig's sizes."""
    out = Path(out)
    if not out.exists():
        return None
    calibration = load(out)
    if tuple(calibration.rs_size) != data.rs_size or tuple(calibration.event_size) != data.event_size:
        raise CalibrationError(f"{out}: calibration is for RS {calibration.rs_size} / events "
                               f"{calibration.event_size}, but {data.path} has RS {data.rs_size} / events "
                               f"{data.event_size}; write to a new file")
    return calibration


def update_calibration(out: str | os.PathLike, data: SessionData, *, sync: SyncResult | None = None,
                       line: LineTimeResult | None = None, homography: HomographyResult | None = None) -> Calibration:
    """Merge results into `out` (created if absent; sizes must match an existing file)."""
    out = Path(out)
    calibration = existing_calibration(out, data) or Calibration(rs_size=data.rs_size, event_size=data.event_size)
    residuals = dict(calibration.extra.get("residuals", {}))
    if sync is not None:
        calibration.clock_scale, calibration.clock_offset_us = sync.scale, sync.offset_us
        residuals["sync"] = sync.to_dict()
    if line is not None:
        calibration.line_time_us = line.line_time_us
        calibration.extra["row0_offset_us"] = line.row0_offset_us
        residuals["line_time"] = line.to_dict()
    if homography is not None:
        calibration.homography_event_to_rs = homography.homography_event_to_rs
        residuals["homography"] = homography.to_dict()
    calibration.extra["residuals"] = residuals
    calibration.extra["exposure_us"] = data.frames[0].exposure_ns / 1e3
    calibration.extra["source_session"] = str(data.path)
    save(calibration, out)
    return calibration
