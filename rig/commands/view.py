"""`rig view SESSION [--rrd OUT | --connect ADDRESS] [--corrected corrected.mcap]`: the session in rerun.

Without --rrd or --connect it spawns the rerun viewer here, which needs a display; on a headless
machine write a recording with --rrd and open it with `rerun OUT` where there is a screen.
"""

from __future__ import annotations

import argparse

from rig.commands import require_file


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("view", help="show a session in rerun: frames, event frames, triggers, truth",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("file", help="session (.mcap)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--rrd", help="write a rerun recording (.rrd) here instead of opening a viewer")
    where.add_argument("--connect", metavar="ADDRESS", help="send to a rerun viewer already running at HOST:PORT "
                       "or rerun+http://HOST:PORT/proxy (default: spawn one here)")
    p.add_argument("--window-us", type=int, default=5000, help="events accumulated per event frame (default 5000)")
    p.add_argument("--corrected", help="the corrected.mcap of `rig correct` for this session: adds its GS frames")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    require_file(args.file, "session file")
    if args.corrected:
        require_file(args.corrected, "corrected session file")
    from rig.viewer_target import viewer_target

    target = viewer_target(rrd=args.rrd, connect=args.connect)  # no display or viewer: said before any reading
    from rig.viewer import session_to_rerun

    n = session_to_rerun(args.file, target, window_us=args.window_us, corrected=args.corrected)
    print(f"logged {n} items {target.describe()}")
    return 0
