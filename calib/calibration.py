"""The rig calibration file and the `Calibration` object that applies it.

One versioned JSON file. Fixed keys other programs rely on:

* `version` (integer), `rs_size` and `event_size` ([width, height]);
* `homography_event_to_rs`: 3x3 row-major, event pixel (x, y, 1) -> RS pixel, mirror flip included;
* `clock`: `scale` and `offset_us` with t_rs = scale * t_event + offset_us (microseconds: the project's one
  clock model, `drivers.sim.clock.EventToRSClock`);
* `line_time_us`.

More keys are kept: `exposure_us`, `row0_offset_us`, `residuals`, `source_session`, ...
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np

from calib.errors import CalibrationError
from drivers.events import EVENT_DTYPE
from drivers.sim.clock import EventToRSClock

__all__ = ["CALIBRATION_VERSION", "Calibration", "load", "save"]

CALIBRATION_VERSION = 1


@dataclass
class Calibration:
    """A rig calibration. Parts not calibrated yet are None."""

    rs_size: tuple[int, int]
    event_size: tuple[int, int]
    homography_event_to_rs: np.ndarray | None = None
    clock_scale: float | None = None
    clock_offset_us: float | None = None
    line_time_us: float | None = None
    extra: dict = field(default_factory=dict)

    # --- applying it ----------------------------------------------------------------------------
    @property
    def clock(self) -> EventToRSClock:
        """The time sync as the shared clock model."""
        self._need("clock", self.clock_scale is not None)
        return EventToRSClock(self.clock_scale, self.clock_offset_us)

    def event_time_to_rs_us(self, t_event_us: np.ndarray | float) -> np.ndarray:
        """Event-clock microseconds -> RS-clock microseconds."""
        return self.clock.rs_us(t_event_us)

    def rs_time_to_event_us(self, t_rs_us: np.ndarray | float) -> np.ndarray:
        return self.clock.event_us(t_rs_us)

    def event_xy_to_rs(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Event pixel coordinates -> RS pixel coordinates (float)."""
        self._need("homography", self.homography_event_to_rs is not None)
        x, y = np.broadcast_arrays(np.asarray(x, np.float64), np.asarray(y, np.float64))
        if x.size == 0:
            return x.copy(), y.copy()
        points = np.stack([x.ravel(), y.ravel()], axis=1)[None]
        mapped = cv2.perspectiveTransform(points, np.asarray(self.homography_event_to_rs, np.float64))[0]
        return mapped[:, 0].reshape(x.shape), mapped[:, 1].reshape(x.shape)

    def map_events(self, cd: np.ndarray) -> np.ndarray:
        """CD events in RS pixels and on the RS clock (us), in their original order.

        Each RS pixel receives the events of the event pixel it sees (the homography's inverse at
        the RS pixel's centre, rounded). So every RS pixel inside the event view gets a stream with
        the right contrast per event, whatever the two resolutions: an event pixel seen by several
        RS pixels gives its events to each (no holes), and of several event pixels inside one RS
        pixel only the nearest is used (no multiplied counts). Events seen by no RS pixel are dropped.
        """
        starts, rs_index = self._pull_table()
        ew, eh = self.event_size
        x, y = cd["x"].astype(np.int64), cd["y"].astype(np.int64)
        valid = (x < ew) & (y < eh)
        cd, x, y = (cd[valid], x[valid], y[valid]) if not valid.all() else (cd, x, y)
        pixel = y * ew + x
        first, counts = starts[pixel], starts[pixel + 1] - starts[pixel]
        source = np.repeat(np.arange(len(cd)), counts)
        within = np.arange(len(source)) - np.repeat(np.cumsum(counts) - counts, counts)
        target = rs_index[np.repeat(first, counts) + within]
        out = np.empty(len(source), EVENT_DTYPE)
        out["x"], out["y"] = target % self.rs_size[0], target // self.rs_size[0]
        out["p"] = cd["p"][source]
        out["t"] = np.rint(self.event_time_to_rs_us(cd["t"][source])).astype(np.int64)
        return out

    def _pull_table(self) -> tuple[np.ndarray, np.ndarray]:
        """For each event pixel k, the RS pixels that see it: rs_index[starts[k]:starts[k + 1]] (cached)."""
        self._need("homography", self.homography_event_to_rs is not None)
        key = np.asarray(self.homography_event_to_rs, np.float64).tobytes() + bytes(str((self.rs_size,
                                                                                        self.event_size)), "ascii")
        cached = getattr(self, "_pull_cache", None)
        if cached is not None and cached[0] == key:
            return cached[1]
        rw, rh = self.rs_size
        ew, eh = self.event_size
        gy, gx = np.divmod(np.arange(rw * rh, dtype=np.int64), rw)
        inv = np.linalg.inv(self.homography_event_to_rs)
        den = inv[2, 0] * gx + inv[2, 1] * gy + inv[2, 2]
        ex = np.rint((inv[0, 0] * gx + inv[0, 1] * gy + inv[0, 2]) / den)
        ey = np.rint((inv[1, 0] * gx + inv[1, 1] * gy + inv[1, 2]) / den)
        seen = (ex >= 0) & (ex < ew) & (ey >= 0) & (ey < eh) & (den > 0)
        event_pixel = np.where(seen, ey * ew + ex, -1).astype(np.int64)
        order = np.argsort(event_pixel, kind="stable")
        order = order[event_pixel[order] >= 0]
        starts = np.searchsorted(event_pixel[order], np.arange(ew * eh + 1)).astype(np.int64)
        table = (starts, order)
        self._pull_cache = (key, table)
        return table

    def _need(self, part: str, ok: bool) -> None:
        if not ok:
            raise CalibrationError(f"the calibration has no {part} yet: run `rig calibrate {part}` first")

    # --- file -----------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        out = {"version": CALIBRATION_VERSION, "rs_size": list(self.rs_size), "event_size": list(self.event_size)}
        if self.homography_event_to_rs is not None:
            out["homography_event_to_rs"] = np.asarray(self.homography_event_to_rs).tolist()
        if self.clock_scale is not None:
            out["clock"] = {"scale": self.clock_scale, "offset_us": self.clock_offset_us}
        if self.line_time_us is not None:
            out["line_time_us"] = self.line_time_us
        out.update(self.extra)
        return out

    @classmethod
    def from_dict(cls, data: dict, source: object = "calibration") -> Calibration:
        def fail(problem: str) -> CalibrationError:
            return CalibrationError(f"{source}: {problem}")

        if not isinstance(data, dict):
            raise fail("not a JSON object")
        version = data.get("version")
        if not isinstance(version, int) or isinstance(version, bool):
            raise fail("missing integer 'version'")
        if version > CALIBRATION_VERSION:
            raise fail(f"version {version} is newer than this software understands ({CALIBRATION_VERSION}); "
                       "upgrade hybrid-rig")
        sizes = {}
        for key in ("rs_size", "event_size"):
            value = data.get(key)
            if (not isinstance(value, list) or len(value) != 2
                    or not all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in value)):
                raise fail(f"'{key}' must be [width, height] in pixels")
            sizes[key] = (value[0], value[1])
        homography = data.get("homography_event_to_rs")
        if homography is not None:
            try:
                homography = np.array(homography, np.float64)
            except (TypeError, ValueError):
                raise fail("'homography_event_to_rs' must be a 3x3 array of numbers") from None
            if homography.shape != (3, 3) or not np.isfinite(homography).all():
                raise fail("'homography_event_to_rs' must be a 3x3 array of finite numbers")
            if abs(np.linalg.det(homography)) < 1e-12:
                raise fail("'homography_event_to_rs' is singular")
        clock = data.get("clock")
        scale = offset = None
        if clock is not None:
            if not isinstance(clock, dict) or not all(isinstance(clock.get(k), int | float) for k in
                                                      ("scale", "offset_us")):
                raise fail("'clock' must have numbers 'scale' and 'offset_us'")
            scale, offset = float(clock["scale"]), float(clock["offset_us"])
            if not (math.isfinite(scale) and math.isfinite(offset)) or not 0.99 < scale < 1.01:
                raise fail(f"clock scale {scale} is not within 1 +- 1% (event and RS clocks both count us)")
        line = data.get("line_time_us")
        if line is not None and (not isinstance(line, int | float) or not 0 < line < 1e5):
            raise fail("'line_time_us' must be a positive number of microseconds")
        fixed = {"version", "rs_size", "event_size", "homography_event_to_rs", "clock", "line_time_us"}
        return cls(rs_size=sizes["rs_size"], event_size=sizes["event_size"], homography_event_to_rs=homography,
                   clock_scale=scale, clock_offset_us=offset, line_time_us=None if line is None else float(line),
                   extra={k: v for k, v in data.items() if k not in fixed})


def load(path: str | os.PathLike) -> Calibration:
    """Read and validate a calibration file.

    Raises:
        CalibrationError: missing file, not JSON, or invalid content (one line, naming the file).
    """
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise CalibrationError(f"{path}: no such calibration file") from None
    except (OSError, UnicodeDecodeError) as error:
        raise CalibrationError(f"{path}: cannot read: {error}") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as error:
        raise CalibrationError(f"{path}: not valid JSON ({error.msg} at line {error.lineno})") from None
    return Calibration.from_dict(data, path)


def save(calibration: Calibration, path: str | os.PathLike) -> Path:
    """Write atomically (beside, then renamed), so a crash never leaves half a calibration."""
    path = Path(path)
    text = json.dumps(calibration.to_dict(), indent=2, default=_jsonable)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent if str(path.parent) else ".")
    with os.fdopen(fd, "w") as f:
        f.write(text + "\n")
    os.replace(tmp, path)
    return path


def _jsonable(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if hasattr(value, "__dataclass_fields__"):
        return asdict(value)
    raise TypeError(f"cannot store {type(value).__name__} in a calibration file")
