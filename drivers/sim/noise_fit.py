"""Fit event-sensor noise to real recordings: `python -m drivers.sim.noise_fit [FILES...]`.

Measures, on each Prophesee recording (default: every RAW/DAT file in `../shared/data/prophesee/`
long enough to say something), the noise terms the simulated event camera models, and prints them
with how they were measured (`docs/sensor-noise.md` records the figures and the preset made from them):

- **background activity** (BA): an event with no event at any of its 8 neighbours within +-5 ms is
  *unsupported* (the classic BA filter's test). Real edges drive neighbouring pixels together, noise
  does not. BA rate per pixel = unsupported events of non-hot pixels / (pixels x duration); it counts
  only noise that is not by chance next to signal, so it is a lower bound in busy scenes and close
  to the truth in quiet ones.
- **hot pixels**: pixels whose unsupported-event count is beyond the Poisson tail (p < 1e-6) of the
  BA rate and at least 10 events: fraction of the array, their median rate, their ON fraction.
- **refractory period**: the lower edge of the same-pixel intervals between supported events (0.1th
  percentile of those under 1 ms, with the minimum beside it); a driven pixel cannot fire again faster.
- **threshold mismatch**: adjacent pixels see nearly the same signal, so the ratio of their event
  counts of one polarity is the ratio of their thresholds: var(ln k_a - ln k_b) = 2 sigma_rel^2,
  over horizontally adjacent pairs with at least 15 events of the polarity each (ON and OFF pooled).
  Count rounding and scene edges between neighbours add to it (and crossing counts are not
  Poisson, so no shot-noise term is taken off), so it bounds the relative spread sigma_C / C from above.
- **timestamp jitter**: for each event, the time to the nearest same-polarity event of the pixel to
  its right (within 1 ms); an edge's travel time between the pixels adds to the spread, so half
  the robust spread (1.4826 MAD / sqrt 2 per event) of those differences bounds the jitter from
  above. A trigger input's square wave, where there is one, gives the clock's own period jitter.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numba as nb
import numpy as np

__all__ = ["NoiseFit", "default_recordings", "fit_events", "fit_file", "summarise"]

SUPPORT_US = 5000  # +-5 ms: the usual background-activity filter window
HOT_P_VALUE = 1e-6
HOT_MIN_EVENTS = 10
MISMATCH_MIN_EVENTS = 15
JITTER_WINDOW_US = 1000
MIN_DURATION_S = 0.5  # shorter cuts say little about rates of ~0.1 Hz per pixel
_DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "prophesee"


@dataclass(frozen=True)
class NoiseFit:
    """What one recording says about its sensor's noise (rates per pixel in Hz, times in us)."""

    file: str
    width: int
    height: int
    events: int
    duration_s: float
    event_rate_hz_per_px: float
    background_hz: float
    unsupported_fraction: float
    hot_pixel_fraction: float
    hot_pixel_hz: float
    hot_on_fraction: float
    refractory_us: float
    min_interval_us: float
    threshold_sigma_rel: float
    mismatch_pairs: int
    jitter_us_bound: float
    trigger_period_jitter_us: float | None


@nb.njit(cache=True)
def _unsupported(px, t, starts, ends, width, height, window):
    """True for each event (sorted by pixel, then time) with no neighbour event within +-window."""
    n = px.shape[0]
    out = np.ones(n, np.bool_)
    for i in range(n):
        x = px[i] % width
        y = px[i] // width
        ti = t[i]
        found = False
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                if (dx == 0 and dy == 0) or not (0 <= x + dx < width and 0 <= y + dy < height):
                    continue
                q = (y + dy) * width + x + dx
                lo, hi = starts[q], ends[q]
                if lo == hi:
                    continue
                k = lo + np.searchsorted(t[lo:hi], ti - window)
                if k < hi and t[k] <= ti + window:
                    found = True
                    break
            if found:
                break
        out[i] = not found
    return out


@nb.njit(cache=True)
def _right_neighbour_dt(px, p, t, starts, ends, width, window):
    """Signed time to the nearest same-polarity event of the right-hand pixel (NaN if none within window)."""
    n = px.shape[0]
    out = np.full(n, np.nan)
    for i in range(n):
        if px[i] % width == width - 1:
            continue
        q = px[i] + 1
        lo, hi = starts[q], ends[q]
        best = window + 1.0
        k = lo + np.searchsorted(t[lo:hi], t[i] - window)
        while k < hi and t[k] <= t[i] + window:
            if p[k] == p[i] and abs(t[k] - t[i]) < abs(best):
                best = float(t[k] - t[i])
            k += 1
        if abs(best) <= window:
            out[i] = best
    return out


def _poisson_upper(lam: float, p_value: float) -> int:
    """Smallest k with P(X >= k) < p_value for X ~ Poisson(lam)."""
    k, term, cdf = 0, math.exp(-lam), 0.0
    while 1.0 - cdf - term >= p_value and k < 100_000:
        cdf += term
        k += 1
        term *= lam / k
    return k + 1


def fit_events(cd: np.ndarray, width: int, height: int, *, name: str = "",
               triggers: np.ndarray | None = None) -> NoiseFit:
    """Measure the noise terms of one CD array (Metavision dtype, any order)."""
    pixels = width * height
    px = cd["y"].astype(np.int64) * width + cd["x"].astype(np.int64)
    order = np.lexsort((cd["t"], px))
    px, t, p = px[order], cd["t"][order].astype(np.int64), cd["p"][order].astype(np.int64)
    counts = np.bincount(px, minlength=pixels)
    ends = np.cumsum(counts)
    starts = ends - counts
    duration = max(float(t.max() - t.min()) * 1e-6, 1e-6)

    lonely = _unsupported(px, t, starts, ends, width, height, SUPPORT_US)
    lonely_counts = np.bincount(px[lonely], minlength=pixels)
    # Two passes: a BA rate without the most active pixels, then hot pixels against it, then BA without them.
    rate = np.sort(lonely_counts)[: int(0.999 * pixels)].mean() / duration
    hot = (lonely_counts >= max(HOT_MIN_EVENTS, _poisson_upper(rate * duration, HOT_P_VALUE)))
    rate = lonely_counts[~hot].sum() / ((pixels - hot.sum()) * duration)
    hot = (lonely_counts >= max(HOT_MIN_EVENTS, _poisson_upper(rate * duration, HOT_P_VALUE)))
    background = lonely_counts[~hot].sum() / ((pixels - hot.sum()) * duration)
    hot_px = np.flatnonzero(hot)
    on = np.bincount(px[p == 1], minlength=pixels)
    hot_hz = float(np.median(counts[hot_px]) / duration) if len(hot_px) else 0.0
    hot_on = float(on[hot_px].sum() / max(counts[hot_px].sum(), 1)) if len(hot_px) else float("nan")

    # Intervals of driven pixels: both events supported (noise events may escape the dead time).
    same = (px[1:] == px[:-1]) & ~lonely[1:] & ~lonely[:-1]
    intervals = np.diff(t)[same]
    short = intervals[intervals < 1000]
    refractory = float(np.percentile(short, 0.1)) if len(short) >= 100 else float("nan")
    min_interval = float(intervals.min()) if len(intervals) else float("nan")

    not_hot = ~hot.reshape(height, width)
    pooled = []
    for polarity_counts in (on, counts - on):  # ON and OFF thresholds spread alike: pool both
        grid = polarity_counts.reshape(height, width).astype(np.float64)
        a, b = grid[:, :-1].ravel(), grid[:, 1:].ravel()
        both = (np.minimum(a, b) >= MISMATCH_MIN_EVENTS) & not_hot[:, :-1].ravel() & not_hot[:, 1:].ravel()
        pooled.append(np.log(a[both]) - np.log(b[both]))
    d = np.concatenate(pooled)
    pairs = len(d)
    sigma_rel = math.sqrt(float(np.var(d)) / 2) if pairs >= 20 else float("nan")

    dt = _right_neighbour_dt(px, p, t, starts, ends, width, JITTER_WINDOW_US)
    dt = dt[np.isfinite(dt) & ~lonely]
    jitter = float(1.4826 * np.median(np.abs(dt - np.median(dt))) / math.sqrt(2)) if len(dt) >= 100 else float("nan")

    trig_jitter = None
    if triggers is not None and len(triggers) > 10:
        rising = np.sort(triggers["t"][triggers["p"] == 1].astype(np.int64))
        periods = np.diff(rising)
        if len(periods) > 10:
            trig_jitter = float(np.std(periods - np.median(periods)))
    return NoiseFit(file=name, width=width, height=height, events=len(cd), duration_s=round(duration, 4),
                    event_rate_hz_per_px=len(cd) / (pixels * duration), background_hz=float(background),
                    unsupported_fraction=float(lonely.mean()), hot_pixel_fraction=float(hot.mean()),
                    hot_pixel_hz=hot_hz, hot_on_fraction=hot_on, refractory_us=refractory,
                    min_interval_us=min_interval, threshold_sigma_rel=sigma_rel, mismatch_pairs=pairs,
                    jitter_us_bound=jitter, trigger_period_jitter_us=trig_jitter)


def fit_file(path: Path) -> NoiseFit:
    from drivers.event_files import read_events

    events = read_events(path)
    return fit_events(events.cd, events.width, events.height, name=Path(path).name, triggers=events.triggers)


def default_recordings(folder: Path = _DATA) -> list[Path]:
    """The sample recordings with a sensor geometry (DAT crops have none)."""
    return sorted(p for p in folder.glob("*") if p.suffix == ".raw")


def summarise(fits: list[NoiseFit]) -> dict[str, float]:
    """One sensor from several recordings: rates from the long ones, the rest as medians of what was measurable.

    Rates (BA, hot pixels) come only from recordings of at least `MIN_DURATION_S`; the refractory
    period (median) and the mismatch and jitter bounds (the tightest) from every recording that measured them.
    """
    long = [f for f in fits if f.duration_s >= MIN_DURATION_S] or fits

    def median(values) -> float:
        values = [v for v in values if v is not None and np.isfinite(v)]
        return float(np.median(values)) if values else float("nan")

    def smallest(values) -> float:  # of several upper bounds, the tightest
        values = [v for v in values if v is not None and np.isfinite(v)]
        return float(min(values)) if values else float("nan")

    return {"background_hz": median(f.background_hz for f in long),
            "hot_pixel_fraction": median(f.hot_pixel_fraction for f in long),
            "hot_pixel_hz": median(f.hot_pixel_hz for f in long if f.hot_pixel_fraction > 0),
            "refractory_us": median(f.refractory_us for f in fits),
            "threshold_sigma_rel": smallest(f.threshold_sigma_rel for f in fits),
            "jitter_us_bound": smallest(f.jitter_us_bound for f in fits)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("files", nargs="*", type=Path, help="RAW recordings (default: ../shared/data/prophesee/*.raw)")
    args = parser.parse_args()
    files = args.files or default_recordings()
    if not files:
        raise SystemExit(f"noise_fit: no recordings given and none in {_DATA}")
    fits = [fit_file(f) for f in files]
    columns = ("file", "duration_s", "event_rate_hz_per_px", "background_hz", "unsupported_fraction",
               "hot_pixel_fraction", "hot_pixel_hz", "hot_on_fraction", "refractory_us", "min_interval_us",
               "threshold_sigma_rel", "mismatch_pairs", "jitter_us_bound", "trigger_period_jitter_us")
    print("| " + " | ".join(columns) + " |")
    print("|" + "---|" * len(columns))
    for fit in fits:
        row = asdict(fit)
        print("| " + " | ".join(_fmt(row[c]) for c in columns) + " |")
    print()
    for key, value in summarise(fits).items():
        print(f"{key}: {_fmt(value)}")
    print(__doc__.split("\n\n", 1)[1])


def _fmt(value) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


if __name__ == "__main__":
    main()
