"""The `rig` command line: parse arguments, call one library function, print, exit.

Every user-caused failure is a `RigError` (or an OS error such as a missing file) and ends as
one line on stderr with a non-zero exit code; tracebacks are for bugs only. Heavy modules are
imported inside each command so `rig info` starts fast.
"""

from __future__ import annotations

import argparse
import gc
import sys
import warnings
from collections.abc import Callable, Sequence

from drivers.errors import RigError

__all__ = ["main"]

EXIT_ERROR = 1


def _print_warning(message, category, filename, lineno, file=None, line=None) -> None:
    print(f"rig: warning: {message}", file=sys.stderr)


class _Parser(argparse.ArgumentParser):
    """Usage errors in one line too, pointing to the command's --help (subcommands inherit this class)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see `{self.prog} --help`)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="rig", description="Hybrid rolling-shutter + event camera rig: calibrate, record, correct.")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress bars (for scripts)")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    from rig.commands import calibrate, correct, demo, devices, export, import_capture, info, record, recover, view

    info.add_parser(sub)
    devices.add_parser(sub)
    calibrate.add_parser(sub)
    correct.add_parser(sub)
    import_capture.add_parser(sub)
    export.add_parser(sub)
    record.add_parsers(sub)
    recover.add_parser(sub)
    view.add_parser(sub)
    demo.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """`rig ARGS`; the exit status. Called without `argv` it is the program, and the process ends next."""
    code = _main(argv)
    if argv is None:
        # The interpreter's last collection would walk every object torch and numba made (about 0.3 s of a
        # short `rig correct`) only to free memory the exit frees anyway.
        gc.freeze()
    return code


def _main(argv: Sequence[str] | None) -> int:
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
