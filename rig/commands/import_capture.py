"""`rig import`: build a session from recordings made with other tools."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "import", help="build a session from other tools' recordings (Prophesee RAW/DAT, ROS 2 bag, image files)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="TIMES.csv has a header row and the columns frame (file name in DIR), exposure_start_us\n"
               "(start of exposure of row 0, RS clock, integer us), exposure_us and line_time_us.")
    p.add_argument("--events", type=Path, help="Prophesee RAW (any EVT encoding), DAT, or ROS 2 bag (.db3 or dir)")
    p.add_argument("--frames", type=Path, help="directory of RS frames as image files")
    p.add_argument("--frame-times", type=Path, help="CSV of frame timing (see below)")
    p.add_argument("--out", required=True, type=Path, help="session file to write (.mcap)")
    p.add_argument("--compression", choices=["zstd", "lz4", "none"], default="zstd")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from rig.importer import import_session

    counts = import_session(args.out, events=args.events, frames=args.frames, frame_times=args.frame_times,
                            compression=args.compression)
    print(f"wrote {args.out}: {counts['frames']} frames, {counts['event_packets']} event packets "
          f"({counts['events']} events)")
    return 0
