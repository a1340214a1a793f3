"""RS line time from a blinking LED: bands in the RS frames against LED edges seen by the event camera.

A diffuse LED square wave lights the view. In an RS frame, row r integrates the light over its own
exposure [t0 + phi + r * L, ... + E]: the row profile rises and falls in bands, and a band edge
(where the profile crosses half way) sits at the row whose mid-exposure time is an LED edge:
tau = t0 + phi + E / 2 + L * r. The event camera time-stamps every LED edge (a burst of ON events
at a rising edge, OFF at a falling one); mapped onto the RS clock with the time sync, each frame
gives pairs (edge row, edge time), and one straight-line fit over all frames gives the line time
L and the row-0 offset phi (how far the true first-row exposure start is from the reported one).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from calib.errors import CalibrationError

__all__ = ["LineTimeResult", "band_edges_rs_us", "led_edges", "line_time_from_led", "readout_order"]


@dataclass
class LineTimeResult:
    line_time_us: float
    row0_offset_us: float
    edges_used: int
    residual_rms_rows: float
    reported_line_time_us: float | None = None
    # The fitted points (band row, LED edge time after the frame's first mid-exposure, us), for the plot.
    rows: list[float] = field(default_factory=list, repr=False)
    times_us: list[float] = field(default_factory=list, repr=False)

    @property
    def disagreement(self) -> float | None:
        """Relative difference to the line time the camera reported (None if it reported none)."""
        if not self.reported_line_time_us:
            return None
        return self.line_time_us / self.reported_line_time_us - 1.0

    def to_dict(self) -> dict:
        out = {**asdict(self), "disagreement": self.disagreement}
        out.pop("rows")
        out.pop("times_us")
        return out


def led_edges(cd: np.ndarray, *, bin_us: int = 10, min_fraction: float = 0.2) -> tuple[np.ndarray, np.ndarray]:
    """LED edge times (event clock, us) and polarities (1 rising, 0 falling) from bursts of events."""
    if len(cd) == 0:
        raise CalibrationError("no events: is the LED in the event camera's view?")
    t = cd["t"].astype(np.int64)
    t0 = int(t.min())
    bins = (t - t0) // bin_us
    on = np.bincount(bins, weights=(cd["p"] == 1).astype(float))
    off = np.bincount(bins, weights=(cd["p"] == 0).astype(float), minlength=len(on))
    times, polarity = [], []
    for counts, pol in ((on, 1), (off, 0)):
        # Relative to a high but robust level (the 10th busiest bin), so one huge burst does not hide the rest.
        threshold = min_fraction * np.sort(counts)[-min(10, len(counts))]
        busy = counts >= threshold
        starts = np.flatnonzero(busy & ~np.r_[False, busy[:-1]])
        ends = np.flatnonzero(busy & ~np.r_[busy[1:], False])
        sel_pol = cd["p"] == pol
        tp = t[sel_pol]
        for s, e in zip(starts, ends, strict=True):
            lo, hi = t0 + s * bin_us, t0 + (e + 1) * bin_us
            burst = tp[(tp >= lo) & (tp < hi)]
            times.append(float(np.median(burst)))
            polarity.append(pol)
    order = np.argsort(times)
    return np.asarray(times)[order], np.asarray(polarity)[order]


def readout_order(profile: np.ndarray, frame) -> np.ndarray:
    """A per-row profile in the order the rows were read, so index k is exposed k line times after row 0.

    Read bottom-to-top, a light turning on brightens the rows read last, the top ones: in image rows
    that is a falling profile, in readout order a rising one, as for any readout.
    """
    return profile[::-1] if frame.readout.value == "bottom_to_top" else profile


def _band_edges(profile: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sub-row positions where a readout-order profile crosses half way, rising (1: light on) or falling (0)."""
    lo, hi = np.percentile(profile, 5), np.percentile(profile, 95)
    if hi - lo < 4:
        return np.zeros(0), np.zeros(0, int)
    mid = (lo + hi) / 2
    s = profile - mid
    idx = np.flatnonzero((s[:-1] < 0) != (s[1:] < 0))
    frac = s[idx] / (s[idx] - s[idx + 1])
    return idx + frac, (s[idx + 1] > 0).astype(int)


def band_edges_rs_us(frames: list, *, line_time_us: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """RS-clock times (us) and polarities of the light steps the frames show as row bands.

    A whole-view light step (a blinking monitor or LED) during a readout makes a band edge at the row
    whose mid-exposure is the step's time: start + E / 2 + L * row, with L the reported line time.
    """
    times, polarity = [], []
    for frame in frames:
        line = line_time_us or frame.line_time_ns / 1e3
        img = frame.image.astype(np.float64)
        img = img if img.ndim == 2 else img.mean(-1)
        positions, rising = _band_edges(readout_order(img.mean(axis=1), frame))
        # Only edges well inside the frame: near the top or bottom row a band edge is ambiguous.
        inner = (positions > 2) & (positions < frame.height - 3)
        base = frame.exposure_start_ns / 1e3 + frame.exposure_ns / 2e3
        times.extend(base + line * positions[inner])
        polarity.extend(rising[inner])
    order = np.argsort(times)
    return np.asarray(times, np.float64)[order], np.asarray(polarity, int)[order]


def line_time_from_led(frames: list, edge_times_rs_us: np.ndarray, edge_polarity: np.ndarray, *,
                       reported_line_time_us: float | None = None) -> LineTimeResult:
    """Fit line time and row-0 offset.

    Args:
        frames: RSFrames of the LED scene (short exposure: a fraction of the LED period).
        edge_times_rs_us: LED edge times already mapped onto the RS clock (us).
        edge_polarity: 1 for rising edges, 0 for falling.
        reported_line_time_us: what the camera says, for the initial guess and the comparison;
            by default the line time stored with the frames (None when they carry none).
    """
    if reported_line_time_us is None and frames and frames[0].line_time_ns > 0:
        reported_line_time_us = frames[0].line_time_ns / 1e3
    edge_times_rs_us = np.asarray(edge_times_rs_us, np.float64)
    if len(edge_times_rs_us) < 4:
        raise CalibrationError("too few LED edges in the event stream to measure the line time")
    period = float(np.median(np.diff(edge_times_rs_us[edge_polarity == 1])))
    rows_t, frame_idx = [], []
    guesses = []
    # The LED may light only part of the view: use the columns that change most between frames.
    stack = np.stack([f.image.astype(np.float32) if f.image.ndim == 2 else f.image.astype(np.float32).mean(-1)
                      for f in frames[: min(len(frames), 20)]])
    spread = stack.std(axis=0).mean(axis=0)
    lit = spread >= 0.5 * spread.max()
    for k, frame in enumerate(frames):
        img = frame.image.astype(np.float64)
        img = img if img.ndim == 2 else img.mean(-1)
        positions, rising = _band_edges(readout_order(img[:, lit].mean(axis=1), frame))
        if len(positions) < 2:
            continue
        same = positions[rising == rising[0]]
        if len(same) >= 2:
            guesses.append(period / float(np.median(np.diff(np.sort(same)))))
        rows_t.append(positions)
        frame_idx.append((k, rising))
    if not rows_t or (not guesses and not reported_line_time_us):
        raise CalibrationError("no LED bands found in the RS frames: use an exposure well below the LED period")
    line = reported_line_time_us or float(np.median(guesses))
    phi = 0.0
    ts, rs, ks = [], [], []
    for _ in range(3):
        ts, rs, ks = [], [], []
        for (k, rising), positions in zip(frame_idx, rows_t, strict=True):
            frame = frames[k]
            base = frame.exposure_start_ns / 1e3 + frame.exposure_ns / 2e3 + phi
            for pos, up in zip(positions, rising, strict=True):
                predicted = base + line * pos
                same = edge_times_rs_us[edge_polarity == up]
                j = int(np.argmin(np.abs(same - predicted)))
                if abs(same[j] - predicted) < period / 4:
                    ts.append(same[j] - (frame.exposure_start_ns / 1e3 + frame.exposure_ns / 2e3))
                    rs.append(pos)
                    ks.append(k)
        if len(ts) < 4:
            raise CalibrationError("LED edges and RS bands do not line up: check the time sync first")
        line, phi = np.polyfit(np.asarray(rs), np.asarray(ts), 1)
    residual = np.asarray(ts) - (line * np.asarray(rs) + phi)
    return LineTimeResult(line_time_us=float(line), row0_offset_us=float(phi), edges_used=len(ts),
                          residual_rms_rows=float(np.sqrt(np.mean(residual**2)) / line),
                          reported_line_time_us=reported_line_time_us, rows=[float(r) for r in rs],
                          times_us=[float(t) for t in ts])
