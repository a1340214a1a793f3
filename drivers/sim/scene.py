"""A scene: textured layers that move, occlude each other and blink, rendered at any time.

Everything is rendered in RS image coordinates (pixels of the RS camera) as float32 linear
intensity. Two ways to render, both exact for the motion model:

* `render_rows(row_times)`: the RS grid with each row at its own time (rolling shutter);
* `render_view(view_to_image, size, t)`: any other pixel grid (the event camera's, through its
  homography) at one instant; `render_view(identity)` is the global-shutter truth.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass, field

import cv2
import numba as nb
import numpy as np

from drivers.interface import LUMA_WEIGHTS
from drivers.sim.motion import Blink, Constant, Gate, PoseSequence, Scanned, SmoothMotion

__all__ = ["BladeLayer", "Scene", "TextureLayer"]

Motion = SmoothMotion | PoseSequence
Modulation = Blink | Constant | Gate | Scanned
# What a layer contributes: colour before its brightness, the brightness (a number, one per row or one per pixel),
# alpha (None = opaque) and the (x, y) offset of that patch; None when the layer is outside the view.
# Colour and alpha stay unscaled so that a layer held still hands back the very same arrays.
Part = tuple[np.ndarray, np.float32 | np.ndarray, np.ndarray | None, tuple[int, int]] | None


def _bounding_box(view_from_texture: np.ndarray, shape: tuple[int, ...], size: tuple[int, int]):
    """Pixel box (x0, y0, w, h) of the view that a texture's footprint covers, or None if outside."""
    h, w = shape[:2]
    corners = np.array([[0, 0, 1], [w - 1, 0, 1], [0, h - 1, 1], [w - 1, h - 1, 1]], np.float64).T
    p = view_from_texture @ corners
    if np.any(p[2] <= 0):  # behind the camera: no box, warp everything
        return 0, 0, size[0], size[1]
    xs, ys = p[0] / p[2], p[1] / p[2]
    x0, x1 = max(int(np.floor(xs.min())) - 2, 0), min(int(np.ceil(xs.max())) + 3, size[0])
    y0, y1 = max(int(np.floor(ys.min())) - 2, 0), min(int(np.ceil(ys.max())) + 3, size[1])
    if x1 <= x0 or y1 <= y0:
        return None
    return x0, y0, x1 - x0, y1 - y0


class _LastWarp:
    """The last warp of a layer for each output grid, reused while the layer's mapping stays the same.

    A board between pose switches, a wall or an LED stripe holds still while only its brightness
    changes: without this the event camera re-warped them at every sample (most of a calibration
    session's simulation time). The result is the same computation's, so rendering is unchanged.
    One slot per grid (RS rows, event sensor, truth), each a tuple swapped whole: safe for the
    simulator's threads, which render different grids.
    """

    def __init__(self) -> None:
        self._slots: dict = {}

    def get(self, grid, mapping: bytes, warp):
        slot = self._slots.get(grid)
        if slot is not None and slot[0] == mapping:
            return slot[1]
        result = warp()
        self._slots[grid] = (mapping, result)
        return result


def _read_only(*arrays):
    """Cached warps are handed out again and again: no caller may change them in place."""
    for a in arrays:
        if a is not None:
            a.flags.writeable = False
    return arrays


@dataclass(frozen=True)
class TextureLayer:
    """A texture (with optional alpha for a foreground object) carried by a motion."""

    texture: np.ndarray
    motion: Motion
    alpha: np.ndarray | None = None  # (h, w) in [0, 1]; None = opaque everywhere (a background)
    modulation: Modulation = field(default_factory=Constant)
    _warps: _LastWarp = field(default_factory=_LastWarp, init=False, repr=False, compare=False)

    def _sample(self, image: np.ndarray, map_x: np.ndarray, map_y: np.ndarray, border: int) -> np.ndarray:
        return cv2.remap(image, map_x, map_y, cv2.INTER_LINEAR, borderMode=border, borderValue=0)

    def rows(self, xs: np.ndarray, ys: np.ndarray, row_times: np.ndarray) -> Part:
        """Colour and alpha on the grid (xs (W,), ys (H,)) with row r at row_times[r]."""
        inv = np.linalg.inv(self.motion.matrices(row_times))  # image -> texture, one per row

        def warp() -> tuple[np.ndarray, np.ndarray | None]:
            x = xs[None, :]
            y = ys[:, None]
            den = inv[:, 2, 0, None] * x + inv[:, 2, 1, None] * y + inv[:, 2, 2, None]
            map_x = ((inv[:, 0, 0, None] * x + inv[:, 0, 1, None] * y + inv[:, 0, 2, None]) / den).astype(np.float32)
            map_y = ((inv[:, 1, 0, None] * x + inv[:, 1, 1, None] * y + inv[:, 1, 2, None]) / den).astype(np.float32)
            color = self._sample(self.texture, map_x, map_y, cv2.BORDER_REFLECT_101)
            alpha = None if self.alpha is None else self._sample(self.alpha, map_x, map_y, cv2.BORDER_CONSTANT)
            bands = None if self._bands is None else cv2.remap(self._bands, map_x, map_y, cv2.INTER_NEAREST,
                                                               borderMode=cv2.BORDER_REPLICATE).astype(np.intp)
            return _read_only(color, alpha, bands)

        grid = ("rows", xs.tobytes(), ys.tobytes())
        color, alpha, bands = self._warps.get(grid, inv.tobytes(), warp)
        gains = self.modulation.gains(row_times).astype(np.float32)
        if bands is not None:  # a scanned brightness: each pixel's band at its row's time
            gains = gains[np.arange(len(row_times))[:, None], bands]
        return color, gains, alpha, (0, 0)

    @functools.cached_property
    def _bands(self) -> np.ndarray | None:
        """With a `Scanned` modulation, each texel's band (float32, for warping); else None."""
        if not isinstance(self.modulation, Scanned):
            return None
        rows, cols = self.texture.shape[:2]
        band = (np.arange(rows) * self.modulation.bands // rows).astype(np.float32)
        return np.ascontiguousarray(np.repeat(band[:, None], cols, axis=1))

    def view(self, view_to_image: np.ndarray, size: tuple[int, int], t: float) -> Part:
        """Colour and alpha on a (width, height) grid whose pixels map to image px by `view_to_image`.

        A foreground object is only warped inside its bounding box: the returned part says where.
        """
        texture_from_view = np.linalg.inv(self.motion.matrices(np.array([t]))[0]) @ view_to_image

        def warp() -> Part:
            x0, y0, w, h = 0, 0, size[0], size[1]
            matrix = texture_from_view
            if self.alpha is not None:
                box = _bounding_box(np.linalg.inv(matrix), self.alpha.shape, size)
                if box is None:
                    return None
                x0, y0, w, h = box
                matrix = matrix @ np.array([[1.0, 0, x0], [0, 1, y0], [0, 0, 1]])
            flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
            color = cv2.warpPerspective(self.texture, matrix, (w, h), flags=flags, borderMode=cv2.BORDER_REFLECT_101)
            alpha = None if self.alpha is None else cv2.warpPerspective(
                self.alpha, matrix, (w, h), flags=flags, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
            bands = None if self._bands is None else cv2.warpPerspective(
                self._bands, matrix, (w, h), flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                borderMode=cv2.BORDER_REPLICATE).astype(np.intp)
            color, alpha, bands = _read_only(color, alpha, bands)
            return color, alpha, (x0, y0), bands

        part = self._warps.get(("view", tuple(size), view_to_image.tobytes()), texture_from_view.tobytes(), warp)
        if part is None:
            return None
        color, alpha, offset, bands = part
        gain = self.modulation.gains(np.array([t]))[0]
        gain = np.float32(gain) if bands is None else gain.astype(np.float32)[bands]
        return color, gain, alpha, offset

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
    value: float = 0.12
    edge_px: float = 2.0

    def _polar(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        dx, dy = x - self.center[0], y - self.center[1]
        return np.hypot(dx, dy).astype(np.float32), np.arctan2(dy, dx).astype(np.float32)

    def _alpha(self, r: np.ndarray, theta: np.ndarray, t: np.ndarray) -> np.ndarray:
        turn = np.asarray(2 * np.pi * self.rev_per_s * t, np.float64) % (2 * np.pi)
        r, theta, turn = (np.ascontiguousarray(a) for a in np.broadcast_arrays(r, theta, turn.astype(np.float32)))
        out = np.empty(r.shape, np.float32)
        _blade_alpha(r.reshape(-1), theta.reshape(-1), turn.reshape(-1), out.reshape(-1),
                     2 * np.pi / self.blades, self.half_width_rad, self.radius, self.edge_px)
        return out

    def rows(self, xs: np.ndarray, ys: np.ndarray, row_times: np.ndarray) -> Part:
        r, theta = self._polar(xs[None, :], ys[:, None])
        alpha = self._alpha(r, theta, np.asarray(row_times)[:, None])
        return np.full_like(alpha, self.value), np.float32(1.0), alpha, (0, 0)

    def view(self, view_to_image: np.ndarray, size: tuple[int, int], t: float) -> Part:
        polar = _view_polar(self, view_to_image.tobytes(), size)
        if polar is None:
            return None
        r, theta, offset = polar
        alpha = self._alpha(r, theta, np.float64(t))
        return np.full_like(alpha, self.value), np.float32(1.0), alpha, offset

    def max_speed(self, image_size: tuple[int, int]) -> float:
        return 2 * np.pi * abs(self.rev_per_s) * self.radius

    def discontinuities(self, t0: float, t1: float) -> np.ndarray:
        return np.zeros(0)


@nb.njit(cache=True, nogil=True)
def _blade_alpha(r, theta, turn, out, sector, half_width, radius, edge_px):
    # Edges blurred over about two pixels, as optics deliver them: keeps the log-intensity
    # gradient (and so the event simulator's step count) finite at the dark blade's edge.
    reach = radius + edge_px
    for i in range(r.shape[0]):
        ri = r[i]
        if ri >= reach:
            out[i] = 0.0
            continue
        f = (theta[i] - turn[i]) / sector
        a = (f - np.floor(f + 0.5)) * sector
        side = min(max((half_width * ri - abs(a) * ri) / edge_px + 0.5, 0.0), 1.0)
        rim = min(max((radius - ri) / edge_px + 0.5, 0.0), 1.0)
        out[i] = side * rim


@functools.lru_cache(maxsize=8)
def _view_polar(blade: BladeLayer, matrix: bytes, size: tuple[int, int]):
    """Polar coordinates about the hub of the view's pixels that the fan can cover, and where that box is.

    Fixed for a view, so computed once; None when the fan is outside it. Outside the box the blades'
    alpha is 0, so rendering only the box gives the same image for less work.
    """
    view_to_image = np.frombuffer(matrix, np.float64).reshape(3, 3)
    u, v = np.meshgrid(np.arange(size[0], dtype=np.float64), np.arange(size[1], dtype=np.float64))
    den = view_to_image[2, 0] * u + view_to_image[2, 1] * v + view_to_image[2, 2]
    x = (view_to_image[0, 0] * u + view_to_image[0, 1] * v + view_to_image[0, 2]) / den
    y = (view_to_image[1, 0] * u + view_to_image[1, 1] * v + view_to_image[1, 2]) / den
    r, theta = blade._polar(x, y)
    rows, cols = np.nonzero(r < blade.radius + blade.edge_px)
    if not len(rows):
        return None
    y0, y1, x0, x1 = rows.min(), rows.max() + 1, cols.min(), cols.max() + 1
    return (np.ascontiguousarray(r[y0:y1, x0:x1]), np.ascontiguousarray(theta[y0:y1, x0:x1]),
            (int(x0), int(y0)))


Layer = TextureLayer | BladeLayer


def _same_parts(old: list[Part], new: list[Part]) -> bool:
    """Whether two renders' layers are the very same arrays at the same brightness (nothing changed)."""
    for a, b in zip(old, new, strict=True):
        if a is None or b is None:
            if a is not b:
                return False
        elif a[0] is not b[0] or a[2] is not b[2] or a[3] != b[3] or not np.array_equal(a[1], b[1]):
            return False
    return True


@dataclass(frozen=True)
class Scene:
    """Layers back to front over an RS image of `size` = (width, height); the first is opaque.

    `name` and `params` say how it was made (for session metadata).
    """

    size: tuple[int, int]
    layers: tuple[Layer, ...]
    name: str = "custom"
    params: dict = field(default_factory=dict)
    _last_views: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    @property
    def channels(self) -> int:
        first = self.layers[0]
        return 3 if isinstance(first, TextureLayer) and first.texture.ndim == 3 else 1

    def _composite(self, parts: list[Part]) -> np.ndarray:
        out = None
        for part in parts:
            if part is None:
                continue
            color, gain, alpha, (x0, y0) = part
            if np.ndim(gain) == 1:  # one brightness per row
                gain = gain[:, None]
            if np.ndim(gain) and color.ndim == 3:
                gain = gain[..., None]
            color = color * gain
            if out is None:  # the first layer is opaque and covers the view
                out = color.astype(np.float32, copy=False)
                continue
            h, w = alpha.shape
            region = out[y0:y0 + h, x0:x0 + w]
            a = alpha[..., None] if out.ndim == 3 else alpha
            c = color if color.ndim == out.ndim else (color[..., None] if out.ndim == 3 else color.mean(-1))
            region += a * (c - region)
        return out

    def render_rows(self, row_times: np.ndarray) -> np.ndarray:
        """(H, W[, 3]) image on the RS grid, row r rendered at row_times[r] (seconds)."""
        w, h = self.size
        row_times = np.asarray(row_times, np.float64)
        xs, ys = np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64)
        return self._composite([layer.rows(xs, ys, row_times) for layer in self.layers])

    def render_view(self, view_to_image: np.ndarray, size: tuple[int, int], t: float) -> np.ndarray:
        """(height, width[, 3]) image of another camera whose pixel (u, v) sees image point view_to_image (u, v).

        Read-only: while nothing in view moves or changes brightness, the same image object comes back
        (the event simulator then knows, without comparing pixels, that no event can fire).
        """
        parts = [layer.view(view_to_image, size, t) for layer in self.layers]
        grid = (tuple(size), view_to_image.tobytes())
        last = self._last_views.get(grid)
        if last is not None and _same_parts(last[0], parts):
            return last[1]
        image = self._composite(parts)
        image.flags.writeable = False
        self._last_views[grid] = (parts, image)
        return image

    @functools.cached_property
    def luma(self) -> Scene:
        """This scene in Rec. 709 luma, for a mono sensor (the event camera).

        Warping, brightness and blending are all linear, so it renders the luma of the colour image
        (to float rounding) for a third of the work. A mono scene is its own luma.
        """
        if self.channels == 1:
            return self
        layers = tuple(dataclasses.replace(layer, texture=np.ascontiguousarray(layer.texture @ LUMA_WEIGHTS))
                       if isinstance(layer, TextureLayer) and layer.texture.ndim == 3 else layer
                       for layer in self.layers)
        return Scene(size=self.size, layers=layers, name=self.name, params=self.params)

    def render(self, t: float) -> np.ndarray:
        """The global-shutter image at time t on the RS grid (the ground truth)."""
        return self.render_view(np.eye(3), self.size, t)

    def max_speed(self) -> float:
        return max(layer.max_speed(self.size) for layer in self.layers)

    def discontinuities(self, t0: float, t1: float) -> np.ndarray:
        """Times in (t0, t1] where the image jumps (blinks, pose switches), sorted."""
        found = [layer.discontinuities(t0, t1) for layer in self.layers]
        return np.unique(np.concatenate(found)) if found else np.zeros(0)
