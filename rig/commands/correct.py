"""`rig correct SESSION --calib CALIB --out DIR`: RS frames + events -> GS video, with the bundled model.

  rig correct scene.mcap --calib calib.json --out corrected/ --times 8
  rig correct scene.mcap --calib calib.json --out corrected/ --times 0,0.5,1 --frames 10:20
  rig correct scene.mcap --calib calib.json --out corrected/ --times-us 1234567.5,1240000

Writes DIR/frames/*.png, DIR/gs.mp4, DIR/corrected.mcap (/gs/image), DIR/correction.rrd and
DIR/report.json (with PSNR/SSIM against the truth of simulated sessions).
"""

from __future__ import annotations

import argparse
from pathlib import Path


def _frames(text: str) -> slice:
    try:
        parts = [int(p) if p else None for p in text.split(":")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--frames: expected A:B (frame indexes), not {text!r}") from None
    if len(parts) == 1 and parts[0] is not None:
        return slice(parts[0], parts[0] + 1)
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"--frames: expected A:B (frame indexes), not {text!r}")
    return slice(parts[0], parts[1])


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("correct", help="correct a recorded session's RS frames into a GS video",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("session", type=Path)
    p.add_argument("--calib", required=True, type=Path, help="the rig's calibration file (rig calibrate all)")
    p.add_argument("--out", required=True, type=Path, help="output folder")
    times = p.add_mutually_exclusive_group()
    times.add_argument("--times", default="8", help="GS frames per RS frame (N), or fractions of the readout "
                       "window (0,0.5,1); default 8")
    times.add_argument("--times-us", help="absolute target times, RS clock microseconds, comma-separated")
    p.add_argument("--frames", type=_frames, default=slice(None), help="frames A:B (or one index)")
    p.add_argument("--device", default="cpu", help="cpu or cuda")
    p.add_argument("--model", type=Path, help="a TorchScript EvUnroll export (default: the bundled model)")
    p.add_argument("--tile", type=int, default=1024, help="tile size in pixels for large frames (0: no tiling)")
    p.add_argument("--outputs", default="png,mp4,mcap,rerun", help="which outputs to write")
    p.add_argument("--fps", type=float, default=30.0, help="frame rate of the MP4")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from inference.pipeline import TargetTimes, correct_session

    times = TargetTimes.parse(args.times_us, absolute=True) if args.times_us else TargetTimes.parse(args.times)
    outputs = tuple(o.strip() for o in args.outputs.split(",") if o.strip())
    bars = []  # made on the first frame, so a run refused up front prints only its error

    def progress(done: int, total: int) -> None:
        if not bars:
            bars.append(tqdm(total=total, unit="frame", desc="correcting", leave=False))
        bars[0].update(done - bars[0].n)

    try:
        report = correct_session(args.session, args.calib, args.out, times=times, frames=args.frames,
                                 model=args.model, device=args.device, tile=args.tile or None, outputs=outputs,
                                 video_fps=args.fps, progress=progress)
    finally:
        for bar in bars:
            bar.close()
    print(summary(report))
    return 0


def summary(report: dict) -> str:
    lines = [f"corrected {report['frames']} RS frames into {report['gs_frames']} GS frames in "
             f"{report['seconds']:.1f} s ({report['gs_frames_per_s']:.2f} GS frames/s, {report['device']})"]
    if report["skipped_frames"]:
        lines.append(f"skipped {len(report['skipped_frames'])} frames without events: {report['skipped_frames'][:10]}")
    if "psnr_rs" in report:
        lines.append(f"against the simulated truth: PSNR {report['psnr_rs']:.2f} dB (RS) -> "
                     f"{report['psnr_corrected']:.2f} dB (corrected), SSIM {report['ssim_rs']:.3f} -> "
                     f"{report['ssim_corrected']:.3f}")
    for kind, path in report["outputs"].items():
        lines.append(f"  {kind:6s} {path}")
    lines.append(f"  report {report['report']}")
    return "\n".join(lines)
