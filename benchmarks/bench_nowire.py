"""Calibration without the trigger wire on rigs drawn at random from the documented ranges (issue 30).

    python benchmarks/bench_nowire.py [--rigs 30] [--seed 1000] [--rs-sizes small|lucid] [--jobs 2]

Each rig is drawn from a seeded generator: event-clock drift -60 to +60 ppm, line time 8 to 60 us, an event
sensor from 320x240 to 1280x720 (4:3 or 16:9), an RS size up to the LUCID's 2880x1860 and its binned modes
(`--rs-sizes small`, the default, stops at 1440x930 so a sweep of 30 rigs fits in about half an hour on 2
cores), an LED of 150 to 400 Hz, an exposure of 100 to 300 us, a monitor that switches at once or scans
in 16 ms, and board poses held 0.5 to 2 s. The event lens is chosen as on a real rig, so that the event sensor
sees all of the RS field and a little more (event px per RS px: 0.85 to 0.98 of the ratio that fits the RS
frame inside the sensor). Its calibration session (six poses, then 1 s of LED) is
simulated without the ExposureActive wire, run through `rig calibrate all`, and scored against the
simulator's truth: the clock error (largest over the session), the drift error, the line time error and
the homography's RMS transfer error over the RS frame. One line per rig, then the worst case and 90th
percentile of each figure and a last line

    summary: rigs=N worst clock_us=A drift_ppm=B line_pct=C homography_px=D

The targets (issue 30): clock <= 5 us, drift <= 0.5 ppm, line time <= 0.05 %, homography <= 0.2 px. A rig
that fails prints its parameters, so it can be simulated again with `rig simulate --config`.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

TARGETS = {"clock_us": 5.0, "drift_ppm": 0.5, "line_pct": 0.05, "homography_px": 0.2}
EVENT_SIZES = ((320, 240), (640, 480), (640, 360), (960, 540), (1280, 720), (1024, 768))
RS_SIZES = {"small": ((640, 360), (720, 465), (960, 540), (1280, 720), (1440, 930)),
            "lucid": ((640, 360), (720, 465), (960, 540), (1280, 720), (1440, 930), (2880, 1860))}


def draw_rig(rng: np.random.Generator, rs_sizes) -> dict:
    """One rig's parameters, uniform over the documented ranges."""
    rs_w, rs_h = rs_sizes[rng.integers(len(rs_sizes))]
    ev_w, ev_h = EVENT_SIZES[rng.integers(len(EVENT_SIZES))]
    line_us = float(rng.uniform(8.0, 60.0))
    exposure_us = float(rng.uniform(100.0, 300.0))
    readout_ms = ((rs_h - 1) * line_us + exposure_us) / 1e3
    fps = 20.0 if readout_ms < 45.0 else float(np.floor(900.0 / readout_ms))  # the camera slows for long readouts
    return {"seed": int(rng.integers(1, 2**31)), "drift_ppm": round(float(rng.uniform(-60, 60)), 2),
            "line_us": round(line_us, 3), "exposure_us": round(exposure_us, 1), "rs": [int(rs_w), int(rs_h)],
            "events": [int(ev_w), int(ev_h)], "fps": fps, "led_hz": round(float(rng.uniform(150, 400)), 2),
            "monitor_scan_s": float(rng.choice([0.0, 0.016])), "pose_s": round(float(rng.uniform(0.5, 2.0)), 2),
            "event_scale": round(float(rng.uniform(0.85, 0.98) * min(ev_w / rs_w, ev_h / rs_h)), 4)}


def sim_config(rig: dict):
    from drivers.sim import ClockModel, EventCameraConfig, RSCameraConfig, SceneConfig, SimConfig, SyncConfig

    return SimConfig(rs=RSCameraConfig(width=rig["rs"][0], height=rig["rs"][1], fps=rig["fps"],
                                       exposure_ns=round(rig["exposure_us"] * 1000),
                                       line_time_ns=round(rig["line_us"] * 1000)),
                     events=EventCameraConfig(width=rig["events"][0], height=rig["events"][1],
                                              scale=rig["event_scale"]),
                     clock=ClockModel(drift_ppm=rig["drift_ppm"]),
                     scene=SceneConfig(name="calibration", led_hz=rig["led_hz"], monitor_scan_s=rig["monitor_scan_s"],
                                       pose_s=rig["pose_s"]),
                     sync=SyncConfig(enabled=False), seed=rig["seed"])


def score_rig(rig: dict) -> dict:
    """Simulate, calibrate with `rig calibrate all`, and score one rig; the figures, or the error it gave."""
    from calib.calibration import load
    from drivers.sim import SimRig
    from rig.cli import main
    from rig.demo import calibration_errors
    from rig.simulate import simulate_session

    config = sim_config(rig)
    seconds = 6 * rig["pose_s"] + 1.0
    started = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        session, out = Path(tmp) / "cal.mcap", Path(tmp) / "calib.json"
        simulate_session(session, config, seconds, truth_per_frame=0)
        printed, errors = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(printed), contextlib.redirect_stderr(errors):
            code = main(["-q", "calibrate", "all", str(session), "--out", str(out), "--no-plots"])
        if code != 0:
            return {**rig, "error": errors.getvalue().strip().splitlines()[-1][:200], "seconds": 0}
        calibration = load(out)
        data = json.loads(out.read_text())
    if calibration.homography_event_to_rs is None or calibration.clock is None or not calibration.line_time_us:
        missing = [name for name, part in (("homography", calibration.homography_event_to_rs),
                                           ("clock", calibration.clock), ("line time", calibration.line_time_us))
                   if part is None or (name == "line time" and not part)]
        return {**rig, "error": f"calibrated without {', '.join(missing)}: "
                                f"{(data.get('quality') or {}).get('verdict', '')}"[:300], "seconds": 0}
    truth = config.clock.event_to_rs
    t_event = config.clock.ev_us(np.linspace(0.0, seconds, 101))
    clock = float(np.abs(calibration.clock.rs_us(t_event) - truth.rs_us(t_event)).max())
    return {**rig, "clock_us": clock, "drift_ppm": abs(calibration.clock.drift_ppm - rig["drift_ppm"]),
            "line_pct": 100 * abs(calibration.line_time_us / rig["line_us"] - 1),
            "homography_px": calibration_errors(calibration, SimRig(config))["homography_rms_px"],
            "method": data.get("residuals", {}).get("sync", {}).get("method"),
            "verdict": (data.get("quality") or {}).get("verdict", ""),
            "seconds": round(time.perf_counter() - started, 1)}


def _score_or_say(rig: dict) -> dict:
    """A rig that breaks the pipeline is a result too (its error), not the end of the sweep."""
    try:
        return score_rig(rig)
    except Exception as error:  # noqa: BLE001 - reported per rig, with its parameters
        return {**rig, "error": f"{type(error).__name__}: {error}"[:300], "seconds": 0}


def _line(k: int, r: dict) -> str:
    what = (f"rig {k:2d} seed {r['seed']}: {r['rs'][0]}x{r['rs'][1]} @ {r['fps']:g} fps, line {r['line_us']:.2f} us, "
            f"exp {r['exposure_us']:.0f} us, events {r['events'][0]}x{r['events'][1]} x{r['event_scale']:.2f}, "
            f"LED {r['led_hz']:.0f} Hz, scan {r['monitor_scan_s'] * 1e3:.0f} ms, poses {r['pose_s']:.2f} s")
    if "error" in r:
        return f"{what}: FAILED ({r['error']})"
    flags = [k for k, limit in TARGETS.items() if r[k] > limit]
    return (f"{what}: clock {r['clock_us']:.2f} us, drift {r['drift_ppm']:.3f} ppm, line {r['line_pct']:.4f} %, "
            f"homography {r['homography_px']:.3f} px ({r['method']}, {r['seconds']:.0f} s)"
            + (f"  OVER: {', '.join(flags)}" if flags else ""))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rigs", type=int, default=30, help="rigs to draw (default 30)")
    parser.add_argument("--seed", type=int, default=1000, help="seed of the draw (default 1000)")
    parser.add_argument("--rs-sizes", choices=sorted(RS_SIZES), default="small",
                        help="small: up to 1440x930 (default); lucid: up to 2880x1860 (slow)")
    parser.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1), help="rigs at once (default 2)")
    parser.add_argument("--json", type=Path, help="also write every rig's figures here")
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    rigs = [draw_rig(rng, RS_SIZES[args.rs_sizes]) for _ in range(args.rigs)]
    os.environ.setdefault("RIG_QUIET", "1")
    results = []
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        for k, result in enumerate(pool.map(_score_or_say, rigs)):
            results.append(result)
            print(_line(k, result), flush=True)
    scored = [r for r in results if "error" not in r]
    failed = len(results) - len(scored)
    for key, limit in TARGETS.items():
        values = np.array([r[key] for r in scored]) if scored else np.array([np.nan])
        print(f"{key:14s} worst {np.max(values):.4f}  p90 {np.percentile(values, 90):.4f}  target {limit:g}  "
              f"over {int((values > limit).sum())} of {len(scored)}")
    if args.json:
        args.json.write_text(json.dumps(results, indent=1) + "\n")
    worst = {k: max((r[k] for r in scored), default=float("nan")) for k in TARGETS}
    print(f"summary: rigs={len(results)} worst clock_us={worst['clock_us']:.3f} drift_ppm={worst['drift_ppm']:.4f} "
          f"line_pct={worst['line_pct']:.4f} homography_px={worst['homography_px']:.4f} failed={failed}")
    sys.exit(0)


if __name__ == "__main__":
    main()
