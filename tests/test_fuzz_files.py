"""Fuzzing the file parsers other than the event codecs: session MCAP files, calibration JSON, rig config TOML.

Every mutated input ends either in a result (possibly partial, with a warning) or in our own typed
error with a one-line message; never another exception. Bounded in time for the normal suite;
`benchmarks/fuzz_long.py` runs the same properties with a large budget.
"""

from __future__ import annotations

import json
import re
import warnings
from pathlib import Path

import pytest
from conftest import fuzz_budget
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from calib.calibration import Calibration
from calib.errors import CalibrationError
from drivers.errors import RigError, SessionError
from drivers.interface import decode_packets
from drivers.session.reader import SessionReader
from drivers.session.recover import recover_session
from drivers.sim import EventCameraConfig, RSCameraConfig, SceneConfig, SimConfig
from rig.simulate import simulate_session

CONFIG = SimConfig(rs=RSCameraConfig(width=64, height=48, fps=50, line_time_ns=100_000, exposure_ns=500_000),
                   events=EventCameraConfig(width=60, height=50), scene=SceneConfig(name="pan", speed=300.0), seed=1)


def small_session(directory: Path, config: SimConfig = CONFIG, seconds: float = 0.1) -> Path:
    """A tiny simulated session in small chunks (many to damage), with truth."""
    path = directory / "s.mcap"
    simulate_session(path, config, seconds, truth_per_frame=1, chunk_bytes=1 << 14)
    return path


@pytest.fixture(scope="module")
def session_file(tmp_path_factory) -> Path:
    return small_session(tmp_path_factory.mktemp("fuzz"))


def read_whole_session(path: Path) -> None:
    """Everything a user's command reads from a session; raises only RigError."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with SessionReader(path) as s:
            s.topic_counts()
            s.metadata()
            list(s.frames())
            for _ in decode_packets(s.packets()):
                pass
            list(s.truth_images())


def mutate(data: bytes, draw) -> bytes:
    out = bytearray(data)
    kind = draw(st.sampled_from(["flip", "truncate", "duplicate", "zero", "swap"]))
    if kind == "flip":
        for _ in range(draw(st.integers(1, 8))):
            i = draw(st.integers(0, len(out) - 1))
            out[i] ^= 1 << draw(st.integers(0, 7))
    elif kind == "truncate":
        out = out[: draw(st.integers(0, len(out) - 1))]
    elif kind == "duplicate":
        a = draw(st.integers(0, len(out) - 1))
        b = draw(st.integers(a, min(len(out), a + 4096)))
        out[b:b] = out[a:b]
    elif kind == "zero":
        a = draw(st.integers(0, len(out) - 1))
        out[a:a + draw(st.integers(1, 512))] = bytes(min(512, len(out) - a))[: len(out[a:a + 512])]
    else:
        a, b = sorted(draw(st.integers(0, len(out) - 64)) for _ in range(2))
        out[a:a + 32], out[b:b + 32] = out[b:b + 32], out[a:a + 32]
    return bytes(out)


def mutated_copy(session: Path, directory: Path, draw) -> Path:
    """`session` with hypothesis-drawn damage (`mutate`), as directory/m.mcap."""
    path = directory / "m.mcap"
    path.write_bytes(mutate(session.read_bytes(), draw))
    return path


def assert_names_the_file(error: Exception, path: Path, kind: type) -> None:
    """The error is of the expected type and its one line starts with the file it is about."""
    assert isinstance(error, kind), f"{type(error).__name__} is not a {kind.__name__}: {error}"
    assert str(error).startswith(f"{path}: ") and "\n" not in str(error), str(error)


@settings(max_examples=fuzz_budget(60), deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_mutated_sessions_give_results_or_typed_errors(session_file, tmp_path, data):
    path = mutated_copy(session_file, tmp_path, data.draw)
    try:
        read_whole_session(path)
    except RigError as error:
        assert_names_the_file(error, path, SessionError)
        assert "rig recover" in str(error) or "not an MCAP" in str(error)
    # `rig recover` on the same file: a session that reads whole, or a SessionError naming the file.
    fixed = tmp_path / "fixed.mcap"
    try:
        recover_session(path, fixed)
    except RigError as error:
        assert_names_the_file(error, path, SessionError)
    else:
        read_whole_session(fixed)


def file_messages(path: Path) -> list[tuple]:
    """Every message in file order as (topic, log time, sequence, data)."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        return [(ch.topic, m.log_time, m.sequence, bytes(m.data))
                for _, ch, m in reader.iter_messages(log_time_order=False)]


@settings(max_examples=fuzz_budget(30), deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(fraction=st.floats(0.0, 1.0))
def test_any_prefix_of_a_session_recovers_to_a_prefix_of_its_messages(session_file, tmp_path, fraction):
    data = session_file.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:int(fraction * len(data))])
    fixed = tmp_path / "fixed.mcap"
    try:
        report = recover_session(cut, fixed)
    except SessionError as error:  # only a cut inside the file's first record (its header) has nothing to keep
        assert_names_the_file(error, cut, SessionError)
        assert int(fraction * len(data)) < 64
        return
    read_whole_session(fixed)  # a valid, indexed session
    original, got = file_messages(session_file), file_messages(fixed)
    assert got == original[:len(got)]
    assert sum(report.messages.values()) == len(got)
    # At most the chunk being cut (16 KiB before compression here) is lost, and that is reported.
    if len(got) < len(original):
        assert report.damage and report.damage[-1].end == len(data[:int(fraction * len(data))])


json_values = st.recursive(st.none() | st.booleans() | st.integers(-10**6, 10**6) | st.floats(allow_nan=True)
                           | st.text(max_size=8), lambda inner: st.lists(inner, max_size=4)
                           | st.dictionaries(st.text(max_size=8), inner, max_size=4), max_leaves=12)
GOOD = {"version": 1, "rs_size": [64, 48], "event_size": [60, 50],
        "homography_event_to_rs": [[-1, 0, 63], [0, 1, 0], [0, 0, 1]], "clock": {"scale": 1.0, "offset_us": 0.0},
        "line_time_us": 100.0}


@settings(max_examples=fuzz_budget(200), deadline=None)
@given(key=st.sampled_from(sorted(GOOD)), value=json_values)
def test_calibration_with_any_field_replaced_is_valid_or_refused(key, value):
    data = dict(GOOD, **{key: value})
    try:
        calibration = Calibration.from_dict(json.loads(json.dumps(data)), "c.json")
    except RigError as error:
        assert_names_the_file(error, Path("c.json"), CalibrationError)
    else:
        assert calibration.rs_size[0] > 0


@settings(max_examples=fuzz_budget(200), deadline=None)
@given(text=st.text(max_size=200))
def test_rig_config_text_is_valid_or_refused(tmp_path_factory, text):
    from drivers.backends import BackendError
    from rig.commands.record import load_rig_config

    path = tmp_path_factory.mktemp("cfg") / "rig.toml"
    path.write_text(text)
    try:
        load_rig_config(path)
    except RigError as error:
        assert_names_the_file(error, path, BackendError)


toml_values = st.sampled_from(["0", "-1", "1e300", "nan", "true", '"x"', "[1, 2]", "[]", "{}", "3", "0.5",
                               '"top_to_bottom"', "99999999"])


@settings(max_examples=fuzz_budget(200), deadline=None)
@given(table=st.sampled_from(["scene", "rs", "events", "clock", "sync", "lucid", "bogus"]),
       key=st.sampled_from(["width", "height", "fps", "speed", "name", "offset_px", "c_pos", "readout", "enabled",
                            "drop_frame_prob", "exposure_us", "nonsense"]), value=toml_values)
def test_rig_config_settings_are_valid_or_refused(tmp_path_factory, table, key, value):
    from drivers.backends import BackendError
    from drivers.sim import SimRig
    from rig.commands.record import load_rig_config

    path = tmp_path_factory.mktemp("cfg") / "rig.toml"
    path.write_text(f"[{table}]\n{key} = {value}\n")
    try:
        data = load_rig_config(path)
    except RigError as error:
        assert_names_the_file(error, path, BackendError)
        return
    if table not in ("lucid", "genicam", "prophesee"):  # accepted simulated rigs must really build
        SimRig(SimConfig.from_dict(data))


# Regressions: each finding of the fuzzing, pinned down.

def test_regression_invalid_utf8_in_a_session_record_is_one_line(session_file, tmp_path):
    data = session_file.read_bytes()
    at = data.index(b"hybrid-rig 0.1.0", data.index(b"software"))  # inside the software metadata record
    bad = tmp_path / "utf8.mcap"
    bad.write_bytes(data[:at] + b"\xff\xfe" + data[at + 2:])
    with pytest.raises(RigError) as info:
        read_whole_session(bad)
    assert_names_the_file(info.value, bad, SessionError)


@pytest.mark.parametrize("text, problem", [('[rs]\nwidth = "wide"\n', "[rs] width must be an integer"),
                                           ('[scene]\nname = "x"\n', "unknown scene 'x'"),
                                           ("[events]\nc_pos = -0.2\n", "[events] c_pos must be positive"),
                                           ("[rs]\nwidth = 100000\n", "at most 16384")])
def test_regression_config_values_are_checked_when_read(tmp_path, text, problem):
    from rig.commands.record import load_rig_config

    path = tmp_path / "rig.toml"
    path.write_text(text)
    with pytest.raises(RigError, match=re.escape(problem)):
        load_rig_config(path)
