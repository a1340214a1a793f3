"""GS frames per second of the correction model (target: at least 2 at 640x360 on 2 CPU cores).

Each case runs in its own process so its peak memory is its own: 640x360 in one piece, and
2880x1860 (the LUCID camera) in overlapping tiles. Eight target times per RS frame, as `rig
correct` uses by default, so the per-frame work is shared. The peer, measured in the same run on
the same inputs, is the learning-free Eq. 4 baseline (`inference.physics`): what the network's
extra quality costs in time. `--device cuda` times a GPU where there is one.

`--models A B` times several model files on the same inputs in the same run (issue 28: a new model beside the
previous one), with each one's ratio to the first; `--events 2.2e6` sets the events of the 640x360 frame (the
issue's measured frame had 2.2 M); `--cases 640x360` skips the tiled LUCID case.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

CASES = {"640x360": (640, 360, None), "2880x1860 tiled": (2880, 1860, 1024)}


def run_case(name: str, device: str, targets: int, repeats: int, model: str | None = None,
             events: float | None = None) -> dict:
    from inference.evaluate import timing_frame
    from inference.physics import physics_unroll
    from inference.unroller import Unroller

    width, height, tile = CASES[name]
    per_pixel = 0.5 if events is None else events / (width * height)
    image, events, timing = timing_frame(width, height, events_per_pixel=per_pixel)
    times = np.linspace(0, timing.window_us, targets)
    unroller = Unroller.load(model, device=device) if model else Unroller.load(device=device)
    corner = dataclasses.replace(timing, height=64)
    unroller.correct(image[:64, :64], events[(events["x"] < 64) & (events["y"] < 64)], corner,
                     times[:1])  # warm-up outside the timing
    best = best_physics = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        unroller.correct(image, events, timing, times, tile=tile)
        best = min(best, time.perf_counter() - start)
        start = time.perf_counter()
        physics_unroll(image, events, timing, times)
        best_physics = min(best_physics, time.perf_counter() - start)
    import torch

    return {"case": name, "device": device, "threads": torch.get_num_threads(), "gs_fps": targets / best,
            "s_per_gs_frame": best / targets, "events": len(events), "model": model or "bundled",
            "physics_gs_fps": targets / best_physics, "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
            / 1024}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--targets", type=int, default=8, help="GS frames per RS frame")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--models", nargs="+", help="model files to time side by side (default: the bundled one)")
    parser.add_argument("--events", type=float, help="events in the 640x360 frame (default 0.5 per pixel)")
    parser.add_argument("--cases", nargs="+", choices=sorted(CASES), default=list(CASES))
    parser.add_argument("--case", choices=sorted(CASES), help=argparse.SUPPRESS)  # one case, in a child process
    parser.add_argument("--model", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.case:
        print(json.dumps(run_case(args.case, args.device, args.targets, args.repeats, args.model, args.events)))
        return
    for name in args.cases:
        repeats = args.repeats if name == "640x360" else 1
        first = None
        for model in args.models or [None]:
            extra = (["--model", model] if model else []) + (["--events", str(args.events)]
                                                             if args.events and name == "640x360" else [])
            command = [sys.executable, __file__, "--case", name, "--device", args.device,
                       "--targets", str(args.targets), "--repeats", str(repeats), *extra]
            child = subprocess.run(command, capture_output=True, text=True)
            if child.returncode != 0:
                print(f"{name}: failed: {child.stderr.strip().splitlines()[-1] if child.stderr.strip() else '?'}")
                continue
            r = json.loads(child.stdout.strip().splitlines()[-1])
            first = first or r
            print(f"{r['case']:16s} | {r['model']} {r['s_per_gs_frame']:.3f} s per GS frame "
                  f"({r['gs_fps']:6.2f}/s, {r['s_per_gs_frame'] / first['s_per_gs_frame']:.2f}x the first model) | "
                  f"Eq. 4 physics {r['physics_gs_fps']:6.2f} GS frames/s | EvUnroll/physics "
                  f"{r['gs_fps'] / r['physics_gs_fps']:.2f}x | peak RAM {r['peak_rss_mb']:.0f} MB | "
                  f"{r['events']} events | "
                  f"{r['device']}, {r['threads']} threads, {args.targets} targets per frame")


if __name__ == "__main__":
    main()
