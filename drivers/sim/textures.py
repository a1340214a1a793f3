"""Scene textures: real photographs shipped inside scikit-image, and procedural images.

All textures are float32 linear intensity in [0, 1], (H, W) or (H, W, 3). Nothing is downloaded:
we read only the image files that the scikit-image wheel carries in `skimage/data/`.
"""

from __future__ import annotations

from importlib import resources

import cv2
import numpy as np

__all__ = ["PHOTOS", "TEXTURES", "charuco_board_image", "dead_leaves", "load_texture"]

# Photographs bundled in the scikit-image wheel (no network needed).
PHOTOS = {
    "astronaut": "astronaut.png", "brick": "brick.png", "camera": "camera.png", "chelsea": "chelsea.png",
    "coffee": "coffee.png", "coins": "coins.png", "grass": "grass.png", "gravel": "gravel.png",
    "hubble": "hubble_deep_field.jpg", "moon": "moon.png", "page": "page.png", "retina": "retina.jpg",
    "rocket": "rocket.jpg", "text": "text.png", "motorcycle": "motorcycle_left.png",
}
TEXTURES = (*PHOTOS, "dead_leaves", "checker")


def _srgb_to_linear(img: np.ndarray) -> np.ndarray:
    img = img.astype(np.float32) / 255.0
    return np.where(img <= 0.04045, img / 12.92, ((img + 0.055) / 1.055) ** 2.4).astype(np.float32)


def dead_leaves(size: tuple[int, int], *, seed: int = 0, color: bool = False, density: float = 0.0015,
                r_min: float = 6.0, r_max: float = 120.0) -> np.ndarray:
    """Procedural "dead leaves" image: overlapping discs with power-law radii (natural-image statistics).

    Args:
        size: (height, width) in pixels.
        density: leaves per pixel of area; large leaves are laid first, small ones on top, so the
            plane is covered and detail exists at every scale.
    """
    h, w = size
    rng = np.random.default_rng(seed)
    n_leaves = int(density * (h + 2 * r_max) * (w + 2 * r_max))
    img = np.full((h, w, 3) if color else (h, w), rng.uniform(0.1, 0.9), np.float32)
    # Radius density ~ r^-3 (scale invariance), sampled by inverse CDF.
    u = rng.random(n_leaves)
    radii = np.sort(1.0 / np.sqrt(u / r_min**2 + (1 - u) / r_max**2))[::-1]
    xs, ys = rng.uniform(-r_max, w + r_max, n_leaves), rng.uniform(-r_max, h + r_max, n_leaves)
    values = rng.uniform(0.1, 0.9, (n_leaves, 3 if color else 1))
    for x, y, r, value in zip(xs, ys, radii, values, strict=True):
        cv2.circle(img, (int(x), int(y)), int(r), value.tolist() if color else float(value[0]), -1, cv2.LINE_AA)
    return img


def _checker(size: tuple[int, int], square: int = 32) -> np.ndarray:
    yy, xx = np.mgrid[:size[0], :size[1]]
    return np.where((xx // square + yy // square) % 2 == 0, 0.85, 0.1).astype(np.float32)


def load_texture(name: str, *, size: tuple[int, int] | None = None, color: bool = False, seed: int = 0) -> np.ndarray:
    """A texture by name (see `TEXTURES`), optionally resized to `size` = (height, width).

    Raises:
        ValueError: unknown name.
    """
    if name == "dead_leaves":
        img = dead_leaves(size or (1024, 1024), seed=seed, color=color)
    elif name == "checker":
        img = _checker(size or (1024, 1024))
        img = np.dstack([img] * 3) if color else img
    elif name in PHOTOS:
        path = resources.files("skimage.data") / PHOTOS[name]
        raw = cv2.imdecode(np.frombuffer(path.read_bytes(), np.uint8), cv2.IMREAD_COLOR)
        if raw is None:
            raise ValueError(f"load_texture: could not read scikit-image's {PHOTOS[name]}")
        if not color:
            raw = cv2.cvtColor(raw, cv2.COLOR_BGR2GRAY)
        else:
            raw = cv2.cvtColor(raw, cv2.COLOR_BGR2RGB)
        img = _srgb_to_linear(raw)
    else:
        raise ValueError(f"load_texture: unknown texture {name!r}; known: {', '.join(TEXTURES)}")
    if size is not None and img.shape[:2] != tuple(size):
        img = cv2.resize(img, (size[1], size[0]), interpolation=cv2.INTER_AREA if img.shape[0] > size[0]
                         else cv2.INTER_CUBIC)
        img = np.clip(img, 0.0, 1.0)
    return np.ascontiguousarray(img, np.float32)


def charuco_board_image(*, squares: tuple[int, int] = (9, 6), dictionary: str = "DICT_4X4_50",
                        marker_ratio: float = 0.75, size: tuple[int, int] = (600, 900),
                        margin: int = 30) -> np.ndarray:
    """A ChArUco board as a float32 image (white 1.0, black 0.0) of `size` = (height, width)."""
    aruco = cv2.aruco
    board = aruco.CharucoBoard(squares, 1.0, marker_ratio, aruco.getPredefinedDictionary(getattr(aruco, dictionary)))
    img = board.generateImage((size[1], size[0]), marginSize=margin, borderBits=1)
    return img.astype(np.float32) / 255.0
