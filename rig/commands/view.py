"""`rig view SESSION [--rrd OUT] [--corrected corrected.mcap]`: the session in rerun (a file, or the viewer)."""

from __future__ import annotations

import argparse


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("view", help="show a session in rerun: frames, event frames, triggers, truth",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("file", help="session (.mcap)")
    p.add_argument("--rrd", help="write a rerun recording here instead of spawning the viewer")
    p.add_argument("--window-us", type=int, default=5000, help="events accumulated per event frame")
    p.add_argument("--corrected", help="the corrected.mcap of `rig correct` for this session: adds its GS frames")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from rig.viewer import session_to_rerun

    n = session_to_rerun(args.file, args.rrd, window_us=args.window_us, spawn=args.rrd is None,
                         corrected=args.corrected)
    print(f"logged {n} items" + (f" to {args.rrd}" if args.rrd else " to the rerun viewer"))
    return 0
