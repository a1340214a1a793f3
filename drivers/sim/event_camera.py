"""The simulated event camera: ESIM-style log-intensity change detection behind the beam splitter.

Each pixel keeps a reference log intensity; when the current log intensity moves by more than the
pixel's own threshold (C+ up, C- down, spread from pixel to pixel) it emits an event and moves the
reference by one threshold. The scene is sampled adaptively, so no pixel's log intensity moves by
more than `max_step` thresholds between samples, and exactly at every discontinuity (blinks);
event times are interpolated linearly inside each step, rounded down to 1 us on the event clock.
A refractory period suppresses events that follow too closely, background activity adds
random events at a fixed rate per pixel, hot pixels fire on their own at a much higher rate, and
timestamp jitter blurs each event's time.

Noise presets (`NOISE_PRESETS`, `EventCameraConfig.with_noise`): "ideal" is the defaults (what the
bundled model's evaluation and the tests were made with); "realistic" is fitted to real Prophesee
recordings by `python -m drivers.sim.noise_fit` (figures and method: `docs/sensor-noise.md`).

The camera sees the scene through the beam splitter: event pixel (u, v) looks at RS pixel
`rs_from_event @ (u, v, 1)`. The reflected path mirrors the image, so that homography has a
negative determinant in its 2x2 part.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import cv2
import numba as nb
import numpy as np

from drivers.sim.scene import Scene

__all__ = ["NOISE_PRESETS", "EventCameraConfig", "EventSimulator", "beam_splitter_homography"]

_LOG_EPS = 0.01  # log(I + eps): keeps the dark end finite, like a photoreceptor's dark current
_JUMP_GUARD_S = 1e-9

# Fitted by drivers.sim.noise_fit on ../shared/data/prophesee (docs/sensor-noise.md): BA and hot pixels
# from the two recordings over a second long, the refractory period as the median lower edge of driven
# pixels' intervals, the threshold spread and jitter at their tightest measured upper bounds
# (sigma_C / C <= 0.13, so 0.033 at C = 0.25; jitter <= 21 us).
NOISE_PRESETS: dict[str, dict[str, float]] = {
    "ideal": {},
    "realistic": {"background_hz": 0.13, "hot_pixel_fraction": 0.0069, "hot_pixel_hz": 8.4,
                  "refractory_us": 18.0, "c_sigma": 0.033, "jitter_us": 21.0},
}


@dataclass(frozen=True)
class EventCameraConfig:
    """Event camera settings.

    Attributes:
        width, height: sensor size.
        mirror: "horizontal", "vertical" or "none": the flip of the reflected path.
        scale: event px per RS px (below 1: the event sensor sees a wider field).
        rotation_deg, offset_px: residual rotation and shift of the event sensor (event px).
        c_pos, c_neg: mean contrast thresholds (log intensity); c_sigma: pixel-to-pixel spread.
        refractory_us: minimum time between two events of one pixel.
        background_hz: background-activity noise rate per pixel.
        hot_pixel_fraction, hot_pixel_hz: share of pixels that fire on their own, and their rate.
        jitter_us: standard deviation of the Gaussian error on each signal event's time.
        max_step: largest log-intensity change per sample, in thresholds.
        dt_min_us, dt_max_us: bounds of the adaptive sampling step.
        packet_us: event-clock length of one packet of raw data.
    """

    width: int = 640
    height: int = 360
    mirror: str = "horizontal"
    scale: float = 0.92
    rotation_deg: float = 1.5
    offset_px: tuple[float, float] = (6.0, -4.0)
    c_pos: float = 0.25
    c_neg: float = 0.25
    c_sigma: float = 0.03
    refractory_us: float = 50.0
    background_hz: float = 0.05
    hot_pixel_fraction: float = 0.0
    hot_pixel_hz: float = 0.0
    jitter_us: float = 0.0
    max_step: float = 0.75
    dt_min_us: float = 20.0
    dt_max_us: float = 5000.0
    packet_us: int = 2000

    def __post_init__(self) -> None:
        if self.mirror not in ("horizontal", "vertical", "none"):
            raise ValueError(f"EventCameraConfig: mirror must be horizontal, vertical or none, not {self.mirror!r}")
        if not 0.0 <= self.hot_pixel_fraction <= 1.0:
            raise ValueError(f"EventCameraConfig: hot_pixel_fraction must be in [0, 1], not {self.hot_pixel_fraction}")
        if self.hot_pixel_hz < 0 or self.jitter_us < 0:
            raise ValueError("EventCameraConfig: hot_pixel_hz and jitter_us must not be negative")

    def with_noise(self, preset: str, *, contrast_relative: bool = True) -> EventCameraConfig:
        """This camera with a named noise preset's settings (see `NOISE_PRESETS`).

        With `contrast_relative`, the preset's threshold spread is scaled from C = 0.25 to this
        camera's mean threshold (the fit measures the spread relative to C).
        """
        if preset not in NOISE_PRESETS:
            raise ValueError(f"EventCameraConfig: unknown noise preset {preset!r}; known: {', '.join(NOISE_PRESETS)}")
        values = dict(NOISE_PRESETS[preset])
        if contrast_relative and "c_sigma" in values:
            values["c_sigma"] *= (self.c_pos + self.c_neg) / 2 / 0.25
        return dataclasses.replace(self, **values)


def beam_splitter_homography(config: EventCameraConfig, rs_size: tuple[int, int]) -> np.ndarray:
    """3x3 homography from RS pixels to event pixels: mirror, scale, rotation and offset about the centres."""
    rw, rh = rs_size
    flip = {"horizontal": np.diag([-1.0, 1.0, 1.0]), "vertical": np.diag([1.0, -1.0, 1.0]),
            "none": np.eye(3)}[config.mirror]
    a = np.deg2rad(config.rotation_deg)
    rot = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    to_rs_center = np.array([[1, 0, -(rw - 1) / 2], [0, 1, -(rh - 1) / 2], [0, 0, 1.0]])
    to_ev = np.array([[1, 0, (config.width - 1) / 2 + config.offset_px[0]],
                      [0, 1, (config.height - 1) / 2 + config.offset_px[1]], [0, 0, 1.0]])
    return to_ev @ rot @ np.diag([config.scale, config.scale, 1.0]) @ flip @ to_rs_center


@nb.njit(cache=True, nogil=True)
def _emit_crossings(l_prev, l_new, l_ref, c_pos, c_neg, last_t, t_prev, t_new, refractory, xs, ys, ps, ts):
    """Move each pixel's reference across every threshold between l_ref and l_new.

    Returns the number of events written, or -1 if the buffers were too small (nothing is then
    changed, and the caller retries with larger buffers).
    """
    h, w = l_new.shape
    # First pass: how many crossings, so a too-small buffer leaves the state untouched.
    needed = 0
    for y in range(h):
        for x in range(w):
            d = l_new[y, x] - l_ref[y, x]
            if d >= c_pos[y, x]:
                needed += int(d / c_pos[y, x])
            elif -d >= c_neg[y, x]:
                needed += int(-d / c_neg[y, x])
    if needed > xs.shape[0]:
        return -1 - needed
    n = 0
    span = t_new - t_prev
    for y in range(h):
        for x in range(w):
            ln = l_new[y, x]
            ref = l_ref[y, x]
            cp = c_pos[y, x]
            cn = c_neg[y, x]
            if ln - ref < cp and ref - ln < cn:
                continue
            lp = l_prev[y, x]
            slope = ln - lp
            while True:
                if ln - ref >= cp:
                    ref += cp
                    pol = 1
                elif ref - ln >= cn:
                    ref -= cn
                    pol = 0
                else:
                    break
                frac = (ref - lp) / slope if slope != 0.0 else np.float32(0.0)
                frac = min(max(frac, np.float32(0.0)), np.float32(1.0))
                t = t_prev + frac * span
                if t - last_t[y, x] >= refractory:
                    last_t[y, x] = t
                    xs[n] = x
                    ys[n] = y
                    ps[n] = pol
                    ts[n] = t
                    n += 1
            l_ref[y, x] = ref
    return n


class EventSimulator:
    """Turns a scene into CD events on the true time axis (seconds), step by step.

    Args:
        scene: what the RS camera's image plane shows.
        config: the event camera.
        rs_from_event: 3x3 homography from event pixels to RS pixels (the inverse of the
            beam-splitter homography).
        seed: thresholds, noise.
        t_start: true time of the first sample.
    """

    def __init__(self, scene: Scene, config: EventCameraConfig, rs_from_event: np.ndarray, *, seed: int,
                 t_start: float = 0.0) -> None:
        self.scene = scene
        self.config = config
        self.rs_from_event = rs_from_event
        self._rng = np.random.default_rng(seed)
        shape = (config.height, config.width)
        self._c_pos = np.maximum(self._rng.normal(config.c_pos, config.c_sigma, shape), 0.05).astype(np.float32)
        self._c_neg = np.maximum(self._rng.normal(config.c_neg, config.c_sigma, shape), 0.05).astype(np.float32)
        self._t = t_start
        self._last_view = (None, None)
        self._log = self._render(t_start)
        self._ref = self._log.copy()
        self._last = np.full(shape, -np.inf)
        self._dt = config.dt_min_us * 1e-6
        self._buffers = _EventBuffers(1 << 16)
        # Drawn only when asked for, so the default ("ideal") camera's random stream stays as it was.
        n_hot = int(round(config.hot_pixel_fraction * config.width * config.height)) if config.hot_pixel_hz else 0
        self._hot = self._rng.choice(config.width * config.height, n_hot, replace=False) if n_hot else None

    def _render(self, t: float) -> np.ndarray:
        # The sensor is mono: a colour scene is rendered in luma straight away.
        view = self.scene.luma.render_view(self.rs_from_event, (self.config.width, self.config.height), t)
        return self._to_log(view)

    def _to_log(self, img: np.ndarray) -> np.ndarray:
        """Log intensity of a rendered view; the same array again for the same (unchanged) view."""
        if img is self._last_view[0]:
            return self._last_view[1]
        log = cv2.log(np.ascontiguousarray(img, np.float32) + np.float32(_LOG_EPS))  # OpenCV's SIMD log
        self._last_view = (img, log)
        return log

    def _log_image(self, t: float) -> tuple[np.ndarray, float]:
        """Log intensity at t and its largest change since the last sample."""
        new = self._render(t)
        if new is self._log:  # nothing in view moved or changed brightness
            return new, 0.0
        return new, float(cv2.minMaxLoc(cv2.absdiff(new, self._log))[1])

    def log_intensity(self, t: float) -> np.ndarray:
        """The event camera's log intensity at time t (for checks; a copy, the simulator keeps its own)."""
        return self._render(t).copy()

    @property
    def contrast_thresholds(self) -> tuple[np.ndarray, np.ndarray]:
        return self._c_pos, self._c_neg

    def advance(self, t_end: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Simulate up to t_end; returns (x, y, p, t_seconds) of the new events, sorted by time."""
        cfg = self.config
        dt_min, dt_max = cfg.dt_min_us * 1e-6, cfg.dt_max_us * 1e-6
        c_min = min(cfg.c_pos, cfg.c_neg)
        jumps = list(self.scene.discontinuities(self._t, t_end))
        parts = []
        while self._t < t_end:
            target = min(self._t + self._dt, t_end)
            if jumps and jumps[0] <= target:
                # Step exactly to a jump: sample just before it, then let it happen at once. The
                # samples sit 1 ns either side, well clear of floating-point doubt about which side
                # of the edge the jump time itself falls, and far below the 1 us event resolution.
                target = jumps.pop(0)
                parts.append(self._step(self._log_image(target - _JUMP_GUARD_S)[0], target))
                parts.append(self._step(self._log_image(target + _JUMP_GUARD_S)[0], target))
                continue
            new, change = self._log_image(target)
            change /= c_min
            if change > 1.5 * cfg.max_step and self._dt > dt_min:
                self._dt = max(self._dt / 2, dt_min)  # too coarse: retry the step finer
                continue
            parts.append(self._step(new, target))
            # Aim the next step at max_step thresholds of change.
            scale = cfg.max_step / change if change > 0 else 2.0
            self._dt = float(np.clip(self._dt * min(max(scale, 0.5), 2.0), dt_min, dt_max))
        parts = [p for p in parts if len(p[0])]
        if not parts:
            return np.zeros(0, np.uint16), np.zeros(0, np.uint16), np.zeros(0, np.int16), np.zeros(0)
        xs, ys, ps, ts = (np.concatenate([p[k] for p in parts]) for k in range(4))
        return xs, ys, ps, ts

    def _step(self, new: np.ndarray, t_new: float) -> tuple[np.ndarray, ...]:
        cfg = self.config
        t_prev = self._t
        while True:
            buf = self._buffers
            if new is self._log:
                # The same view as the last sample: every reference already sits within a threshold
                # of it (each step leaves it so), so no pixel can cross one. Only noise fires.
                n = 0
                break
            n = _emit_crossings(self._log, new, self._ref, self._c_pos, self._c_neg, self._last, t_prev, t_new,
                                cfg.refractory_us * 1e-6, buf.x, buf.y, buf.p, buf.t)
            if n >= 0:
                break
            self._buffers = _EventBuffers(2 * (-1 - n))
        xs, ys, ps, ts = buf.x[:n].copy(), buf.y[:n].copy(), buf.p[:n].copy(), buf.t[:n].copy()
        if cfg.jitter_us > 0 and n:
            ts = ts + self._rng.normal(0.0, cfg.jitter_us * 1e-6, n)
        if self._hot is not None and t_new > t_prev:
            fired = self._rng.poisson(cfg.hot_pixel_hz * (t_new - t_prev), len(self._hot))
            where = np.repeat(self._hot, fired)
            if len(where):
                xs = np.concatenate([xs, (where % cfg.width).astype(np.uint16)])
                ys = np.concatenate([ys, (where // cfg.width).astype(np.uint16)])
                ps = np.concatenate([ps, self._rng.integers(0, 2, len(where)).astype(np.int16)])
                ts = np.concatenate([ts, self._rng.uniform(t_prev, t_new, len(where))])
        if cfg.background_hz > 0 and t_new > t_prev:
            k = self._rng.poisson(cfg.background_hz * cfg.width * cfg.height * (t_new - t_prev))
            if k:
                xs = np.concatenate([xs, self._rng.integers(0, cfg.width, k).astype(np.uint16)])
                ys = np.concatenate([ys, self._rng.integers(0, cfg.height, k).astype(np.uint16)])
                ps = np.concatenate([ps, self._rng.integers(0, 2, k).astype(np.int16)])
                ts = np.concatenate([ts, self._rng.uniform(t_prev, t_new, k)])
        self._log = new
        self._t = t_new
        return xs, ys, ps, ts


class _EventBuffers:
    """Reusable output columns for one simulation step."""

    def __init__(self, n: int) -> None:
        self.x = np.empty(n, np.uint16)
        self.y = np.empty(n, np.uint16)
        self.p = np.empty(n, np.int16)
        self.t = np.empty(n, np.float64)
