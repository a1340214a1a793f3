"""Batch correction: shards of a plan, in-process and on Ray, frame order, failed shards, resume."""

from __future__ import annotations

import pickle

import cv2
import numpy as np
import pytest

from calib.calibration import save
from drivers.sim import EventCameraConfig, RSCameraConfig, SceneConfig, SimConfig, SimRig
from inference.batch import InProcessRunner, Job, ShardFailure, ShardOutput, correct_batch
from inference.dataset import true_calibration
from inference.pipeline import RunSettings, TargetTimes, correct_session, plan_correction
from inference.unroller import Unroller
from rig.cli import main
from rig.simulate import simulate_session

RIG = SimConfig(rs=RSCameraConfig(width=64, height=48, fps=60, line_time_ns=100_000, exposure_ns=800_000),
                events=EventCameraConfig(width=70, height=52), scene=SceneConfig(name="objects", speed=300), seed=5)
PNG_ONLY = RunSettings(outputs=("png",))


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    root = tmp_path_factory.mktemp("batch")
    simulate_session(root / "scene.mcap", RIG, 0.1, truth_per_frame=2)
    return root / "scene.mcap", save(true_calibration(SimRig(RIG)), root / "calib.json")


def _pngs(folder) -> dict[str, np.ndarray]:
    return {p.name: cv2.imread(str(p), cv2.IMREAD_UNCHANGED) for p in sorted((folder / "frames").glob("*.png"))}


def _same_pngs(a, b) -> bool:
    pa, pb = _pngs(a), _pngs(b)
    return bool(pa) and pa.keys() == pb.keys() and all(np.array_equal(pa[k], pb[k]) for k in pa)


class _Counting:
    """A runner that records which shards it was given, and fails the ones named (a worker dying on them)."""

    def __init__(self, inner, fail: tuple[int, ...] = ()) -> None:
        self.inner, self.fail, self.given = inner, fail, []
        self.model, self.device, self.description = inner.model, inner.device, "test"

    def run(self, shards, tile):
        self.given.extend(s.frames.start for s in shards)
        for piece in self.inner.run(shards, tile):
            if shards[piece.index].frames.start not in self.fail:
                yield piece
            elif piece.last:  # the worker's frames never came back: only its death
                yield ShardOutput(piece.index, error=RuntimeError("worker died"))

    def close(self) -> None:
        pass


def test_plan_pickles_and_splits_by_frame_range(scene):
    session, calib = scene
    plan = plan_correction(session, calib, times=TargetTimes(count=2))
    shards = plan.split(2)
    assert [list(s.frames) for s in shards] == [list(plan.frames[k:k + 2]) for k in range(0, len(plan.frames), 2)]
    back = pickle.loads(pickle.dumps(shards[1]))
    assert back.frames == shards[1].frames and back.name == "scene.mcap[2:4]"
    assert np.array_equal(back.calibration.homography_event_to_rs, plan.calibration.homography_event_to_rs)


def test_shards_in_process_match_one_pass_and_a_rerun_resumes(scene, tiny_model_path, tmp_path):
    session, calib = scene
    plan = plan_correction(session, calib, times=TargetTimes(count=2))
    unroller = Unroller.load(tiny_model_path)
    one = correct_session(plan, unroller, tmp_path / "one", PNG_ONLY)
    runner = _Counting(InProcessRunner(unroller), fail=(2,))
    first = correct_batch([Job(plan, tmp_path / "batch")], runner, PNG_ONLY, shard_frames=2)
    # The failed shard is named, the others are written; the report covers what was corrected.
    assert first.failed == (ShardFailure("scene.mcap[2:4]", "RuntimeError: worker died"),)
    [report] = first.reports
    assert report.out_dir == tmp_path / "batch"
    written = [r["frame"] for r in report.per_frame]
    assert written == [r["frame"] for r in one["per_frame"] if r["frame"] not in (2, 3)]
    rerun = _Counting(InProcessRunner(unroller))
    second = correct_batch([Job(plan, tmp_path / "batch")], rerun, PNG_ONLY, shard_frames=2)
    assert rerun.given == [2] and not second.failed  # only the failed shard is corrected again
    assert len(second.resumed) == len(plan.split(2)) - 1
    assert _same_pngs(tmp_path / "one", tmp_path / "batch")  # shards see exactly the windows one pass sees
    assert list(second.reports[0].per_frame) == one["per_frame"]  # scores included


class _Interrupted(_Counting):
    """Ctrl-C after the first shard's frames (a runner's loop cut short)."""

    def run(self, shards, tile):
        for piece in self.inner.run(shards, tile):
            yield piece
            if piece.last:
                raise KeyboardInterrupt


def test_an_interrupted_batch_leaves_closed_readable_outputs(scene, tiny_model_path, tmp_path):
    from mcap.reader import make_reader

    session, calib = scene
    plan = plan_correction(session, calib, times=TargetTimes(count=2))
    settings = RunSettings(outputs=("mp4", "mcap"))
    with pytest.raises(KeyboardInterrupt):
        correct_batch([Job(plan, tmp_path / "cut")], _Interrupted(InProcessRunner(Unroller.load(tiny_model_path))),
                      settings, shard_frames=2)
    video = cv2.VideoCapture(str(tmp_path / "cut" / "gs.mp4"))
    assert video.isOpened() and int(video.get(cv2.CAP_PROP_FRAME_COUNT)) == 2 * 2  # the first shard: 2 RS x 2 times
    with (tmp_path / "cut" / "corrected.mcap").open("rb") as f:
        reader = make_reader(f)
        assert reader.get_summary() is not None and sum(1 for _ in reader.iter_messages()) == 2 * 2


@pytest.mark.slow
@pytest.mark.ray
def test_ray_with_two_workers_gives_the_in_process_pngs(scene, tiny_model_path, tmp_path, capsys):
    # `rig correct A B --ray --workers 2`: a local Ray cluster with two workers, against the same command in-process.
    pytest.importorskip("ray", reason="ray is an optional extra (pip install '.[ray]')")
    import json

    session, calib = scene
    argv = ["correct", str(session), str(session), "--calib", str(calib), "--model", str(tiny_model_path),
            "--times", "2", "--outputs", "png", "--shard-frames", "2"]
    assert main([*argv, "--out", str(tmp_path / "local")]) == 0
    assert main([*argv, "--out", str(tmp_path / "ray"), "--ray", "--workers", "2"]) == 0
    assert "on Ray, 2 workers" in capsys.readouterr().out
    for name in ("scene-0", "scene-1"):
        local, on_ray = tmp_path / "local" / name, tmp_path / "ray" / name
        assert _same_pngs(local, on_ray)
        reports = [json.loads((d / "report.json").read_text())["per_frame"] for d in (local, on_ray)]
        assert reports[0] == reports[1]


def test_cli_several_sessions_a_list_and_no_ray(scene, tiny_model_path, tmp_path, monkeypatch, capsys):
    import inference.ray_runner

    session, calib = scene
    listing = tmp_path / "sessions.txt"
    listing.write_text(f"{session} {calib}  # its own calibration\n\n")
    monkeypatch.setattr(inference.ray_runner, "ray_available", lambda: False)
    argv = ["correct", str(session), str(listing), "--out", str(tmp_path / "out"), "--calib", str(calib),
            "--model", str(tiny_model_path), "--times", "2", "--outputs", "png", "--ray"]
    assert main(argv) == 0
    out = capsys.readouterr()
    assert "ray is not installed" in out.err and "corrected 2 of 2 sessions (in-process" in out.out
    assert _same_pngs(tmp_path / "out" / "scene-0", tmp_path / "out" / "scene-1")
    assert main(argv) == 0 and "were complete from an earlier run" in capsys.readouterr().out


def test_cli_refuses_a_session_without_calibration(scene, tmp_path, capsys):
    session, _ = scene
    assert main(["correct", str(session), "--out", str(tmp_path / "out")]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("rig: error:") and "no calibration for this session" in err and "\n" not in err
    assert main(["correct", str(tmp_path / "none*.mcap"), "--calib", "c.json", "--out", str(tmp_path / "out")]) == 1
    assert "no session matches" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


@pytest.mark.ray
def test_cli_unreachable_ray_address_is_one_line(scene, tmp_path, capsys):
    pytest.importorskip("ray", reason="ray is an optional extra (pip install '.[ray]')")
    session, calib = scene
    assert main(["correct", str(session), "--calib", str(calib), "--out", str(tmp_path / "out"),
                 "--ray", "127.0.0.1:1"]) == 1
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("rig: error: cannot reach the Ray cluster at 127.0.0.1:1")
    assert not (tmp_path / "out").exists()
