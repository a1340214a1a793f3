"""Scene textures: real photographs shipped inside scikit-image, and procedural images.

All textures are float32 linear intensity in [0, 1], (H, W) or (H, W, 3). Nothing is downloaded:
we read only the image files that the scikit-image wheel carries in `skimage/data/`, or an image
file named as `file:PATH` (a photograph collection installed on the machine, `inference.photos`),
of which each seed takes its own crop.
"""

from __future__ import annotations

from importlib import resources

import cv2
import numpy as np

from drivers.interface import LUMA_WEIGHTS

__all__ = ["FILE_TEXTURE", "PHOTOS", "TEXTURES", "charuco_board_image", "dead_leaves", "facade", "is_texture",
           "load_texture"]

# Photographs bundled in the scikit-image wheel (no network needed).
PHOTOS = {
    "astronaut": "astronaut.png", "brick": "brick.png", "camera": "camera.png", "chelsea": "chelsea.png",
    "coffee": "coffee.png", "coins": "coins.png", "grass": "grass.png", "gravel": "gravel.png",
    "hubble": "hubble_deep_field.jpg", "moon": "moon.png", "page": "page.png", "retina": "retina.jpg",
    "rocket": "rocket.jpg", "text": "text.png", "motorcycle": "motorcycle_left.png",
}
TEXTURES = (*PHOTOS, "dead_leaves", "checker", "facade")
FILE_TEXTURE = "file:"  # prefix of a texture that is an image file's path


def is_texture(name: str) -> bool:
    """A name `load_texture` knows, or an image file named with the `file:` prefix."""
    return name in TEXTURES or name.startswith(FILE_TEXTURE)


def _file_texture(path: str, size: tuple[int, int] | None, color: bool, seed: int) -> np.ndarray:
    """A seeded crop (a quarter of the image's area up to all of it, of `size`'s aspect) of an image file."""
    raw = cv2.imread(path, cv2.IMREAD_COLOR)
    if raw is None:
        raise ValueError(f"load_texture: {path}: not a readable image file")
    raw = cv2.cvtColor(raw, cv2.COLOR_BGR2RGB if color else cv2.COLOR_BGR2GRAY)
    if size is not None:
        rng = np.random.default_rng([seed, 17])
        h, w = raw.shape[:2]
        aspect = size[1] / size[0]
        ch = int(min(h, w / aspect) * np.sqrt(rng.uniform(0.25, 1.0)))
        cw = min(w, int(round(ch * aspect)))
        y0, x0 = int(rng.integers(0, h - ch + 1)), int(rng.integers(0, w - cw + 1))
        raw = raw[y0:y0 + ch, x0:x0 + cw]
    return _srgb_to_linear(raw)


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


def facade(size: tuple[int, int], *, seed: int = 0) -> np.ndarray:
    """A colour street of buildings under a sky: walls, window grids, pillars and lamp posts.

    Made for showing rolling shutter: its many long verticals lean visibly under a horizontal pan.

    Args:
        size: (height, width) in pixels.
    """
    h, w = size
    rng = np.random.default_rng(seed)
    yy = np.linspace(0.0, 1.0, h, dtype=np.float32)[:, None, None]
    img = np.broadcast_to((1 - yy) * np.float32([0.35, 0.55, 0.95]) + yy * np.float32([0.75, 0.85, 1.0]),
                          (h, w, 3)).copy()  # sky: deeper blue overhead
    walls = ([0.55, 0.18, 0.12], [0.85, 0.72, 0.50], [0.45, 0.47, 0.50], [0.20, 0.45, 0.42], [0.80, 0.55, 0.25],
             [0.90, 0.88, 0.82])
    street = int(0.9 * h)
    x = 0
    while x < w:
        bw = int(rng.uniform(0.12, 0.3) * h * 2)
        top = int(rng.uniform(0.08, 0.35) * h)
        wall = np.float32(walls[rng.integers(len(walls))]) * np.float32(rng.uniform(0.8, 1.1))
        cv2.rectangle(img, (x, top), (x + bw - 1, street), wall.tolist(), -1)
        cv2.rectangle(img, (x, top), (x + 5, street), (wall * 0.55).tolist(), -1)  # a shaded corner pillar
        cv2.rectangle(img, (x, top), (x + bw - 1, top + 6), (wall * 0.7).tolist(), -1)  # cornice
        pitch_x, pitch_y = int(rng.uniform(0.09, 0.14) * h), int(rng.uniform(0.1, 0.14) * h)
        glass = np.float32([0.10, 0.16, 0.28]) * np.float32(rng.uniform(0.7, 1.3))
        for wy in range(top + pitch_y // 2 + 6, street - pitch_y, pitch_y):
            for wx in range(x + pitch_x // 2 + 6, x + bw - pitch_x // 2, pitch_x):
                lit = rng.random() < 0.15  # a few lit windows
                colour = [0.95, 0.85, 0.45] if lit else glass.tolist()
                cv2.rectangle(img, (wx, wy), (wx + pitch_x // 2, wy + int(pitch_y * 0.6)), colour, -1)
                cv2.rectangle(img, (wx, wy), (wx + pitch_x // 2, wy + int(pitch_y * 0.6)), (wall * 0.4).tolist(), 1)
        x += bw
    img[street:] = np.float32([0.18, 0.18, 0.2])
    img[street:street + 3] = np.float32([0.8, 0.8, 0.75])  # kerb line
    for px in range(int(rng.uniform(0, 0.4) * h), w, int(0.9 * h)):  # lamp posts in front of the walls
        cv2.rectangle(img, (px, int(0.3 * h)), (px + 3, street + 2), (0.05, 0.06, 0.05), -1)
        cv2.rectangle(img, (px - 10, int(0.3 * h) - 4), (px + 13, int(0.3 * h)), (0.05, 0.06, 0.05), -1)
    return np.clip(img, 0.0, 1.0)


def load_texture(name: str, *, size: tuple[int, int] | None = None, color: bool = False, seed: int = 0) -> np.ndarray:
    """A texture by name (see `TEXTURES`), optionally resized to `size` = (height, width).

    Raises:
        ValueError: unknown name.
    """
    if name == "dead_leaves":
        img = dead_leaves(size or (1024, 1024), seed=seed, color=color)
    elif name == "facade":
        img = facade(size or (720, 2880), seed=seed)
        img = img if color else img @ LUMA_WEIGHTS
    elif name == "checker":
        img = _checker(size or (1024, 1024))
        img = np.dstack([img] * 3) if color else img
    elif name.startswith(FILE_TEXTURE):
        img = _file_texture(name[len(FILE_TEXTURE):], size, color, seed)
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
