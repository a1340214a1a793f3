"""Time sync: the event clock against the RS clock, t_rs = scale * t_event + offset (microseconds).

With triggers: the RS camera's ExposureActive drives the event camera's Trigger In, so each frame's
exposure start appears as a rising EXT_TRIGGER edge on the event clock. Frames and edges are paired
by time, never by index (either side may have lost some): every pairing of one of the first edges
with one of the first frames proposes an offset, the offset that puts the most edges next to a
frame wins, and a least-squares line through the paired times, refined with outlier rejection,
gives offset and drift.

Without triggers: a content-based estimate. Intensity change between consecutive frames, per row
band, is compared with event activity at each band's own readout time over a range of offsets; the
offset with the highest correlation wins (drift is taken as zero).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from enum import StrEnum

import numpy as np

from calib.errors import CalibrationError
from drivers.clock import EventToRSClock

__all__ = ["SyncMethod", "SyncResult", "refine_sync_per_pixel", "sync_from_bands", "sync_from_content",
           "sync_from_host_clock", "sync_from_triggers"]


class SyncMethod(StrEnum):
    """How a clock model was found (a StrEnum: it prints and stores as its value)."""

    TRIGGERS = "triggers"  # ExposureActive edges in the event stream: under 1 us
    MARKERS = "sync markers"  # sync-box pulses both cameras stamped: a few us (offset and, with two, drift)
    LIGHT_STEPS = "light steps"  # every board blink and LED edge, offset and drift: tens of us
    BANDS = "bands"  # LED bands against event bursts around the host clock, offset only: about 0.2 ms
    CONTENT_PER_PIXEL = "content-per-pixel"  # frame change against events through the homography: ms
    CONTENT = "content"  # frame change against event activity per row band: tens of ms
    HOST_CLOCK = "host clock"  # arrival times on the host: the difference of two latencies, ms


@dataclass
class SyncResult:
    """t_rs_us = scale * t_event_us + offset_us (`clock`), how it was found, and its residuals."""

    scale: float
    offset_us: float
    method: SyncMethod
    pairs: int = 0
    residual_rms_us: float = 0.0
    unpaired_frames: list[int] = field(default_factory=list)
    unpaired_triggers: int = 0
    exposure_active_us: float | None = None
    residuals_us: list[float] = field(default_factory=list)
    # Event-clock time of each residual (us), for the plot; empty when they have no time order.
    residual_times_us: list[float] = field(default_factory=list)
    # Without a trigger wire, the LED fit's row-0 offset moved into the clock (`fold_row0_offset`).
    row0_folded: bool = False
    # Light steps paired, by source ("board", "led", "markers"), for the report.
    steps: dict[str, int] = field(default_factory=dict)
    # Sync-box markers against this clock (`calib.markers.marker_report`): residual or host-clock bound.
    markers: list[dict] = field(default_factory=list)

    @property
    def clock(self) -> EventToRSClock:
        return EventToRSClock(self.scale, self.offset_us)

    @property
    def drift_ppm(self) -> float:
        return self.clock.drift_ppm

    def to_dict(self) -> dict:
        out = asdict(self)
        out["method"] = str(self.method)
        out.pop("residuals_us")
        out.pop("residual_times_us")
        return out


def _pair(frame_us: np.ndarray, edge_us: np.ndarray, tolerance: float, scale: float, offset: float):
    """For each edge, the index of the frame start within `tolerance` after mapping (or -1)."""
    mapped = scale * edge_us + offset
    idx = np.clip(np.searchsorted(frame_us, mapped), 1, len(frame_us) - 1)
    prev, nxt = frame_us[idx - 1], frame_us[idx]
    best = np.where(np.abs(mapped - prev) <= np.abs(mapped - nxt), idx - 1, idx)
    close = np.abs(mapped - frame_us[best]) <= tolerance
    return np.where(close, best, -1)


def sync_from_triggers(frame_start_ns: np.ndarray, frame_ids: np.ndarray, triggers: np.ndarray, *,
                       channel: int | None = None) -> SyncResult:
    """Fit the clock model from frame exposure starts (RS clock, ns) and trigger events (event clock).

    Raises:
        CalibrationError: too few frames or edges, or no consistent pairing.
    """
    frames = np.asarray(frame_start_ns, np.float64) / 1e3
    order = np.argsort(frames)
    frames, frame_ids = frames[order], np.asarray(frame_ids)[order]
    if channel is not None:
        triggers = triggers[triggers["id"] == channel]
    rising = np.sort(triggers["t"][triggers["p"] == 1].astype(np.float64))
    falling = np.sort(triggers["t"][triggers["p"] == 0].astype(np.float64))
    if len(frames) < 3 or len(rising) < 3:
        raise CalibrationError(f"time sync needs at least 3 frames and 3 rising trigger edges "
                               f"(got {len(frames)} frames, {len(rising)} edges): is ExposureActive wired "
                               "to Trigger In, and Trigger In enabled?")
    period = float(np.median(np.diff(frames)))
    tolerance = period / 4
    # Offset hypotheses from the first edges against the first frames; drift is tiny at this stage.
    candidates = (frames[:30, None] - rising[None, :30]).ravel()
    scores = [int((_pair(frames, rising, tolerance, 1.0, c) >= 0).sum()) for c in candidates]
    best = float(candidates[int(np.argmax(scores))])
    scale, offset = 1.0, best
    # Pair again at the first tolerance with the fitted drift before tightening: a long recording's last
    # edges drift past it at scale 1 (60 ppm over 10 min is 36 ms), not once the head has given the drift.
    for tol in (tolerance, tolerance, 200.0, 50.0):
        match = _pair(frames, rising, tol, scale, offset)
        ok = match >= 0
        # One edge per frame: keep the closest when two edges claim the same frame.
        _, first = np.unique(match[ok], return_index=True)
        edges, starts = rising[ok][first], frames[match[ok][first]]
        if len(edges) < 3:
            raise CalibrationError("trigger edges do not line up with frame starts: is the trigger channel "
                                   "right, and are both streams from the same capture?")
        a, b = np.polyfit(edges - edges[0], starts, 1)
        scale, offset = float(a), float(b - a * edges[0])
        residual = starts - (scale * edges + offset)
        keep = np.abs(residual - np.median(residual)) <= max(5 * 1.4826 * np.median(np.abs(residual)), 3.0)
        if keep.sum() >= 3 and not keep.all():
            a, b = np.polyfit(edges[keep] - edges[0], starts[keep], 1)
            scale, offset = float(a), float(b - a * edges[0])
    match = _pair(frames, rising, 50.0, scale, offset)
    paired = np.zeros(len(frames), bool)
    paired[match[match >= 0]] = True
    residual = frames[match[match >= 0]] - (scale * rising[match >= 0] + offset)
    high = None
    if len(falling):
        nxt = np.searchsorted(falling, rising)
        valid = nxt < len(falling)
        widths = falling[nxt[valid]] - rising[valid]
        widths = widths[widths < 0.9 * period]
        high = float(np.median(widths) * scale) if len(widths) else None
    return SyncResult(scale=scale, offset_us=offset, method=SyncMethod.TRIGGERS, pairs=int((match >= 0).sum()),
                      residual_rms_us=float(np.sqrt(np.mean(residual**2))) if len(residual) else 0.0,
                      unpaired_frames=[int(i) for i in frame_ids[~paired]],
                      unpaired_triggers=int((match < 0).sum()), exposure_active_us=high,
                      residuals_us=residual.tolist(), residual_times_us=rising[match >= 0].tolist())


def sync_from_host_clock(frames: list, packet_host_us: np.ndarray, packet_end_us: np.ndarray) -> SyncResult | None:
    """Offset from the host clock both streams arrived on: good to the difference of their latencies (ms).

    host = last event time of a packet + A (event clock) and host = readout end of a frame + B (RS
    clock), each up to its transfer latency, so t_rs = t_event + A - B. Medians keep it robust to
    late deliveries. None when the session carries no host times (an import, for example).
    """
    frame_host = np.array([f.host_time_ns / 1e3 for f in frames if f.host_time_ns > 0])
    frame_end = np.array([f.readout_end_ns / 1e3 for f in frames if f.host_time_ns > 0])
    if len(frame_host) < 3 or len(packet_host_us) < 3:
        return None
    a = float(np.median(np.asarray(packet_host_us) - np.asarray(packet_end_us)))
    b = float(np.median(frame_host - frame_end))
    return SyncResult(scale=1.0, offset_us=a - b, method=SyncMethod.HOST_CLOCK, pairs=int(min(len(frame_host),
                                                                                      len(packet_host_us))))


def sync_from_content(frames: list, event_times_us: np.ndarray, event_rows: np.ndarray, *, event_height: int,
                      search_us: float = 2e6, bands: int = 8, center_us: float | None = None) -> SyncResult:
    """Offset from frame-to-frame change against event activity, per row band (no triggers needed).

    Each pair of consecutive frames gives, for each band of rows, the mean absolute change over
    the time between the band's two exposures (each band has its own readout time). The same band
    of the event sensor (rows in the same proportion; both vertical orders are tried, as the beam
    splitter may flip vertically) should be as active over the same interval. The offset that
    correlates best wins; drift is taken as zero.

    Args:
        frames: consecutive RSFrames of one capture.
        event_times_us, event_rows: times (event clock, sorted) and rows of the CD events.
        event_height: event sensor height in pixels.
        search_us: half-width of the searched offsets around `center_us` (default: the offset that
            aligns the first frame with the first event).
    """
    if len(frames) < 4 or len(event_times_us) < 1000:
        raise CalibrationError("content-based sync needs at least 4 frames and some motion in view")
    h = frames[0].height
    edges = np.linspace(0, h, bands + 1).astype(int)
    lo_t, hi_t, change, band_of = [], [], [], []
    for f0, f1 in zip(frames[:-1], frames[1:], strict=True):
        d = np.abs(f1.image.astype(np.float32) - f0.image.astype(np.float32))
        d = d.mean(axis=tuple(range(1, d.ndim)))
        mid0 = f0.row_start_ns() / 1e3 + f0.exposure_ns / 2e3
        mid1 = f1.row_start_ns() / 1e3 + f1.exposure_ns / 2e3
        for b, (b0, b1) in enumerate(zip(edges[:-1], edges[1:], strict=True)):
            lo_t.append(float(mid0[b0:b1].mean()))
            hi_t.append(float(mid1[b0:b1].mean()))
            change.append(float(d[b0:b1].mean()))
            band_of.append(b)
    lo_t, hi_t, band_of = np.array(lo_t), np.array(hi_t), np.array(band_of)
    change = _per_band_z(np.array(change), band_of, bands)
    order = np.argsort(event_times_us, kind="stable")
    t_ev = np.asarray(event_times_us, np.float64)[order]
    ev_band = np.minimum((np.asarray(event_rows)[order].astype(np.int64) * bands) // event_height, bands - 1)
    per_band = [t_ev[ev_band == b] for b in range(bands)]
    coarse = lo_t[0] - t_ev[0] if center_us is None else center_us

    def score(offset: float, flipped: bool) -> float:
        counts = np.empty(len(lo_t))
        for b in range(bands):
            sel = band_of == b
            times = per_band[bands - 1 - b if flipped else b]
            counts[sel] = (np.searchsorted(times, hi_t[sel] - offset) - np.searchsorted(times, lo_t[sel] - offset))
        # Per band, so texture (how many events a band makes) does not count, only when it is busy.
        return float(np.mean(change * _per_band_z(counts, band_of, bands)))

    period = float(np.median(hi_t - lo_t))
    grid = coarse + np.arange(-search_us, search_us + 1, period / 8)
    results = [(score(o, flip), o, flip) for flip in (False, True) for o in grid]
    best_score, best, flipped = max(results)
    for step in (period / 32, period / 128, period / 512, period / 2048):
        fine = best + np.arange(-8, 9) * step
        best_score, best = max((score(o, flipped), o) for o in fine)
    return SyncResult(scale=1.0, offset_us=float(best), method=SyncMethod.CONTENT, pairs=len(lo_t),
                      residual_rms_us=0.0)


def _per_band_z(values: np.ndarray, band_of: np.ndarray, bands: int) -> np.ndarray:
    out = np.zeros_like(values, np.float64)
    for b in range(bands):
        sel = band_of == b
        v = values[sel]
        out[sel] = (v - v.mean()) / v.std() if v.std() > 0 else 0.0
    return out


def refine_sync_per_pixel(frames: list, cd: np.ndarray, homography_event_to_rs: np.ndarray,
                          event_size: tuple[int, int], coarse: SyncResult, *, search_us: float | None = None
                          ) -> SyncResult:
    """Refine a content-based offset pixel by pixel, once the homography is known (no triggers needed).

    Between two frames, an RS pixel's log intensity changes by C times the signed sum of the
    polarities its event pixel fired between the pixel row's two mid-exposure times (Eq. 4 of
    EvUnroll). Moving the offset moves only the events near a row's mid-exposure from one frame
    pair to the next, so the score is the sum, over every event, of its polarity times the log
    change of the frame pair the offset puts it in, at its pixel: highest where each event sits
    in the pair whose change it agrees with. (A normalised correlation would be swamped by the
    events far from any boundary, which do not move.) The peak is about an exposure wide, far
    sharper than the frame-period-wide band correlation of `sync_from_content`, which gives the
    starting point (searched +- one frame period).

    Measured on simulated rigs: 0.2 to 2.5 ms from the true offset (the coarse estimate: 2 to 24 ms).
    What is left is physics, not noise: a pixel fires once its log intensity has moved a
    threshold from where it last fired (hysteresis), so events trail slow edges, and the estimate
    leans early by a fraction of an edge's transit time (0.2 ms at 1500 px/s, 1-2 ms at 400 px/s).
    Fast motion in view gives the best sync; for correction the content-aligned offset is what counts.
    """
    from calib.calibration import Calibration

    if len(frames) < 8:
        raise CalibrationError("per-pixel sync needs at least 8 consecutive frames")
    h, w = frames[0].height, frames[0].width
    mapping = Calibration(rs_size=(w, h), event_size=tuple(event_size), homography_event_to_rs=homography_event_to_rs,
                          clock_scale=1.0, clock_offset_us=0.0)
    starts = np.array([f.exposure_start_ns / 1e3 for f in frames])
    line_us, exposure_us = frames[0].line_time_ns / 1e3, frames[0].exposure_ns / 1e3
    period = float(np.median(np.diff(starts)))
    half = search_us if search_us is not None else period
    logs = []
    for f in frames:
        image = f.image.astype(np.float64)
        image = image.mean(axis=2) if image.ndim == 3 else image
        full = 255.0 if f.image.dtype == np.uint8 else float((1 << f.bit_depth) - 1)
        logs.append(np.log(np.clip(image / full, 1e-3, None) + 1.0 / 255))
    logs = np.array(logs)
    valid_level = (logs > np.log(0.03)) & (logs < np.log(0.97))  # clipped pixels say nothing
    change = ((logs[1:] - logs[:-1]) * (valid_level[1:] & valid_level[:-1])).reshape(len(frames) - 1, -1)
    mapped = mapping.map_events(cd)  # RS pixels, still on the event clock
    pixel = mapped["y"].astype(np.int64) * w + mapped["x"]
    polarity = np.where(mapped["p"] == 1, 1.0, -1.0)
    # Event time minus its row's offset to mid-exposure: compared with frame starts directly.
    t_event = mapped["t"].astype(np.float64) - (mapped["y"].astype(np.float64) * line_us + exposure_us / 2)
    margin = int(np.ceil(half / period)) + 1
    k0 = np.searchsorted(starts, t_event + coarse.offset_us, side="right") - 1
    inside = (k0 >= margin) & (k0 < len(frames) - 1 - margin)  # in an inner pair for every offset searched
    if inside.sum() < 1000:
        raise CalibrationError("per-pixel sync: too few events inside the frames' time span")
    pixel, polarity, t_event = pixel[inside], polarity[inside], t_event[inside]

    def score(offset: float) -> float:
        k = np.searchsorted(starts, t_event + offset, side="right") - 1
        return float(np.sum(polarity * change[k, pixel]))

    best = coarse.offset_us
    for step, width in ((exposure_us / 4 + 100.0, half), (20.0, exposure_us / 4 + 200.0), (2.0, 25.0)):
        grid = best + np.arange(-width, width + step / 2, step)
        best = float(grid[int(np.argmax([score(o) for o in grid]))])
    return SyncResult(scale=1.0, offset_us=best, method=SyncMethod.CONTENT_PER_PIXEL, pairs=len(frames) - 1,
                      residual_rms_us=0.0)



def sync_from_bands(band_times_rs_us: np.ndarray, band_polarity: np.ndarray, edge_times_us: np.ndarray,
                    edge_polarity: np.ndarray, coarse: SyncResult, *, search_us: float = 200_000.0,
                    bin_us: float = 100.0) -> SyncResult:
    """Offset from light steps seen by both cameras: RS row bands against event bursts (no triggers needed).

    Each step (a blinking monitor or LED) is one RS-clock time from the band it leaves in a frame
    (`calib.line_time.band_edges_rs_us`) and one event-clock time from the burst of events it causes
    (`calib.line_time.led_edges`). Every same-polarity pair within `search_us` of the coarse offset
    votes for its difference; the offset most pairs agree on wins (an LED alone is periodic, so its
    votes tie every period; the slower, irregular monitor blinks break the tie), refined by the
    median of the pairs that agree with it. Precision is about a line time; drift is taken as zero.
    """
    votes = []
    for pol in (0, 1):
        bands = np.asarray(band_times_rs_us)[np.asarray(band_polarity) == pol]
        edges = np.asarray(edge_times_us, np.float64)[np.asarray(edge_polarity) == pol]
        if not len(bands) or not len(edges):
            continue
        for t in bands:
            lo, hi = np.searchsorted(edges, [t - coarse.offset_us - search_us, t - coarse.offset_us + search_us])
            votes.append(t - edges[lo:hi])
    votes = np.concatenate(votes) if votes else np.zeros(0)
    if len(votes) < 4:
        raise CalibrationError("no light steps seen by both cameras (blinking board or LED) to sync on")
    lo = coarse.offset_us - search_us
    counts = np.bincount(((votes - lo) // bin_us).astype(np.int64))
    # Neighbouring bins together, so a peak split across a bin edge still wins.
    smooth = counts + np.r_[counts[1:], 0] + np.r_[0, counts[:-1]]
    peak = lo + (int(np.argmax(smooth)) + 0.5) * bin_us
    agree = votes[np.abs(votes - peak) <= 1.5 * bin_us]
    if len(agree) < 3:
        raise CalibrationError("light steps in the frames and in the events do not line up")
    offset = float(np.median(agree))
    residual = agree - offset
    return SyncResult(scale=1.0, offset_us=offset, method=SyncMethod.BANDS, pairs=int(len(agree)),
                      residual_rms_us=float(np.sqrt(np.mean(residual**2))), residuals_us=residual.tolist())
