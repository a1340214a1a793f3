"""Light steps: moments the view changes brightness at once (board blinks, LED edges, monitor flashes),
seen by both cameras: the sync without a trigger wire, offset and drift.

RS side: a step during a frame's readout splits the frame: the rows read before it saw one level,
the rows read after it the other. Per pixel, the two levels are the lowest and highest values over
a few neighbouring frames; per row, the median fraction between them, over the pixels that blink,
is a profile from 0 to 1 whose half-way crossing (to a fraction of a row) is the row whose
mid-exposure is the step: t_rs = start + E / 2 + L * row, row counted in readout order. An LED
whose period divides the frame period looks the same in every frame; there the frame's own row
profile over its lit columns is used.

Event side: a step is a burst of ON (or OFF) events; its time is the median over pixels of each
pixel's first event of the burst (a pixel's later events trail by its refractory period). With a
homography, only the event pixels that see the RS region where the edge was found count, so a
monitor that scans out from top to bottom is timed where the RS camera saw it.

A step that no RS row shows as one clean edge (a monitor that scans its blinks over ms, a posed board's
rows crossing the RS rows at a slant) is timed pixel by pixel instead (`calib.pixel_steps`), once the row
steps have set the clock to microseconds.

Fit: every RS step is paired with the burst around its predicted event time, and one least-squares
fit gives t_rs = scale * t_event + offset (and, with an LED in the session, the line time L too);
steps without a burst (missed) or off the line (spurious) are dropped over a few rounds.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from calib.errors import CalibrationError
from calib.frame_levels import MIN_LEVEL_SPAN, FrameLevels, frame_levels
from calib.line_time import LineTimeResult, led_edges, readout_order
from calib.pixel_steps import PixelSteps, pixel_step_times, rs_pixel_steps
from calib.time_sync import SyncMethod, SyncResult

__all__ = ["RSSteps", "event_step_times", "fit_light_steps", "rs_light_steps", "split_bursts",
           "sync_from_light_steps"]

_REGION_ROWS = 16  # RS rows each side of an edge whose event pixels time its burst
_MIN_ROW_SPREAD = 0.25  # of the frame height: edges this far apart give the line time
_MIN_DRIFT_SPAN_US = 500_000.0  # steps spread over this long give the drift
_MIN_PAIRS, _MAX_RMS_US = 6, 100.0  # fewer pairs, or a wider spread, is a wrong pairing (a step is a few us)
_LED_RUN = 8  # an LED's bursts come in runs at least this long
_LED_ALTERNATION = 0.7  # and this share of consecutive bursts change polarity (on, off, on, ...)
_FAST_BURSTS_S = 0.05  # same-polarity bursts closer than this are an LED's; a blinking monitor is slower
_LED_GUARD_US = 5000.0  # around an LED's run of bursts, no monitor burst is looked for
_SLOW_BIN_US, _SLOW_SMOOTH_BINS = 1000, 5  # the monitor's bursts: 1 ms bins, smoothed over 5
_SLOW_MIN_SHARE = 0.1  # of the 10th largest burst's events: smaller ones are stray events, not a blink
_ANCHOR_WEIGHT = 5.0  # a sync-box marker's pair against a light step's, in the fit
_ANCHOR_AGREE_US = 20.0  # a marker further off the light steps' fit than this (and 4 sigma) is not used


@dataclass
class RSSteps:
    """Light steps found in RS frames (one entry per step)."""

    base_us: np.ndarray  # the frame's exposure start + E / 2, RS clock (us)
    row: np.ndarray  # readout position of the edge (sub-row): t_rs = base + L * row
    polarity: np.ndarray  # 1: light on, 0: off
    frame: np.ndarray  # index into the frames given
    y: np.ndarray  # image row of the edge
    x_lo: np.ndarray  # image columns of the pixels that showed it
    x_hi: np.ndarray

    def __len__(self) -> int:
        return len(self.base_us)


def split_bursts(cd: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Event bursts (whole-view light steps): fast ones (an LED), and slow ones (the monitor) with their spans.

    Returns {"led": (times, polarities), "board": (times, polarities), "board_spans": (starts, ends)}, event
    clock us. A monitor refreshes top to bottom, so its blink reaches the events as a burst up to ~20 ms
    long (an LCD at 60 Hz), where the LED's is a few us: the board's bursts are found at a coarser scale.
    """
    times, polarity = led_edges(cd, bin_us=200, min_fraction=0.2)
    fast = _close_same_polarity(times, polarity)
    # An LED blinks on and on: its bursts come in long runs, on and off in turn. A few fast bursts on
    # their own (a board blink next to the board moving to its next pose) are neither the LED nor a
    # clean blink, and nor is a run of one polarity (a refreshing monitor's blink, cut into pieces).
    led = np.zeros(len(times), bool)
    idx = np.flatnonzero(fast)
    runs = []
    if len(idx):
        runs = [run for run in np.split(idx, np.flatnonzero(np.diff(times[idx]) >= _FAST_BURSTS_S * 1e6) + 1)
                if len(run) >= _LED_RUN and np.mean(np.diff(polarity[run]) != 0) >= _LED_ALTERNATION]
        for run in runs:
            led[run] = True
    led_spans = [(times[run[0]] - _LED_GUARD_US, times[run[-1]] + _LED_GUARD_US) for run in runs]
    board_times, board_polarity, starts, ends = _slow_bursts(cd, led_spans)
    board = ~_close_same_polarity(board_times, board_polarity)
    return {"led": (times[led], polarity[led]), "board": (board_times[board], board_polarity[board]),
            "board_spans": (starts[board], ends[board])}


def _close_same_polarity(times: np.ndarray, polarity: np.ndarray) -> np.ndarray:
    """Bursts with another of the same polarity closer than `_FAST_BURSTS_S` (an LED's, or ambiguous)."""
    gaps = np.full(len(times), np.inf)
    for pol in (0, 1):
        idx = np.flatnonzero(polarity == pol)
        if len(idx) > 1:
            d = np.diff(times[idx])
            gaps[idx] = np.minimum(np.r_[np.inf, d], np.r_[d, np.inf])
    return gaps < _FAST_BURSTS_S * 1e6


def _slow_bursts(cd: np.ndarray, exclude: list[tuple[float, float]]):
    """Bursts of events spread over up to tens of ms (a refreshing monitor), outside the `exclude` spans.

    Counts per polarity in 1 ms bins, smoothed over `_SLOW_SMOOTH_BINS`; a burst is a run of busy bins.
    Its time is the median of its events.
    Returns (times, polarities, span starts, span ends), sorted by time.
    """
    t = cd["t"].astype(np.int64)
    keep = np.ones(len(cd), bool)
    for lo, hi in exclude:
        keep &= (t < lo) | (t > hi)
    t, p = t[keep], cd["p"][keep]
    found = []
    if len(t):
        t0 = int(t.min())
        bins = (t - t0) // _SLOW_BIN_US
        kernel = np.ones(_SLOW_SMOOTH_BINS) / _SLOW_SMOOTH_BINS
        half = _SLOW_SMOOTH_BINS // 2
        for pol in (0, 1):
            raw = np.bincount(bins[p == pol], minlength=int(bins.max()) + 1)
            counts = np.convolve(raw, kernel)[half:half + len(raw)]  # centred, at any length
            # Above the quiet level (the median bin: noise) by a share of a busy one (the 99th percentile),
            # not of the busiest: a pose change lights every pixel at once and would hide a scanned blink.
            floor, high = np.median(counts), np.percentile(counts, 99)
            busy = counts > max(floor + 0.15 * (high - floor), 3 * floor, 1e-9)
            starts = np.flatnonzero(busy & ~np.r_[False, busy[:-1]])
            ends = np.flatnonzero(busy & ~np.r_[busy[1:], False])
            tp = t[p == pol]
            for s, e in zip(starts, ends, strict=True):
                lo, hi = t0 + s * _SLOW_BIN_US, t0 + (e + 1) * _SLOW_BIN_US
                burst = tp[(tp >= lo) & (tp < hi)]
                if len(burst):
                    found.append((float(np.median(burst)), pol, float(lo), float(hi), len(burst)))
    if found:
        # A quiet sensor (little noise, slow blinks) makes a "burst" of every few stray events: a blink
        # holds a good share of what the big bursts hold (pose changes, other blinks), stray events do not.
        sizes = np.sort([f[4] for f in found])
        found = [f for f in found if f[4] >= _SLOW_MIN_SHARE * sizes[-min(10, len(sizes))]]
    found = sorted(f[:4] for f in found)
    columns = list(zip(*found, strict=True)) if found else [(), (), (), ()]
    return (np.asarray(columns[0], float), np.asarray(columns[1], int), np.asarray(columns[2], float),
            np.asarray(columns[3], float))


def _same_polarity_gap(times: np.ndarray, polarity: np.ndarray) -> float:
    """Median time between consecutive bursts of one polarity (inf with too few)."""
    gaps = [np.diff(np.sort(times[polarity == pol])) for pol in (0, 1)]
    gaps = np.concatenate(gaps)
    return float(np.median(gaps)) if len(gaps) else np.inf


def _crossings(profile: np.ndarray, margin: int) -> tuple[np.ndarray, np.ndarray]:
    """Sub-row half-way crossings of a 0..1 profile with a clean level `margin` rows on either side."""
    s = profile - 0.5
    i = np.flatnonzero(np.isfinite(s[:-1]) & np.isfinite(s[1:]) & ((s[:-1] < 0) != (s[1:] < 0)))
    i = i[(i - margin >= 0) & (i + 1 + margin < len(profile))]
    rising = s[i + 1] > 0
    before, after = profile[i - margin], profile[i + 1 + margin]
    clean = np.where(rising, (before < 0.2) & (after > 0.8), (before > 0.8) & (after < 0.2))
    i, rising = i[clean], rising[clean]
    positions = i + s[i] / (s[i] - s[i + 1])
    # The ramp is an exposure wide (E / L rows): a line through all of it, not only the two rows
    # around half way, averages out each row's noise.
    for n, k in enumerate(i):
        rows = np.arange(k - margin + 1, k + margin + 1)
        ramp = rows[np.isfinite(profile[rows]) & (profile[rows] > 0.1) & (profile[rows] < 0.9)]
        if len(ramp) >= 3:
            slope, at0 = np.polyfit(ramp, profile[ramp], 1)
            if abs(slope) > 0 and abs((0.5 - at0) / slope - positions[n]) < 1.0:
                positions[n] = (0.5 - at0) / slope
    return positions, rising.astype(int)


def rs_light_steps(frames: list, levels: FrameLevels | None = None) -> RSSteps:
    """Every light step the frames show as an edge between two levels, located to a fraction of a row.

    `levels`: `frame_levels(frames)`, when the caller already has it."""
    out: dict[str, list] = {k: [] for k in ("base_us", "row", "polarity", "frame", "y", "x_lo", "x_hi")}
    if len(frames) < 3:
        return RSSteps(**{k: np.zeros(0) for k in out})
    levels = levels or frame_levels(frames)
    grays = levels.grays
    h, w = grays[0].shape
    for k, frame in enumerate(frames):
        stack = np.stack([grays[j] for j in levels.neighbours(k)])
        lo, hi = stack.min(axis=0), stack.max(axis=0)
        span = hi - lo
        blinking = span > MIN_LEVEL_SPAN
        enough = blinking.sum(axis=1) >= max(8, w // 50)
        line_us = frame.line_time_ns / 1e3 if frame.line_time_ns > 0 else 40.0
        margin = int(np.ceil(frame.exposure_ns / 1e3 / line_us / 2)) + 2
        positions = rising = np.zeros(0)
        if enough.mean() > 0.05:
            fraction = np.where(blinking, (grays[k] - lo) / np.maximum(span, 1e-6), np.nan)
            profile = np.full(h, np.nan)
            profile[enough] = np.nanmedian(fraction[enough], axis=1)
            # A light step leaves every blinking pixel of a row at the same level; a board moved
            # to its next pose mixes both levels in one row: such rows are no plateau.
            close = np.abs(fraction[enough] - profile[enough, None]) < 0.25  # False where not blinking
            agree = close.sum(axis=1) / blinking[enough].sum(axis=1)
            profile[np.flatnonzero(enough)[agree < 0.8]] = np.nan
            positions, rising = _crossings(readout_order(profile, frame), margin)
        if not len(positions):
            # Levels that barely change from frame to frame (an LED nearly locked to the frame rate: only
            # its bands' edges move, so the neighbours give no plateau): the frame's own rows.
            own = _own_rows_profile(grays[k])
            if own is None:
                continue
            profile, blinking = own
            positions, rising = _crossings(readout_order(profile, frame), margin)
        for pos, up in zip(positions, rising, strict=True):
            y = (h - 1) - pos if frame.readout.value == "bottom_to_top" else pos
            rows = slice(max(0, int(y) - margin), min(h, int(y) + margin + 2))
            cols = np.flatnonzero(blinking[rows].any(axis=0))
            if not len(cols):
                continue
            out["base_us"].append(levels.starts_us[k] + frame.exposure_ns / 2e3)
            out["row"].append(pos)
            out["polarity"].append(up)
            out["frame"].append(k)
            out["y"].append(y)
            out["x_lo"].append(cols.min())
            out["x_hi"].append(cols.max())
    return RSSteps(**{k: np.asarray(v, np.int64 if k in ("polarity", "frame") else np.float64) for k, v in out.items()})


def _own_rows_profile(gray: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """A frame's own row profile (0..1) over the columns whose rows differ most, and those pixels; None without.

    Rows where those columns disagree (a board's squares alternate along a row; an LED's band does not) are
    left out, so a still board is no band pattern.
    """
    spread = np.percentile(gray, 95, axis=0) - np.percentile(gray, 5, axis=0)
    if spread.max() < MIN_LEVEL_SPAN:
        return None
    lit = spread >= 0.5 * spread.max()
    rows = gray[:, lit].mean(axis=1)
    low, high = np.percentile(rows, 5), np.percentile(rows, 95)
    if high - low < MIN_LEVEL_SPAN / 2:
        return None
    profile = (rows - low) / (high - low)
    pixels = (gray[:, lit] - low) / (high - low)
    agree = (np.abs(pixels - profile[:, None]) < 0.25).mean(axis=1)
    profile[agree < 0.8] = np.nan
    return profile, np.broadcast_to(lit, gray.shape)


def event_step_times(cd: np.ndarray, steps: RSSteps, predicted_us: np.ndarray, *, window_us: np.ndarray | float,
                     homography_event_to_rs: np.ndarray | None = None) -> np.ndarray:
    """Each step's burst time on the event clock (NaN where no burst is within `window_us` of its prediction).

    The median over pixels of each pixel's first event of the step's polarity in the window; with a
    homography, only the event pixels that see the RS rows and columns where the edge was found.
    `cd` must be sorted by time.
    """
    t = cd["t"]
    times = np.full(len(steps), np.nan)
    window = np.broadcast_to(np.asarray(window_us, np.float64), (len(steps),))
    for i in range(len(steps)):
        lo, hi = np.searchsorted(t, [predicted_us[i] - window[i], predicted_us[i] + window[i]])
        burst = cd[lo:hi]
        burst = burst[burst["p"] == steps.polarity[i]]
        if homography_event_to_rs is not None and len(burst):
            xy = np.stack([burst["x"], burst["y"]], axis=1).astype(np.float64)[None]
            rs = cv2.perspectiveTransform(xy, homography_event_to_rs)[0]
            inside = ((np.abs(rs[:, 1] - steps.y[i]) <= _REGION_ROWS)
                      & (rs[:, 0] >= steps.x_lo[i] - 2) & (rs[:, 0] <= steps.x_hi[i] + 2))
            burst = burst[inside]
        if len(burst) < 20:
            continue
        pixel = burst["y"].astype(np.int64) * 65536 + burst["x"]
        _, first = np.unique(pixel, return_index=True)  # events are in time order: the first per pixel
        if len(first) >= 10:
            times[i] = _burst_centre(burst["t"][first].astype(np.float64))
    return times


def _burst_centre(first_us: np.ndarray) -> float:
    """A burst's time from its pixels' first events: the mean of those near the median, mid-tick.

    Event times are whole microseconds, rounded down. With timestamp jitter (any real sensor), the
    mean over hundreds of pixels resolves a fraction of a microsecond where the median of whole
    ticks cannot; a pixel far off (noise, a straggler) is left out. Every tick stands for the
    microsecond after it: +0.5 us centres it.
    """
    median = float(np.median(first_us))
    spread = 1.4826 * float(np.median(np.abs(first_us - median)))
    near = first_us[np.abs(first_us - median) <= max(3.0 * spread, 1.0)]
    return float(np.mean(near)) + 0.5


def fit_light_steps(steps: RSSteps, event_us: np.ndarray, line_time_us: float, *, fit_line_time: bool,
                    fit_drift: bool = True, rounds: int = 4, anchors: tuple[np.ndarray, np.ndarray] | None = None,
                    groups: np.ndarray | None = None) -> tuple[float, float, float, np.ndarray]:
    """Least squares t_rs = scale * t_event + offset with t_rs = base + L * row: (scale, offset, L, kept).

    Pairs off the line by more than 4 robust standard deviations (at least 5 us) are dropped and the
    fit repeated. `anchors`: exact (event us, RS us) pairs (sync-box markers both cameras stamped),
    in every round, weighted by `_ANCHOR_WEIGHT` (a stamp is good to a microsecond, a step to a few).
    `groups`: each step's kind (0 board blink, 1 LED edge); from the second round each kind is weighted
    by its own residual spread (1 / sigma^2), so a few coarse board steps far up and down the frame do
    not lean the line time that many tight LED steps give, yet still carry the drift over the session.
    """
    kept = np.isfinite(event_us)
    if kept.sum() < 4:
        raise CalibrationError(f"only {int(kept.sum())} light steps seen by both cameras; at least 4 are needed")
    ref = float(np.median(event_us[kept]))
    scale, offset, line = 1.0, 0.0, line_time_us
    a_ev, a_rs = (np.zeros(0), np.zeros(0)) if anchors is None else (np.asarray(anchors[0]), np.asarray(anchors[1]))
    groups = np.zeros(len(steps), int) if groups is None else np.asarray(groups, int)
    step_w = np.ones(len(steps))
    for _ in range(rounds):
        e = np.r_[event_us[kept], a_ev] - ref
        b, r = np.r_[steps.base_us[kept], a_rs], np.r_[steps.row[kept], np.zeros(len(a_ev))]
        w = np.r_[step_w[kept], np.full(len(a_ev), _ANCHOR_WEIGHT)]
        columns = [np.ones_like(e)] + ([e] if fit_drift else []) + ([-r] if fit_line_time else [])
        target = b + (0.0 if fit_line_time else line * r) - (0.0 if fit_drift else e)
        solution = np.linalg.lstsq(np.stack(columns, axis=1) * w[:, None], target * w, rcond=None)[0]
        offset = float(solution[0])
        scale = float(solution[1]) if fit_drift else 1.0
        line = float(solution[-1]) if fit_line_time else line_time_us
        residual = steps.base_us + line * steps.row - (scale * (event_us - ref) + offset)
        spread = 1.4826 * np.median(np.abs(residual[kept] - np.median(residual[kept])))
        good = np.isfinite(residual) & (np.abs(residual - np.median(residual[kept])) <= max(4 * spread, 5.0))
        weights = _group_weights(residual, good if good.sum() >= 4 else kept, groups)
        if good.sum() < 4 or (np.array_equal(good, kept) and np.allclose(weights, step_w, rtol=0.05)):
            break
        kept, step_w = good, weights
    return scale, offset - scale * ref, line, kept


def _group_weights(residual: np.ndarray, kept: np.ndarray, groups: np.ndarray) -> np.ndarray:
    """Row weights (sqrt of 1 / sigma^2, relative to the tightest kind) from each kind's robust spread.

    A kind with fewer than 4 kept steps cannot say its own spread: it gets the spread of all kept
    steps together. A session of one kind keeps weight 1. Spreads are floored at 0.2 us (a tick's
    rounding) so that no kind takes over entirely.
    """
    def robust_sigma(r: np.ndarray) -> float:
        return max(1.4826 * float(np.median(np.abs(r - np.median(r)))), 0.2)

    present = np.unique(groups[kept])
    if len(present) < 2:
        return np.ones(len(residual))
    pooled = robust_sigma(residual[kept])
    sigma = {g: robust_sigma(residual[kept & (groups == g)]) if (kept & (groups == g)).sum() >= 4 else pooled
             for g in present}
    best = min(sigma.values())
    return np.array([best / sigma.get(g, best) for g in groups])


def _agreeing_anchors(anchors: tuple[np.ndarray, np.ndarray] | None, clock, rms_us: float,
                      ) -> tuple[np.ndarray, np.ndarray]:
    """The anchor pairs within 4 residual RMS (at least `_ANCHOR_AGREE_US`) of the light steps' clock.

    A marker far off is not forced on the steps: its camera's timestamps then mean another moment
    than the frames' (reported with its residual by `calib.markers.marker_report`).
    """
    if anchors is None or not len(anchors[0]):
        return np.zeros(0), np.zeros(0)
    ev, rs = np.asarray(anchors[0], np.float64), np.asarray(anchors[1], np.float64)
    agree = np.abs(rs - clock.rs_us(ev)) <= max(4 * rms_us, _ANCHOR_AGREE_US)
    return ev[agree], rs[agree]


def _search_windows(bursts: dict, predicted: np.ndarray, window_us: float) -> tuple[np.ndarray, np.ndarray]:
    """Which steps are the LED's, and how far around its predicted time each step's burst is searched for (us).

    A step near the LED's bursts is the LED's. Its window stays under a third of the LED's period
    (5 ms at 200 Hz), so it holds one burst; the monitor's blinks are far apart and searched wider.
    """
    led_times = np.sort(bursts["led"][0])
    if len(led_times):
        nearest = np.clip(np.searchsorted(led_times, predicted), 1, max(1, len(led_times) - 1))
        distance = np.minimum(np.abs(predicted - led_times[nearest - 1]),
                              np.abs(predicted - led_times[np.minimum(nearest, len(led_times) - 1)]))
        led = distance < 3 * window_us
    else:
        led = np.zeros(len(predicted), bool)
    window = np.where(led, min(window_us, 0.3 * _same_polarity_gap(*bursts["led"])),
                      min(20 * window_us, 0.3 * _same_polarity_gap(*bursts["board"])))
    return led, window


def _with_pixel_steps(steps: RSSteps, pixels: PixelSteps, base: np.ndarray, rows: np.ndarray) -> RSSteps:
    """The row steps followed by the pixel steps, as one list for the fit (a pixel step's y: its mean row)."""
    h = {k: getattr(steps, k) for k in ("base_us", "row", "polarity", "frame", "y", "x_lo", "x_hi")}
    xs = [xy[:, 0] for xy in pixels.xy]
    extra = {"base_us": np.where(np.isfinite(base), base, pixels.base_us), "row": np.nan_to_num(rows),
             "polarity": pixels.polarity, "frame": pixels.frame,
             "y": np.array([float(np.mean(xy[:, 1])) for xy in pixels.xy]),
             "x_lo": np.array([float(x.min()) for x in xs]), "x_hi": np.array([float(x.max()) for x in xs])}
    return RSSteps(**{k: np.r_[h[k], extra[k]].astype(h[k].dtype if len(h[k]) else extra[k].dtype) for k in h})


def sync_from_light_steps(frames: list, cd: np.ndarray, coarse: SyncResult, *, line_time_us: float | None = None,
                          fit_line_time: bool = True, homography_event_to_rs: np.ndarray | None = None,
                          window_us: float = 1500.0, anchors: tuple[np.ndarray, np.ndarray] | None = None,
                          ) -> tuple[SyncResult, LineTimeResult | None]:
    """Offset and drift (and with `fit_line_time` the line time) from every light step in a session.

    Args:
        frames: the session's RSFrames; cd: its CD events, sorted by time.
        coarse: a sync good to well under `window_us` (the LED bands against their bursts, about 0.2 ms);
            an LED's steps of one polarity repeat every period, so the window must stay under half of it.
        line_time_us: the line time to start from (default: the one the frames report).
        anchors: (event us, RS us) of sync-box markers both cameras stamped; those that agree with
            the steps join the final fit.
    Returns:
        The sync (method `light steps`, residuals per pair) and, with `fit_line_time` and band edges
        over at least a quarter of the rows, the line time (else None).
    Raises:
        CalibrationError: fewer than 6 light steps seen by both cameras, or pairs that do not line up.
    """
    levels = frame_levels(frames) if len(frames) >= 3 else None  # one grey copy for the row and pixel steps
    steps = rs_light_steps(frames, levels)
    if len(steps) < 4:
        raise CalibrationError(f"only {len(steps)} light steps (band edges) in the RS frames; at least 4 are needed")
    reported = frames[0].line_time_ns / 1e3 if frames[0].line_time_ns > 0 else None
    line = line_time_us or reported
    if line is None:
        raise CalibrationError("light-step sync needs a line time to start from: the frames report none")
    clock = coarse.clock
    bursts = split_bursts(cd)
    row_steps = steps
    row_led, row_window = _search_windows(bursts, clock.event_us(steps.base_us + line * steps.row), window_us)
    # Frames whose rows show no clean edge (a scanning monitor's blinks) are timed pixel by pixel, where the
    # homography says which event pixel sees which RS pixel; searched as widely as a board blink.
    pixels = (rs_pixel_steps(frames, skip=set(row_steps.frame.tolist()), levels=levels)
              if homography_event_to_rs is not None
              else PixelSteps(np.zeros(0), np.zeros(0, np.int64), np.zeros(0, np.int64)))
    pixel_window = np.full(len(pixels), min(20 * window_us, 0.3 * _same_polarity_gap(*bursts["board"])))
    rs_size = (frames[0].width, frames[0].height)
    # Around the coarse sync (ms off) a pixel's first event can be another blink's: the pixel steps join once
    # the row steps have set the clock to microseconds, unless the rows alone are too few to fit.
    for round_ in range(3):  # around the coarse sync, then twice around the fit, with a narrower window
        events = event_step_times(cd, row_steps, clock.event_us(row_steps.base_us + line * row_steps.row),
                                  window_us=row_window, homography_event_to_rs=homography_event_to_rs)
        steps, led = row_steps, row_led
        if len(pixels) and (round_ > 0 or np.isfinite(events).sum() < _MIN_PAIRS):
            pixel_events, base, rows = pixel_step_times(cd, pixels, clock, line, rs_size, homography_event_to_rs,
                                                        window_us=pixel_window)
            steps, led = _with_pixel_steps(row_steps, pixels, base, rows), np.r_[row_led, np.zeros(len(pixels), bool)]
            events = np.r_[events, pixel_events]
        found = np.isfinite(events)
        span = np.ptp(events[found]) if found.any() else 0.0
        # The line time needs edges on many rows (an LED locked to the frame rate puts them on the same
        # few), the drift steps spread over half a second or more.
        rows_spread = np.ptp(steps.row[found]) if found.any() else 0.0
        fitting_line = fit_line_time and rows_spread >= _MIN_ROW_SPREAD * frames[0].height
        scale, offset, line, kept = fit_light_steps(steps, events, line, fit_line_time=fitting_line,
                                                    fit_drift=span >= _MIN_DRIFT_SPAN_US, groups=led)
        clock = SyncResult(scale, offset, SyncMethod.LIGHT_STEPS).clock
        row_window, pixel_window = np.minimum(row_window, 500.0), np.minimum(pixel_window, 500.0)
    residual = (steps.base_us + line * steps.row - clock.rs_us(events))[kept]
    rms = float(np.sqrt(np.mean(residual**2)))
    used = _agreeing_anchors(anchors, clock, rms)
    if len(used[0]):  # the markers both cameras stamped, in the same fit (they pin offset and drift)
        span = np.ptp(np.r_[events[kept], used[0]])
        scale, offset, line, kept = fit_light_steps(steps, np.where(kept, events, np.nan), line,
                                                    fit_line_time=fitting_line, fit_drift=span >= _MIN_DRIFT_SPAN_US,
                                                    rounds=2, anchors=used, groups=led)
        clock = SyncResult(scale, offset, SyncMethod.LIGHT_STEPS).clock
        residual = (steps.base_us + line * steps.row - clock.rs_us(events))[kept]
        rms = float(np.sqrt(np.mean(residual**2)))
    if kept.sum() < _MIN_PAIRS or rms > _MAX_RMS_US:
        raise CalibrationError(f"light steps in the frames and bursts in the events do not line up ({int(kept.sum())} "
                               f"pairs, residual RMS {rms:.0f} us)")
    led = led[kept]
    sync = SyncResult(scale=scale, offset_us=offset, method=SyncMethod.LIGHT_STEPS, pairs=int(kept.sum()),
                      residual_rms_us=rms, residuals_us=residual.tolist(),
                      residual_times_us=events[kept].tolist(),
                      steps={"board": int((~led).sum()), "led": int(led.sum()), "markers": len(used[0]),
                             "unpaired": int(len(steps) - kept.sum())})
    if not fitting_line:
        return sync, None
    after_mid = clock.rs_us(events[kept]) - steps.base_us[kept]
    rows = steps.row[kept]
    return sync, LineTimeResult(line_time_us=line, row0_offset_us=0.0, edges_used=int(kept.sum()),
                                residual_rms_rows=rms / line,
                                reported_line_time_us=reported, rows=rows.tolist(), times_us=after_mid.tolist())
