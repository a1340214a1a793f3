"""Evaluate a model on the held-out simulated sets: `python -m inference.evaluate [--model PATH]`.

Compares, by PSNR and SSIM against the simulator's sharp GS truth: the RS input as is; the
learning-free Eq. 4 baseline (`inference.physics`, told the sensor's true mean contrast threshold,
so it is a best case for that baseline); the flow branch alone; the synthesis branch alone; and the
full model. Also times the model on CPU (milliseconds per GS frame at 640x360, eight target times
per RS frame so the per-frame work is shared as in use). The held-out sets are generated on first
use from fixed seeds and textures never used in training (`inference.dataset`), so anyone gets the
same numbers. The table goes into the model card (`<model>.card.json` and `.card.md`).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from skimage.metrics import structural_similarity

from inference.dataset import write_split
from inference.physics import physics_unroll
from inference.representations import RSTiming
from inference.scoring import psnr
from inference.train import load_samples
from inference.unroller import BUNDLED_MODEL, Unroller

__all__ = ["METHODS", "evaluate_samples", "psnr", "time_per_frame", "timing_frame", "write_card"]

METHODS = ("rs", "physics", "flow", "synthesis", "full")
HELD_OUT = {"test-clean": 60, "test-noisy": 60}


def evaluate_samples(unroller: Unroller, samples) -> dict:
    """{method: {"psnr": mean dB, "ssim": mean}} over every target time of every sample, plus "frames".

    The model is scored through `Unroller.correct_branches`, the code `rig correct` runs (its inputs,
    padding, tiling and uint8 output), with the branches' own outputs alongside the full model's.
    """
    scores = {m: {"psnr": [], "ssim": []} for m in METHODS}
    for sample in samples:
        physics = physics_unroll(sample.rs, sample.events, sample.timing, sample.targets_us,
                                 contrast=sample.contrast)
        rs = np.rint(sample.rs * 255).astype(np.uint8)  # the samples' RS frames are 8-bit images scaled to [0, 1]
        made = unroller.correct_branches(rs, sample.events, sample.timing, sample.targets_us)
        for k, truth in enumerate(sample.truth):
            outputs = (made["flow"][k] / 255.0, made["synthesis"][k] / 255.0, made["full"][k] / 255.0)
            for method, image in zip(METHODS, (sample.rs, physics[k], *outputs), strict=True):
                image = np.clip(image, 0, 1)
                scores[method]["psnr"].append(psnr(image, truth))
                scores[method]["ssim"].append(float(structural_similarity(image, truth, data_range=1.0)))
    table = {m: {key: round(float(np.mean(v)), 4) for key, v in s.items()} for m, s in scores.items()}
    table["frames"] = len(scores["rs"]["psnr"])
    return table


def timing_frame(width: int, height: int, *, readout_us: float = 14_400.0, exposure_us: float = 2000.0,
                 events_per_pixel: float = 0.5, seed: int = 0) -> tuple[np.ndarray, np.ndarray, RSTiming]:
    """A random RS frame and events over its window, for timing (speed does not depend on content)."""
    from drivers.events import EVENT_DTYPE

    rng = np.random.default_rng(seed)
    timing = RSTiming(0.0, readout_us / height, exposure_us, height)
    n = int(width * height * events_per_pixel)
    events = np.zeros(n, EVENT_DTYPE)
    events["x"], events["y"] = rng.integers(0, width, n), rng.integers(0, height, n)
    events["p"], events["t"] = rng.integers(0, 2, n), np.sort(rng.integers(0, int(timing.window_us), n))
    return rng.integers(0, 256, (height, width), dtype=np.uint8), events, timing


def time_per_frame(unroller: Unroller, *, size: tuple[int, int] = (640, 360), targets: int = 8,
                   repeats: int = 2) -> float:
    """Milliseconds per GS frame on `unroller`'s device, `targets` target times per RS frame."""
    image, events, timing = timing_frame(*size)
    times = np.linspace(0, timing.window_us, targets)
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        unroller.correct(image, events, timing, times)
        best = min(best, time.perf_counter() - start)
    return 1000 * best / targets


def held_out(folder: Path, split: str) -> list:
    """The held-out split, generated into `folder` on first use (fixed seeds: the same for everyone)."""
    if not list(folder.glob("*.npz")):
        write_split(folder, split, HELD_OUT[split])
    return load_samples(folder)


def format_table(results: dict) -> str:
    lines = ["| method | " + " | ".join(f"{s} PSNR (dB) | {s} SSIM" for s in results) + " |",
             "|---|" + "---|---|" * len(results)]
    names = {"rs": "RS input", "physics": "Eq. 4 physics baseline (true C)", "flow": "flow branch only",
             "synthesis": "synthesis branch only", "full": "full model"}
    for m in METHODS:
        cells = " | ".join(f"{r[m]['psnr']:.2f} | {r[m]['ssim']:.3f}" for r in results.values())
        lines.append(f"| {names[m]} | {cells} |")
    return "\n".join(lines)


def write_card(model: Path, evaluation: dict) -> Path:
    """Put the evaluation into `<model>.card.json` and render `<model>.card.md` from it."""
    card_path = model.with_suffix(".card.json")
    card = json.loads(card_path.read_text()) if card_path.is_file() else {"model": model.name}
    card["evaluation"] = evaluation
    card_path.write_text(json.dumps(card, indent=2) + "\n")
    arch, training = card.get("architecture", {}), card.get("training", {})
    sizes = ", ".join(f"{name}: {result['frames']} GS frames" for name, result in evaluation["sets"].items())
    md = [f"# Model card: {card['model']}", "",
          f"- SHA-256: `{card.get('sha256', '?')}` ({card.get('bytes', 0) / 1e6:.1f} MB)",
          f"- Architecture: EvUnroll (CVPR 2022) after the paper's Sec. 3.3, width {arch.get('width')}, "
          f"depth {arch.get('depth')}, {arch.get('bins')} bins, {arch.get('parameters', 0) / 1e6:.2f} M parameters",
          f"- Training: {training.get('steps')} steps on simulated samples (`python -m inference.dataset --split "
          f"train`), stages flow / synthesis / refine / joint, config `{json.dumps(training.get('config', {}))}`",
          f"- Data: {training.get('samples')} simulated 192x128 samples (randomised sensor, motion, scenes, event "
          "sensors from 0.4 to 1 event px per RS px; textures and seeds disjoint from the held-out sets), crops 64 px "
          f"wide at full height, horizontal flips; {(training.get('wall_s') or 0) / 60:.0f} min on 2 CPU cores"
          + (f", starting from a run of {init['steps']} steps on "
             f"{init.get('data') or str(init['samples']) + ' samples'} ({init['seconds'] / 60:.0f} min)"
             if (init := training.get("init")) else ""),
          "- Loss: Charbonnier + image-gradient term (no pretrained perceptual network offline) + flow TV; "
          f"curves: `{model.with_suffix('').name}.loss.png`",
          f"- {card.get('trust', '')}", "",
          f"## Held-out evaluation ({sizes})",
          "", format_table(evaluation["sets"]), "",
          f"CPU time: {evaluation['ms_per_gs_frame_cpu']:.0f} ms per GS frame at 640x360 "
          f"({evaluation['targets_per_rs_frame']} target times per RS frame, {evaluation['threads']} threads).", ""]
    model.with_suffix(".card.md").write_text("\n".join(md))
    return card_path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=BUNDLED_MODEL)
    parser.add_argument("--data", type=Path, default=Path("data"), help="folder holding the held-out splits")
    parser.add_argument("--no-card", action="store_true", help="print only; leave the model card alone")
    args = parser.parse_args()
    unroller = Unroller.load(args.model)
    sets = {split: evaluate_samples(unroller, held_out(args.data / split, split)) for split in HELD_OUT}
    evaluation = {"sets": sets, "ms_per_gs_frame_cpu": round(time_per_frame(unroller), 1), "targets_per_rs_frame": 8,
                  "threads": torch.get_num_threads()}
    print(format_table(sets))
    print(f"{evaluation['ms_per_gs_frame_cpu']:.0f} ms per GS frame (640x360, CPU, {evaluation['threads']} threads)")
    if not args.no_card:
        print(write_card(args.model, evaluation))


if __name__ == "__main__":
    main()
