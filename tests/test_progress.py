"""Progress bars on every long command: rate and ETA when shown, nothing with --quiet, no log spam off a terminal."""

from __future__ import annotations

import io
import re
import sys

import pytest

from inference import progress
from rig.cli import main

SMALL = ["--rs-size", "96x64", "--ev-size", "100x70", "--fps", "40"]
# n/total [elapsed<left, rate: "2.5frame/s", or "12.9s/frame" when slower than one a second
RATE_ETA = re.compile(r"(\d+)/(\d+) \[[\d:]+<[\d:]+, +[\d.]+(?:(\w+)/s|s/(\w+))[],]")


@pytest.fixture
def every_update(monkeypatch):
    """Bars on: off a terminal (as under pytest), one line per update instead of one per 10 s."""
    monkeypatch.delenv("RIG_QUIET", raising=False)
    monkeypatch.setattr(progress, "NON_TTY_INTERVAL_S", 0.0)
    progress.set_quiet(False)
    yield
    progress.set_quiet(False)


def _lines(err: str, desc: str) -> list[tuple[str, str, str]]:
    """(done, total, unit) of each line of the bar `desc` that shows a rate and the time left."""
    found = [m for line in err.splitlines() if line.startswith(desc) and (m := RATE_ETA.search(line))]
    return [(m.group(1), m.group(2), m.group(3) or m.group(4)) for m in found]


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_bar_on_a_terminal_redraws_in_place(monkeypatch):
    monkeypatch.delenv("RIG_QUIET", raising=False)
    monkeypatch.setattr(sys, "stderr", _Terminal())
    bar = progress.bar(4, desc="working", unit="frame")
    bar.update(2)
    assert not bar.disable and "frame/s" in str(bar) and "<" in str(bar)  # rate, and the time left
    bar.close()
    assert "\r" in sys.stderr.getvalue() and "working" in sys.stderr.getvalue()


def test_bar_off_a_terminal_writes_a_line_every_few_seconds_at_most(monkeypatch, capsys):
    monkeypatch.delenv("RIG_QUIET", raising=False)
    bar = progress.bar(1000, desc="working", unit="frame")
    for _ in range(1000):
        bar.update(1)
    bar.close()
    assert capsys.readouterr().err == ""  # shorter than NON_TTY_INTERVAL_S: not one line
    monkeypatch.setattr(progress, "NON_TTY_INTERVAL_S", 0.0)
    with progress.Tracker("working", unit="frame") as tracker:
        for done in range(4):
            tracker(done, 3)
    lines = capsys.readouterr().err.splitlines()
    assert lines and all("\r" not in line and line.startswith("working") for line in lines)
    assert _lines("\n".join(lines), "working")[-1] == ("3", "3", "frame")


def test_quiet_switches_every_bar_off(monkeypatch, every_update):
    progress.set_quiet(True)
    assert progress.bar(4, desc="working", unit="frame").disable
    progress.set_quiet(False)
    assert not progress.bar(4, desc="working", unit="frame").disable
    monkeypatch.setenv("RIG_QUIET", "1")
    assert progress.bar(4, desc="working", unit="frame").disable
    monkeypatch.setenv("RIG_QUIET", "0")
    assert not progress.bar(4, desc="working", unit="frame").disable


@pytest.mark.parametrize("command", [["simulate"], ["record", "--rs", "sim", "--ev", "sim"]])
def test_record_and_simulate_show_frames_with_rate_and_eta(command, tmp_path, capsys, every_update):
    argv = [*command, "--out", str(tmp_path / "s.mcap"), "--duration", "0.2", *SMALL]
    assert main(argv) == 0
    out = capsys.readouterr()
    shown = _lines(out.err, "recording")
    assert shown and shown[-1] == ("8", "8", "frame") and "Mev/s" in out.err  # 0.2 s at 40 fps
    assert "recorded" in out.out and "recording" not in out.out  # bars on stderr only
    assert main(["--quiet", *command, "--out", str(tmp_path / "q.mcap"), "--duration", "0.2", *SMALL]) == 0
    assert capsys.readouterr().err == ""


def test_import_shows_frames_then_event_packets(tmp_path, capsys, every_update):
    from rig.simulate import simulate_session
    from tests.test_report import RIG

    simulate_session(tmp_path / "s.mcap", RIG, 0.1, truth_per_frame=0)
    assert main(["export", str(tmp_path / "s.mcap"), "--rosbag", str(tmp_path / "bag")]) == 0
    capsys.readouterr()
    assert main(["import", "--bag", str(tmp_path / "bag"), "--out", str(tmp_path / "in.mcap")]) == 0
    out = capsys.readouterr()
    frames, packets = _lines(out.err, "importing frames"), _lines(out.err, "importing event packets")
    assert frames and frames[-1][0] == frames[-1][1] and frames[-1][2] == "frame"
    assert packets and packets[-1][0] == packets[-1][1] and packets[-1][2] == "packet"
    assert f"{frames[-1][0]} frames, {packets[-1][0]} event packets" in out.out
    assert main(["--quiet", "import", "--bag", str(tmp_path / "bag"), "--out", str(tmp_path / "q.mcap")]) == 0
    assert capsys.readouterr().err == ""


def test_correct_loads_the_model_once(tmp_path, tiny_model_path, capsys, monkeypatch, every_update):
    from calib.calibration import save
    from drivers.sim import SimRig
    from inference.dataset import true_calibration
    from inference.unroller import Unroller
    from rig.simulate import simulate_session
    from tests.test_report import RIG

    simulate_session(tmp_path / "s.mcap", RIG, 0.1, truth_per_frame=0)
    save(true_calibration(SimRig(RIG)), tmp_path / "calib.json")
    loads = []
    real = Unroller.load.__func__
    monkeypatch.setattr(Unroller, "load", classmethod(lambda cls, *a, **k: loads.append(a) or real(cls, *a, **k)))
    argv = ["correct", str(tmp_path / "s.mcap"), "--calib", str(tmp_path / "calib.json"), "--out",
            str(tmp_path / "out"), "--model", str(tiny_model_path), "--times", "2", "--outputs", "png"]
    assert main(argv) == 0
    err = capsys.readouterr().err
    shown = _lines(err, "correcting")
    assert len(loads) == 1 and shown and shown[-1][0] == shown[-1][1] == "4", err


@pytest.mark.slow
def test_train_and_evaluate_commands_show_bars(tmp_path, tiny_model_path, capsys, monkeypatch, every_update):
    from inference import evaluate, train
    from inference.dataset import write_split

    write_split(tmp_path / "data", "train", 1)
    argv = ["train", "--data", str(tmp_path / "data"), "--out", str(tmp_path / "run"), "--steps", "3", "2", "1",
            "0", "--width", "4", "--depth", "2", "--crop", "32", "--batch", "1"]
    monkeypatch.setattr(sys, "argv", argv)
    train.main()
    out = capsys.readouterr()
    shown = _lines(out.err, "training")
    assert shown and shown[-1] == ("6", "6", "step") and "checkpoint" in out.out
    monkeypatch.setattr(sys, "argv", [*argv, "--quiet"])
    train.main()  # resumes a finished run: nothing to do, and nothing shown
    assert capsys.readouterr().err == ""

    monkeypatch.setattr(evaluate, "PHOTO_HELD_OUT", {})  # the built-in held-out sets only, one sample each
    monkeypatch.setattr(evaluate, "BENCHMARK_HELD_OUT", {})
    argv = ["evaluate", "--model", str(tiny_model_path), "--data", str(tmp_path / "held"), "--samples", "1"]
    monkeypatch.setattr(sys, "argv", argv)
    evaluate.main()
    out = capsys.readouterr()
    for name in evaluate.HELD_OUT:
        assert _lines(out.err, f"scoring {name}")[-1] == ("1", "1", "sample")
    assert "full model" in out.out and "scoring" not in out.out
    monkeypatch.setattr(sys, "argv", [*argv, "--quiet"])
    evaluate.main()
    assert capsys.readouterr().err == ""


def test_calibrate_shows_event_packets_then_steps(tmp_path, capsys, every_update):
    session, calib = tmp_path / "s.mcap", tmp_path / "calib.json"
    assert main(["simulate", "--out", str(session), "--duration", "0.3", *SMALL]) == 0
    capsys.readouterr()
    assert main(["calibrate", "sync", str(session), "--out", str(calib), "--no-plots"]) == 0
    out = capsys.readouterr()
    packets, steps = _lines(out.err, "reading events"), _lines(out.err, "calibrating")
    assert packets and packets[-1][0] == packets[-1][1] and packets[-1][2] == "packet"
    assert steps and steps[-1] == ("4", "4", "step")
    assert "sync (triggers)" in out.out and "reading events" not in out.out  # bars on stderr only
    assert main(["--quiet", "calibrate", "sync", str(session), "--out", str(calib), "--no-plots"]) == 0
    assert capsys.readouterr().err == ""
