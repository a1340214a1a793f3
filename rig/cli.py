"""The `rig` command line: parse arguments, call one library function, print, exit.

Every user-caused failure is a `RigError` (or an OS error such as a missing file) and ends as
one line on stderr with a non-zero exit code; tracebacks are for bugs only. Heavy modules are
imported inside each command so `rig info` starts fast.
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path

from rig.errors import RigError

__all__ = ["main"]

EXIT_OK, EXIT_ERROR, EXIT_USAGE = 0, 1, 2
_EVENT_SUFFIXES = {".raw", ".dat"}


def _print_warning(message, category, filename, lineno, file=None, line=None) -> None:
    print(f"rig: warning: {message}", file=sys.stderr)


def _cmd_info(args: argparse.Namespace) -> int:
    path = Path(args.file)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file")
    if path.suffix.lower() not in _EVENT_SUFFIXES:
        from drivers.event_files import read_raw_header

        read_raw_header(path)  # a RAW file by another name passes; anything else says why
    from drivers.event_summary import summarize_event_file

    summary = summarize_event_file(path)
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(_format_event_summary(summary))
    return EXIT_OK


def _format_event_summary(s: dict) -> str:
    lines = [
        f"file        {s['file']}",
        f"encoding    {s['encoding']}",
        f"geometry    {s['width']}x{s['height']}",
        f"events      {s['events']} (ON {s['on']}, OFF {s['off']})",
    ]
    if s["t_min"] is not None:
        rate = f"{s['rate_ev_per_s'] / 1e6:.3f} Mev/s" if s["rate_ev_per_s"] else "n/a"
        lines.append(f"time        {s['t_min']} .. {s['t_max']} us ({s['duration_s']:.6f} s), mean rate {rate}")
    lines.append(f"triggers    {s['triggers']}")
    for channel, edges in s["triggers_by_channel"].items():
        lines.append(f"  channel {channel}: {edges['rising']} rising, {edges['falling']} falling")
    if s["dropped_outside_geometry"]:
        lines.append(f"dropped     {s['dropped_outside_geometry']} events outside the geometry")
    if s["trailing_bytes"]:
        lines.append(f"truncated   {s['trailing_bytes']} trailing bytes ignored")
    return "\n".join(lines)


def _cmd_demo(args: argparse.Namespace) -> int:
    raise RigError("rig demo is not built yet: it arrives with the simulator, recording, calibration and "
                   "correction issues; `make test` runs what exists today")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rig", description="Hybrid rolling-shutter + event camera rig: calibrate, record, correct.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    info = sub.add_parser("info", help="describe an event file (.raw, .dat)",
                          formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    info.add_argument("file", help="Prophesee RAW (EVT 2.0/2.1/3.0) or DAT file")
    info.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    info.set_defaults(run=_cmd_info)

    demo = sub.add_parser("demo", help="the whole rig simulated, from recording to corrected video")
    demo.add_argument("--out", default="demo", help="output directory")
    demo.set_defaults(run=_cmd_demo)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    warnings.showwarning = _print_warning
    run: Callable[[argparse.Namespace], int] = args.run
    try:
        return run(args)
    except RigError as error:
        print(f"rig: error: {error}", file=sys.stderr)
    except (OSError, ValueError) as error:
        print(f"rig: error: {error}", file=sys.stderr)
    except KeyboardInterrupt:
        print("rig: interrupted", file=sys.stderr)
        return 130
    return EXIT_ERROR


if __name__ == "__main__":
    sys.exit(main())
