"""`rig correct`: outputs and report on a simulated session, target times, and refusals before any output."""

from __future__ import annotations

import dataclasses
import json

import cv2
import numpy as np
import pytest

from calib.calibration import save
from calib.errors import CalibrationError
from drivers.errors import SessionError
from drivers.interface import decode_packets
from drivers.sim import EventCameraConfig, RSCameraConfig, SceneConfig, SimConfig, SimRig
from inference.dataset import true_calibration
from inference.errors import ModelError
from inference.pipeline import RunSettings, TargetTimes, correct_session, plan_correction
from inference.sinks import OUTPUT_KINDS
from inference.unroller import Unroller
from rig.cli import main
from rig.simulate import simulate_session

RIG = SimConfig(rs=RSCameraConfig(width=96, height=64, fps=40, line_time_ns=100_000, exposure_ns=1_000_000),
                events=EventCameraConfig(width=100, height=70), scene=SceneConfig(name="objects", speed=300), seed=3)


def _correct(session, calib, out, *, times, model, frames=slice(None), outputs=OUTPUT_KINDS) -> dict:
    """plan -> correct, as `rig correct` composes them for one session in-process."""
    plan = plan_correction(session, calib, times=times, frames=frames)
    return correct_session(plan, Unroller.load(model), out, RunSettings(outputs=outputs))


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    root = tmp_path_factory.mktemp("scene")
    simulate_session(root / "scene.mcap", RIG, 0.12, truth_per_frame=3)
    calib = save(true_calibration(SimRig(RIG)), root / "calib.json")
    return root / "scene.mcap", calib


def test_outputs_and_report(scene, tiny_model_path, tmp_path):
    session, calib = scene
    out = tmp_path / "out"
    report = _correct(session, calib, out, times=TargetTimes(count=3), model=tiny_model_path)
    frames = report["frames"]
    assert frames >= 3 and report["gs_frames"] == 3 * frames and not report["skipped_frames"]
    assert len(list((out / "frames").glob("*.png"))) == 3 * frames
    video = cv2.VideoCapture(str(out / "gs.mp4"))
    assert int(video.get(cv2.CAP_PROP_FRAME_COUNT)) == 3 * frames
    from mcap.reader import make_reader

    with open(out / "corrected.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    topics = {c.id: c.topic for c in summary.channels.values()}
    counts = {topics[k]: v for k, v in summary.statistics.channel_message_counts.items()}
    assert counts == {"/gs/image": 3 * frames} and summary.schemas[1].name == "sensor_msgs/msg/Image"
    from rig.session_info import summarize_session

    assert summarize_session(out / "corrected.mcap")["correction"]["session"] == str(session)  # says what made it
    assert (out / "correction.rrd").stat().st_size > 1000
    # rig view puts the corrected frames on the session's timelines.
    from drivers.session.reader import SessionReader
    from rig.viewer import session_to_rerun

    with SessionReader(out / "corrected.mcap") as corrected:
        stamps = [t for _, t, _ in corrected.gs_images()]
    assert len(stamps) == 3 * frames and stamps == sorted(stamps)
    plain = session_to_rerun(session, tmp_path / "plain.rrd")
    assert session_to_rerun(session, tmp_path / "with.rrd", corrected=out / "corrected.mcap") == plain + 3 * frames
    saved = json.loads((out / "report.json").read_text())
    # The truth was rendered at the same three fractions: every frame is scored, RS and corrected.
    assert all({"psnr_rs", "psnr_corrected", "ssim_rs", "ssim_corrected"} <= set(r) for r in saved["per_frame"])
    assert 10 < saved["psnr_rs"] < 60 and np.isfinite(saved["psnr_corrected"])


@pytest.mark.parametrize("text, expected", [
    ("4", TargetTimes(count=4)), ("0,0.5,1", TargetTimes(fractions=(0.0, 0.5, 1.0))),
    ("0.25", TargetTimes(fractions=(0.25,)))])
def test_target_times_parse(text, expected):
    assert TargetTimes.parse(text) == expected
    assert TargetTimes.parse("100,250.5", absolute=True).in_window(0, 200) == [100.0]
    assert TargetTimes(count=3).in_window(10, 20) == [10.0, 15.0, 20.0]


@pytest.mark.parametrize("text", ["0", "x", "0,2", ""])
def test_bad_target_times_are_refused(text):
    with pytest.raises(ValueError, match="target times"):
        TargetTimes.parse(text)


def _refused(tmp_path, calib_change, error, match, scene, model):
    session, calib = scene
    calibration = true_calibration(SimRig(RIG))
    bad = save(calib_change(calibration), tmp_path / "bad.json")
    out = tmp_path / "out"
    with pytest.raises(error, match=match):
        _correct(session, bad, out, times=TargetTimes(count=2), model=model)
    assert not out.exists()  # refused before any output was written


def test_refuses_a_calibration_from_another_rig(scene, tiny_model_path, tmp_path):
    _refused(tmp_path, lambda c: dataclasses.replace(c, rs_size=(640, 360)), CalibrationError,
             "640x360 RS camera but the session's frames are 96x64", scene, tiny_model_path)


def test_refuses_a_calibration_without_homography(scene, tiny_model_path, tmp_path):
    _refused(tmp_path, lambda c: dataclasses.replace(c, homography_event_to_rs=None), CalibrationError,
             "no homography", scene, tiny_model_path)


def _imported_capture(tmp_path, rig, seconds: float) -> tuple:
    """Events as an EVT 2.0 RAW file and frames as PNGs with a times CSV, as other programs leave them, imported."""
    import drivers

    frames = list(rig.frames(seconds))
    cd = np.concatenate([d.cd for d in decode_packets(rig.event_packets(seconds))])
    drivers.write_raw(tmp_path / "events.raw", cd, encoding="EVT2", width=rig.config.events.width,
                      height=rig.config.events.height)
    folder = tmp_path / "frames"
    folder.mkdir()
    rows = ["frame,exposure_start_us,exposure_us,line_time_us"]
    for f in frames:
        cv2.imwrite(str(folder / f"{f.frame_id:04d}.png"), f.image)
        rows.append(f"{f.frame_id:04d}.png,{f.exposure_start_ns // 1000},{f.exposure_ns // 1000},"
                    f"{f.line_time_ns / 1000:g}")
    (tmp_path / "times.csv").write_text("\n".join(rows) + "\n")
    session = tmp_path / "imported.mcap"
    assert main(["import", "--events", str(tmp_path / "events.raw"), "--images", str(folder), "--frame-times",
                 str(tmp_path / "times.csv"), "--out", str(session)]) == 0
    return session, frames


def test_refuses_clocks_that_do_not_overlap(tiny_model_path, tmp_path):
    # No trigger edges and no common host clock (an imported capture): a wrong calibration clock cannot be
    # repaired, and nothing lines up.
    untriggered = SimRig(dataclasses.replace(RIG, sync=dataclasses.replace(RIG.sync, enabled=False)))
    session, _ = _imported_capture(tmp_path, untriggered, 0.12)
    with pytest.warns(UserWarning, match="no events in its readout window"):
        _refused(tmp_path, lambda c: dataclasses.replace(c, clock_offset_us=c.clock_offset_us + 60e6),
                 SessionError, "no frame could be corrected", (session, None), tiny_model_path)


def test_a_session_without_triggers_is_synced_from_its_content(tiny_model_path, tmp_path):
    # No trigger wire and a calibration clock from another recording: the host clock, then frame changes
    # against events pixel by pixel, give this session's offset.
    config = dataclasses.replace(RIG, sync=dataclasses.replace(RIG.sync, enabled=False))
    simulate_session(tmp_path / "untriggered.mcap", config, 0.8, truth_per_frame=0)
    calibration = true_calibration(SimRig(config))
    stale = save(dataclasses.replace(calibration, clock_offset_us=calibration.clock_offset_us + 60e6),
                 tmp_path / "stale.json")
    with pytest.warns(UserWarning, match="synced from its own content"):
        report = _correct(tmp_path / "untriggered.mcap", stale, tmp_path / "out", times=TargetTimes(count=2),
                                 model=tiny_model_path, outputs=("png",))
    assert report["clock"]["source"].startswith("session content") and not report["skipped_frames"]
    t_event = float(calibration.rs_time_to_event_us(1.2e6))
    error = abs(report["clock"]["offset_us"] + t_event - 1.2e6)
    print(f"\nsession synced from content ({report['clock']['source']}): offset error {error:.0f} us")
    assert error < 5000


def test_a_session_with_triggers_is_synced_from_its_own(scene, tiny_model_path, tmp_path):
    # Clocks restart between recordings: a calibration 60 s off is overridden by the session's trigger edges.
    session, _ = scene
    calibration = true_calibration(SimRig(RIG))
    stale = save(dataclasses.replace(calibration, clock_offset_us=calibration.clock_offset_us + 60e6),
                 tmp_path / "stale.json")
    with pytest.warns(UserWarning, match="synced from its own trigger edges"):
        report = _correct(session, stale, tmp_path / "out", times=TargetTimes(count=2), model=tiny_model_path,
                                 outputs=("png",))
    assert report["clock"]["source"] == "session triggers" and not report["skipped_frames"]
    t_event = float(calibration.rs_time_to_event_us(1.05e6))  # an event time inside the session
    assert abs(report["clock"]["scale"] * t_event + report["clock"]["offset_us"] - 1.05e6) < 10
    assert abs(report["clock"]["calibration_off_by_us"] - 60e6) < 100


def test_cli_one_line_errors(scene, tmp_path, capsys):
    session, calib = scene
    bad_model = tmp_path / "bad.pt"
    bad_model.write_bytes(b"\0" * 100)
    cases = [(["correct", str(session), "--calib", str(tmp_path / "none.json"), "--out", str(tmp_path / "o")],
              "no such calibration file"),
             (["correct", str(session), "--calib", str(calib), "--out", str(tmp_path / "o"), "--model", str(bad_model)],
              "not a loadable TorchScript"),
             (["correct", str(calib), "--calib", str(calib), "--out", str(tmp_path / "o"), "--model", str(bad_model)],
              "not a loadable TorchScript|not an MCAP")]
    for argv, message in cases:
        assert main(argv) == 1
        err = capsys.readouterr().err.strip()
        assert err.startswith("rig: error:") and "\n" not in err and any(m in err for m in message.split("|")), err
    assert not (tmp_path / "o").exists()


def test_model_errors_are_typed(tmp_path):
    from inference.unroller import Unroller

    with pytest.raises(ModelError, match="no such file"):
        Unroller.load(tmp_path / "missing.pt")


def test_correct_a_capture_made_by_other_programs(tmp_path):
    # Events as an EVT 2.0 RAW file and frames as PNGs with a times CSV, as Metavision and a frame grabber
    # would leave them; imported, then corrected with the bundled model: the output beats the RS frames.
    from inference.evaluate import psnr

    rig = SimRig(RIG)
    session, frames = _imported_capture(tmp_path, rig, 0.12)
    calib = save(true_calibration(rig), tmp_path / "calib.json")
    out = tmp_path / "out"
    assert main(["correct", str(session), "--calib", str(calib), "--out", str(out), "--times", "3",
                 "--outputs", "png"]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["frames"] == len(frames) and "psnr_rs" not in report  # no truth in an imported capture
    gains = []
    for record, frame in zip(report["per_frame"], frames, strict=True):
        for k, t in enumerate(record["targets_us"]):
            truth = rig.gs_image(int(round(t * 1000)))
            gs = cv2.imread(str(out / "frames" / f"frame{record['frame']:06d}_gs{k:02d}.png"), cv2.IMREAD_GRAYSCALE)
            gains.append(psnr(gs / 255.0, truth) - psnr(frame.image / 255.0, truth))
    print(f"\nimported capture: bundled model gains {np.mean(gains):+.2f} dB over the RS frames "
          f"({len(gains)} GS frames)")
    assert np.mean(gains) > 1.0, gains


def test_frame_selection_and_fractions(scene, tiny_model_path, tmp_path):
    session, calib = scene
    report = _correct(session, calib, tmp_path / "out", times=TargetTimes.parse("0,1"), frames=slice(1, 3),
                             model=tiny_model_path, outputs=("png",))
    assert [r["frame"] for r in report["per_frame"]] == [1, 2]
    for r in report["per_frame"]:
        start, end = r["targets_us"]
        assert abs((end - start) - (63 * 100 + 1000)) < 1e-3  # the readout window: (H - 1) line times + exposure


def test_frames_become_uint8_mono_or_rgb():
    from drivers.interface import RSFrame
    from inference.pipeline import rs_image_u8

    def frame(image, fmt, bits=8):
        return RSFrame(image=image, pixel_format=fmt, bit_depth=bits, frame_id=0, exposure_start_ns=0,
                       exposure_ns=1, line_time_ns=1)

    mosaic = np.zeros((8, 8), np.uint8)
    mosaic[0::2, 0::2] = 200  # the red sites of an RGGB sensor: a red scene
    assert rs_image_u8(frame(mosaic, "bayer_rggb8"))[4, 4].tolist() == [200, 0, 0]
    twelve = np.full((4, 4), 4095, np.uint16)
    assert rs_image_u8(frame(twelve, "mono16", 12)).tolist() == np.full((4, 4), 255).tolist()


def test_absolute_times_outside_every_window_say_so(scene, tiny_model_path, tmp_path):
    session, calib = scene
    with pytest.raises(SessionError, match="no target time lies inside a selected frame's readout window"):
        _correct(session, calib, tmp_path / "out", times=TargetTimes.parse("5", absolute=True),
                        model=tiny_model_path)
    assert not (tmp_path / "out").exists()


class _FailsOnFrame:
    """An Unroller stand-in: each GS frame is the RS frame itself, until it raises on frame `fail_at`."""

    source, device = "fake", "cpu"

    def __init__(self, fail_at: int, error: Exception) -> None:
        self.fail_at, self.error, self.calls = fail_at, error, 0

    def correct(self, rs, events, timing, targets_us, *, tile=None):
        if self.calls == self.fail_at:
            raise self.error
        self.calls += 1
        return [rs.copy() for _ in targets_us]


@pytest.mark.parametrize("error, raised_as, expected", [
    (RuntimeError("CUDA out of memory\n(a second line the user need not see)"), ModelError,
     "{session}: frame 3: correction failed (RuntimeError: CUDA out of memory)"),
    (ModelError("the model does not fit this input"), ModelError, "the model does not fit this input"),
    (KeyboardInterrupt(), KeyboardInterrupt, "")])  # ours and Ctrl-C are raised as they are
def test_a_frame_that_raises_leaves_closed_readable_outputs(scene, tmp_path, error, raised_as, expected):
    # The unroller raises on the fourth frame (index 3): the error is one line (naming the session and the
    # frame when it was not already ours), and the MP4 and MCAP were finished: they hold the frames before it.
    from mcap.reader import make_reader

    session, calib = scene
    plan = plan_correction(session, calib, times=TargetTimes(count=2))
    assert len(plan.frames) > 3
    out = tmp_path / "out"
    with pytest.raises(raised_as) as raised:
        correct_session(plan, _FailsOnFrame(3, error), out, RunSettings(outputs=("png", "mp4", "mcap")))
    message = str(raised.value)
    assert "\n" not in message and expected.format(session=session) in message, message
    video = cv2.VideoCapture(str(out / "gs.mp4"))
    assert video.isOpened() and int(video.get(cv2.CAP_PROP_FRAME_COUNT)) == 3 * 2
    with open(out / "corrected.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()  # present only when the writer was finished
        assert summary is not None and summary.statistics.message_count == 3 * 2
        assert sum(1 for _ in reader.iter_messages()) == 3 * 2
    assert len(list((out / "frames").glob("*.png"))) == 3 * 2 and not (out / "report.json").exists()
