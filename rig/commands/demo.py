"""`rig demo [--out DIR]`: the whole rig simulated, from recording to corrected video (`rig.demo.run_demo`)."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="the whole rig simulated, from recording to corrected video")
    p.add_argument("--out", default="demo", help="output directory (default demo)")
    p.add_argument("--model", help="a TorchScript EvUnroll export (default: the bundled model)")
    p.add_argument("--times", type=int, default=4, help="GS frames per RS frame (default 4: the scene is colour)")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from rig.demo import run_demo

    report = run_demo(args.out, model=args.model, times=args.times)
    print(f"\nRS input  PSNR {report.psnr_rs:.2f} dB, SSIM {report.ssim_rs:.3f}\n"
          f"corrected PSNR {report.psnr_corrected:.2f} dB, SSIM {report.ssim_corrected:.3f} "
          f"({report.gs_frames} GS frames from {report.frames} RS frames, {report.timings['total_s']:.0f} s)")
    for name, path in report.outputs.items():
        print(f"  {name:18s} {path}")
    print(f"  {'report':18s} {Path(args.out) / 'report.json'}")
    return 0
