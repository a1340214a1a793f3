"""How scene layers move and change over time: smooth homography trajectories, pose sequences, blinking.

A motion maps texture coordinates to image (RS pixel) coordinates at time t (seconds of true
time): `matrices(times)` returns one 3x3 homography per time. Anything that jumps (a blink, a
pose switch) lists its jump times in `discontinuities`, so the event simulator can sample exactly
on both sides of the jump instead of smearing it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Blink", "Constant", "Gate", "IrregularBlink", "PoseSequence", "Scanned", "SmoothMotion", "placement"]


def placement(texture_shape: tuple[int, ...], image_size: tuple[int, int], *, scale: float = 1.0,
              center: tuple[float, float] | None = None) -> np.ndarray:
    """3x3 homography putting a texture's centre at `center` (image px), `scale` image px per texel."""
    th, tw = texture_shape[:2]
    w, h = image_size
    cx, cy = center if center is not None else ((w - 1) / 2, (h - 1) / 2)
    return np.array([[scale, 0, cx - scale * (tw - 1) / 2], [0, scale, cy - scale * (th - 1) / 2], [0, 0, 1]])


@dataclass(frozen=True)
class SmoothMotion:
    """Image-plane motion of a layer: translation, rotation and zoom about a centre, plus shake.

    Attributes:
        base: texture -> image homography at t = 0.
        velocity: content translation in px/s (+x right, +y down).
        angular_velocity: rotation in rad/s about `center` (image px).
        zoom_rate: d(log scale)/dt in 1/s.
        shake_px, shake_hz: sinusoidal hand shake (x, and half of it in y).
    """

    base: np.ndarray
    center: tuple[float, float] = (0.0, 0.0)
    velocity: tuple[float, float] = (0.0, 0.0)
    angular_velocity: float = 0.0
    zoom_rate: float = 0.0
    shake_px: float = 0.0
    shake_hz: float = 0.0

    def matrices(self, times: np.ndarray) -> np.ndarray:
        t = np.asarray(times, np.float64).reshape(-1)
        shake = self.shake_px * np.sin(2 * np.pi * self.shake_hz * t)
        px = self.center[0] + self.velocity[0] * t + shake
        py = self.center[1] + self.velocity[1] * t + 0.5 * shake
        s = np.exp(self.zoom_rate * t)
        c, d = s * np.cos(self.angular_velocity * t), s * np.sin(self.angular_velocity * t)
        m = np.zeros((len(t), 3, 3))
        # T(p) . R S . T(-center)
        m[:, 0, 0], m[:, 0, 1], m[:, 1, 0], m[:, 1, 1] = c, -d, d, c
        m[:, 0, 2] = px - (c * self.center[0] - d * self.center[1])
        m[:, 1, 2] = py - (d * self.center[0] + c * self.center[1])
        m[:, 2, 2] = 1.0
        return m @ self.base

    def max_speed(self, image_size: tuple[int, int]) -> float:
        """Upper bound of any image point's speed in px/s."""
        reach = float(np.hypot(*image_size))
        return (float(np.hypot(*self.velocity)) + abs(self.angular_velocity) * reach + abs(self.zoom_rate) * reach
                + 2 * np.pi * self.shake_hz * self.shake_px * 1.2)

    def discontinuities(self, t0: float, t1: float) -> np.ndarray:
        return np.zeros(0)


@dataclass(frozen=True)
class PoseSequence:
    """A layer held still in one pose after another (a board moved between poses), `hold_s` each."""

    poses: tuple[np.ndarray, ...]
    hold_s: float

    def _index(self, t: np.ndarray) -> np.ndarray:
        return np.clip(np.floor(t / self.hold_s).astype(np.int64), 0, None) % len(self.poses)

    def matrices(self, times: np.ndarray) -> np.ndarray:
        t = np.asarray(times, np.float64).reshape(-1)
        return np.stack(self.poses)[self._index(t)]

    def max_speed(self, image_size: tuple[int, int]) -> float:
        return 0.0

    def discontinuities(self, t0: float, t1: float) -> np.ndarray:
        k0, k1 = int(np.floor(t0 / self.hold_s)) + 1, int(np.floor(t1 / self.hold_s))
        return np.arange(max(k0, 1), k1 + 1) * self.hold_s


@dataclass(frozen=True)
class Blink:
    """Square-wave intensity gain: `high` for `duty` of each period, else `low` (monitor or LED)."""

    hz: float
    duty: float = 0.5
    low: float = 0.0
    high: float = 1.0
    phase_s: float = 0.0

    def gains(self, times: np.ndarray) -> np.ndarray:
        frac = np.mod((np.asarray(times, np.float64) - self.phase_s) * self.hz, 1.0)
        return np.where(frac < self.duty, self.high, self.low)

    def discontinuities(self, t0: float, t1: float) -> np.ndarray:
        period = 1.0 / self.hz
        k = np.arange(np.floor((t0 - self.phase_s) * self.hz) - 1, np.ceil((t1 - self.phase_s) * self.hz) + 1)
        edges = np.concatenate([k * period, k * period + self.duty * period]) + self.phase_s
        edges = np.sort(edges)
        return edges[(edges > t0) & (edges <= t1)]


@dataclass(frozen=True, eq=False)
class IrregularBlink:
    """A square wave whose half periods each vary by up to +-`spread` around 1 / (2 hz), seeded.

    A monitor toggled by a slideshow or by hand is never locked to a camera's frame rate, so its
    edges fall at every phase of the frames (a strict `Blink` at 4 Hz against 20 fps always misses
    the readouts). `high` from t = 0 until the first edge, then `low`, and so on.
    """

    hz: float
    low: float = 0.0
    high: float = 1.0
    spread: float = 0.3
    seed: int = 0
    duration_s: float = 3600.0

    def __post_init__(self) -> None:
        rng = np.random.default_rng([self.seed, 77])
        n = int(np.ceil(2 * self.hz * self.duration_s / (1 - self.spread))) + 2
        halves = 0.5 / self.hz * (1 + rng.uniform(-self.spread, self.spread, n))
        object.__setattr__(self, "_edges", np.cumsum(halves))

    def gains(self, times: np.ndarray) -> np.ndarray:
        passed = np.searchsorted(self._edges, np.asarray(times, np.float64), side="right")
        return np.where(passed % 2 == 0, self.high, self.low)

    def discontinuities(self, t0: float, t1: float) -> np.ndarray:
        lo, hi = np.searchsorted(self._edges, [t0, t1], side="right")
        return self._edges[lo:hi]


@dataclass(frozen=True)
class Constant:
    """No intensity change."""

    value: float = 1.0

    def gains(self, times: np.ndarray) -> np.ndarray:
        return np.full(np.shape(times), self.value)

    def discontinuities(self, t0: float, t1: float) -> np.ndarray:
        return np.zeros(0)


@dataclass(frozen=True)
class Gate:
    """Another modulation, but only within [start_s, end_s): the layer is dark outside (scene sequences)."""

    inner: Blink | IrregularBlink | Constant
    start_s: float = 0.0
    end_s: float = float("inf")

    def gains(self, times: np.ndarray) -> np.ndarray:
        t = np.asarray(times, np.float64)
        return np.where((t >= self.start_s) & (t < self.end_s), self.inner.gains(t), 0.0)

    def discontinuities(self, t0: float, t1: float) -> np.ndarray:
        inner = self.inner.discontinuities(max(t0, self.start_s), min(t1, self.end_s))
        own = np.array([b for b in (self.start_s, self.end_s) if t0 < b <= t1])
        return np.sort(np.concatenate([inner, own]))


@dataclass(frozen=True)
class Scanned:
    """Another modulation reaching a texture's rows band by band over `scan_s`, top to bottom.

    A monitor refreshes its rows in turn (an LCD at 60 Hz takes most of its 16.7 ms frame), so a
    blink reaches the bottom of the screen later than the top. `gains` gives one column per band;
    each band switches at once, at a time the event simulator steps to exactly.
    """

    inner: Blink | IrregularBlink | Constant | Gate
    scan_s: float
    bands: int = 24

    def delays(self) -> np.ndarray:
        return self.scan_s * (np.arange(self.bands) + 0.5) / self.bands

    def gains(self, times: np.ndarray) -> np.ndarray:
        """(len(times), bands)."""
        return self.inner.gains(np.asarray(times, np.float64).reshape(-1, 1) - self.delays()[None, :])

    def discontinuities(self, t0: float, t1: float) -> np.ndarray:
        return np.unique(np.concatenate([self.inner.discontinuities(t0 - d, t1 - d) + d for d in self.delays()]))
