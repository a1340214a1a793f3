"""Score correction models on `../shared/tools/rsgen` sets made from our held-out photographs (issue 28).

    .venv/bin/python benchmarks/rsgen_check.py --models inference/models/evunroll-small.pt RUN/model.pt

rsgen is a second renderer written apart from the project: its own motion (the public benchmarks'
regime: 5 to 38 px of skew at 640x360, RS input near 21 dB) and its own event model. It is a check,
never training data, so the sets here are made only from the *evaluation* side of `inference.photos`
(photographs no model of ours trains on). Three sets, each `--n` samples at the generator's defaults:

* `clean`: rsgen's default sensor (C 0.2, spread 0.03, 0.1 Hz noise, 10 us refractory);
* `noisy`: a worse sensor (spread 0.06, 2 Hz background, 50 us refractory), so a learned model must
  cope with lost and spurious events that Eq. 4 integrates blindly;
* `coarse`: another sensor model (C 0.3, spread 0.05, 0.5 Hz, 100 us refractory, as a Gen4 at a high bias):
  fewer events per edge, each a larger step, a stand-in for the issue's undisclosed third sensor.

Each model runs through rsgen's own `evaluate.py` (which calls `Unroller.correct`); the table gives
PSNR for the RS input, Eq. 4 at the true C, and each model, over all frames, per motion type and per
target position, with model - Eq. 4. The sets are cached under `--work` and reused.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
RSGEN = ROOT.parent / "shared" / "tools" / "rsgen"
# name: gen.py arguments beyond the defaults, and the C the physics baseline is told.
SETS = {"clean": ([], 0.2),
        "noisy": (["--contrast-sigma", "0.06", "--noise-hz", "2", "--refractory-us", "50"], 0.2),
        "coarse": (["--contrast", "0.3", "--contrast-sigma", "0.05", "--noise-hz", "0.5", "--refractory-us", "100"],
                   0.3)}
ROWS = ("all", "global", "global+object", "object", "t=0.00", "t=0.50", "t=1.00")


def held_out_photos(folder: Path) -> int:
    """Copy the evaluation side of our photographs into `folder` (rsgen reads image files)."""
    import cv2

    from inference.photos import find_photos, photo_split

    folder.mkdir(parents=True, exist_ok=True)
    names = set(photo_split("eval"))
    count = 0
    for photo in find_photos():
        if photo.texture not in names:
            continue
        if photo.texture.startswith("file:"):
            source = Path(photo.texture[5:])
            shutil.copy2(source, folder / f"{photo.key.replace('/', '_')}{source.suffix}")
        else:  # a scikit-image picture: write it out
            import skimage.data

            image = getattr(skimage.data, photo.texture)()
            if image.ndim == 3 and image.shape[2] == 4:
                image = image[..., :3]
            bgr = cv2.cvtColor(image, cv2.COLOR_RGB2BGR) if image.ndim == 3 else image
            cv2.imwrite(str(folder / f"{photo.key.replace('/', '_')}.png"), bgr)
        count += 1
    return count


def make_set(work: Path, name: str, n: int, seed: int) -> Path:
    out = work / f"{name}-n{n}-s{seed}"
    if (out / "index.json").is_file():
        return out
    extra, _ = SETS[name]
    subprocess.run([sys.executable, str(RSGEN / "gen.py"), "--images", str(work / "photos"), "--out", str(out),
                    "--n", str(n), "--seed", str(seed), *extra], check=True)
    return out


def evaluate(samples: Path, model: Path | None, contrast: float, out_json: Path) -> dict:
    command = [sys.executable, str(RSGEN / "evaluate.py"), "--samples", str(samples), "--json", str(out_json),
               "--project", str(ROOT), "--C", str(contrast)]
    command += ["--model", str(model)] if model else ["--baseline-only"]
    subprocess.run(command, check=True, stdout=subprocess.DEVNULL)
    return json.loads(out_json.read_text())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--models", type=Path, nargs="+", default=[ROOT / "inference/models/evunroll-small.pt"])
    parser.add_argument("--sets", nargs="+", default=list(SETS), choices=list(SETS))
    parser.add_argument("--n", type=int, default=12, help="samples per set (3 GS frames each)")
    parser.add_argument("--seed", type=int, default=28)
    parser.add_argument("--work", type=Path, default=ROOT / "data" / "rsgen-check")
    parser.add_argument("--json", type=Path, help="write every figure here")
    parser.add_argument("--card", action="store_true",
                        help="put each model's tables into its card (MODEL.card.json / .card.md)")
    args = parser.parse_args()
    if not (RSGEN / "gen.py").is_file():
        sys.exit(f"rsgen_check: {RSGEN} not found (it ships in ../shared/tools/rsgen beside the project)")
    if not (args.work / "photos").is_dir() or not any((args.work / "photos").iterdir()):
        count = held_out_photos(args.work / "photos")
        print(f"{count} held-out photographs copied to {args.work / 'photos'}")
    results = {}
    for name in args.sets:
        samples = make_set(args.work, name, args.n, args.seed)
        _, contrast = SETS[name]
        per_model = {}
        for model in args.models:
            tag = str(model)
            report = evaluate(samples, model, contrast, args.work / f"{name}-{str(model).replace('/', '_')}.json")
            per_model[str(model)] = report["summary"]
            timing = report.get("timing") or {}
            print(f"[{name}] {tag}: median {timing.get('median_ms_per_frame', float('nan')):.0f} ms per GS frame")
        results[name] = per_model
        first = next(iter(per_model.values()))
        head = "| " + name + " | frames | RS | Eq. 4 | " + " | ".join(f"{m} (- Eq. 4)" for m in per_model) + " |"
        print("\n" + head + "\n" + "|---" * (head.count("|") - 1) + "|")
        for row in ROWS:
            if row not in first:
                continue
            g = first[row]
            cells = [row, str(g["n_frames"]), f"{g['rs']['psnr']:.2f}", f"{g['physics']['psnr']:.2f}"]
            for summary in per_model.values():
                model_psnr = summary[row]["model"]["psnr"]
                cells.append(f"{model_psnr:.2f} ({model_psnr - summary[row]['physics']['psnr']:+.2f})")
            print("| " + " | ".join(cells) + " |")
        print()
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))
    if args.card:
        for model in args.models:
            write_rsgen_card(model, {name: per_model[str(model)] for name, per_model in results.items()}, args)


def write_rsgen_card(model: Path, summaries: dict, args) -> None:
    """Record the rsgen tables in the model's card and re-render its page."""
    from inference.evaluate import write_card

    card_path = model.with_suffix(".card.json")
    if not card_path.is_file():
        print(f"{card_path}: no card to write the rsgen tables into")
        return
    card = json.loads(card_path.read_text())
    sets = {name: {row: {"n_frames": g[row]["n_frames"], "rs": g[row]["rs"]["psnr"],
                         "physics": g[row]["physics"]["psnr"], "model": g[row]["model"]["psnr"]}
                   for row in ROWS if row in g} for name, g in summaries.items()}
    about = (f"`benchmarks/rsgen_check.py --n {args.n} --seed {args.seed}`: `../shared/tools/rsgen` (a renderer "
             "written apart from the project, never trained on) at its default motion (5 to 38 px of skew at 640x360, "
             "RS input near 21 dB) on the 10 photographs of the evaluation side of `inference.photos`; PSNR in dB, "
             "colour input. Sensors: " + "; ".join(f"{name} `{' '.join(SETS[name][0]) or 'rsgen defaults'}`"
                                                  for name in summaries) + ".")
    card["rsgen"] = {"about": about, "sets": sets}
    card_path.write_text(json.dumps(card, indent=2) + "\n")
    if card.get("evaluation"):
        write_card(model, card["evaluation"])
    print(f"rsgen tables written into {card_path}")


if __name__ == "__main__":
    main()
