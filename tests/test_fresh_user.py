"""What a new user meets first: fast help and one-line errors that say what to do, a viewer that cannot open
said in one line, `rig info` on a session still being recorded."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from drivers.errors import SessionError, SessionInProgressError
from drivers.session.reader import SessionReader
from drivers.session.writer import SessionWriter
from drivers.sim import EventCameraConfig, RSCameraConfig, SceneConfig, SimConfig
from rig.cli import main
from rig.simulate import simulate_session

CONFIG = SimConfig(rs=RSCameraConfig(width=96, height=64, fps=50, line_time_ns=80_000, exposure_ns=500_000),
                   events=EventCameraConfig(width=100, height=70), scene=SceneConfig(name="pan", speed=300.0), seed=5)
HEAVY = ("torch", "rerun", "cv2", "numba", "mcap", "matplotlib")


@pytest.fixture(scope="module")
def session(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("fresh") / "sim.mcap"
    simulate_session(path, CONFIG, 0.1, truth_per_frame=0, chunk_bytes=1 << 16)
    return path


def _modules_after(argv: list[str]) -> tuple[int, set[str], str]:
    """Run `rig argv` in a fresh interpreter: exit code, the heavy top-level packages it imported, stderr."""
    code = ("import sys\nfrom rig.cli import main\ntry:\n    rc = main(sys.argv[1:])\nexcept SystemExit as e:\n"
            "    rc = e.code\nprint(sorted({m.split('.')[0] for m in sys.modules}), file=sys.stderr)\n"
            "sys.exit(rc)\n")
    proc = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True, check=False)
    *lines, imported = proc.stderr.strip().splitlines()
    return proc.returncode, set(eval(imported)) & set(HEAVY), "\n".join(lines)  # noqa: S307 - our own print


@pytest.mark.parametrize("argv", [["--help"], ["correct", "--help"], ["record", "--help"], ["calibrate", "all", "-h"]])
def test_help_imports_no_heavy_library(argv):
    rc, heavy, _ = _modules_after(argv)
    assert rc == 0 and not heavy, heavy


@pytest.mark.parametrize("argv", [["info", "missing.mcap"], ["correct", "missing.mcap", "--calib", "c.json",
                                                               "--out", "o"],
                                  ["calibrate", "all", "missing.mcap", "--out", "c.json"], ["view", "missing.mcap"],
                                  ["recover", "missing.mcap", "--out", "f.mcap"],
                                  ["import", "--events", "missing.raw", "--out", "s.mcap"]])
def test_a_missing_file_is_said_before_any_heavy_import(argv, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rc, heavy, err = _modules_after(argv)
    assert rc == 1 and "missing" in err and "no such" in err and err.count("\n") == 0, err
    assert not heavy & {"torch", "rerun", "numba", "cv2"}, heavy


def test_usage_errors_are_one_line_pointing_to_help(capsys):
    with pytest.raises(SystemExit) as stop:
        main(["correct", "s.mcap", "--out", "o", "--frames", "3:2"])
    err = capsys.readouterr().err
    assert stop.value.code == 2 and err.count("\n") == 1
    assert "selects no frame" in err and "rig correct --help" in err


def test_frames_outside_the_session_name_its_range(session, tmp_path, capsys):
    from calib.calibration import save
    from drivers.sim import SimRig
    from inference.dataset import true_calibration

    calib = tmp_path / "calib.json"
    save(true_calibration(SimRig(CONFIG)), calib)
    frames = SessionReader(session).topic_counts()["/rs/image"]
    assert main(["correct", str(session), "--calib", str(calib), "--out", str(tmp_path / "o"),
                 "--frames", f"{frames + 10}:{frames + 20}"]) == 1
    err = capsys.readouterr().err
    assert f"select none of its {frames} RS frames" in err and f"0 <= A < B <= {frames}" in err
    assert not (tmp_path / "o").exists()


def test_files_of_the_wrong_kind_say_what_they_are(prophesee_dir, tmp_path, capsys):
    picture = tmp_path / "picture.png"
    picture.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(64))
    assert main(["info", str(picture)]) == 1
    assert "not a RAW, DAT or MCAP file" in capsys.readouterr().err
    raw = prophesee_dir / "expelliarmus__evt2_sample.raw"
    assert main(["calibrate", "all", str(raw), "--out", str(tmp_path / "c.json")]) == 1
    err = capsys.readouterr().err
    assert f"rig import --events {raw}" in err and err.count("\n") == 1
    with pytest.raises(SessionError, match="a folder, not a session file"):
        SessionReader(tmp_path)


def test_view_without_a_display_is_one_line(session, monkeypatch, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(sys, "platform", "linux")
    assert main(["view", str(session)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no display" in err and "--rrd FILE" in err


def test_view_with_no_viewer_at_the_address_is_one_line(session, capsys):
    import socket

    with socket.socket() as free:  # a port nothing listens on
        free.bind(("127.0.0.1", 0))
        port = free.getsockname()[1]
    assert main(["view", str(session), "--connect", f"127.0.0.1:{port}"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"cannot reach a rerun viewer at 127.0.0.1:{port}" in err and "--rrd" in err
    assert main(["view", str(session), "--connect", "http://"]) == 1
    assert "expected HOST:PORT" in capsys.readouterr().err


def test_view_spawns_the_viewer_next_to_this_python(session, monkeypatch, tmp_path):
    """Where there is a display, the venv's own `rerun` is used even when the venv is not on PATH."""
    from rig.viewer_target import viewer_target

    monkeypatch.setenv("DISPLAY", ":99")
    monkeypatch.setenv("PATH", str(tmp_path))  # no rerun on PATH
    target = viewer_target()
    assert target.executable and Path(target.executable).name.startswith("rerun")
    assert Path(target.executable).parent == Path(sys.executable).parent


def test_info_on_a_session_being_recorded_shows_what_is_written(session, tmp_path, capsys):
    growing = tmp_path / "growing.mcap"
    writer = SessionWriter(growing, chunk_bytes=1 << 14)
    with SessionReader(session) as source:
        frames, packets = list(source.frames()), list(source.packets())
    for frame in frames:
        writer.write_frame(frame)
    for packet in packets:
        writer.write_packet(packet)
    writer.flush()
    try:
        assert main(["info", str(growing)]) == 0
        out = capsys.readouterr().out
        assert "IN PROGRESS" in out and f"/rs/image          {len(frames)} messages" in out, out
        assert "damaged" not in out
        with pytest.raises(SessionInProgressError, match="still being recorded"):
            SessionReader(growing)
        assert main(["calibrate", "all", str(growing), "--out", str(tmp_path / "c.json")]) == 1
        assert "still being recorded" in capsys.readouterr().err
    finally:
        writer.finish()
    assert main(["info", str(growing)]) == 0
    assert "IN PROGRESS" not in capsys.readouterr().out


def test_a_viewer_that_exits_at_once_is_one_line(tmp_path):
    """As rerun does where it cannot open a window (no usable display or GPU): said at once, not after a hang."""
    import rerun as rr

    from drivers.errors import RigError
    from rig.viewer_target import DEFAULT_PORT, ViewerTarget, _listening

    if _listening("127.0.0.1", DEFAULT_PORT):
        pytest.skip(f"a viewer already listens on port {DEFAULT_PORT} here")
    fake = tmp_path / "rerun"
    fake.write_text("#!/bin/sh\necho 'Error: winit EventLoopError' >&2\nexit 3\n")
    fake.chmod(0o755)
    with pytest.raises(RigError, match=r"the rerun viewer exited at once \(exit 3\).*--rrd FILE"):
        ViewerTarget(executable=str(fake)).attach(rr.RecordingStream("test"), None)


def test_correct_help_lists_every_output_kind():
    from inference.sinks import OUTPUT_KINDS
    from rig.commands.correct import OUTPUTS

    assert OUTPUTS == OUTPUT_KINDS  # --help names them without importing the sinks


def test_report_numbers_keep_their_precision_and_units():
    from rig.report import _clock_text, _fmt

    assert _fmt("scale", 0.999980038415896) == "0.999980038 (-19.962 ppm)"  # not "1"
    assert _fmt("line_time_us", 40.00135275759222) == "40.0014 us"  # not "40"
    assert _fmt("rms_px", 0.44582) == "0.446 px" and _fmt("pairs", 130) == "130" and _fmt("mirrored", True) == "True"
    text = _clock_text({"source": "session triggers", "scale": 0.999974000503997, "offset_us": -15499569.878,
                        "pairs": 5, "calibration_off_by_us": -0.784})
    assert text == ("from session triggers: scale 0.999974001 (-25.999 ppm); offset -15499569.8780 us; pairs 5; "
                    "calibration off by -0.7840 us")
    assert "{" not in _clock_text({"scale": 1.0, "offset_us": 2.0})  # never raw JSON
