"""The one correction driver (`inference.batch.correct_batch`): its failure policy, runners, reports, model loads."""

from __future__ import annotations

import cv2
import pytest

from calib.calibration import save
from drivers.sim import SimRig
from inference import sinks
from inference.batch import InProcessRunner, Job, ShardFailure, correct_batch
from inference.dataset import true_calibration
from inference.errors import ModelError
from inference.pipeline import RunSettings, TargetTimes, correct_session, plan_correction
from inference.unroller import Unroller
from rig.cli import main
from rig.simulate import simulate_session
from tests.test_batch import RIG

VIDEO = RunSettings(outputs=("mp4", "mcap"))


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    root = tmp_path_factory.mktemp("driver")
    simulate_session(root / "scene.mcap", RIG, 0.1, truth_per_frame=2)
    return root / "scene.mcap", save(true_calibration(SimRig(RIG)), root / "calib.json")


@pytest.fixture
def plan(scene):
    plan = plan_correction(*scene, times=TargetTimes(count=2))
    assert len(plan.frames) >= 5
    return plan


class _FailsOnFrame:
    """An Unroller stand-in: each GS frame is the RS frame itself, until it raises on its call `fail_at`."""

    source, device = "fake", "cpu"

    def __init__(self, fail_at: int | None = None) -> None:
        self.fail_at, self.calls = fail_at, 0

    def correct(self, rs, events, timing, targets_us, *, tile=None):
        if self.calls == self.fail_at:
            raise RuntimeError("out of memory")
        self.calls += 1
        return [rs.copy() for _ in targets_us]


def _video_frames(path) -> int:
    video = cv2.VideoCapture(str(path))
    assert video.isOpened(), path
    return int(video.get(cv2.CAP_PROP_FRAME_COUNT))


class _Interrupted:
    """A runner cut short by Ctrl-C once `after` frames came back."""

    def __init__(self, inner, after: int) -> None:
        self.inner, self.after = inner, after
        self.model, self.device, self.description = inner.model, inner.device, "test"

    def run(self, shards, tile):
        frames = 0
        for piece in self.inner.run(shards, tile):
            yield piece
            frames += len(piece.corrected)
            if frames == self.after:
                raise KeyboardInterrupt

    def close(self) -> None:
        pass


def _one_session_stopping(plan, out):
    correct_session(plan, _FailsOnFrame(fail_at=3), out, VIDEO)


def _batch_interrupted(plan, out):
    correct_batch([Job(plan, out)], _Interrupted(InProcessRunner(_FailsOnFrame()), after=3), VIDEO, shard_frames=2)


@pytest.mark.parametrize("run, raised", [(_one_session_stopping, ModelError), (_batch_interrupted, KeyboardInterrupt)])
def test_an_output_that_cannot_close_after_a_failure_is_one_warning_everywhere(plan, tmp_path, monkeypatch, run,
                                                                              raised):
    # `rig demo`'s path (one session, stop at the failure) and `rig correct`'s (a batch, cut short): the MCAP
    # cannot be closed, so each says so in the same one line; the run's own error is the one raised, and the
    # MP4 still holds the three frames written before the failure.
    def full_disk(self, handle):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(sinks.McapSink, "_finish", full_disk)
    out = tmp_path / "out"
    with pytest.warns(UserWarning) as caught, pytest.raises(raised):
        run(plan, out)
    said = [str(w.message) for w in caught if "could not be closed" in str(w.message)]
    assert said == [f"{out}: the mcap output could not be closed after the failure: [Errno 28] No space left on device"]
    assert _video_frames(out / "gs.mp4") == 3 * 2 and not (out / "report.json").exists()


def test_in_process_frames_come_back_one_by_one_and_a_failed_shard_keeps_its_first_frames(plan, tmp_path):
    # One shard of every frame, failing on its fourth: the frames before it are written and reported, the
    # failure is named, progress counts frames as they come and ends at the total.
    pieces = list(InProcessRunner(_FailsOnFrame()).run(plan.split(len(plan.frames)), None))
    assert [len(p.corrected) for p in pieces] == [1] * len(plan.frames) + [0] and pieces[-1].last
    assert not any(p.last for p in pieces[:-1])
    shown = []
    result = correct_batch([Job(plan, tmp_path / "out")], InProcessRunner(_FailsOnFrame(fail_at=3)), VIDEO,
                           shard_frames=len(plan.frames), progress=lambda done, total: shown.append((done, total)))
    [failure] = result.failed
    assert isinstance(failure, ShardFailure) and failure.name == plan.name
    assert failure.reason.startswith(f"{plan.session}: frame {plan.frames[3]}: correction failed (RuntimeError: "
                                     "out of memory)")
    [report] = result.reports
    assert [r["frame"] for r in report.per_frame] == list(plan.frames[:3]) and report.gs_frames == 3 * 2
    assert _video_frames(report.outputs["mp4"]) == 3 * 2
    total = len(plan.frames)
    assert shown == [(0, total), (1, total), (2, total), (3, total), (total, total)]


def test_the_session_report_is_report_json_with_named_fields(plan, tmp_path):
    import json

    result = correct_batch([Job(plan, tmp_path / "out")], InProcessRunner(_FailsOnFrame()),
                           RunSettings(outputs=("png",)))
    [report] = result.reports
    saved = json.loads(report.path.read_text())
    assert list(saved) == ["session", "calibration", "model", "device", "frames", "skipped_frames", "gs_frames",
                           "seconds", "gs_frames_per_s", "line_time_us", "clock", "outputs", "per_frame",
                           "psnr_rs", "psnr_corrected", "ssim_rs", "ssim_corrected", "report"]
    assert saved == report.as_dict() and report.scored and report.frames == len(plan.frames)
    assert report.out_dir == tmp_path / "out" and saved["report"] == str(tmp_path / "out" / "report.json")


def test_a_ray_worker_loads_the_model_once_for_all_its_shards(plan, tiny_model_path, monkeypatch):
    from inference.ray_runner import _Worker

    loads = []
    real = Unroller.load.__func__
    monkeypatch.setattr(Unroller, "load", classmethod(lambda cls, *a, **k: loads.append(a) or real(cls, *a, **k)))
    worker = _Worker(str(tiny_model_path), "cpu", 1)
    assert worker.ready() == str(tiny_model_path)
    assert [len(worker.run(shard, None)) for shard in plan.split(2)] == [len(s.frames) for s in plan.split(2)]
    assert len(loads) == 1


def test_a_bad_ray_address_is_a_value_in_the_library_and_a_flag_on_the_command_line(scene, tmp_path, capsys):
    pytest.importorskip("ray", reason="ray is an optional extra (pip install '.[ray]')")
    from inference.ray_runner import RayAddressError, RayOptions, RayRunner

    with pytest.raises(RayAddressError) as raised:
        RayRunner(RayOptions(address="nowhere"))
    assert raised.value.address == "nowhere" and "--ray" not in str(raised.value)
    session, calib = scene
    argv = ["correct", str(session), "--calib", str(calib), "--out", str(tmp_path / "out"), "--ray", "nowhere"]
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert err == "rig: error: --ray nowhere: expected HOST:PORT (the head node's GCS port, 6379 by default) or auto\n"
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
@pytest.mark.ray
def test_on_ray_only_the_workers_load_the_model(scene, tiny_model_path, tmp_path, monkeypatch, capsys):
    # `rig correct --ray`: a broken model is refused in one line before anything is written, and a good one is
    # loaded by the workers alone (this process loads none).
    pytest.importorskip("ray", reason="ray is an optional extra (pip install '.[ray]')")
    session, calib = scene
    argv = ["correct", str(session), "--calib", str(calib), "--times", "2", "--outputs", "png", "--ray",
            "--workers", "1"]
    broken = tmp_path / "broken.pt"
    broken.write_bytes(b"not a model")
    assert main([*argv, "--out", str(tmp_path / "refused"), "--model", str(broken)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == f"rig: error: {broken}: not a loadable TorchScript model (RuntimeError)"
    assert not (tmp_path / "refused").exists()
    loads = []
    monkeypatch.setattr(Unroller, "load", classmethod(lambda cls, *a, **k: loads.append(a)))
    assert main([*argv, "--out", str(tmp_path / "out"), "--model", str(tiny_model_path)]) == 0
    assert "on Ray, 1 workers" in capsys.readouterr().out and loads == []
    assert (tmp_path / "out" / "report.json").is_file()


def test_the_demo_command_prints_its_figures(tmp_path, monkeypatch, capsys):
    import rig.demo
    from rig.demo import DemoReport

    report = DemoReport(psnr_rs=22.4156, psnr_corrected=32.1426, ssim_rs=0.7741, ssim_corrected=0.9454,
                        homography_rms_px=0.1368, sync_offset_error_us=0.468, line_time_error_pct=0.0034, frames=5,
                        gs_frames=20, gs_frames_per_s=0.756, timings={"total_s": 44.25},
                        outputs={"mp4": "d/corrected/gs.mp4", "report_page": "d/index.html"})
    asked = []
    monkeypatch.setattr(rig.demo, "run_demo", lambda out, **options: asked.append((out, options)) or report)
    assert main(["demo", "--out", str(tmp_path / "d"), "--times", "3"]) == 0
    assert asked == [(str(tmp_path / "d"), {"model": None, "times": 3})]
    assert capsys.readouterr().out.splitlines() == [
        "", "RS input  PSNR 22.42 dB, SSIM 0.774",
        "corrected PSNR 32.14 dB, SSIM 0.945 (20 GS frames from 5 RS frames, 44 s)",
        f"  {'mp4':18s} d/corrected/gs.mp4", f"  {'report_page':18s} d/index.html",
        f"  {'report':18s} {tmp_path / 'd' / 'report.json'}"]
