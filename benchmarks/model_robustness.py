"""How the bundled model's lead over Eq. 4 holds when the data leave our simulator's assumptions.

The independent set of issue 16 measured a much smaller gain (+1.2 dB over Eq. 4) than our own held-out
sets (+4.7 dB). This looks for the shared assumption: it takes the photograph held-out set (clean sensor,
fixed seeds) and changes one thing at a time: faster motion, event times floored to a coarser clock (a
frame-based event generator), timestamp jitter, half the events dropped (a higher threshold), Eq. 4 given
a wrong contrast. Prints RS, Eq. 4 and model PSNR and the gain for each (mean over every target time).
Needs the photographs (`make system-packages`); about 20 s per variant at the default 24 samples on 2 cores.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from inference.dataset import make_sample, split_configs  # noqa: E402
from inference.evaluate import score_frames  # noqa: E402
from inference.unroller import Unroller  # noqa: E402


def faster(factor: float):
    def change(config):
        return dataclasses.replace(config, scene=dataclasses.replace(config.scene, speed=config.scene.speed * factor))
    return change


def floored_times(step_us: int):
    def change(sample, rng):
        events = sample.events.copy()
        events["t"] = events["t"] // step_us * step_us
        return dataclasses.replace(sample, events=events)
    return change


def jittered(sigma_us: float):
    def change(sample, rng):
        events = sample.events.copy()
        events["t"] = np.clip(events["t"] + rng.normal(0, sigma_us, len(events)), 0, None).astype(events["t"].dtype)
        return dataclasses.replace(sample, events=events[np.argsort(events["t"], kind="stable")])
    return change


def thinned(keep: float):
    def change(sample, rng):
        return dataclasses.replace(sample, events=sample.events[rng.random(len(sample.events)) < keep],
                                   contrast=sample.contrast / keep)
    return change


def wrong_contrast(factor: float):
    def change(sample, rng):
        return dataclasses.replace(sample, contrast=sample.contrast * factor)
    return change


# (label, change to the rig before simulating, change to the sample after)
VARIANTS = [("as simulated", None, None), ("motion x2", faster(2), None), ("motion x5", faster(5), None),
            ("event times floored to 1 ms", None, floored_times(1000)),
            ("event times floored to 250 us", None, floored_times(250)),
            ("300 us timestamp jitter", None, jittered(300)), ("half the events (2x threshold)", None, thinned(0.5)),
            ("Eq. 4 given 1.5x the contrast", None, wrong_contrast(1.5))]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=24, help="samples of the photograph held-out set")
    parser.add_argument("--model", help="a TorchScript export (default: the bundled model)")
    args = parser.parse_args()
    unroller = Unroller.load(args.model)
    lo, _, make, rows = split_configs("test-clean", "photos")
    seeds = range(lo, lo + args.samples)
    plain = [make_sample(make(seed), rows=rows) for seed in seeds]
    print(f"{'variant':<32} {'RS':>6} {'Eq. 4':>6} {'model':>6} {'gain':>6}   ({args.samples} samples)")
    for label, before, after in VARIANTS:
        samples = plain if before is None else [make_sample(before(make(seed)), rows=rows) for seed in seeds]
        if after is not None:
            rng = np.random.default_rng(0)
            samples = [after(s, rng) for s in samples]
        records = score_frames(unroller, samples)
        rs, eq4, model = (float(np.mean([r[m]["psnr"] for r in records])) for m in ("rs", "physics", "full"))
        print(f"{label:<32} {rs:6.2f} {eq4:6.2f} {model:6.2f} {model - eq4:+6.2f}", flush=True)


if __name__ == "__main__":
    main()
