"""The calibration file on load: every key checked by type and range, and no file (deep, huge, garbage,
half-written) ends in anything but one `CalibrationError` line naming the file and the key (issue 32)."""

from __future__ import annotations

import json
import math
import random
from pathlib import Path

import numpy as np
import pytest

from calib.calibration import LINE_TIME_US, MAX_DRIFT, MAX_SIDE_PX, Calibration, load, save
from calib.errors import CalibrationError
from drivers.sim import EventCameraConfig, RSCameraConfig, SceneConfig, SimConfig, SimRig
from inference.dataset import true_calibration
from rig.cli import main
from rig.simulate import simulate_session

CONFIG = SimConfig(rs=RSCameraConfig(width=48, height=32, fps=50, line_time_ns=100_000, exposure_ns=500_000),
                   events=EventCameraConfig(width=40, height=30), scene=SceneConfig(name="pan", speed=300.0), seed=2)
# What `rig calibrate` adds beside the calibrated parts (calib.calibrate.update_calibration).
EXTRAS = {"exposure_us": 500.0, "row0_offset_us": -1.5, "source_session": "calibration.mcap",
          "residuals": {"sync": {"method": "triggers", "pairs": 5, "residual_rms_us": 0.4}},
          "sources": {"sync": "trigger edges"}, "note": "kept as it is"}


@pytest.fixture(scope="module")
def valid(tmp_path_factory) -> dict:
    """A valid calibration file's object, as `save` writes it, to mutate."""
    path = tmp_path_factory.mktemp("valid") / "calib.json"
    calibration = true_calibration(SimRig(CONFIG))
    calibration.extra.update(EXTRAS)
    save(calibration, path)
    return json.loads(path.read_text())


@pytest.fixture(scope="module")
def session(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("session") / "s.mcap"
    simulate_session(path, CONFIG, 0.1, truth_per_frame=0)
    return path


def _with(**changes):
    """The valid file with top-level keys replaced (a dict for "clock" merges into it)."""
    def text(valid: dict) -> str:
        data = json.loads(json.dumps(valid))
        for key, value in changes.items():
            data[key] = {**data[key], **value} if key == "clock" and isinstance(value, dict) else value
        return json.dumps(data)  # allow_nan: NaN and Infinity literals, as json.loads accepts them
    return text


def _nested(depth: int):
    return lambda valid: "[" * depth + "]" * depth


def _nested_under(key: str, depth: int):
    return lambda valid: json.dumps(valid)[:-1] + f', "{key}": ' + "[" * depth + "]" * depth + "}"


def _text(content: str | bytes):
    return lambda valid: content


def _truncated(valid: dict) -> str:
    text = json.dumps(valid, indent=2)
    return text[:len(text) // 2]


def _duplicate_key(valid: dict) -> str:
    return json.dumps(valid)[:-1] + ', "line_time_us": 5.0}'


def _huge_integer(valid: dict) -> str:
    return json.dumps(valid)[:-1] + ', "note": ' + "9" * 5000 + "}"


BAD_FILES = {  # case -> (the file's text from the valid object, the key the message must name or None)
    "nested 5000 deep": (_nested(5000), None),
    "a value nested 5000 deep": (_nested_under("residuals", 5000), None),
    "a value nested 500 deep": (_nested_under("note", 500), "note"),
    "line time true": (_with(line_time_us=True), "line_time_us"),
    "line time NaN": (_with(line_time_us=math.nan), "line_time_us"),
    "line time in ns": (_with(line_time_us=100_000.0), "line_time_us"),
    "line time negative": (_with(line_time_us=-3), "line_time_us"),
    "homography a string": (_with(homography_event_to_rs="identity"), "homography_event_to_rs"),
    "homography of strings": (_with(homography_event_to_rs=[["1", "0", "0"], ["0", "1", "0"], ["0", "0", "1"]]),
                              "homography_event_to_rs"),
    "homography 2x3": (_with(homography_event_to_rs=[[1, 0, 0], [0, 1, 0]]), "homography_event_to_rs"),
    "homography singular": (_with(homography_event_to_rs=[[1, 2, 0], [2, 4, 0], [0, 0, 1]]),
                            "homography_event_to_rs"),
    "homography with NaN": (_with(homography_event_to_rs=[[1, 0, 0], [0, math.nan, 0], [0, 0, 1]]),
                            "homography_event_to_rs"),
    "homography of booleans": (_with(homography_event_to_rs=[[True, False, False], [False, True, False],
                                                             [False, False, True]]), "homography_event_to_rs"),
    "homography near the float limit": (_with(homography_event_to_rs=np.diag([1e300] * 3).tolist()),
                                        "homography_event_to_rs"),
    "size negative": (_with(rs_size=[-48, 32]), "rs_size"),
    "size a boolean": (_with(event_size=[True, 30]), "event_size"),
    "size a float": (_with(event_size=[40.0, 30]), "event_size"),
    "size absurd": (_with(rs_size=[10**9, 10**9]), "rs_size"),
    "size missing": (lambda valid: json.dumps({k: v for k, v in valid.items() if k != "rs_size"}), "rs_size"),
    "scale a string": (_with(clock={"scale": "1.0"}), "clock.scale"),
    "scale true": (_with(clock={"scale": True}), "clock.scale"),
    "scale 1% off": (_with(clock={"scale": 1.01}), "clock.scale"),
    "offset Infinity": (_with(clock={"offset_us": math.inf}), "clock.offset_us"),
    "clock a number": (_with(clock=1.0), "clock"),
    "clock without its scale": (lambda valid: json.dumps({**valid, "clock": {"offset_us": 0.0}}), "clock.scale"),
    "version a boolean": (_with(version=True), "version"),
    "version newer": (_with(version=99), None),
    "residuals a list": (_with(residuals=[1, 2]), "residuals"),
    "sources a string": (_with(sources="triggers"), "sources"),
    "exposure negative": (_with(exposure_us=-1.0), "exposure_us"),
    "source session a number": (_with(source_session=3), "source_session"),
    "a key given twice": (_duplicate_key, "line_time_us"),
    "an integer of 5000 digits": (_huge_integer, None),
    "top level an array": (_text("[1, 2, 3]"), None),
    "top level a number": (_text("3"), None),
    "top level null": (_text("null"), None),
    "binary garbage": (_text(bytes(random.Random(7).randrange(256) for _ in range(512))), None),
    "not UTF-8": (_text(b'{"version": 1, "note": "\xff\xfe"}'), None),
    "truncated": (_truncated, None),
    "empty": (_text(""), None),
}


def _write(path: Path, content: str | bytes) -> Path:
    path.write_bytes(content if isinstance(content, bytes) else content.encode())
    return path


def _assert_one_line_naming(error: CalibrationError, path: Path, key: str | None) -> None:
    message = str(error)
    assert message.startswith(f"{path}: ") and "\n" not in message, message
    assert len(message) < 300, message
    if key is not None:
        assert f'"{key}"' in message, message


@pytest.mark.parametrize("case", list(BAD_FILES))
def test_a_bad_calibration_file_is_one_line_naming_file_and_key(case, valid, tmp_path):
    make, key = BAD_FILES[case]
    path = _write(tmp_path / "calib.json", make(valid))
    with pytest.raises(CalibrationError) as info:
        load(path)
    _assert_one_line_naming(info.value, path, key)


def test_the_message_says_what_the_value_must_be_and_what_it_is(valid, tmp_path):
    path = _write(tmp_path / "calib.json", _with(line_time_us=True)(valid))
    with pytest.raises(CalibrationError) as info:
        load(path)
    assert str(info.value) == (f'{path}: "line_time_us" must be a positive number (us) from {LINE_TIME_US[0]:g} '
                               f"to {LINE_TIME_US[1]:g}, not true")


def test_a_huge_file_is_refused_unread(valid, tmp_path):
    path = tmp_path / "calib.json"
    with path.open("wb") as f:  # sparse: 1 GiB of nothing after a valid start
        f.write(json.dumps(valid).encode())
        f.truncate(1 << 30)
    with pytest.raises(CalibrationError, match="larger than a calibration file") as info:
        load(path)
    _assert_one_line_naming(info.value, path, None)


def test_saved_files_load_unchanged(valid, tmp_path):
    first = Calibration.from_dict(valid, "valid")
    path = save(first, tmp_path / "again.json")
    assert json.loads(path.read_text()) == valid
    again = load(path)
    assert again.to_dict() == first.to_dict() and again.extra == {**EXTRAS}


def test_clock_details_of_another_tool_survive_a_save_but_not_a_new_fit(valid, tmp_path):
    """Keys beside scale and offset_us in "clock" are kept while that clock is kept; a new fit drops them."""
    import dataclasses

    details = {"drift_ppm": 12.5, "method": "their-sync", "pairs": [1, 2]}
    read = Calibration.from_dict(json.loads(_with(clock=details)(valid)), "theirs")
    assert json.loads(save(read, tmp_path / "kept.json").read_text())["clock"] == {**valid["clock"], **details}
    refit = dataclasses.replace(read, clock_offset_us=read.clock_offset_us + 3.0)
    assert set(json.loads(save(refit, tmp_path / "refit.json").read_text())["clock"]) == {"scale", "offset_us"}


def test_optional_parts_may_be_absent_or_null(valid, tmp_path):
    parts = ("homography_event_to_rs", "clock", "line_time_us", *EXTRAS)
    bare = load(_write(tmp_path / "bare.json", json.dumps({k: v for k, v in valid.items() if k not in parts})))
    assert (bare.homography_event_to_rs, bare.clock_scale, bare.line_time_us, bare.extra) == (None, None, None, {})
    nulls = load(_write(tmp_path / "nulls.json", _with(homography_event_to_rs=None, clock=None,
                                                       line_time_us=None)(valid)))
    assert (nulls.homography_event_to_rs, nulls.clock_scale, nulls.line_time_us) == (None, None, None)


def test_saving_what_load_would_refuse_writes_nothing(tmp_path):
    calibration = Calibration(rs_size=(48, 32), event_size=(40, 30), clock_scale=1.0, clock_offset_us=0.0,
                              line_time_us=float("nan"))
    path = tmp_path / "calib.json"
    with pytest.raises(CalibrationError, match='not written.*"line_time_us"'):
        save(calibration, path)
    assert not path.exists() and not list(tmp_path.iterdir())


# --- through the command line ---------------------------------------------------------------------------------------
CLI_CASES = ["nested 5000 deep", "a value nested 5000 deep", "line time true", "homography singular", "binary garbage"]


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err
    assert err.startswith("rig: error: ") and err.count("\n") == 1, err
    return err


@pytest.mark.parametrize("case", CLI_CASES)
def test_rig_correct_with_a_bad_calibration_is_one_error_line(case, valid, session, tmp_path, capsys):
    make, key = BAD_FILES[case]
    bad = _write(tmp_path / "calib.json", make(valid))
    assert main(["correct", str(session), "--calib", str(bad), "--out", str(tmp_path / "out")]) == 1
    err = _one_error_line(capsys)
    assert str(bad) in err and (key is None or f'"{key}"' in err), err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("case", ["nested 5000 deep", "line time true", "sources a string"])
def test_rig_calibrate_into_a_bad_existing_file_is_one_error_line(case, valid, session, tmp_path, capsys):
    make, key = BAD_FILES[case]
    bad = _write(tmp_path / "calib.json", make(valid))
    before = bad.read_bytes()
    assert main(["calibrate", "all", str(session), "--out", str(bad), "--no-plots"]) == 1
    err = _one_error_line(capsys)
    assert str(bad) in err and (key is None or f'"{key}"' in err), err
    assert bad.read_bytes() == before  # the file being updated is left as it was


# --- any mutation: loaded with values the schema allows, or one line ---------------------------------------------
def _random_json(rng: random.Random, depth: int = 0) -> object:
    kinds = ["null", "bool", "int", "float", "special", "text"] + (["list", "object"] if depth < 3 else [])
    kind = rng.choice(kinds)
    if kind == "list":
        return [_random_json(rng, depth + 1) for _ in range(rng.choice([0, 1, 2, 3, 3, 3, 4]))]
    if kind == "object":
        keys = ["scale", "offset_us", "x", ""]
        return {rng.choice(keys): _random_json(rng, depth + 1) for _ in range(rng.randint(0, 3))}
    return {"null": None, "bool": rng.random() < 0.5,
            "int": rng.choice([0, 1, -1, 2, 40, 48, 10**6, 10**30, -(10**20)]),
            "float": rng.choice([0.0, 1.0, 1.0001, 0.5, -40.0, 1e-9, 1e308, rng.uniform(-1e3, 1e3)]),
            "special": rng.choice([math.nan, math.inf, -math.inf]),
            "text": rng.choice(["", "1", "1.0", "true", "NaN", "\n", "\x00", "é"])}[kind]


def _mutated(valid: dict, rng: random.Random) -> str:
    """The valid file with a few values (top level, in the clock, or one entry of a size or the homography) replaced."""
    data = json.loads(json.dumps(valid))
    for _ in range(rng.randint(1, 3)):
        key = rng.choice(sorted(data) + ["clock.scale", "clock.offset_us", "rs_size.0", "event_size.1",
                                         "homography_event_to_rs.1"])
        head, _, tail = key.partition(".")
        holder = data.get(head)
        if tail and isinstance(holder, dict):
            holder[tail] = _random_json(rng)
        elif tail and isinstance(holder, list) and len(holder) > int(tail):
            holder[int(tail)] = _random_json(rng)
        elif rng.random() < 0.15:
            data.pop(head, None)
        else:
            data[head] = _random_json(rng)
    text = json.dumps(data)
    if rng.random() < 0.1:  # and now and then a damaged byte
        at = rng.randrange(len(text))
        text = text[:at] + rng.choice(["", "[", "}", ",", "\ufffd", '"']) + text[at + 1:]
    return text


def _assert_within_schema(calibration: Calibration) -> None:
    """The values a loaded calibration holds, checked independently of the schema's code."""
    for size in (calibration.rs_size, calibration.event_size):
        assert len(size) == 2 and all(type(v) is int and 1 <= v <= MAX_SIDE_PX for v in size)
    h = calibration.homography_event_to_rs
    if h is not None:
        assert h.shape == (3, 3) and h.dtype == np.float64 and np.isfinite(h).all()
        assert np.isfinite(np.linalg.inv(h)).all()
    if calibration.clock_scale is not None:
        assert type(calibration.clock_scale) is float and abs(calibration.clock_scale - 1) <= MAX_DRIFT
        assert type(calibration.clock_offset_us) is float and math.isfinite(calibration.clock_offset_us)
    if calibration.line_time_us is not None:
        assert type(calibration.line_time_us) is float
        assert LINE_TIME_US[0] <= calibration.line_time_us <= LINE_TIME_US[1]


def test_mutated_files_load_within_the_schema_or_give_one_line(valid, tmp_path):
    rng = random.Random(32)
    path = tmp_path / "calib.json"
    outcomes = {"loaded": 0, "refused": 0}
    for _ in range(600):
        _write(path, _mutated(valid, rng))
        try:
            calibration = load(path)
        except CalibrationError as error:
            _assert_one_line_naming(error, path, None)
            outcomes["refused"] += 1
        else:
            _assert_within_schema(calibration)
            assert load(save(calibration, tmp_path / "saved.json")).to_dict() == calibration.to_dict()
            outcomes["loaded"] += 1
    assert min(outcomes.values()) > 20, outcomes  # both ways were exercised
