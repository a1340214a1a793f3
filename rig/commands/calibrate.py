"""`rig calibrate`: time sync, line time and homography from a session, into one calibration file.

  rig calibrate board --out board.png [--size 1920x1080] [--board charuco:9x6:DICT_4X4_50:0.75]
  rig calibrate sync SESSION --out calib.json
  rig calibrate line-time SESSION --out calib.json
  rig calibrate homography SESSION --out calib.json
  rig calibrate all SESSION --out calib.json

Each step prints its residuals and saves a plot beside the calibration file (calib.sync.png, ...).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from rig.commands.record import _size

STEPS = ("sync", "line-time", "homography", "all")


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("calibrate", help="calibrate the rig from a session (sync, line time, homography)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    steps = p.add_subparsers(dest="step", required=True, metavar="STEP")
    board = steps.add_parser("board", help="write the ChArUco board image to show on the monitor")
    board.add_argument("--out", required=True, type=Path)
    board.add_argument("--size", type=_size, default=(1920, 1080), help="image WIDTHxHEIGHT (default 1920x1080)")
    board.add_argument("--board", default="charuco:9x6:DICT_4X4_50:0.75")
    board.set_defaults(run=run_board)
    for step in STEPS:
        s = steps.add_parser(step, help=f"{step} from a session")
        s.add_argument("session", type=Path)
        s.add_argument("--out", required=True, type=Path, help="calibration file to write or update (.json)")
        s.add_argument("--board", default="charuco:9x6:DICT_4X4_50:0.75", help="the board shown (homography)")
        s.add_argument("--channel", type=int, help="trigger channel (default: any)")
        s.add_argument("--method", choices=["ransac", "lmeds"], default="ransac", help="homography estimator")
        s.add_argument("--no-plots", action="store_true")
        s.set_defaults(run=run_step)


def run_board(args: argparse.Namespace) -> int:
    import cv2

    from calib.homography import BoardSpec

    image = BoardSpec.parse(args.board).image(args.size)
    if not cv2.imwrite(str(args.out), image):
        raise OSError(f"{args.out}: cannot write the board image")
    print(f"wrote {args.out} ({args.size[0]}x{args.size[1]}); show it full screen, blinking with black")
    return 0


def _plot(args, name: str) -> Path | None:
    return None if args.no_plots else args.out.with_suffix(f".{name}.png")


def _known_homography(out: Path, data):
    """The homography already in the calibration file being updated, if it is for this rig's sizes."""
    from calib.calibration import load

    if not out.exists():
        return None
    calibration = load(out)
    same_rig = tuple(calibration.rs_size) == data.rs_size and tuple(calibration.event_size) == data.event_size
    return calibration.homography_event_to_rs if same_rig else None


def run_step(args: argparse.Namespace) -> int:
    from calib import calibrate as cal
    from calib import plots
    from calib.homography import BoardSpec

    data = cal.load_session_data(args.session)
    sync = line = homography = None
    known = _known_homography(args.out, data)
    if args.step in ("sync", "all", "line-time", "homography"):
        sync = cal.calibrate_sync(data, channel=args.channel, homography_event_to_rs=known)
        if sync.method == "content" and args.step == "all":
            # No triggers: the board gives the homography from the coarse sync (its poses are held
            # still for a second), and the homography then refines the sync pixel by pixel.
            homography, _ = cal.calibrate_homography(data, sync, board=BoardSpec.parse(args.board),
                                                     method=args.method)
            sync = cal.calibrate_sync(data, homography_event_to_rs=homography.homography_event_to_rs)
        print(f"sync ({sync.method}): t_rs = {sync.scale:.9f} * t_event + {sync.offset_us:.1f} us; "
              f"drift {sync.drift_ppm:.3f} ppm; {sync.pairs} pairs, residual RMS {sync.residual_rms_us:.2f} us; "
              f"unpaired frames {sync.unpaired_frames or 'none'}, unpaired edges {sync.unpaired_triggers}")
        if sync.residuals_us and (path := _plot(args, "sync")):  # content estimates have no residuals to show
            plots.plot_sync(sync, path)
    if args.step in ("line-time", "all"):
        line = cal.calibrate_line_time(data, sync)
        if args.step == "all" and sync.method != "triggers":
            sync, line = cal.fold_row0_offset(sync, line)
            print(f"sync ({sync.method}): offset {sync.offset_us:.1f} us after the LED fit")
        print(f"line time: {line.line_time_us:.4f} us (row-0 offset {line.row0_offset_us:.2f} us) from "
              f"{line.edges_used} LED edges, residual {line.residual_rms_rows:.3f} rows")
        if line.disagreement is not None and abs(line.disagreement) > 0.01:
            print(f"warning: the camera reports {line.reported_line_time_us:.4f} us, {line.disagreement:+.1%} off "
                  "the measurement; the measured value is used")
        if path := _plot(args, "line_time"):
            plots.plot_line_time(line, path)
    if args.step in ("homography", "all"):
        homography, used = cal.calibrate_homography(data, sync, board=BoardSpec.parse(args.board),
                                                    method=args.method)
        print(f"homography: {homography.inliers}/{homography.correspondences} corners from {len(used)} board views, "
              f"RMS transfer {homography.rms_px:.3f} px, mirrored={homography.mirrored}")
        if path := _plot(args, "homography"):
            plots.plot_homography(homography, data.rs_size, path)
    # A step on its own records only its part; sync is always computed as other steps need it.
    keep_sync = args.step in ("sync", "all")
    cal.update_calibration(args.out, data, sync=sync if keep_sync else None, line=line, homography=homography)
    print(f"wrote {args.out}")
    return 0
