"""Batch correction throughput: in-process (the peer) against Ray with 1 and 2 workers, same session, same run.

A simulated session (default 320x180, 0.4 s) is corrected three ways with the bundled model, PNG
output only, shards of `--shard-frames` frames: in-process one shard after another, then on a
local Ray with 1 worker and with 2 (1 CPU each). It prints GS frames per second for each, the
2-worker/1-worker scaling ratio, and, with `--full-res`, the GS frames per second of one worker on
one 2880x1860 LUCID frame in tiles (what `docs/scaling.md`'s throughput model starts from).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _session(root: Path, width: int, height: int, seconds: float):
    from calib.calibration import save
    from drivers.sim import EventCameraConfig, RSCameraConfig, SceneConfig, SimConfig, SimRig
    from inference.dataset import true_calibration
    from rig.simulate import simulate_session

    rig = SimConfig(rs=RSCameraConfig(width=width, height=height, fps=20, line_time_ns=40_000, exposure_ns=2_000_000),
                    events=EventCameraConfig(width=width + 16, height=height + 12),
                    scene=SceneConfig(name="objects", speed=500), seed=11)
    simulate_session(root / "scene.mcap", rig, seconds, truth_per_frame=0)
    return root / "scene.mcap", save(true_calibration(SimRig(rig)), root / "calib.json")


def _timed(jobs_for, runner, settings, shard_frames: int) -> tuple[float, int]:
    from inference.batch import correct_batch

    start = time.perf_counter()
    result = correct_batch(jobs_for(), runner, settings, shard_frames=shard_frames)
    seconds = time.perf_counter() - start
    if result.failed:
        raise SystemExit("failed shards: " + "; ".join(f"{f.name}: {f.reason}" for f in result.failed))
    return seconds, sum(report.gs_frames for report in result.reports)


def full_res_fps(targets: int) -> float:
    """GS frames per second of one worker (this process's threads) on one 2880x1860 frame, tiled."""
    import numpy as np

    from inference.evaluate import timing_frame
    from inference.unroller import Unroller

    image, events, timing = timing_frame(2880, 1860)
    unroller = Unroller.load()
    start = time.perf_counter()
    unroller.correct(image, events, timing, np.linspace(0, timing.window_us, targets))
    return targets / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", default="320x180")
    parser.add_argument("--seconds", type=float, default=0.4)
    parser.add_argument("--times", type=int, default=4, help="GS frames per RS frame")
    parser.add_argument("--shard-frames", type=int, default=2)
    parser.add_argument("--full-res", action="store_true", help="also time one 2880x1860 frame (minutes on 2 cores)")
    args = parser.parse_args()
    import torch

    from inference.batch import InProcessRunner, Job
    from inference.pipeline import RunSettings, TargetTimes, plan_correction
    from inference.ray_runner import RayOptions, RayRunner
    from inference.unroller import Unroller

    width, height = (int(v) for v in args.size.split("x"))
    settings = RunSettings(outputs=("png",))
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        session, calib = _session(root, width, height, args.seconds)
        plan = plan_correction(session, calib, times=TargetTimes(count=args.times))
        runs = iter(range(100))

        def jobs():  # a fresh folder each time, so nothing is resumed
            return [Job(dataclasses.replace(plan), root / f"out{next(runs)}")]

        local = InProcessRunner(Unroller.load())
        warm = [Job(dataclasses.replace(plan, frames=plan.frames[:1]), root / "warm-up")]
        _timed(lambda: warm, local, settings, 1)  # the decoders' first-call compilation stays out of the timing
        rows = [("in-process", *_timed(jobs, local, settings, args.shard_frames),
                 f"1 process, {torch.get_num_threads()} threads")]
        for workers in (1, 2):
            runner = RayRunner(RayOptions(workers=workers))
            try:
                rows.append((f"Ray, {workers} worker{'s' * (workers > 1)}",
                             *_timed(jobs, runner, settings, args.shard_frames), f"{workers} x 1 CPU"))
            finally:
                runner.close()
    print(f"{len(plan.frames)} RS frames of {width}x{height}, {args.times} GS frames each, shards of "
          f"{args.shard_frames} frames, bundled model, CPU")
    for name, seconds, gs, where in rows:
        print(f"{name:16s} | {gs / seconds:6.3f} GS frames/s | {seconds:6.1f} s | {where}")
    one, two = rows[1][2] / rows[1][1], rows[2][2] / rows[2][1]
    print(f"scaling 2 workers / 1 worker: {two / one:.2f}x (ideal 2.00x on 2 free cores; load average "
          f"{os.getloadavg()[0]:.1f} during the run)")
    if args.full_res:
        print(f"2880x1860 tiled, one worker ({torch.get_num_threads()} threads): {full_res_fps(1):.4f} GS frames/s")


if __name__ == "__main__":
    main()
