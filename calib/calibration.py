"""The rig calibration file and the `Calibration` object that applies it.

One versioned JSON file. Fixed keys other programs rely on:

* `version` (integer), `rs_size` and `event_size` ([width, height]);
* `homography_event_to_rs`: 3x3 row-major, event pixel (x, y, 1) -> RS pixel, mirror flip included;
* `clock`: `scale` and `offset_us` with t_rs = scale * t_event + offset_us (microseconds: the project's one
  clock model, `drivers.clock.EventToRSClock`);
* `line_time_us`.

More keys are kept: `exposure_us`, `row0_offset_us`, `residuals`, `sources`, `source_session`, ...

`SCHEMA` says what each key the project reads must hold; `load` refuses anything else (wrong type, out of
range, NaN, not JSON, not UTF-8, absurdly large or deep) with one `CalibrationError` line naming the file
and the key, and `save` refuses to write what `load` would refuse. Keys it does not name are kept as they are.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import tempfile
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np

from calib.errors import CalibrationError
from drivers.clock import EventToRSClock
from drivers.events import EVENT_DTYPE

__all__ = ["CALIBRATION_VERSION", "SCHEMA", "Calibration", "Rule", "load", "save", "validate"]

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
    # Keys of the file's "clock" object beyond scale and offset_us (another tool's fit details), with the
    # (scale, offset_us) they were read with: saved again only while the clock is that one, never beside a new fit.
    clock_extra: tuple[tuple[float, float], dict] | None = field(default=None, repr=False)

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
            if self.clock_extra is not None and self.clock_extra[0] == (self.clock_scale, self.clock_offset_us):
                out["clock"] = {**self.clock_extra[1], **out["clock"]}
        if self.line_time_us is not None:
            out["line_time_us"] = self.line_time_us
        out.update(self.extra)
        return out

    @classmethod
    def from_dict(cls, data: dict, source: object = "calibration") -> Calibration:
        """A calibration from the file's object, every key checked against `SCHEMA` (`CalibrationError` if not)."""
        validate(data, source)
        homography, clock, line = (data.get(k) for k in ("homography_event_to_rs", "clock", "line_time_us"))
        scale, offset = (None, None) if clock is None else (float(clock["scale"]), float(clock["offset_us"]))
        clock_extra = {k: v for k, v in (clock or {}).items() if k not in ("scale", "offset_us")}
        return cls(rs_size=tuple(int(v) for v in data["rs_size"]), event_size=tuple(int(v) for v in data["event_size"]),
                   homography_event_to_rs=None if homography is None else np.array(homography, np.float64),
                   clock_scale=scale, clock_offset_us=offset,
                   line_time_us=None if line is None else float(line),
                   extra={k: v for k, v in data.items() if k not in _ATTRIBUTE_KEYS},
                   clock_extra=((scale, offset), clock_extra) if clock_extra else None)


# --- the file's schema --------------------------------------------------------------------------------------------
MAX_FILE_BYTES = 16 << 20  # a real calibration is a few kB: refuse what cannot be one before parsing it
MAX_NESTING = 32  # a real one nests 5 deep; far deeper breaks `save` (the indenting JSON encoder recurses)
MAX_DRIFT = 1e-3  # 1000 ppm: clock crystals drift tens of ppm, a few hundred at worst; more is a bad fit or unit
LINE_TIME_US = (0.1, 10_000.0)  # high-speed 4K readouts are under 1 us a row, slow-scan sensors take ms
MAX_OFFSET_US = 1e17  # ~3000 years: the offset between any two epochs, still exact after rounding to int64 us
# Its largest entry: any usual normalisation (h22 = 1, unit norm) is within this; outside, cv2 maps points to 0 or inf.
HOMOGRAPHY_SCALE = (1e-3, 1e9)
MAX_CONDITION = 1e12  # nearer singular, its inverse (the pixel maps) keeps under 4 digits
MAX_SIDE_PX = 1 << 16  # the largest sensors are ~14k pixels wide; more is a typo that would exhaust memory


def _is_number(value: object) -> bool:
    """int or float (numpy's too), never a bool: JSON's true is a Python int."""
    return isinstance(value, int | float | np.integer | np.floating) and not isinstance(value, bool | np.bool_)


def _number(low: float = -math.inf, high: float = math.inf) -> Callable[[object], bool]:
    """A finite number within [low, high] (NaN and Infinity, which json.loads accepts, are not)."""
    def accepts(value: object) -> bool:
        try:
            return _is_number(value) and math.isfinite(float(value)) and low <= float(value) <= high
        except OverflowError:  # an integer too large for a float
            return False
    return accepts


def _integer(low: int, high: int | float = math.inf) -> Callable[[object], bool]:
    def accepts(value: object) -> bool:
        return isinstance(value, int | np.integer) and not isinstance(value, bool | np.bool_) and low <= value <= high
    return accepts


def _size(value: object) -> bool:
    side = _integer(1, MAX_SIDE_PX)
    return isinstance(value, list | tuple) and len(value) == 2 and all(side(v) for v in value)


def _invertible_3x3(value: object) -> bool:
    rows = value.tolist() if isinstance(value, np.ndarray) else value
    if not (isinstance(rows, list | tuple) and len(rows) == 3
            and all(isinstance(row, list | tuple) and len(row) == 3 and all(map(_number(), row)) for row in rows)):
        return False
    matrix = np.array(rows, np.float64)
    if not HOMOGRAPHY_SCALE[0] <= np.abs(matrix).max() <= HOMOGRAPHY_SCALE[1]:
        return False
    try:
        return bool(np.linalg.cond(matrix) < MAX_CONDITION)  # scale-free, as a homography is
    except np.linalg.LinAlgError:
        return False


def _is_object(value: object) -> bool:
    return isinstance(value, dict)


def _is_text(value: object) -> bool:
    return isinstance(value, str)


@dataclass(frozen=True)
class Rule:
    """What one key must hold. `nullable`: null means "not calibrated yet", as if the key were absent."""

    expected: str
    accepts: Callable[[object], bool]
    required: bool = False
    nullable: bool = False


# Every key the project reads, in checking order (a parent before its "parent.child" keys, which are checked
# only where the parent is given). Other keys are kept as they are, in `Calibration.extra`.
SCHEMA: dict[str, Rule] = {
    "version": Rule(f"a positive integer ({CALIBRATION_VERSION} for this software)", _integer(1), required=True),
    "rs_size": Rule(f"[width, height]: two integers from 1 to {MAX_SIDE_PX} (pixels)", _size, required=True),
    "event_size": Rule(f"[width, height]: two integers from 1 to {MAX_SIDE_PX} (pixels)", _size, required=True),
    "homography_event_to_rs": Rule(f"an invertible 3x3 array of finite numbers (its largest entry "
                                   f"{HOMOGRAPHY_SCALE[0]:g} to {HOMOGRAPHY_SCALE[1]:g} in magnitude)",
                                   _invertible_3x3, nullable=True),
    "clock": Rule('an object with numbers "scale" and "offset_us"', _is_object, nullable=True),
    "clock.scale": Rule(f"a number within 1 +- {MAX_DRIFT:g} ({MAX_DRIFT * 1e6:.0f} ppm: both clocks count us)",
                        _number(1 - MAX_DRIFT, 1 + MAX_DRIFT), required=True),
    "clock.offset_us": Rule(f"a number (us) within +-{MAX_OFFSET_US:g}", _number(-MAX_OFFSET_US, MAX_OFFSET_US),
                            required=True),
    "line_time_us": Rule(f"a positive number (us) from {LINE_TIME_US[0]:g} to {LINE_TIME_US[1]:g}",
                         _number(*LINE_TIME_US), nullable=True),
    "exposure_us": Rule("a finite number >= 0 (us)", _number(0.0)),
    "row0_offset_us": Rule("a finite number (us)", _number()),
    "residuals": Rule("an object (calibration step -> its residuals)", _is_object),
    "sources": Rule("an object (part -> where it came from)", _is_object),
    "source_session": Rule("a string (the session's path)", _is_text),
}
_ATTRIBUTE_KEYS = {"version", "rs_size", "event_size", "homography_event_to_rs", "clock", "line_time_us"}


def validate(data: object, source: object = "calibration") -> None:
    """Refuse, with one line naming `source` and the key, the first value `SCHEMA` does not allow."""
    if not isinstance(data, dict):
        raise CalibrationError(f"{source}: not a JSON object (the top level is {_json_kind(data)})")
    _check(data, "version", source)
    if data["version"] > CALIBRATION_VERSION:  # a newer layout: say so before judging its other keys
        raise CalibrationError(f"{source}: version {_shown(data['version'])} is newer than this software understands "
                               f"({CALIBRATION_VERSION}); upgrade hybrid-rig")
    for key in SCHEMA:
        _check(data, key, source)
    _check_nesting(data, source)


def _check(data: dict, key: str, source: object) -> None:
    parent, _, name = key.rpartition(".")
    holder = data.get(parent) if parent else data
    if not isinstance(holder, dict):  # the parent is absent or null (anything else was refused by its own rule)
        return
    rule = SCHEMA[key]
    if name not in holder:
        if rule.required:
            raise CalibrationError(f'{source}: "{key}" is missing: it must be {rule.expected}')
        return
    value = holder[name]
    if not (value is None and rule.nullable) and not rule.accepts(value):
        raise CalibrationError(f'{source}: "{key}" must be {rule.expected}, not {_shown(value)}')


def _check_nesting(data: dict, source: object) -> None:
    for key, value in data.items():
        if _depth(value) > MAX_NESTING:
            raise CalibrationError(f"{source}: {_shown(key)} is nested more than {MAX_NESTING} levels deep; "
                                   "no calibration value is")


def _depth(value: object) -> int:
    """How deeply lists and objects nest in `value` (without recursion: it may be nested thousands deep)."""
    deepest, stack = 0, [(value, 1)]
    while stack:
        item, depth = stack.pop()
        if isinstance(item, dict | list | tuple):
            deepest = max(deepest, depth)
            stack.extend((child, depth + 1) for child in (item.values() if isinstance(item, dict) else item))
    return deepest


def _shown(value: object, levels: int = 2, width: int = 72) -> str:
    """`value` as JSON on one short line, for a message (bounded: it may be huge or nested deeply)."""
    text = _as_json(value, levels)
    return text if len(text) <= width else text[:width - 3] + "..."


def _as_json(value: object, levels: int) -> str:
    if isinstance(value, np.ndarray | np.generic):
        value = value.tolist()
    if isinstance(value, dict | list | tuple):
        return _container_json(value, levels)
    try:
        return json.dumps(value[:80] if isinstance(value, str) else value)  # true, null, NaN, "text" as in the file
    except (TypeError, ValueError):  # not JSON, or an integer of more digits than Python prints
        return f"a {type(value).__name__}"


def _container_json(value: dict | list | tuple, levels: int) -> str:
    """The first few items, `levels` deep; "..." for the rest."""
    opening, closing = "{}" if isinstance(value, dict) else "[]"
    if not value or levels <= 0:
        return opening + ("..." if value else "") + closing
    if isinstance(value, dict):
        parts = [f"{_as_json(str(k), 0)}: {_as_json(v, levels - 1)}" for k, v in itertools.islice(value.items(), 4)]
    else:
        parts = [_as_json(v, levels - 1) for v in itertools.islice(value, 4)]
    return opening + ", ".join(parts + ["..."] * (len(value) > 4)) + closing


def _json_kind(value: object) -> str:
    kinds = ((bool, "a boolean"), (int | float, "a number"), (str, "a string"), (list, "an array"))
    return next((name for kind, name in kinds if isinstance(value, kind)), "null" if value is None else "not JSON")


# --- the file -----------------------------------------------------------------------------------------------------
class _DuplicateKey(Exception):
    def __init__(self, key: str):
        super().__init__(key)
        self.key = key


def _refuse_duplicate_keys(pairs: list[tuple[str, object]]) -> dict:
    """json.loads keeps the last of two equal keys: a silent loss of the first value."""
    data = dict(pairs)
    if len(data) < len(pairs):
        seen: set[str] = set()
        raise _DuplicateKey(next(k for k, _ in pairs if k in seen or seen.add(k)))
    return data


def load(path: str | os.PathLike) -> Calibration:
    """Read and validate a calibration file.

    Raises:
        CalibrationError: missing file, not JSON, or invalid content (one line, naming the file and the key).
    """
    path = Path(path)
    return Calibration.from_dict(_parse(_read_text(path), path), path)


def _read_text(path: Path) -> str:
    try:
        with path.open("rb") as f:
            raw = f.read(MAX_FILE_BYTES + 1)  # bounded: a huge file is refused, not read into memory
    except FileNotFoundError:
        raise CalibrationError(f"{path}: no such calibration file") from None
    except OSError as error:
        raise CalibrationError(f"{path}: cannot read: {error.strerror or error}") from None
    if len(raw) > MAX_FILE_BYTES:
        raise CalibrationError(f"{path}: over {MAX_FILE_BYTES >> 20} MiB, far larger than a calibration file")
    try:
        return raw.decode("utf-8-sig")  # JSON is UTF-8; an editor's byte-order mark is harmless
    except UnicodeDecodeError as error:
        raise CalibrationError(f"{path}: not a calibration file: byte {error.start} is not UTF-8 text") from None


def _parse(text: str, path: Path) -> object:
    try:
        return json.loads(text, object_pairs_hook=_refuse_duplicate_keys)
    except json.JSONDecodeError as error:
        raise CalibrationError(f"{path}: not valid JSON ({error.msg} at line {error.lineno})") from None
    except _DuplicateKey as error:
        raise CalibrationError(f"{path}: {_shown(error.key)} is given twice; keep one") from None
    except RecursionError:
        raise CalibrationError(f"{path}: nested too deeply to read (JSON arrays or objects thousands deep); "
                               "no calibration value is") from None
    except ValueError:  # an integer literal of thousands of digits (Python's int_max_str_digits)
        raise CalibrationError(f"{path}: not valid JSON (a number with thousands of digits)") from None
    except MemoryError:
        raise CalibrationError(f"{path}: too large to read as JSON") from None

def save(calibration: Calibration, path: str | os.PathLike) -> Path:
    """Write atomically (beside, then renamed), so a crash never leaves half a calibration.

    Raises:
        CalibrationError: a value `load` would refuse (nothing is written: a file that never loads is a loss).
    """
    path = Path(path)
    text = json.dumps(calibration.to_dict(), indent=2, default=_jsonable)
    validate(json.loads(text), f"{path} (not written)")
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
