"""The `rig` command line: parse arguments, call one library function, print, exit.

Every user-caused failure is a `RigError` (or an OS error such as a missing file) and ends as
one line on stderr with a non-zero exit code; tracebacks are for bugs only. Heavy modules are
imported inside each command so `rig info` starts fast.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path

from drivers.errors import RigError

__all__ = ["main"]

EXIT_ERROR = 1


def _print_warning(message, category, filename, lineno, file=None, line=None) -> None:
    print(f"rig: warning: {message}", file=sys.stderr)


def _cmd_demo(args: argparse.Namespace) -> int:
    from rig.demo import run_demo

    report = run_demo(args.out, model=args.model, times=args.times)
    print(f"\nRS input  PSNR {report['psnr_rs']:.2f} dB, SSIM {report['ssim_rs']:.3f}\n"
          f"corrected PSNR {report['psnr_corrected']:.2f} dB, SSIM {report['ssim_corrected']:.3f} "
          f"({report['gs_frames']} GS frames from {report['frames']} RS frames, {report['timings']['total_s']:.0f} s)")
    for name, path in report["outputs"].items():
        print(f"  {name:18s} {path}")
    print(f"  {'report':18s} {Path(args.out) / 'report.json'}")
    return 0


class _Parser(argparse.ArgumentParser):
    """Usage errors in one line too, pointing to the command's --help (subcommands inherit this class)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see `{self.prog} --help`)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="rig", description="Hybrid rolling-shutter + event camera rig: calibrate, record, correct.")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress bars (for scripts)")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    from rig.commands import calibrate, correct, devices, export, import_capture, info, record, recover, view

    info.add_parser(sub)
    devices.add_parser(sub)
    calibrate.add_parser(sub)
    correct.add_parser(sub)
    import_capture.add_parser(sub)
    export.add_parser(sub)
    record.add_parsers(sub)
    recover.add_parser(sub)
    view.add_parser(sub)

    demo = sub.add_parser("demo", help="the whole rig simulated, from recording to corrected video")
    demo.add_argument("--out", default="demo", help="output directory (default demo)")
    demo.add_argument("--model", help="a TorchScript EvUnroll export (default: the bundled model)")
    demo.add_argument("--times", type=int, default=4, help="GS frames per RS frame (default 4: the scene is colour)")
    demo.set_defaults(run=_cmd_demo)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    warnings.showwarning = _print_warning
    from rig import progress

    progress.set_quiet(args.quiet)
    run: Callable[[argparse.Namespace], int] = args.run
    try:
        return run(args)
    except (RigError, OSError, ValueError) as error:
        print(f"rig: error: {error}", file=sys.stderr)
    except (RecursionError, MemoryError) as error:  # hostile or absurd input to a parser: still one line
        print(f"rig: error: {type(error).__name__}: the input is nested too deep or too large to read",
              file=sys.stderr)
    except KeyboardInterrupt:
        print("rig: interrupted", file=sys.stderr)
        return 130
    return EXIT_ERROR


if __name__ == "__main__":
    sys.exit(main())
