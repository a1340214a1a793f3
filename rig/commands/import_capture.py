"""`rig import`: build a session from recordings made with other tools."""

from __future__ import annotations

import argparse
from pathlib import Path

from rig.commands import require_file


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "import", help="build a session from other tools' recordings (ROS 2 bag, Prophesee RAW/DAT, image files)",
        description="Build one session (.mcap) from recordings made with other tools: a ROS 2 bag (--bag), a "
                    "Prophesee RAW or DAT event file (--events), and/or a folder of RS frames as image files "
                    "(--images with --frame-times).",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="TIMES.csv has a header row and the columns frame (file name in DIR; for a bag, the image's\n"
               "index on its topic, from 0), exposure_start_us (start of exposure of row 0, RS clock, integer\n"
               "us), exposure_us and line_time_us.\n\n"
               "A bag's images are timed by TIMES.csv, or by their header stamps with --exposure-us and\n"
               "--line-time-us (or exposure_us / line_time_us in the [lucid] or [genicam] table of --config).\n"
               "--frame-stamp says what a stamp marks: start (default) = the first row's exposure start,\n"
               "end = the last row's exposure end, middle = halfway between the two.")
    p.add_argument("--bag", type=Path, help="ROS 2 bag: a rosbag2 directory, or one .mcap or .db3 file")
    p.add_argument("--rs-topic", help="the bag's image topic (sensor_msgs Image or CompressedImage), "
                                      "when it has several")
    p.add_argument("--events-topic", help="the bag's event_camera_msgs/EventPacket topic, when it has several "
                                          "(with --bag or --events)")
    p.add_argument("--events", type=Path, help="Prophesee RAW (any EVT encoding), DAT, or ROS 2 bag")
    p.add_argument("--images", dest="frames", type=Path, metavar="DIR", help="directory of RS frames as image files")
    p.add_argument("--frames", dest="frames", type=Path, help=argparse.SUPPRESS)  # the old name of --images
    p.add_argument("--frame-times", type=Path, metavar="TIMES.csv", help="CSV of frame timing (see below)")
    p.add_argument("--exposure-us", type=float, help="bag frames: exposure of each row")
    p.add_argument("--line-time-us", type=float, help="bag frames: delay between consecutive rows")
    p.add_argument("--frame-stamp", choices=["start", "middle", "end"], default="start",
                   help="bag frames: what the image header stamp marks (default: start of exposure)")
    p.add_argument("--bit-depth", type=int, help="bag frames: significant bits of 16-bit images (default 16)")
    p.add_argument("--config", type=Path, help="rig.toml: exposure_us, line_time_us of [lucid] or [genicam]")
    p.add_argument("--out", required=True, type=Path, help="session file to write (.mcap)")
    p.add_argument("--compression", choices=["zstd", "lz4", "none"], default="zstd",
                   help="chunk compression (default zstd)")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    for path, what in ((args.bag, "bag"), (args.events, "event file"), (args.frames, "image folder"),
                       (args.frame_times, "frame-times file"), (args.config, "rig config")):
        if path is not None:  # said before the importer's heavy imports
            require_file(path, what)
    from rig import progress
    from rig.commands.record import load_rig_config
    from rig.importer import frame_timing, import_session

    timing = None
    # With --images beside a bag, TIMES.csv times those files; otherwise the bag's images.
    bag_csv = args.frame_times if args.frames is None else None
    if args.bag is not None:
        if args.bit_depth is not None and not 8 < args.bit_depth <= 16:
            raise ValueError(f"--bit-depth must be 9..16 (16-bit images), not {args.bit_depth}")
        timing = frame_timing(exposure_us=args.exposure_us, line_time_us=args.line_time_us,
                              frame_times=bag_csv, stamp=args.frame_stamp, bit_depth=args.bit_depth,
                              config=load_rig_config(args.config) if args.config else None)
    with progress.Tracker("importing", unit="frame", units={"event packets": "packet"}) as bar:
        counts = import_session(args.out, events=args.events, frames=args.frames,
                                frame_times=None if args.bag is not None and bag_csv else args.frame_times,
                                bag=args.bag, rs_topic=args.rs_topic, events_topic=args.events_topic, timing=timing,
                                compression=args.compression, progress=bar)
    print(f"wrote {args.out}: {counts['frames']} frames, {counts['event_packets']} event packets "
          f"({counts['events']} events)")
    return 0
