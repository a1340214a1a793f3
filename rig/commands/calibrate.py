"""`rig calibrate`: time sync, line time and homography from a session, into one calibration file.

  rig calibrate board --out board.png [--size 1920x1080] [--board charuco:9x6:DICT_4X4_50:0.75]
  rig calibrate sync SESSION --out calib.json
  rig calibrate line-time SESSION --out calib.json
  rig calibrate homography SESSION --out calib.json
  rig calibrate all SESSION --out calib.json
  rig calibrate target --out target.html   (the board blinking on a monitor, with pose prompts)

Each step prints its residuals and saves a plot beside the calibration file (calib.sync.png, ...), and
a quality page (calib.quality.html: coverage of each sensor, error per pose, sync over time, and what
to redo); the calibration file holds the same verdict under "quality".
Every step is `calib.calibrate.calibrate_rig` (the steps need each other), recording only its part;
the last line says where each part came from. A homography the board views cannot support is refused (left
out of the file, with its reason), and a target the rig cannot reach is a `limit:` line (and in the file's
"quality" "limits"), naming the rig's figures and the accuracy it can expect.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from rig.commands import require_file
from rig.commands.record import _size

STEPS = ("sync", "line-time", "homography", "all")
BOARD = "charuco:9x6:DICT_4X4_50:0.75"
BOARD_HELP = f"the board: charuco:COLSxROWS:ARUCO_DICT:MARKER/SQUARE (default {BOARD})"


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("calibrate", help="calibrate the rig from a session (sync, line time, homography)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    steps = p.add_subparsers(dest="step", required=True, metavar="STEP")
    board = steps.add_parser("board", help="write the ChArUco board image to show on the monitor")
    board.add_argument("--out", required=True, type=Path, help="image file to write (.png)")
    board.add_argument("--size", type=_size, default=(1920, 1080), help="image WIDTHxHEIGHT (default 1920x1080)")
    board.add_argument("--board", default=BOARD, help=BOARD_HELP)
    board.set_defaults(run=run_board)
    from rig import calibration_target as target_page  # no heavy imports: the board is drawn when run

    target = steps.add_parser("target", help="write a page that blinks the board and prompts each pose (HTML)")
    target.add_argument("--out", required=True, type=Path, help="page to write (.html), opened in a browser")
    target.add_argument("--size", type=_size, default=(1920, 1080),
                        help="board image WIDTHxHEIGHT, best the monitor's (default 1920x1080)")
    target.add_argument("--board", default=BOARD, help=BOARD_HELP)
    target.add_argument("--rate", type=float, default=target_page.DEFAULT_RATE_HZ,
                        help=f"blinks a second while held (default {target_page.DEFAULT_RATE_HZ:g}; 2 to 5 suit "
                             "calibration)")
    target.add_argument("--poses", type=int, default=target_page.DEFAULT_POSES,
                        help=f"poses to prompt (default {target_page.DEFAULT_POSES}: centre, corners, tilted)")
    target.add_argument("--hold-s", type=float, default=target_page.DEFAULT_HOLD_S,
                        help=f"seconds each pose is held still and blinks (default {target_page.DEFAULT_HOLD_S:g})")
    target.add_argument("--move-s", type=float, default=target_page.DEFAULT_MOVE_S,
                        help=f"seconds to move the board between poses (default {target_page.DEFAULT_MOVE_S:g})")
    target.set_defaults(run=run_target)
    for step in STEPS:
        s = steps.add_parser(step, help=f"{step} from a session")
        s.add_argument("session", type=Path, help="the session (.mcap) to calibrate from")
        s.add_argument("--out", required=True, type=Path, help="calibration file to write or update (.json)")
        s.add_argument("--channel", type=int, help="trigger channel (default: any)")
        s.add_argument("--no-plots", action="store_true", help="write no residual plots beside the file")
        # Without the trigger wire the sync and the line time rest on the board's blinks, so every step has these.
        g = s.add_argument_group("board" if step in ("homography", "all") else
                                 "board (used for the sync and the line time only without the trigger wire)")
        g.add_argument("--board", default=BOARD, help=BOARD_HELP)
        g.add_argument("--method", choices=["ransac", "lmeds"], default="ransac",
                       help="homography estimator (default ransac)")
        s.set_defaults(run=run_step)


def run_board(args: argparse.Namespace) -> int:
    import cv2

    from calib.homography import BoardSpec

    image = BoardSpec.parse(args.board).image(args.size)
    if not cv2.imwrite(str(args.out), image):
        raise OSError(f"{args.out}: cannot write the board image")
    print(f"wrote {args.out} ({args.size[0]}x{args.size[1]}); show it full screen, blinking with black")
    return 0


def run_target(args: argparse.Namespace) -> int:
    from rig.calibration_target import write_target_page

    out = write_target_page(args.out, args.board, args.size, args.rate, args.poses, args.hold_s, move_s=args.move_s)
    print(f"wrote {out}: {args.poses} poses, {args.hold_s:g} s each at {args.rate:g} Hz; open it on the monitor "
          "the cameras see, start recording, press start")
    return 0


def run_step(args: argparse.Namespace) -> int:
    require_file(args.session, "session file")
    args.out.parent.mkdir(parents=True, exist_ok=True)  # before the work: a folder that cannot be made says so now
    from calib import calibrate as cal
    from calib.homography import BoardSpec
    from rig import progress

    with progress.Tracker("reading events", unit="packet") as bar:
        data = cal.load_session_data(args.session, progress=bar)
    existing = cal.existing_calibration(args.out, data)  # refused now if it is another rig's, not after the work
    parts = cal.PARTS if args.step == "all" else (args.step.replace("-", "_"),)
    with progress.Tracker("calibrating", unit="step") as bar:
        result = cal.calibrate_rig(data, parts=parts, board=BoardSpec.parse(args.board), method=args.method,
                                   channel=args.channel, progress=bar,
                                   known_homography=existing.homography_event_to_rs if existing else None)
    for warning in result.warnings:
        print(f"warning: {warning}")
    sync, line, homography = result.sync, result.line, result.homography
    print(f"sync ({sync.method}): t_rs = {sync.scale:.9f} * t_event + {sync.offset_us:.1f} us; "
          f"drift {sync.drift_ppm:.3f} ppm; {sync.pairs} pairs, residual RMS {sync.residual_rms_us:.2f} us; "
          f"unpaired frames {sync.unpaired_frames or 'none'}, unpaired edges {sync.unpaired_triggers}")
    if line is not None and "line_time" in parts:
        print(f"line time: {line.line_time_us:.4f} us (row-0 offset {line.row0_offset_us:.2f} us) from "
              f"{line.edges_used} edges, residual {line.residual_rms_rows:.3f} rows")
        if line.disagreement is not None and abs(line.disagreement) > 0.01:
            print(f"warning: the camera reports {line.reported_line_time_us:.4f} us, {line.disagreement:+.1%} off "
                  "the measurement; the measured value is used")
    if homography is not None and "homography" in parts:
        print(f"homography: {homography.inliers}/{homography.correspondences} corners from "
              f"{len(result.board_views)} board views, RMS transfer {homography.rms_px:.3f} px, "
              f"mirrored={homography.mirrored}")
    for part, why in result.quality.refused.items():
        print(f"{part}: REFUSED, not written ({why})")
    kept = cal.RigCalibration(sync=sync if "sync" in parts else None,
                              line=line if "line_time" in parts else None,
                              homography=homography if "homography" in parts else None,
                              sources={k: v for k, v in result.sources.items() if k in parts or k == "session"},
                              board_views=result.board_views, quality=result.quality)
    page = None
    if not args.no_plots:
        from calib import plots
        from rig.calibration_report import write_quality_page

        plots.plot_calibration(kept, data.rs_size, args.out)
        page = write_quality_page(args.out, result.quality)
    kept.save(args.out, data)
    print(f"quality: {result.quality.verdict}" + (f" (see {page})" if page else ""))
    for limit in result.quality.limits:  # what this rig cannot reach whatever the take, and what it can
        print(f"limit: {limit.line}")
    print(f"wrote {args.out}; " + "; ".join(f"session {source}" if part == "session" else
                                          f"{part.replace('_', ' ')} from {source}"
                                          for part, source in kept.sources.items()))
    return 0
