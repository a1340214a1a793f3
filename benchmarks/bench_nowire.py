"""Calibration without the trigger wire on rigs drawn at random from the documented ranges (issue 30).

    python benchmarks/bench_nowire.py [--rigs 30] [--seed 1000] [--rs-sizes small|lucid] [--jobs 2] [--only K ...]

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
whose calibration names a limit (`calib.quality.Limit`: the rig cannot reach a target, and says why) prints
it beside its figures (and what the verdict expected, from the session alone); the statistics are given over
all rigs, over the rigs without a named limit, and per figure over the rigs whose limits do not name its part
("not excused": a homography limit does not excuse a clock that misses); the summary line (over the rigs without
a named limit) adds `named=K failed=F`. A rig that fails prints its parameters, so it can be
simulated again with `rig simulate --config`; `--only K` reruns rig K of a draw alone (the draw is the same
whatever runs: `--seed 2001 --only 20` is that sweep's rig 20).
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

from calib.quality import TARGETS  # the targets the verdicts name limits against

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
    quality = data.get("quality") or {}
    named = {"limits": [f"{lim['name']} ({lim['part']})" for lim in quality.get("limits", [])],
             "refused": sorted(quality.get("refused", {})), "verdict": quality.get("verdict", ""),
             "expected": quality.get("expected", {}), "seconds": round(time.perf_counter() - started, 1),
             "method": data.get("residuals", {}).get("sync", {}).get("method")}
    missing = [name for name, part in (("homography", calibration.homography_event_to_rs),
                                       ("clock", calibration.clock_scale), ("line time", calibration.line_time_us))
               if part is None or (name == "line time" and not part)]
    if missing and not named["limits"]:  # a part left out that no limit names: a failure of the method
        return {**rig, **named, "error": f"calibrated without {', '.join(missing)}: {named['verdict']}"[:300]}
    figures = dict.fromkeys(TARGETS)
    if calibration.clock_scale is not None:
        truth = config.clock.event_to_rs
        t_event = config.clock.ev_us(np.linspace(0.0, seconds, 101))
        figures["clock_us"] = float(np.abs(calibration.clock.rs_us(t_event) - truth.rs_us(t_event)).max())
        figures["drift_ppm"] = abs(calibration.clock.drift_ppm - rig["drift_ppm"])
    if calibration.line_time_us:
        figures["line_pct"] = 100 * abs(calibration.line_time_us / rig["line_us"] - 1)
    if calibration.homography_event_to_rs is not None:
        figures["homography_px"] = calibration_errors(calibration, SimRig(config))["homography_rms_px"]
    return {**rig, **named, **figures, "missing": missing}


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
    named = f"  LIMITS: {', '.join(r['limits'])}" if r.get("limits") else ""
    e = r.get("expected") or {}
    if e:  # what the verdict expected, from the session alone (None: it could not say)
        named += (f"  [expected: clock {_maybe(e.get('clock_us'), '{:.1f}')} us, drift "
                  f"{_maybe(e.get('drift_ppm'), '{:.2f}')} ppm, homography "
                  f"{_maybe(e.get('expected_px'), '{:.2f}')} px]")
    if "error" in r:
        return f"{what}: FAILED ({r['error']}){named}"
    shown = {"clock_us": "clock {:.2f} us", "drift_ppm": "drift {:.3f} ppm", "line_pct": "line {:.4f} %",
             "homography_px": "homography {:.3f} px"}
    figures = ", ".join(form.format(r[key]) if r[key] is not None else form.split()[0] + " -" for key, form in
                        shown.items())
    flags = [key for key, limit in TARGETS.items() if r[key] is not None and r[key] > limit]
    refused = f", refused {', '.join(r['refused'])}" if r.get("refused") else ""
    return (f"{what}: {figures} ({r['method']}{refused}, {r['seconds']:.0f} s)"
            + (f"  OVER: {', '.join(flags)}" if flags else "") + named)


def _maybe(value, form: str) -> str:
    return "-" if value is None else form.format(value)


# The figures a limit's part excuses: a homography limit does not excuse a clock that misses.
EXCUSES = {"homography": ("homography_px",), "clock": ("clock_us", "drift_ppm"), "drift": ("clock_us", "drift_ppm")}


def _excused(r: dict, key: str) -> bool:
    return any(key in EXCUSES.get(name.rsplit("(", 1)[-1].rstrip(")"), ()) for name in r.get("limits", ()))


def _statistics(label: str, rigs: list[dict], keep=lambda r, key: True) -> dict:
    """Worst and 90th percentile of each figure over `rigs` (those that have it and `keep`), one line each."""
    worst = {}
    for key, limit in TARGETS.items():
        values = np.array([r[key] for r in rigs if r.get(key) is not None and keep(r, key)])
        worst[key] = float(values.max()) if len(values) else float("nan")
        p90 = float(np.percentile(values, 90)) if len(values) else float("nan")
        print(f"{label:16s} {key:14s} worst {worst[key]:.4f}  p90 {p90:.4f}  target {limit:g}  "
              f"over {int((values > limit).sum())} of {len(values)}")
    return worst


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rigs", type=int, default=30, help="rigs to draw (default 30)")
    parser.add_argument("--seed", type=int, default=1000, help="seed of the draw (default 1000)")
    parser.add_argument("--rs-sizes", choices=sorted(RS_SIZES), default="small",
                        help="small: up to 1440x930 (default); lucid: up to 2880x1860 (slow)")
    parser.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1), help="rigs at once (default 2)")
    parser.add_argument("--json", type=Path, help="also write every rig's figures here")
    parser.add_argument("--only", type=int, nargs="+", metavar="K",
                        help="run only these rigs of the draw (by index, as printed): reproduce one rig quickly")
    args = parser.parse_args()
    if args.rigs < 1 or args.jobs < 1:
        parser.error("--rigs and --jobs must be at least 1")
    rng = np.random.default_rng(args.seed)
    rigs = [draw_rig(rng, RS_SIZES[args.rs_sizes]) for _ in range(args.rigs)]
    indices = list(range(len(rigs)))
    if args.only:  # the draw is the same whatever is run: rig K of a seed is always the same rig
        if not all(0 <= k < len(rigs) for k in args.only):
            parser.error(f"--only takes rig indices 0 to {len(rigs) - 1}")
        indices = list(args.only)
    os.environ.setdefault("RIG_QUIET", "1")
    results = []
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        for k, result in zip(indices, pool.map(_score_or_say, [rigs[k] for k in indices]), strict=True):
            results.append(result)
            print(_line(k, result), flush=True)
    if args.json:
        args.json.write_text(json.dumps(results, indent=1) + "\n")
    failed = [r for r in results if "error" in r]
    named = [r for r in results if "error" not in r and r.get("limits")]
    clean = [r for r in results if "error" not in r and not r.get("limits")]
    _statistics("all rigs", [r for r in results if "error" not in r])
    worst = _statistics("without a limit", clean)
    _statistics("not excused", [r for r in results if "error" not in r], lambda r, key: not _excused(r, key))
    counts: dict[str, int] = {}
    for r in named:
        for name in r["limits"]:
            counts[name] = counts.get(name, 0) + 1
    print("named limits: " + (", ".join(f"{name} {n}" for name, n in sorted(counts.items())) or "none"))
    print(f"summary: rigs={len(results)} worst clock_us={worst['clock_us']:.3f} drift_ppm={worst['drift_ppm']:.4f} "
          f"line_pct={worst['line_pct']:.4f} homography_px={worst['homography_px']:.4f} named={len(named)} "
          f"failed={len(failed)}")
    sys.exit(0)


if __name__ == "__main__":
    main()
