"""`rig demo`: the whole rig simulated, from recording to corrected video, with no hardware and no downloads.

1. record a calibration session (ChArUco board blinking on a monitor, then an LED) on a simulated rig;
2. calibrate the rig from it (time sync from triggers, line time from the LED, homography from the board);
3. record a scene session on the same rig (camera motion, objects crossing and occluding the view);
4. correct the scene with the bundled model, and score it against the simulator's ground truth.

Writes DIR/calibration.mcap, DIR/scene.mcap, DIR/calib.json (+ plots), DIR/corrected/ (PNGs, gs.mp4,
corrected.mcap, correction.rrd), DIR/side_by_side.png (RS | corrected | truth) and DIR/report.json.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from drivers.sim import RSCameraConfig, SceneConfig, SimConfig, SimRig

__all__ = ["DEMO_RIG", "calibration_errors", "run_demo"]

# The simulated rig: a 640x360 RS camera at 20 fps (14.4 ms readout) and a slightly wider-angle,
# mirrored, rotated event sensor on a drifting clock (the defaults of `drivers.sim`).
DEMO_RIG = SimConfig(seed=7)
CALIBRATION_SECONDS = 7.0
SCENE_SECONDS = 0.5


def calibration_errors(calibration, rig: SimRig) -> dict:
    """How far a calibration is from the simulated rig's truth (homography, clock offset, line time)."""
    w, h = rig.config.rs.width, rig.config.rs.height
    gx, gy = np.meshgrid(np.linspace(0, w - 1, 33), np.linspace(0, h - 1, 19))
    p = np.stack([gx.ravel(), gy.ravel(), np.ones(gx.size)])
    q = rig.event_from_rs @ p
    back = calibration.homography_event_to_rs @ (q / q[2])
    rms = float(np.sqrt(np.mean(np.sum((back[:2] / back[2] - p[:2]) ** 2, axis=0))))
    clock = rig.config.clock
    errors = []
    for rs_us in (0.0, 1e6, 5e6):  # across the span of the sessions
        event_us = clock.ev_at_rs_zero + clock.ev_per_rs * rs_us * 1000
        errors.append(abs(float(calibration.event_time_to_rs_us(event_us)) - rs_us))
    true_line_us = rig.config.rs.line_time_ns / 1000
    return {"homography_rms_px": round(rms, 4), "sync_offset_error_us": round(max(errors), 3),
            "line_time_error_pct": round(100 * abs(calibration.line_time_us - true_line_us) / true_line_us, 4)}


def _side_by_side(rs: np.ndarray, corrected: np.ndarray, truth: np.ndarray) -> np.ndarray:
    truth_u8 = np.rint(np.clip(truth, 0, 1) * 255).astype(np.uint8)
    gap = np.full((rs.shape[0], 8), 255, np.uint8)
    panel = np.hstack([rs, gap, corrected, gap, truth_u8])
    label = np.zeros((28, panel.shape[1]), np.uint8)
    for text, x in (("RS input", 8), ("corrected (EvUnroll)", rs.shape[1] + 16), ("GS truth", 2 * rs.shape[1] + 24)):
        cv2.putText(label, text, (x, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, 255, 1, cv2.LINE_AA)
    return np.vstack([label, panel])


def run_demo(out: str | os.PathLike = "demo", *, model: str | os.PathLike | None = None, times: int = 8,
             log: Callable[[str], None] = print) -> dict:
    from calib import calibrate as cal
    from calib import plots
    from calib.calibration import load as load_calibration
    from drivers.session.reader import SessionReader
    from inference.pipeline import TargetTimes, correct_session
    from inference.unroller import Unroller
    from rig.simulate import simulate_session

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    Unroller.load(model)  # refuse a missing or broken model before minutes of simulation
    timings = {}
    start = time.perf_counter()

    calibration_rig = dataclasses.replace(DEMO_RIG, scene=SceneConfig(name="calibration"),
                                          rs=dataclasses.replace(RSCameraConfig(), exposure_ns=150_000))
    log(f"1/4 recording a {CALIBRATION_SECONDS:.0f} s calibration session (board, then LED) ...")
    simulate_session(out / "calibration.mcap", calibration_rig, CALIBRATION_SECONDS, truth_per_frame=0)
    timings["record_calibration_s"] = round(time.perf_counter() - start, 2)

    log("2/4 calibrating the rig: time sync, line time, homography ...")
    t = time.perf_counter()
    data = cal.load_session_data(out / "calibration.mcap")
    sync = cal.calibrate_sync(data)
    line = cal.calibrate_line_time(data, sync)
    homography, _ = cal.calibrate_homography(data, sync)
    cal.update_calibration(out / "calib.json", data, sync=sync, line=line, homography=homography)
    plots.plot_sync(sync, out / "calib.sync.png")
    plots.plot_line_time(line, out / "calib.line_time.png")
    plots.plot_homography(homography, data.rs_size, out / "calib.homography.png")
    calibration = load_calibration(out / "calib.json")
    errors = calibration_errors(calibration, SimRig(calibration_rig))
    timings["calibrate_s"] = round(time.perf_counter() - t, 2)
    log(f"    homography {errors['homography_rms_px']:.3f} px RMS, clock offset "
        f"{errors['sync_offset_error_us']:.2f} us, line time {errors['line_time_error_pct']:.3f}% from the truth")

    scene_rig = dataclasses.replace(DEMO_RIG, scene=SceneConfig(name="objects", speed=700.0))
    log(f"3/4 recording a {SCENE_SECONDS} s scene session (camera motion, occluding objects) ...")
    t = time.perf_counter()
    simulate_session(out / "scene.mcap", scene_rig, SCENE_SECONDS, truth_per_frame=times)
    timings["record_scene_s"] = round(time.perf_counter() - t, 2)

    log(f"4/4 correcting every RS frame into {times} GS frames with the bundled EvUnroll model ...")
    t = time.perf_counter()
    report = correct_session(out / "scene.mcap", out / "calib.json", out / "corrected", times=TargetTimes(count=times),
                             model=model)
    timings["correct_s"] = round(time.perf_counter() - t, 2)

    # One frame side by side: the middle target time of the middle frame.
    middle = report["per_frame"][len(report["per_frame"]) // 2]
    k = times // 2
    with SessionReader(out / "scene.mcap") as session:
        frame = next(f for i, f in enumerate(session.frames()) if i == middle["frame"])
        truth = min(session.truth_images(), key=lambda item: abs(item[0] - middle["targets_us"][k] * 1000))[1]
    corrected = cv2.imread(str(Path(report["outputs"]["png"]) / f"frame{middle['frame']:06d}_gs{k:02d}.png"),
                           cv2.IMREAD_GRAYSCALE)
    side = out / "side_by_side.png"
    cv2.imwrite(str(side), _side_by_side(frame.image, corrected, truth))

    timings["total_s"] = round(time.perf_counter() - start, 2)
    summary = {key: report[key] for key in ("psnr_rs", "psnr_corrected", "ssim_rs", "ssim_corrected")}
    summary.update(errors)
    summary.update({"frames": report["frames"], "gs_frames": report["gs_frames"],
                    "gs_frames_per_s": report["gs_frames_per_s"], "timings": timings,
                    "outputs": {**report["outputs"], "side_by_side": str(side), "calibration": str(out / "calib.json"),
                                "correction_report": report["report"]}})
    (out / "report.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary
