"""Progress bars for long commands (rate and ETA), and the one switch that turns them off.

The one bar implementation of the tree (tqdm underneath): `rig` (through `rig.progress`) and the
`python -m inference.*` commands both draw theirs here. Library functions take a small callback,
`progress(done, total)` (default None: no output), and the command line turns it into a bar with
`Tracker`. `--quiet` (or RIG_QUIET=1 in the environment) silences every bar, for scripts.

Bars go to stderr, so a command's own output on stdout stays clean either way. On a terminal a bar
redraws in place; anywhere else (a CI log, a file) it writes a plain line every NON_TTY_INTERVAL_S
at most, and nothing at all for work shorter than that.
"""

from __future__ import annotations

import os
import sys
from typing import IO

from tqdm import tqdm

__all__ = ["NON_TTY_INTERVAL_S", "Tracker", "bar", "quiet", "set_quiet"]

NON_TTY_INTERVAL_S = 10.0

_quiet = False


def set_quiet(value: bool) -> None:
    global _quiet
    _quiet = value


def quiet() -> bool:
    """True when bars are off: `set_quiet(True)` (a --quiet flag) or RIG_QUIET set to anything but 0."""
    return _quiet or os.environ.get("RIG_QUIET", "") not in ("", "0")


class _Lines:
    """A log stream for tqdm: each redraw (a carriage return and the bar) becomes one plain line."""

    def __init__(self, stream: IO[str]) -> None:
        self.stream = stream

    def write(self, text: str) -> None:
        line = text.replace("\r", "").strip()
        if line:
            self.stream.write(line + "\n")

    def flush(self) -> None:
        self.stream.flush()


def _is_tty(stream: IO[str]) -> bool:
    try:
        return stream.isatty()
    except (AttributeError, ValueError):  # a closed or file-like stream without a terminal
        return False


def bar(total: float | None = None, *, desc: str, unit: str, initial: float = 0) -> tqdm:
    """A bar on stderr: redrawn in place on a terminal, a line every few seconds elsewhere; a no-op when quiet."""
    stream = sys.stderr  # looked up now: tests and callers may have replaced it
    if _is_tty(stream):
        return tqdm(total=total, desc=desc, unit=unit, initial=initial, leave=False, dynamic_ncols=True,
                    disable=quiet(), file=stream)
    interval = NON_TTY_INTERVAL_S
    return tqdm(total=total, desc=desc, unit=unit, initial=initial, leave=True, ncols=100, disable=quiet(),
                file=_Lines(stream), mininterval=interval, maxinterval=max(interval, 1.0), delay=interval)


class Tracker:
    """A library function's `progress(done, total)` callback, drawn as a bar.

    The first call opens the bar (its `done` is where the work starts, so a resumed job's rate counts
    only what it does now); later calls move it to `done`. With `what` (a phase: "frames", "event
    packets"), each new phase closes the last phase's bar and opens its own, counted in `units[what]`.
    """

    def __init__(self, desc: str, unit: str, *, units: dict[str, str] | None = None) -> None:
        self.desc, self.unit, self.units = desc, unit, units or {}
        self._bar: tqdm | None = None
        self._what: str | None = None

    def __call__(self, done: float, total: float | None = None, what: str | None = None) -> None:
        if self._bar is None or what != self._what:
            self.close()
            self._what = what
            self._bar = bar(total, desc=f"{self.desc} {what}" if what else self.desc,
                            unit=self.units.get(what, self.unit), initial=done)
            return
        if total != self._bar.total:
            self._bar.total = total
        self._bar.update(done - self._bar.n)

    def write(self, line: str) -> None:
        """A log line printed above the bar (or plainly, with no bar open)."""
        if self._bar is not None and not self._bar.disable:
            self._bar.write(line, file=sys.stdout)
        else:
            print(line)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __enter__(self) -> Tracker:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
