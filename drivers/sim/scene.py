"""A scene: textured layers that move, occlude each other and blink, rendered at any time.

Everything is rendered in RS image coordinates (pixels of the RS camera) as float32 linear
intensity. Two ways to render, both exact for the motion model:

* `render_rows(row_times)`: the RS grid with each row at its own time (rolling shutter);
* `render_view(view_to_image, size, t)`: any other pixel grid (the event camera's, through its
  homography) at one instant; `render_view(identity)` is the global-shutter truth.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from drivers.sim.motion import Blink, Constant, PoseSequence, SmoothMotion

__all__ = ["BladeLayer", "Scene", "TextureLayer"]

Motion = SmoothMotion | PoseSequence
Modulation = Blink | Constant


@dataclass(frozen=True)
class TextureLayer:
    """A texture (with optional alpha for a foreground object) carried by a motion."""

    texture: np.ndarray
    motion: Motion
    alpha: np.ndarray | None = None  # (h, w) in [0, 1]; None = opaque everywhere (a background)
    modulation: Modulation = field(default_factory=Constant)

    def _sample(self, image: np.ndarray, map_x: np.ndarray, map_y: np.ndarray, border: int) -> np.ndarray:
        return cv2.remap(image, map_x, map_y, cv2.INTER_LINEAR, borderMode=border, borderValue=0)

    def rows(self, xs: np.ndarray, ys: np.ndarray, row_times: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """Colour and alpha on the grid (xs (W,), ys (H,)) with row r at row_times[r]."""
        inv = np.linalg.inv(self.motion.matrices(row_times))  # image -> texture, one per row
        x = xs[None, :]
        y = ys[:, None]
        den = inv[:, 2, 0, None] * x + inv[:, 2, 1, None] * y + inv[:, 2, 2, None]
        map_x = ((inv[:, 0, 0, None] * x + inv[:, 0, 1, None] * y + inv[:, 0, 2, None]) / den).astype(np.float32)
        map_y = ((inv[:, 1, 0, None] * x + inv[:, 1, 1, None] * y + inv[:, 1, 2, None]) / den).astype(np.float32)
        color = self._sample(self.texture, map_x, map_y, cv2.BORDER_REFLECT_101)
        gain = self.modulation.gains(row_times).astype(np.float32)
        color = color * (gain[:, None, None] if color.ndim == 3 else gain[:, None])
        alpha = None if self.alpha is None else self._sample(self.alpha, map_x, map_y, cv2.BORDER_CONSTANT)
        return color, alpha

    def view(self, view_to_image: np.ndarray, size: tuple[int, int], t: float) -> tuple[np.ndarray, np.ndarray | None]:
        """Colour and alpha on a (width, height) grid whose pixels map to image px by `view_to_image`."""
        texture_from_view = np.linalg.inv(self.motion.matrices(np.array([t]))[0]) @ view_to_image
        flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
        color = cv2.warpPerspective(self.texture, texture_from_view, size, flags=flags,
                                    borderMode=cv2.BORDER_REFLECT_101)
        color = color * np.float32(self.modulation.gains(np.array([t]))[0])
        alpha = None if self.alpha is None else cv2.warpPerspective(
            self.alpha, texture_from_view, size, flags=flags, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        return color, alpha

    def max_speed(self, image_size: tuple[int, int]) -> float:
        return self.motion.max_speed(image_size)

    def discontinuities(self, t0: float, t1: float) -> np.ndarray:
        return np.concatenate([self.motion.discontinuities(t0, t1), self.modulation.discontinuities(t0, t1)])


@dataclass(frozen=True)
class BladeLayer:
    """A fan of `blades` dark blades of `radius` px spinning at `rev_per_s` about `center` (image px)."""

    center: tuple[float, float]
    radius: float
    rev_per_s: float
    blades: int = 3
    half_width_rad: float = 0.18
    value: float = 0.05

    def _alpha(self, x: np.ndarray, y: np.ndarray, t: np.ndarray) -> np.ndarray:
        dx, dy = x - self.center[0], y - self.center[1]
        r = np.hypot(dx, dy)
        sector = 2 * np.pi / self.blades
        angle = np.mod(np.arctan2(dy, dx) - 2 * np.pi * self.rev_per_s * t + sector / 2, sector) - sector / 2
        # Soft one-pixel edges, so motion is continuous at the pixel scale (as optics make it).
        side = np.clip(self.half_width_rad * r - np.abs(angle) * r + 0.5, 0, 1)
        rim = np.clip(self.radius - r + 0.5, 0, 1)
        return (side * rim).astype(np.float32)

    def rows(self, xs: np.ndarray, ys: np.ndarray, row_times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        alpha = self._alpha(xs[None, :], ys[:, None], np.asarray(row_times)[:, None])
        return np.full_like(alpha, self.value), alpha

    def view(self, view_to_image: np.ndarray, size: tuple[int, int], t: float) -> tuple[np.ndarray, np.ndarray]:
        u, v = np.meshgrid(np.arange(size[0], dtype=np.float64), np.arange(size[1], dtype=np.float64))
        den = view_to_image[2, 0] * u + view_to_image[2, 1] * v + view_to_image[2, 2]
        x = (view_to_image[0, 0] * u + view_to_image[0, 1] * v + view_to_image[0, 2]) / den
        y = (view_to_image[1, 0] * u + view_to_image[1, 1] * v + view_to_image[1, 2]) / den
        alpha = self._alpha(x, y, np.float64(t))
        return np.full_like(alpha, self.value), alpha

    def max_speed(self, image_size: tuple[int, int]) -> float:
        return 2 * np.pi * abs(self.rev_per_s) * self.radius

    def discontinuities(self, t0: float, t1: float) -> np.ndarray:
        return np.zeros(0)


Layer = TextureLayer | BladeLayer


@dataclass(frozen=True)
class Scene:
    """Layers back to front over an RS image of `size` = (width, height); the first is opaque.

    `name` and `params` say how it was made (for session metadata).
    """

    size: tuple[int, int]
    layers: tuple[Layer, ...]
    name: str = "custom"
    params: dict = field(default_factory=dict)

    @property
    def channels(self) -> int:
        first = self.layers[0]
        return 3 if isinstance(first, TextureLayer) and first.texture.ndim == 3 else 1

    def _composite(self, parts: list[tuple[np.ndarray, np.ndarray | None]]) -> np.ndarray:
        out = parts[0][0].astype(np.float32, copy=True)
        for color, alpha in parts[1:]:
            a = alpha[..., None] if out.ndim == 3 else alpha
            c = color if color.ndim == out.ndim else (color[..., None] if out.ndim == 3 else color.mean(-1))
            out += a * (c - out)
        return out

    def render_rows(self, row_times: np.ndarray) -> np.ndarray:
        """(H, W[, 3]) image on the RS grid, row r rendered at row_times[r] (seconds)."""
        w, h = self.size
        row_times = np.asarray(row_times, np.float64)
        xs, ys = np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64)
        return self._composite([layer.rows(xs, ys, row_times) for layer in self.layers])

    def render_view(self, view_to_image: np.ndarray, size: tuple[int, int], t: float) -> np.ndarray:
        """(height, width[, 3]) image of another camera whose pixel (u, v) sees image point view_to_image (u, v)."""
        return self._composite([layer.view(view_to_image, size, t) for layer in self.layers])

    def render(self, t: float) -> np.ndarray:
        """The global-shutter image at time t on the RS grid (the ground truth)."""
        return self.render_view(np.eye(3), self.size, t)

    def max_speed(self) -> float:
        return max(layer.max_speed(self.size) for layer in self.layers)

    def discontinuities(self, t0: float, t1: float) -> np.ndarray:
        """Times in (t0, t1] where the image jumps (blinks, pose switches), sorted."""
        found = [layer.discontinuities(t0, t1) for layer in self.layers]
        return np.unique(np.concatenate(found)) if found else np.zeros(0)
