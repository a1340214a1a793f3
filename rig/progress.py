"""Progress bars for long commands (rate and ETA), and the one switch that turns them off.

`rig --quiet COMMAND` (or RIG_QUIET=1 in the environment) silences every bar, for scripts and logs.
Bars go to stderr, so a command's own output on stdout stays clean either way.
"""

from __future__ import annotations

import os

from tqdm import tqdm

__all__ = ["bar", "set_quiet"]

_quiet = False


def set_quiet(quiet: bool) -> None:
    global _quiet
    _quiet = quiet


def bar(total: int | None = None, *, desc: str, unit: str) -> tqdm:
    """A bar that disappears when done; a no-op one when quiet."""
    quiet = _quiet or os.environ.get("RIG_QUIET", "") not in ("", "0")
    return tqdm(total=total, desc=desc, unit=unit, leave=False, dynamic_ncols=True, disable=quiet)
