"""Wall time of `rig demo`, stage by stage (target: about 90 s on 2 cores, issue 18).

Runs the demo into a temporary folder (or --out) exactly as `make demo` does, then, as a peer measured
in the same run, the bundled model alone on the same RS frames and target times (`correct_window`:
features and network, no outputs and no scoring). The ratio says how much of the demo is the model
itself, the part that only a faster model or fewer GS frames would shorten.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

TARGET_S = 90.0
STAGES = (("record_calibration_s", "record calibration"), ("calibrate_s", "calibrate"),
          ("record_scene_s", "record scene"), ("correct_s", "correct"), ("report_s", "report page"))


def model_alone_s(out: Path, times: int) -> tuple[float, int]:
    """Seconds the bundled model takes for the demo scene's GS frames, and how many it made."""
    from inference.pipeline import TargetTimes, correct_window, plan_correction, windows
    from inference.unroller import Unroller

    unroller = Unroller.load()
    plan = plan_correction(out / "scene.mcap", out / "calib.json", times=TargetTimes(count=times))
    made, spent = 0, 0.0
    for window in windows(plan):
        start = time.perf_counter()
        made += len(correct_window(unroller, window).gs)
        spent += time.perf_counter() - start
    return spent, made


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, help="where the demo writes (default: a temporary folder)")
    args = parser.parse_args()
    os.environ.setdefault("RIG_QUIET", "1")  # the bars would only add their own time
    from rig.demo import run_demo

    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp)
        start = time.perf_counter()
        summary = run_demo(out, log=lambda line: None)
        wall = time.perf_counter() - start
        timings = summary.timings
        print(f"rig demo: {wall:.1f} s wall on {os.cpu_count()} cores (target about {TARGET_S:.0f} s: "
              f"{wall / TARGET_S:.2f}x)")
        for key, label in STAGES:
            print(f"  {label:<20} {timings[key]:6.1f} s  {100 * timings[key] / wall:4.0f} %")
        print(f"  corrected PSNR {summary.psnr_corrected:.2f} dB (RS {summary.psnr_rs:.2f} dB), "
              f"{summary.gs_frames} GS frames from {summary.frames} RS frames")
        alone, made = model_alone_s(out, summary.gs_frames // max(summary.frames, 1))
        print(f"peer: the bundled model alone on the same {made} GS frames: {alone:.1f} s "
              f"({1000 * alone / max(made, 1):.0f} ms per colour GS frame); the correct stage is "
              f"{timings['correct_s'] / alone:.2f}x it, the whole demo {wall / alone:.2f}x")


if __name__ == "__main__":
    main()
