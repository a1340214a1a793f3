"""`rig correct SESSION... --calib CALIB --out DIR`: RS frames + events -> GS video, with the bundled model.

  rig correct scene.mcap --calib calib.json --out corrected/ --times 8
  rig correct scene.mcap --calib calib.json --out corrected/ --times 0,0.5,1 --frames 10:20
  rig correct scene.mcap --calib calib.json --out corrected/ --times-us 1234567.5,1240000
  rig correct A.mcap B.mcap 'captures/*.mcap' --calib calib.json --out corrected/ --ray
  rig correct sessions.txt --out corrected/ --ray head-node:6379 --gpus-per-worker 1

Writes DIR/frames/*.png, DIR/gs.mp4, DIR/corrected.mcap (/gs/image), DIR/correction.rrd and
DIR/report.json (with PSNR/SSIM against the truth of simulated sessions); with several sessions,
one such folder per session under DIR. A .txt list names one session per line, optionally followed
by its own calibration file. `--ray` corrects shards of frames on Ray workers (a local Ray without
an address); a rerun skips shards whose outputs are complete.
"""

from __future__ import annotations

import argparse
import glob
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from drivers.errors import RigError
from rig.commands import require_file

if TYPE_CHECKING:
    from inference.pipeline import SessionReport

# The output kinds of inference.sinks.SINKS, named here so that `--help` imports no sink (a test keeps them equal).
OUTPUTS = ("png", "mp4", "mcap", "rerun")


def _frames(text: str) -> slice:
    try:
        parts = [int(p) if p else None for p in text.split(":")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--frames: expected A:B (frame indexes), not {text!r}") from None
    if len(parts) == 1 and parts[0] is not None:
        return slice(parts[0], parts[0] + 1)
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"--frames: expected A:B (frame indexes), not {text!r}")
    if None not in parts and 0 <= parts[0] and parts[1] <= parts[0]:
        raise argparse.ArgumentTypeError(f"--frames {text}: selects no frame (A:B is A up to, not including, B)")
    return slice(parts[0], parts[1])


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("correct", help="correct recorded sessions' RS frames into GS video",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("sessions", nargs="+", help="session files, globs, or .txt lists (SESSION [CALIB] per line)")
    p.add_argument("--calib", type=Path, help="the rig's calibration file (rig calibrate all), for every session "
                   "without its own in a list")
    p.add_argument("--out", required=True, type=Path, help="output folder")
    times = p.add_mutually_exclusive_group()
    times.add_argument("--times", default="8", help="GS frames per RS frame (N), or fractions of the readout "
                       "window (0,0.5,1); default 8")
    times.add_argument("--times-us", help="absolute target times, RS clock microseconds, comma-separated")
    p.add_argument("--frames", type=_frames, default=slice(None), metavar="A:B",
                   help="the RS frames to correct: indexes A up to B (A: or :B open; one index N: that frame); "
                   "default all")
    p.add_argument("--device", default="cpu", help="cpu or cuda (in-process; default cpu)")
    p.add_argument("--model", type=Path, help="a TorchScript EvUnroll export (default: the bundled model)")
    p.add_argument("--tile", type=int, default=1024, help="tile size in pixels for large frames (0: no tiling; "
                   "default 1024)")
    p.add_argument("--outputs", default=",".join(OUTPUTS), help=f"which outputs to write, comma-separated, of "
                   f"{', '.join(OUTPUTS)} (default: all)")
    p.add_argument("--fps", type=float, default=30.0, help="frame rate of the MP4 (default 30)")
    p.add_argument("--report", action="store_true", help="also write DIR/index.html: one self-contained page with "
                   "the videos, side-by-side stills, scores, calibration and provenance (rig/report.py)")
    p.add_argument("--ray", nargs="?", const="", metavar="ADDRESS", help="run shards on Ray: a local instance "
                   "without ADDRESS, else the cluster at ADDRESS (auto, or HOST:PORT); needs the [ray] extra")
    p.add_argument("--workers", type=int, help="Ray workers (default: as many as the cluster's CPUs or GPUs fit)")
    p.add_argument("--gpus-per-worker", type=float, default=0.0, help="GPUs per Ray worker (then CUDA)")
    p.add_argument("--shard-frames", type=int, default=8, help="RS frames per shard (the unit of work and resume; "
                   "default 8)")
    p.set_defaults(run=run)


def session_list(names: list[str], calib: Path | None) -> list[tuple[Path, Path]]:
    """(session, calibration) for each name: a file, a glob, or a .txt list of `SESSION [CALIB]` lines."""
    pairs = []
    for name in names:
        if name.endswith(".txt") and Path(name).is_file():
            for n, line in enumerate(Path(name).read_text().splitlines(), 1):
                fields = line.split("#", 1)[0].split()
                if len(fields) > 2:
                    raise RigError(f"{name}:{n}: expected `SESSION [CALIB]`, not {line.strip()!r}")
                if fields:
                    base = Path(name).parent
                    own = base / fields[1] if len(fields) == 2 else None
                    pairs.append((base / fields[0], own))
        elif glob.has_magic(name):
            matched = sorted(glob.glob(name))
            if not matched:
                raise RigError(f"{name}: no session matches this pattern")
            pairs.extend((Path(m), None) for m in matched)
        else:
            pairs.append((Path(name), None))
    for session, own in pairs:
        if own is None and calib is None:
            raise RigError(f"{session}: no calibration for this session (give --calib, or list it as "
                           "`SESSION CALIB` in a .txt file)")
    return [(session, own or calib) for session, own in pairs]


def _out_dirs(out: Path, sessions: list[Path]) -> list[Path]:
    if len(sessions) == 1:
        return [out]
    stems = [s.stem for s in sessions]
    return [out / (stem if stems.count(stem) == 1 else f"{stem}-{k}") for k, stem in enumerate(stems)]


def _runner(args: argparse.Namespace):
    """The runner, with its model loaded before any session is read (a broken model is refused first): in
    this process, or in each Ray worker (then this process loads none) when Ray is asked for and installed."""
    from inference.batch import InProcessRunner
    from inference.ray_runner import RayAddressError, RayOptions, RayRunner, ray_available
    from inference.unroller import Unroller

    if args.ray is not None and ray_available():
        try:
            return RayRunner(RayOptions(address=args.ray or None, workers=args.workers, model=args.model,
                                        gpus_per_worker=args.gpus_per_worker))
        except RayAddressError as error:
            raise RigError(f"--ray {error.address}: {error.problem}") from None
    if args.ray is not None:
        print("rig: ray is not installed (pip install 'hybrid-rig[ray]'): correcting in-process, one shard after "
              "another", file=sys.stderr)
    return InProcessRunner(Unroller.load(args.model, device=args.device))


def run(args: argparse.Namespace) -> int:
    pairs = session_list(args.sessions, args.calib)
    for session, calib in pairs:  # a missing file is said before the model loads
        require_file(session, "session file")
        require_file(calib, "calibration file")
    from inference.batch import Job, correct_batch
    from inference.pipeline import RunSettings
    from inference.plan import TargetTimes, TargetTimesError, plan_correction
    from rig import progress

    try:
        times = TargetTimes.parse(args.times_us, absolute=True) if args.times_us else TargetTimes.parse(args.times)
    except TargetTimesError as error:  # the library names the value; the flag is this command's word
        raise RigError(f"--times{'-us' if args.times_us else ''} {error.text}: {error.problem}") from None
    settings = RunSettings(tile=args.tile or None, outputs=tuple(o.strip() for o in args.outputs.split(",")
                                                                if o.strip()), video_fps=args.fps)
    runner = _runner(args)
    try:
        plans = [plan_correction(session, calib, times=times, frames=args.frames) for session, calib in pairs]
        jobs = [Job(plan, out) for plan, out in zip(plans, _out_dirs(args.out, [s for s, _ in pairs]), strict=True)]
        with progress.Tracker("correcting", "frame") as bar:
            result = correct_batch(jobs, runner, settings, shard_frames=args.shard_frames, progress=bar)
    finally:
        runner.close()
    print(f"corrected {len(result.reports)} of {len(jobs)} sessions ({runner.description})")
    for report in result.reports:
        print(summary(report))
        if args.report:
            from rig.report import build_report

            page = build_report(report.session, report.calibration, report.as_dict(), report.out_dir / "index.html")
            print(f"  page   {page['html']}")
    if result.resumed:
        print(f"  {len(result.resumed)} shards were complete from an earlier run and were not corrected again")
    for failure in result.failed:
        print(f"rig: error: shard {failure.name} failed: {failure.reason}", file=sys.stderr)
    return 1 if result.failed else 0


def summary(report: SessionReport) -> str:
    """One session's report in a few lines."""
    lines = [f"{report.session}: corrected {report.frames} RS frames into {report.gs_frames} GS frames in "
             f"{report.seconds:.1f} s ({report.gs_frames_per_s:.2f} GS frames/s, {report.device})"]
    if report.skipped_frames:
        lines.append(f"skipped {len(report.skipped_frames)} frames without events: {list(report.skipped_frames[:10])}")
    if report.scored:
        lines.append(f"against the simulated truth: PSNR {report.psnr_rs:.2f} dB (RS) -> "
                     f"{report.psnr_corrected:.2f} dB (corrected), SSIM {report.ssim_rs:.3f} -> "
                     f"{report.ssim_corrected:.3f}")
    for kind, path in report.outputs.items():
        lines.append(f"  {kind:6s} {path}")
    lines.append(f"  report {report.path}")
    return "\n".join(lines)
