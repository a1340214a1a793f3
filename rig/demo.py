"""`rig demo`: the whole rig simulated, from recording to corrected video, with no hardware and no downloads.

1. record a calibration session (ChArUco board blinking on a monitor, then an LED) on a simulated rig;
2. calibrate the rig from it (time sync from triggers, line time from the LED, homography from the board);
3. record a scene session on the same rig, in colour: a fast pan along a street of buildings with a
   spinning fan in front (the `city` scene), where rolling shutter visibly leans and bends things;
4. correct the scene with the bundled model, score it against the simulator's ground truth, and
   make the report page.

Writes DIR/calibration.mcap, DIR/scene.mcap, DIR/calib.json (+ plots), DIR/corrected/ (PNGs, gs.mp4,
corrected.mcap, correction.rrd), DIR/comparison.mp4 and DIR/side_by_side.png (RS | corrected | truth,
zoom, error maps), DIR/index.html (everything on one self-contained page) and DIR/report.json.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from drivers.sim import RSCameraConfig, SceneConfig, SimConfig, SimRig

__all__ = ["CALIBRATION_RIG", "DEMO_RIG", "DemoReport", "calibration_errors", "run_demo"]

# The simulated rig: a 640x360 RS camera at 20 fps (14.4 ms readout) and a slightly wider-angle,
# mirrored, rotated event sensor on a drifting clock (the defaults of `drivers.sim`).
DEMO_RIG = SimConfig(seed=7)
# The board's six 1 s poses, then 0.5 s of LED: ten frames, about 60 band edges for the line time (0.003% from
# the truth; the demo needs 0.2%).
CALIBRATION_SECONDS = 6.5
# The calibration session's rig: the demo rig with a short exposure (sharp board, LED bands).
CALIBRATION_RIG = dataclasses.replace(DEMO_RIG, scene=SceneConfig(name="calibration"),
                                      rs=dataclasses.replace(RSCameraConfig(), exposure_ns=150_000))
SCENE_SECONDS = 0.25  # five RS frames: correcting them is most of the demo's time
# The scene: colour (so three planes to correct: a short scene keeps the demo's time), a pan fast
# enough that the buildings' verticals lean by about 13 px over the 14.4 ms readout.
SCENE = SceneConfig(name="city", speed=900.0, color=True)


@dataclass(frozen=True)
class DemoReport:
    """What the demo measured (DIR/report.json holds the same, as `as_dict()`)."""

    psnr_rs: float  # dB, the RS input against the simulator's GS truth (the mean over the RS frames)
    psnr_corrected: float
    ssim_rs: float
    ssim_corrected: float
    homography_rms_px: float  # the calibration against the simulated rig (`calibration_errors`)
    sync_offset_error_us: float
    line_time_error_pct: float
    frames: int  # RS frames corrected
    gs_frames: int
    gs_frames_per_s: float
    timings: dict[str, float]  # seconds per stage: record_calibration_s, calibrate_s, ..., total_s
    outputs: dict[str, str]  # what was written, by name: png, mp4, ..., report_page, correction_report

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def calibration_errors(calibration, rig: SimRig) -> dict:
    """How far a calibration is from the simulated rig's truth (homography, clock offset, line time)."""
    w, h = rig.config.rs.width, rig.config.rs.height
    gx, gy = np.meshgrid(np.linspace(0, w - 1, 33), np.linspace(0, h - 1, 19))
    p = np.stack([gx.ravel(), gy.ravel(), np.ones(gx.size)])
    q = rig.event_from_rs @ p
    back = calibration.homography_event_to_rs @ (q / q[2])
    rms = float(np.sqrt(np.mean(np.sum((back[:2] / back[2] - p[:2]) ** 2, axis=0))))
    truth = rig.config.clock.event_to_rs
    errors = []
    for rs_us in (0.0, 1e6, 5e6):  # across the span of the sessions
        errors.append(abs(float(calibration.clock.rs_us(truth.event_us(rs_us))) - rs_us))
    true_line_us = rig.config.rs.line_time_ns / 1000
    return {"homography_rms_px": round(rms, 4), "sync_offset_error_us": round(max(errors), 3),
            "line_time_error_pct": round(100 * abs(calibration.line_time_us - true_line_us) / true_line_us, 4)}


def run_demo(out: str | os.PathLike = "demo", *, model: str | os.PathLike | None = None, times: int = 4,
             log: Callable[[str], None] = print) -> DemoReport:
    from calib import calibrate as cal
    from calib import plots
    from calib.calibration import load as load_calibration
    from inference.unroller import Unroller
    from rig.report import build_report
    from rig.simulate import simulate_session

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    unroller = Unroller.load(model)  # refuse a missing or broken model before minutes of simulation
    timings = {}
    start = time.perf_counter()

    calibration_rig = CALIBRATION_RIG
    log(f"1/4 recording a {CALIBRATION_SECONDS:g} s calibration session (board, then LED) ...")
    simulate_session(out / "calibration.mcap", calibration_rig, CALIBRATION_SECONDS, truth_per_frame=0)
    timings["record_calibration_s"] = round(time.perf_counter() - start, 2)

    log("2/4 calibrating the rig: time sync, line time, homography ...")
    t = time.perf_counter()
    data = cal.load_session_data(out / "calibration.mcap")
    result = cal.calibrate_rig(data)  # what `rig calibrate all` does
    for warning in result.warnings:
        log(f"    warning: {warning}")
    result.save(out / "calib.json", data)
    plots.plot_calibration(result, data.rs_size, out / "calib.json")
    calibration = load_calibration(out / "calib.json")
    errors = calibration_errors(calibration, SimRig(calibration_rig))
    timings["calibrate_s"] = round(time.perf_counter() - t, 2)
    log(f"    homography {errors['homography_rms_px']:.3f} px RMS, clock offset "
        f"{errors['sync_offset_error_us']:.2f} us, line time {errors['line_time_error_pct']:.3f}% from the truth")

    scene_rig = dataclasses.replace(DEMO_RIG, scene=SCENE, rs=dataclasses.replace(DEMO_RIG.rs, pixel_format="rgb8"))
    log(f"3/4 recording a {SCENE_SECONDS} s colour scene session (a fast pan along a street, a spinning fan) ...")
    t = time.perf_counter()
    simulate_session(out / "scene.mcap", scene_rig, SCENE_SECONDS, truth_per_frame=times)
    timings["record_scene_s"] = round(time.perf_counter() - t, 2)

    log(f"4/4 correcting every RS frame into {times} GS frames with the bundled EvUnroll model ...")
    t = time.perf_counter()
    report = _correct_scene(out, unroller, times)
    timings["correct_s"] = round(time.perf_counter() - t, 2)

    log("    the comparison video and the report page ...")
    t = time.perf_counter()
    page = build_report(out / "scene.mcap", out / "calib.json", report.as_dict(), out / "index.html",
                        title="hybrid-rig demo: a simulated rig, calibrated, recorded and corrected",
                        extra={"demo timings (s)": json.dumps(timings)}, still_name="side_by_side.png")
    timings["report_s"] = round(time.perf_counter() - t, 2)

    timings["total_s"] = round(time.perf_counter() - start, 2)
    summary = DemoReport(
        psnr_rs=report.psnr_rs, psnr_corrected=report.psnr_corrected, ssim_rs=report.ssim_rs,
        ssim_corrected=report.ssim_corrected, **errors, frames=report.frames, gs_frames=report.gs_frames,
        gs_frames_per_s=report.gs_frames_per_s, timings=timings,
        outputs={**report.outputs, "side_by_side": page["comparison_still"],
                 "comparison_video": page["comparison_video"], "report_page": page["html"],
                 "calibration": str(out / "calib.json"), "correction_report": str(report.path)})
    (out / "report.json").write_text(json.dumps(summary.as_dict(), indent=2) + "\n")
    return summary


def _correct_scene(out: Path, unroller, times: int):
    """The scene corrected into out/corrected by the one driver, in this process; its `SessionReport`."""
    from inference.batch import InProcessRunner, Job, correct_batch
    from inference.plan import TargetTimes, plan_correction

    plan = plan_correction(out / "scene.mcap", out / "calib.json", times=TargetTimes(count=times))
    # One shard, nothing resumed (a rerun re-simulates, so it corrects again), and a failure ends the demo.
    result = correct_batch([Job(plan, out / "corrected")], InProcessRunner(unroller),
                           shard_frames=len(plan.frames), resume=False, stop_at_failure=True)
    return result.reports[0]
