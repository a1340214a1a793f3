"""The `rig` command line: correct output for good files, one-line errors and exit codes for bad ones."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from rig.cli import main


def test_info_json_has_the_documented_keys(prophesee_dir, capsys):
    assert main(["info", "--json", str(prophesee_dir / "event_camera_py__test_events_1_evt3_640x480.raw")]) == 0
    info = json.loads(capsys.readouterr().out)
    assert {"encoding", "width", "height", "events", "triggers", "t_min", "t_max"} <= set(info)
    assert (info["encoding"], info["width"], info["height"]) == ("EVT3", 640, 480)
    assert (info["events"], info["on"], info["off"]) == (343474, 125183, 218291)
    assert (info["t_min"], info["t_max"], info["triggers"]) == (7139845, 9218023, 4157)
    assert info["triggers_by_channel"] == {"6": {"rising": 2079, "falling": 2078}}


def test_info_text_for_dat(prophesee_dir, capsys):
    assert main(["info", str(prophesee_dir / "tonic__sample_ncars.dat")]) == 0
    out = capsys.readouterr().out
    assert "DAT" in out and "2009 (ON 1350, OFF 659)" in out


def test_info_on_truncated_file_warns_in_one_line(prophesee_dir, tmp_path, capsys):
    cut = tmp_path / "cut.raw"
    cut.write_bytes((prophesee_dir / "expelliarmus__evt3_sample.raw").read_bytes()[:10001])
    assert main(["info", str(cut)]) == 0
    captured = capsys.readouterr()
    assert "truncated   1 trailing bytes ignored" in captured.out
    assert captured.err.count("\n") == 1 and "warning" in captured.err


@pytest.mark.parametrize("content", [b"", b"\xff" * 100, b"% evt 3.0\n% end\n"])
def test_info_on_bad_file_exits_non_zero_with_one_line(tmp_path, capsys, content):
    path = tmp_path / "bad.raw"
    path.write_bytes(content)
    assert main(["info", str(path)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("rig: error: ") and str(path) in err and err.count("\n") == 1


def test_info_on_missing_file(tmp_path, capsys):
    assert main(["info", str(tmp_path / "absent.raw")]) == 1
    assert "no such file" in capsys.readouterr().err


def test_installed_command_shows_no_traceback(tmp_path):
    path = tmp_path / "bad.dat"
    path.write_bytes(b"% Version 2\n" + bytes([99, 8]))
    proc = subprocess.run([sys.executable, "-m", "rig.cli", "info", str(path)], capture_output=True, text=True,
                          check=False)
    assert proc.returncode == 1
    assert "Traceback" not in proc.stderr and proc.stderr.count("\n") == 1
