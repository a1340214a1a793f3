"""The catalogue of simulated scenes, by name, with their parameters.

| name | what moves | what it is for |
|---|---|---|
| pan | a textured plane: translation, rotation and zoom, with hand shake | RS skew, training data |
| translate | a textured plane, pure horizontal translation | the analytic skew check |
| objects | a slow pan behind independently moving foreground objects | intra-frame occlusion |
| blade | a fast rotating fan in front of a still background | strong non-rigid RS distortion |
| crossing | one or two large objects crossing a still background fast | occlusion and disocclusion at speed |
| city | a fast pan along a colour street of buildings, a spinning fan in front | showing RS bend (`rig demo`) |
| static | nothing | zero-event check |
| charuco | a blinking ChArUco board on a monitor, in several poses | homography calibration |
| led | a vertical stripe of wall lit by a blinking LED | line-time calibration |
| calibration | the board for 6 s (poses over the field, unlocked blinks), then the LED | `rig calibrate all` |
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from drivers.sim.motion import Blink, Gate, IrregularBlink, PoseSequence, Scanned, SmoothMotion, placement
from drivers.sim.scene import BladeLayer, Scene, TextureLayer
from drivers.sim.textures import FILE_TEXTURE, TEXTURES, charuco_board_image, is_texture, load_texture

__all__ = ["MONITOR_SCENES", "OBJECT_SCENES", "SCENES", "make_scene"]

_OPTICAL_BLUR_SIGMA = 0.8  # px: real lenses never deliver texel-sharp edges


def _background(texture: str, size: tuple[int, int], seed: int, color: bool, margin: float = 2.5) -> np.ndarray:
    w, h = size
    tex = load_texture(texture, size=(int(h * margin), int(w * margin)), color=color, seed=seed)
    return cv2.GaussianBlur(tex, (0, 0), _OPTICAL_BLUR_SIGMA)


def _disc_sprite(texture: np.ndarray, radius: int) -> tuple[np.ndarray, np.ndarray]:
    """A round object cut from a texture; lifted off black and blurred like any optical image."""
    d = 2 * radius + 7
    tex = 0.05 + 0.9 * cv2.resize(texture, (d, d), interpolation=cv2.INTER_AREA)
    yy, xx = np.mgrid[:d, :d] - (d - 1) / 2
    alpha = np.clip(radius - np.hypot(xx, yy) + 0.5, 0, 1).astype(np.float32)
    blur = (0, 0), _OPTICAL_BLUR_SIGMA
    return np.ascontiguousarray(cv2.GaussianBlur(tex, *blur)), cv2.GaussianBlur(alpha, *blur)


def _box_alpha(d: int, aspect: float) -> np.ndarray:
    """An anti-aliased rectangle alpha in a d x d disc sprite square: its height, `aspect` times its width."""
    half_w, half_h = min(d / 2 - 3, (d / 2 - 3) * aspect), min(d / 2 - 3, (d / 2 - 3) / aspect)
    yy, xx = np.mgrid[:d, :d] - (d - 1) / 2
    box = np.clip(np.minimum(half_w - np.abs(xx), half_h - np.abs(yy)) + 0.5, 0, 1).astype(np.float32)
    return cv2.GaussianBlur(box, (0, 0), _OPTICAL_BLUR_SIGMA)


@dataclass(frozen=True)
class _Request:
    """What `make_scene` was asked for, handed to the scene's builder."""

    size: tuple[int, int]
    seed: int
    speed: float
    texture: str
    color: bool
    blink_hz: float
    led_hz: float
    board: dict
    monitor_scan_s: float
    board_avoids: str
    pose_s: float
    meet_s: float
    sprite_source: str
    rng: np.random.Generator  # one stream per scene, drawn from in the builder's order

    @property
    def center(self) -> tuple[float, float]:
        return (self.size[0] - 1) / 2, (self.size[1] - 1) / 2

    def plane(self, **motion) -> TextureLayer:
        """The background texture on a plane carried by `motion` (SmoothMotion's arguments)."""
        tex = _background(self.texture, self.size, self.seed, self.color)
        return TextureLayer(tex, SmoothMotion(base=placement(tex.shape, self.size), center=self.center, **motion))

    def mover(self, tex: np.ndarray, alpha: np.ndarray, at: tuple[float, float], velocity: tuple[float, float],
              angular_velocity: float) -> TextureLayer:
        """An object that passes `at` (image px) at `meet_s`, moving at `velocity` px/s."""
        start = (at[0] - velocity[0] * self.meet_s, at[1] - velocity[1] * self.meet_s)
        motion = SmoothMotion(base=placement(tex.shape, self.size, center=start), center=start, velocity=velocity,
                              angular_velocity=angular_velocity)
        return TextureLayer(tex, motion, alpha=alpha)

    def sprite_texture(self, k: int) -> np.ndarray:
        """Object k's texture: a crop of `sprite_source`, or of the background's own texture, so a scene
        never shows a texture outside its split (training scenes would otherwise show the held-out ones)."""
        name = self.sprite_source or self.texture
        if name.startswith(FILE_TEXTURE):
            return load_texture(name, size=(256, 256), color=self.color, seed=self.seed * 3 + k + 1)
        source = load_texture(name, size=(512, 512), color=self.color, seed=self.seed * 3 + k + 1)
        y, x = np.random.default_rng([self.seed, k]).integers(0, 257, size=2)
        return source[y:y + 256, x:x + 256]


# A builder gives a scene's layers (back to front) and the parameters its metadata adds.
Built = tuple[tuple, dict]


def make_scene(name: str, size: tuple[int, int], *, seed: int = 0, speed: float = 600.0, texture: str = "dead_leaves",
               color: bool = False, blink_hz: float = 4.0, led_hz: float = 200.0,
               board: dict | None = None, monitor_scan_s: float = 0.0, board_avoids: str = "",
               pose_s: float = 1.0, meet_s: float = 0.0, sprite_texture: str = "") -> Scene:
    """Build a named scene for an RS image of `size` = (width, height).

    Args:
        speed: typical image speed in px/s (translation of the background, objects, blade tips).
        texture: background texture, one of `textures.TEXTURES`.
        blink_hz: board blink rate (charuco); led_hz: LED square-wave rate (led).
        board: ChArUco options for `textures.charuco_board_image` (squares, dictionary, marker_ratio).
        monitor_scan_s: the board's monitor refreshes top to bottom in this long (charuco, calibration).
        board_avoids: calibration only: every board pose stays out of this quarter of the field (`QUARTERS`).
        pose_s: charuco, calibration: seconds the board is held in each of its six poses.
        meet_s: objects, crossing: the time (s) at which the moving objects are at their drawn places.
        sprite_texture: objects, crossing: the texture the objects are cut from ("": the background's).

    Raises:
        ValueError: unknown scene or texture.
    """
    if name not in SCENES:
        raise ValueError(f"make_scene: unknown scene {name!r}; known: {', '.join(SCENES)}")
    for given in (texture, sprite_texture or texture):
        if not is_texture(given):
            raise ValueError(f"make_scene: unknown texture {given!r}; known: {', '.join(TEXTURES)}")
    request = _Request(size, seed, speed, texture, color, blink_hz, led_hz, board or {}, monitor_scan_s,
                       board_avoids, pose_s, meet_s, sprite_texture, np.random.default_rng(seed))
    layers, extra = _BUILDERS[name](request)
    params = dict(seed=seed, speed=speed, texture=texture, color=color)
    params.update(extra)
    if monitor_scan_s and name in MONITOR_SCENES:
        params["monitor_scan_s"] = monitor_scan_s
    if board_avoids:
        params["board_avoids"] = board_avoids
    if sprite_texture and name in OBJECT_SCENES:
        params["sprite_texture"] = sprite_texture
    return Scene(size=size, layers=layers, name=name, params=params)


def _translate(r: _Request) -> Built:
    return (r.plane(velocity=(r.speed, 0.0)),), {}


def _static(r: _Request) -> Built:
    return (r.plane(),), {}


def _pan(r: _Request) -> Built:
    w, h = r.size
    direction = r.rng.uniform(0, 2 * np.pi)
    return (r.plane(velocity=(r.speed * np.cos(direction), r.speed * np.sin(direction)),
                    angular_velocity=float(r.rng.uniform(-0.3, 0.3)) * r.speed / max(w, h),
                    zoom_rate=float(r.rng.uniform(-0.2, 0.2)) * r.speed / max(w, h),
                    shake_px=2.0, shake_hz=float(r.rng.uniform(2, 6))),), {}


def _objects(r: _Request) -> Built:
    w, h = r.size
    layers = [r.plane(velocity=(0.15 * r.speed, 0.05 * r.speed))]
    for k in range(3):
        radius = int(r.rng.uniform(0.12, 0.22) * h)
        tex, alpha = _disc_sprite(r.sprite_texture(k), radius)
        at = (r.rng.uniform(0.2, 0.8) * w, r.rng.uniform(0.25, 0.75) * h)
        heading = r.rng.uniform(0, 2 * np.pi)
        layers.append(r.mover(tex, alpha, at, (r.speed * np.cos(heading), r.speed * np.sin(heading)),
                              float(r.rng.uniform(-2, 2))))
    return tuple(layers), {}


def _crossing(r: _Request) -> Built:
    """A still camera; one or two large objects (30 to 55 % of the height) cross the view at `speed`, at up to
    1.5 times it, each hiding and uncovering background as it goes: the benchmarks' object motion."""
    w, h = r.size
    layers = [r.plane()]
    for k in range(int(r.rng.integers(1, 3))):
        radius = int(r.rng.uniform(0.15, 0.275) * h)
        tex, alpha = _disc_sprite(r.sprite_texture(k), radius)
        if r.rng.random() < 0.5:  # a box as often as a disc: straight edges and corners occlude too
            aspect = float(r.rng.uniform(0.6, 1.4))
            alpha = _box_alpha(alpha.shape[0], aspect)
        at = (r.rng.uniform(0.25, 0.75) * w, r.rng.uniform(0.3, 0.7) * h)
        heading = r.rng.uniform(0, 2 * np.pi)
        speed = r.speed * float(r.rng.uniform(1.0, 1.5))
        layers.append(r.mover(tex, alpha, at, (speed * np.cos(heading), speed * np.sin(heading)),
                              float(r.rng.uniform(-1.5, 1.5))))
    return tuple(layers), {}


def _blade(r: _Request) -> Built:
    radius = 0.42 * min(r.size)
    rev_per_s = r.speed / (2 * np.pi * radius)
    return (r.plane(), BladeLayer(center=r.center, radius=radius, rev_per_s=rev_per_s, blades=3)), \
        {"rev_per_s": rev_per_s}


def _city(r: _Request) -> Built:
    layers = _city_layers(r.size, r.seed, r.color, r.speed)
    return layers, {"texture": "facade", "rev_per_s": layers[1].rev_per_s}


def _charuco(r: _Request) -> Built:
    layers, poses = _charuco_layers(r.size, r.rng, r.board, Blink(hz=r.blink_hz, low=_MONITOR_BLACK / _MONITOR_WHITE),
                                    scan_s=r.monitor_scan_s, hold_s=r.pose_s)
    return layers, {"blink_hz": r.blink_hz, "board": r.board, "poses": poses, "hold_s": r.pose_s}


def _led(r: _Request) -> Built:
    return _led_layers(r.size, Blink(hz=r.led_hz, low=0.45, high=1.0), left=0.46), {"led_hz": r.led_hz}


def _calibration(r: _Request) -> Built:
    """The board in six poses (6 s at the default 1 s a pose), then the LED, in one session."""
    board_s = 6 * r.pose_s
    # Toggled as a person or a slideshow would, never locked to the frame rate: every blink
    # edge then falls somewhere in the frames, and some inside readouts (light steps to sync on).
    blink = IrregularBlink(hz=r.blink_hz, low=_MONITOR_BLACK / _MONITOR_WHITE, seed=r.seed,
                           duration_s=board_s + 1)
    board_layers, poses = _charuco_layers(r.size, r.rng, r.board, Gate(blink, 0.0, board_s),
                                          cover_field=True, scan_s=r.monitor_scan_s, avoid=r.board_avoids,
                                          hold_s=r.pose_s)
    # The LED runs on its own oscillator, not the camera's, set off `led_hz` so that its period and
    # the frame period are far from any simple ratio: at 20 fps each frame finds the LED 0.618 (the
    # golden ratio) of a period further on, so its edges sweep every row within a few frames, both
    # polarities. Near a simple ratio (0.13 % off, as before) the edges crept over the same ~90 rows
    # for the whole LED phase, and the line time leaned on them.
    led = _led_layers(r.size, Gate(Blink(hz=r.led_hz * (1 + _LED_OSCILLATOR_OFFSET), low=0.45, high=1.0),
                                   board_s), left=0.02)
    return (*board_layers, led[1]), {"blink_hz": r.blink_hz, "board": r.board, "poses": poses, "hold_s": r.pose_s,
                                     "led_hz": r.led_hz, "led_from_s": board_s}


# The catalogue (see the table above): a new scene is one builder and one line here.
_BUILDERS = {"pan": _pan, "translate": _translate, "objects": _objects, "crossing": _crossing, "blade": _blade,
             "city": _city, "static": _static, "charuco": _charuco, "led": _led, "calibration": _calibration}
SCENES = tuple(_BUILDERS)
MONITOR_SCENES = ("charuco", "calibration")  # the scenes whose board is on a monitor (`monitor_scan_s`)
OBJECT_SCENES = ("objects", "crossing")  # the scenes with moving objects (`meet_s`, `sprite_texture`)


def _city_layers(size, seed, color, speed) -> tuple[TextureLayer, BladeLayer]:
    """The facade texture panned right to left at `speed` px/s, and a fan whose tips move 1.5x as fast.

    The street is long enough for 2 s of pan at 1500 px/s before its mirrored continuation shows.
    """
    w, h = size
    street = cv2.GaussianBlur(load_texture("facade", size=(h + 16, 6 * w), color=color, seed=seed), (0, 0),
                              _OPTICAL_BLUR_SIGMA)
    start = ((street.shape[1] - 1) / 2 - 0.02 * w, (h - 1) / 2)  # the street's left end at the left edge
    pan = TextureLayer(street, SmoothMotion(base=placement(street.shape, size, center=start), center=start,
                                            velocity=(-speed, 0.0)))
    radius = 0.3 * h
    fan = BladeLayer(center=(0.7 * w, 0.6 * h), radius=radius, rev_per_s=1.5 * speed / (2 * np.pi * radius),
                     blades=3)
    return pan, fan


_MONITOR_BLACK, _MONITOR_WHITE = 0.05, 0.9
CALIBRATION_BOARD_S = 6.0  # the calibration scene shows the board this long (at 1 s a pose), then the LED
_LED_OSCILLATOR_OFFSET = (np.sqrt(5.0) - 1.0) / 20.0  # 200 Hz -> 212.36 Hz: 10.618 periods a frame at 20 fps


def _charuco_layers(size, rng, board, blink, *, cover_field: bool = False, scan_s: float = 0.0,
                    avoid: str = "", hold_s: float = 1.0) -> tuple[tuple[TextureLayer, ...], list]:
    """A monitor in six poses of `hold_s` whose board whites alternate with the monitor's (unchanging) black.

    With `scan_s`, the monitor refreshes top to bottom over that time (`motion.Scanned`): a blink
    reaches the board's last rows `scan_s` after its first, as on an LCD.

    With `cover_field`, the poses go to the cells of a 3x2 grid over the field (in random order, a
    little off each cell's extreme), as a calibration guide would have a person do: the corners of
    the frame are then measured, not extrapolated. With `avoid` (a quarter's name), smaller boards go two
    to each of the other three quarters and none reaches into that one.
    """
    w, h = size
    center = ((w - 1) / 2, (h - 1) / 2)
    board_img = charuco_board_image(**(board or {}), size=(600, 900))
    fit = 0.8 * h / board_img.shape[0]  # board height is 80% of the frame at scale 1
    poses = []
    cells = rng.permutation([(cx, cy) for cy in (-1, 1) for cx in (-1, 0, 1)]) if cover_field else None
    if avoid:
        return _quarter_poses(size, rng, board_img, blink, scan_s, avoid, hold_s)
    for k in range(6):
        # Covering the field, boards are large and only a little tilted: every pose gives most corners.
        lean, (low, high) = (2.5e-4, (0.68, 0.82)) if cover_field else (4e-4, (0.55, 0.8))
        tilt = np.array([[1, 0, 0], [0, 1, 0], [rng.uniform(-lean, lean), rng.uniform(-lean, lean), 1]])
        angle, scale = rng.uniform(-0.25, 0.25), fit * rng.uniform(low, high)
        c, s = scale * np.cos(angle), scale * np.sin(angle)
        rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        # Spread the poses over the field, as a person covering the view would (the board stays inside).
        reach_x = max(0.0, (w - 1.1 * scale * board_img.shape[1]) / 2)
        reach_y = max(0.0, (h - 1.1 * scale * board_img.shape[0]) / 2)
        where = cells[k] * rng.uniform(0.85, 1.0, 2) if cover_field else rng.uniform(-1, 1, 2)
        shift = np.array([[1, 0, center[0] + where[0] * reach_x],
                          [0, 1, center[1] + where[1] * reach_y], [0, 0, 1]])
        to_origin = np.array([[1, 0, -(board_img.shape[1] - 1) / 2], [0, 1, -(board_img.shape[0] - 1) / 2],
                              [0, 0, 1]])
        poses.append(shift @ rot @ tilt @ to_origin)
    return _monitor_layers(size, board_img, poses, blink, scan_s, hold_s)


QUARTERS = {"top-left": (-1, -1), "top-right": (1, -1), "bottom-left": (-1, 1), "bottom-right": (1, 1)}


def _quarter_poses(size, rng, board_img, blink, scan_s, avoid: str,
                   hold_s: float) -> tuple[tuple[TextureLayer, ...], list]:
    """Six poses, two in each quarter but `avoid`, each board small enough to stay inside its quarter."""
    w, h = size
    fit = 0.8 * h / board_img.shape[0]
    quarters = [sign for name, sign in QUARTERS.items() if name != avoid]
    poses = []
    for k in range(6):
        angle, scale = rng.uniform(-0.08, 0.08), fit * rng.uniform(0.54, 0.6)
        c, s = scale * np.cos(angle), scale * np.sin(angle)
        rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        sx, sy = quarters[k % 3]
        shift = np.array([[1, 0, (w - 1) / 2 + sx * w / 4 * rng.uniform(0.95, 1.05)],
                          [0, 1, (h - 1) / 2 + sy * h / 4 * rng.uniform(0.95, 1.05)], [0, 0, 1]])
        to_origin = np.array([[1, 0, -(board_img.shape[1] - 1) / 2], [0, 1, -(board_img.shape[0] - 1) / 2],
                              [0, 0, 1]])
        poses.append(shift @ rot @ to_origin)
    return _monitor_layers(size, board_img, poses, blink, scan_s, hold_s)


def _monitor_layers(size, board_img, poses, blink, scan_s, hold_s) -> tuple[tuple[TextureLayer, ...], list]:
    """The wall, the monitor's black screen and its blinking whites, moved through `poses` (`hold_s` each)."""
    w, h = size
    whites = cv2.GaussianBlur(board_img, (0, 0), _OPTICAL_BLUR_SIGMA)
    motion = PoseSequence(tuple(poses), hold_s=hold_s)
    screen = np.full(board_img.shape, _MONITOR_BLACK, np.float32)
    wall = np.full((8, 8), 0.02, np.float32)
    if scan_s > 0:
        blink = Scanned(blink, scan_s)
    layers = (TextureLayer(wall, SmoothMotion(base=placement(wall.shape, size, scale=max(w, h)))),
              TextureLayer(screen, motion, alpha=np.ones_like(screen)),
              TextureLayer(np.full(board_img.shape, _MONITOR_WHITE, np.float32), motion, alpha=whites,
                           modulation=blink))
    return layers, [p.tolist() for p in poses]


def _led_layers(size, modulation, *, left: float) -> tuple[TextureLayer, TextureLayer]:
    """A still wall, and a vertical stripe of it (from `left` of the width) lit by a blinking LED."""
    w, h = size
    wall = np.full((8, 8), 0.3, np.float32)
    stripe_w = max(8, w // 16)
    stripe = np.full((h + 8, stripe_w + 8), 0.8, np.float32)
    alpha = np.zeros_like(stripe)
    alpha[:, 4:-4] = 1.0
    alpha = cv2.GaussianBlur(alpha, (0, 0), 1.0)
    at = (left * w + stripe_w / 2, (h - 1) / 2)
    return (TextureLayer(wall, SmoothMotion(base=placement(wall.shape, size, scale=max(w, h)))),
            TextureLayer(stripe, SmoothMotion(base=placement(stripe.shape, size, center=at)), alpha=alpha,
                         modulation=modulation))
