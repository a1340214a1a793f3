"""Evaluate a model on the held-out simulated sets: `python -m inference.evaluate [--model PATH]`.

Compares, by PSNR and SSIM against the simulator's sharp GS truth: the RS input as is; the
learning-free Eq. 4 baseline (`inference.physics`, told the sensor's true mean contrast threshold,
so it is a best case for that baseline); the flow branch alone; the synthesis branch alone; and the
full model. Also times the model on CPU (milliseconds per GS frame at 640x360, eight target times
per RS frame so the per-frame work is shared as in use). The held-out sets are generated on first
use from fixed seeds and textures never used in training (`inference.dataset`), so anyone gets the
same numbers. The table goes into the model card (`<model>.card.json` and `.card.md`).

Where photographs are installed (`inference.photos`, `make system-packages`), two more held-out sets are
scored: photographs the training split never uses, with the fitted sensor noise (clean) and with
4-20x its background rates (noisy), targets at the first, middle and last row's time. Every set
also gets a per-subset table (`subset_table`): global / object / mixed motion and, where the
targets are rows, first / middle / last row, with the RS input and Eq. 4 beside the model. The same two
photograph sets are also made at the public benchmarks' motion (`bench-clean`, `bench-noisy`: skews of 4 to
45 px, objects crossing a still view among the scenes, exposures 0 to 2 ms; issue 28).
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from skimage.metrics import structural_similarity

from inference.dataset import PHOTO_TARGET_ROWS, motion_of, split_configs, split_fingerprint, write_split
from inference.errors import DataError
from inference.physics import physics_unroll
from inference.progress import Tracker, set_quiet
from inference.representations import RSTiming
from inference.scoring import psnr
from inference.train import load_samples
from inference.unroller import BUNDLED_MODEL, Unroller

__all__ = ["BENCHMARK_HELD_OUT", "METHODS", "PHOTO_HELD_OUT", "evaluate_samples", "psnr", "score_frames",
           "subset_table", "time_per_frame", "timing_frame", "write_card"]

METHODS = ("rs", "physics", "flow", "synthesis", "full")
HELD_OUT = {"test-clean": 60, "test-noisy": 60}
PHOTO_HELD_OUT = {"photos-clean": ("test-clean", 60), "photos-noisy": ("test-noisy", 60)}  # set: (split, samples)
# The same held-out photographs at the public benchmarks' motion (`inference.dataset.benchmark_config`).
BENCHMARK_HELD_OUT = {"bench-clean": ("test-clean", 60), "bench-noisy": ("test-noisy", 60)}
ROW_NAMES = dict(zip(PHOTO_TARGET_ROWS, ("first row", "middle row", "last row"), strict=True))
SUBSET_METHODS = ("rs", "physics", "full")


def evaluate_samples(unroller: Unroller, samples) -> dict:
    """{method: {"psnr": mean dB, "ssim": mean}} over every target time of every sample, plus "frames".

    The model is scored through `Unroller.correct_branches`, the code `rig correct` runs (its inputs,
    padding, tiling and uint8 output), with the branches' own outputs alongside the full model's.
    """
    return _mean_table(score_frames(unroller, samples))


def _mean_table(frames: list[dict]) -> dict:
    table = {m: {key: round(float(np.mean([f[m][key] for f in frames])), 4) for key in ("psnr", "ssim")}
             for m in METHODS}
    table["frames"] = len(frames)
    return table


def score_frames(unroller: Unroller, samples, tags=None, *,
                 progress: Callable[[int, int], None] | None = None) -> list[dict]:
    """One record per GS frame: {method: {"psnr", "ssim"}, "sample": i, "target": k, "tags": ...}.

    `tags[i]` (optional) is a list of labels for sample i (its motion, say) that the record carries.
    `progress(done, total)`: samples scored, before the first and after each.
    """
    records = []
    if progress:
        progress(0, len(samples))
    for i, sample in enumerate(samples):
        physics = physics_unroll(sample.rs, sample.events, sample.timing, sample.targets_us,
                                 contrast=sample.contrast)
        rs = np.rint(sample.rs * 255).astype(np.uint8)  # the samples' RS frames are 8-bit images scaled to [0, 1]
        made = unroller.correct_branches(rs, sample.events, sample.timing, sample.targets_us)
        for k, truth in enumerate(sample.truth):
            outputs = (made["flow"][k] / 255.0, made["synthesis"][k] / 255.0, made["full"][k] / 255.0)
            record = {"sample": i, "target": k, "tags": list(tags[i]) if tags is not None else []}
            for method, image in zip(METHODS, (sample.rs, physics[k], *outputs), strict=True):
                image = np.clip(image, 0, 1)
                record[method] = {"psnr": psnr(image, truth),
                                  "ssim": float(structural_similarity(image, truth, data_range=1.0))}
            records.append(record)
        if progress:
            progress(i + 1, len(samples))
    return records


def subset_table(records: list[dict], *, rows: tuple[float, ...] | None = None) -> dict:
    """{subset: {"frames": n, method: mean PSNR, "gain": full - physics}} for all, each motion and each row.

    `rows`: the samples' target rows in order (fractions of the height), when the targets are rows.
    """
    subsets: dict[str, list[dict]] = {"all": records}
    for record in records:
        labels = list(record["tags"])
        if rows is not None:
            labels.append(ROW_NAMES.get(rows[record["target"]], f"row {rows[record['target']]:g}"))
        for label in labels:
            subsets.setdefault(label, []).append(record)
    order = ["all", "global", "object", "mixed", *ROW_NAMES.values()]
    table = {}
    for name in sorted(subsets, key=lambda n: order.index(n) if n in order else len(order)):
        group = subsets[name]
        row = {"frames": len(group)}
        row.update({m: round(float(np.mean([r[m]["psnr"] for r in group])), 2) for m in SUBSET_METHODS})
        row["gain"] = round(row["full"] - row["physics"], 2)
        table[name] = row
    return table


def format_subset_table(name: str, table: dict) -> str:
    lines = [f"| {name} | GS frames | RS input | Eq. 4 physics | full model | model - Eq. 4 |",
             "|---|---|---|---|---|---|"]
    for subset, row in table.items():
        lines.append(f"| {subset} | {row['frames']} | {row['rs']:.2f} | {row['physics']:.2f} | {row['full']:.2f} | "
                     f"{row['gain']:+.2f} |")
    return "\n".join(lines)


def split_motions(split: str, count: int, *, textures: str = "builtin") -> list[list[str]]:
    """Each held-out sample's motion subset, from the split's own config maker and its seeds (a noisy
    split draws its noise before the scene, so a clean config of the same seed has another scene)."""
    lo, _, make, _ = split_configs(split, textures)
    return [[motion_of(make(lo + i))] for i in range(count)]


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


def held_out(folder: Path, split: str, *, samples: int | None = None, textures: str = "builtin") -> list:
    """The held-out split, generated into `folder` on first use (fixed seeds: the same for everyone).

    `folder/definition.json` holds the set's `split_fingerprint`: a stored set that the generator no longer
    makes (its draws changed, or too few samples) is made again, its shards replaced, instead of being scored.
    """
    samples = samples or HELD_OUT[split]
    stamp = folder / "definition.json"
    wanted = split_fingerprint(split, samples, textures=textures)  # no photographs: DataError, nothing touched
    try:
        stored = json.loads(stamp.read_text())
        count = stored["samples"]
        current = count >= samples and stored["fingerprint"] == (
            wanted if count == samples else split_fingerprint(split, count, textures=textures))
    except (OSError, ValueError, KeyError, TypeError):  # none yet, or an older folder without one
        current = False
    if not current:
        for shard in folder.glob(f"*{split}-*.npz"):  # the shards write_split names; nothing else is removed
            shard.unlink()
        write_split(folder, split, samples, textures=textures)
        stamp.write_text(json.dumps({"split": split, "textures": textures, "samples": samples,
                                     "fingerprint": wanted}) + "\n")
    return load_samples(folder)


def evaluate_sets(unroller: Unroller, data: Path, *, sizes: dict[str, int] | None = None, log=print,
                  progress: Callable[[int, int, str], None] | None = None) -> dict:
    """{"sets": {name: evaluate_samples table}, "subsets": {name: subset_table}} over every held-out set.

    The photograph sets are skipped, with a line saying why, where no photographs are installed.
    `sizes` overrides the number of samples per set (for a quick look, 0 to leave a set out; the card
    uses the defaults). `progress(done, total, name)`: samples of set `name` scored.
    """
    sizes = sizes or {}
    plans = [(name, name, HELD_OUT[name], "builtin") for name in HELD_OUT]
    plans += [(name, split, n, "photos") for name, (split, n) in PHOTO_HELD_OUT.items()]
    plans += [(name, split, n, "benchmark") for name, (split, n) in BENCHMARK_HELD_OUT.items()]
    sets, subsets = {}, {}
    for name, split, n, textures in plans:
        n = sizes.get(name, n)
        if n <= 0:
            continue
        try:
            samples = held_out(data / name, split, samples=n, textures=textures)[:n]
        except DataError as error:
            log(f"{name}: skipped ({error})")
            continue
        records = score_frames(unroller, samples, split_motions(split, len(samples), textures=textures),
                               progress=progress and (lambda done, total, name=name: progress(done, total, name)))
        sets[name] = _mean_table(records)
        subsets[name] = subset_table(records, rows=None if textures == "builtin" else PHOTO_TARGET_ROWS)
    return {"sets": sets, "subsets": subsets}


def format_table(results: dict) -> str:
    lines = ["| method | " + " | ".join(f"{s} PSNR (dB) | {s} SSIM" for s in results) + " |",
             "|---|" + "---|---|" * len(results)]
    names = {"rs": "RS input", "physics": "Eq. 4 physics baseline (true C)", "flow": "flow branch only",
             "synthesis": "synthesis branch only", "full": "full model"}
    for m in METHODS:
        cells = " | ".join(f"{r[m]['psnr']:.2f} | {r[m]['ssim']:.3f}" for r in results.values())
        lines.append(f"| {names[m]} | {cells} |")
    return "\n".join(lines)


def _data_summary(data: dict | None) -> str:
    """What the samples were made from, as the card's Data line says it."""
    if not data or not data.get("photographs"):
        return "built-in textures, event sensors from 0.4 to 1 event px per RS px"
    images = sum(c["images"] for c in data["photographs"])
    return (f"scenes from {images} training photographs (below) with the fitted sensor noise and 0.4 to 1.2 event "
            f"px per RS px; {data.get('also', '')}").rstrip("; ")


def _campaign_lines(training: dict) -> list[str]:
    """The training campaign: every run (first or resumed) of this checkpoint with its steps and time."""
    init = training.get("init") or {}
    earlier = init.get("runs") or []
    runs = [*earlier, *(training.get("runs") or [])]
    if not runs:
        return []
    lines = ["## Training campaign", "",
             f"Started from {init.get('from', 'scratch')}"
             + (f" ({init['steps']} steps, {init['seconds'] / 3600:.2f} h before this campaign)" if init else "")
             + ". Each run below is one invocation of `inference.train` (a resume picks up the checkpoint"
             + (f"; runs 1 to {len(earlier)} made the model this one started from" if earlier else "") + ").", "",
             "| run | started (UTC) | steps | hours | threads, device |", "|---|---|---|---|---|"]
    for k, run in enumerate(runs, 1):
        lines.append(f"| {k} | {run['started']} | {run['from_step']} to {run['to_step']} "
                     f"(+{run['to_step'] - run['from_step']}) | {run['seconds'] / 3600:.2f} | "
                     f"{run.get('threads')}, {run.get('device')} |")
    mine = training.get("runs") or []
    steps = sum(r["to_step"] - r["from_step"] for r in mine)
    hours = sum(r["seconds"] for r in mine) / 3600
    lines += ["", f"This checkpoint's runs: {steps} steps in {hours:.2f} h; with all before it (logged or not) "
              f"{steps + init.get('steps', 0)} steps in {hours + init.get('seconds', 0) / 3600:.2f} h.", ""]
    return lines


def _rsgen_lines(rsgen: dict | None) -> list[str]:
    """The independent check (`benchmarks/rsgen_check.py`): rsgen's renderer on held-out photographs."""
    if not rsgen:
        return []
    lines = ["## Independent check: rsgen on held-out photographs", "", rsgen.get("about", ""), ""]
    for name, rows in rsgen.get("sets", {}).items():
        lines += [f"| rsgen {name} | GS frames | RS input | Eq. 4 (true C) | this model | model - Eq. 4 |",
                  "|---|---|---|---|---|---|"]
        for row, g in rows.items():
            lines.append(f"| {row} | {g['n_frames']} | {g['rs']:.2f} | {g['physics']:.2f} | {g['model']:.2f} | "
                         f"{g['model'] - g['physics']:+.2f} |")
        lines.append("")
    return lines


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
          f"- Training: {training.get('steps')} steps on simulated samples "
          f"(`{training.get('script') or 'python -m inference.dataset --split train'}`), stages flow / synthesis / "
          f"refine / joint, config `{json.dumps(training.get('config', {}))}`",
          f"- Data: {training.get('samples')} simulated 192x128 samples ({_data_summary(card.get('data'))}; "
          "randomised sensor, motion, scenes; images and seeds disjoint from the held-out sets), crops "
          f"{training.get('config', {}).get('crop', 64)} px "
          f"wide at full height, horizontal flips; {(training.get('wall_s') or 0) / 60:.0f} min on "
          f"{training.get('hardware') or '2 CPU cores'}"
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
    if "ms_per_gs_frame_gpu" in evaluation:
        md += [f"GPU time: {evaluation['ms_per_gs_frame_gpu']:.1f} ms per GS frame at 640x360 on {evaluation['gpu']}.",
               ""]
    if evaluation.get("note"):
        md += [f"Note: {evaluation['note']}.", ""]
    data = card.get("data") or {}
    if data.get("photographs"):
        md += ["## Training images", "", "| collection | images | licence |", "|---|---|---|"]
        md += [f"| {c['collection']} | {c['images']} | {c['licence']} |" for c in data["photographs"]]
        md += ["", "Photographs split for good by name (`inference.photos`); the evaluation side is never trained on.",
               ""]
    if data.get("sensor_noise"):
        noise = ", ".join(f"{k} {v:g}" for k, v in data["sensor_noise"].items())
        md += ["## Sensor noise", "", f"Fitted to real Prophesee recordings (`python -m drivers.sim.noise_fit`, "
               f"`docs/sensor-noise.md`): {noise}; training draws around it.", ""]
    md += _campaign_lines(training)
    md += _rsgen_lines(card.get("rsgen"))
    if card.get("formats", {}).get("note"):
        md += ["## Formats", "", card["formats"]["note"], ""]
    for name, table in (evaluation.get("subsets") or {}).items():
        md += [f"### {name}: PSNR (dB) by subset", "", format_subset_table(name, table), ""]
    model.with_suffix(".card.md").write_text("\n".join(md))
    return card_path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=BUNDLED_MODEL)
    parser.add_argument("--data", type=Path, default=Path("data"), help="folder holding the held-out splits")
    parser.add_argument("--no-card", action="store_true", help="print only; leave the model card alone")
    parser.add_argument("--samples", type=int, help="score only the first N samples of each set (a quick look; "
                        "implies --no-card)")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress bars (also RIG_QUIET=1)")
    args = parser.parse_args()
    set_quiet(args.quiet)
    unroller = Unroller.load(args.model)
    sizes = {name: args.samples for name in (*HELD_OUT, *PHOTO_HELD_OUT)} if args.samples else None
    # A quick look writes its smaller sets apart, so the full sets are never cut short by one.
    data = args.data / f"first-{args.samples}" if args.samples else args.data
    with Tracker("scoring", unit="sample") as bar:
        scored = evaluate_sets(unroller, data, sizes=sizes, log=bar.write, progress=bar)
    sets = scored["sets"]
    evaluation = {**scored, "ms_per_gs_frame_cpu": round(time_per_frame(unroller), 1), "targets_per_rs_frame": 8,
                  "threads": torch.get_num_threads()}
    print(format_table(sets))
    for name, table in scored["subsets"].items():
        print(format_subset_table(name, table))
    print(f"{evaluation['ms_per_gs_frame_cpu']:.0f} ms per GS frame (640x360, CPU, {evaluation['threads']} threads)")
    if not args.no_card and not args.samples:
        print(write_card(args.model, evaluation))


if __name__ == "__main__":
    main()
