"""`rig import`: sessions from other tools' captures, and one-line errors for bad frame lists."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

import drivers
from drivers.errors import RigError
from drivers.interface import decode_packets
from drivers.session.reader import SessionReader
from rig.cli import main
from rig.importer import import_session


def _session_events(path):
    with SessionReader(path) as s:
        decoded = list(decode_packets(s.packets()))
    return np.concatenate([d.cd for d in decoded]), np.concatenate([d.triggers for d in decoded])


@pytest.mark.parametrize("bag, raw", [
    ("event_camera_codecs__test_data_evt3_trigger_0.db3", "event_camera_codecs__evt3_trigger_1280x720.raw"),
    ("event_camera_py__test_events_1.db3", "event_camera_py__test_events_1_evt3_640x480.raw"),
])
def test_ros2_bag_imports_to_the_same_events_as_its_raw_file(prophesee_dir, tmp_path, bag, raw):
    out = tmp_path / "bag.mcap"
    counts = import_session(out, events=prophesee_dir / bag)
    cd, tr = _session_events(out)
    want = drivers.read_events(prophesee_dir / raw)
    np.testing.assert_array_equal(cd, want.cd)
    np.testing.assert_array_equal(tr, want.triggers)
    assert counts["events"] == len(want.cd)


@pytest.mark.parametrize("name", ["expelliarmus__evt2_sample.raw", "expelliarmus__evt3_sample.raw",
                                  "tonic__sample_ncars.dat"])
def test_raw_and_dat_files_import_as_evt3(prophesee_dir, tmp_path, name):
    out = tmp_path / "file.mcap"
    import_session(out, events=prophesee_dir / name)
    cd, _ = _session_events(out)
    np.testing.assert_array_equal(cd, drivers.read_events(prophesee_dir / name).cd)


def _frame_dir(tmp_path, n=4, size=(64, 48)):
    d = tmp_path / "frames"
    d.mkdir()
    rows = ["frame,exposure_start_us,exposure_us,line_time_us"]
    for k in range(n):
        img = np.full((size[1], size[0]), 10 * k, np.uint8)
        cv2.imwrite(str(d / f"f{k:03d}.png"), img)
        rows.append(f"f{k:03d}.png,{1000 + 50000 * k},2000,12.5")
    csv = tmp_path / "times.csv"
    csv.write_text("\n".join(rows) + "\n")
    return d, csv


def test_frames_with_times_import(tmp_path):
    d, csv = _frame_dir(tmp_path)
    out = tmp_path / "frames.mcap"
    assert main(["import", "--images", str(d), "--frame-times", str(csv), "--out", str(out)]) == 0
    with SessionReader(out) as s:
        frames = list(s.frames())
    assert [f.exposure_start_ns for f in frames] == [(1000 + 50000 * k) * 1000 for k in range(4)]
    assert frames[2].line_time_ns == 12500 and frames[3].image[0, 0] == 30 and frames[0].pixel_format == "mono8"


@pytest.mark.parametrize("damage, message", [
    ("missing", "missing"),
    ("unreadable", "not a readable image"),
    ("mixed", "differs"),
    ("unsorted", "must increase"),
    ("column", "missing column"),
])
def test_bad_frame_lists_are_one_line_errors(tmp_path, capsys, damage, message):
    d, csv = _frame_dir(tmp_path)
    if damage == "missing":
        (d / "f002.png").unlink()
    elif damage == "unreadable":
        (d / "f001.png").write_bytes(b"not a png")
    elif damage == "mixed":
        cv2.imwrite(str(d / "f003.png"), np.zeros((10, 10), np.uint8))
    elif damage == "unsorted":
        csv.write_text(csv.read_text().replace(",151000,", ",1000,"))
    else:
        csv.write_text(csv.read_text().replace("line_time_us", "line_us"))
    out = tmp_path / "bad.mcap"
    assert main(["import", "--images", str(d), "--frame-times", str(csv), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not out.exists()


def test_import_needs_something(tmp_path):
    with pytest.raises(RigError, match="nothing to import"):
        import_session(tmp_path / "x.mcap")
