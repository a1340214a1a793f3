"""`rig export`: a session as a rosbag2 directory for ROS 2 tools."""

from __future__ import annotations

import argparse
from pathlib import Path

from rig.commands import require_file


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("export", help="write a session as a ROS 2 bag (rosbag2 directory, MCAP storage)",
                       description="Copy every message of SESSION into a rosbag2 directory (metadata.yaml and "
                                   "one MCAP file) that `ros2 bag info` and `ros2 bag play` read.")
    p.add_argument("session", type=Path, help="session file (.mcap)")
    p.add_argument("--rosbag", required=True, type=Path, help="bag directory to create (must not exist)")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    require_file(args.session, "session file")
    from rig.exporter import export_rosbag

    counts = export_rosbag(args.session, args.rosbag)
    print(f"wrote {args.rosbag}: " + ", ".join(f"{topic} {n}" for topic, n in counts.items()))
    return 0
