"""Progress bars for `rig` commands: the bars of `inference.progress` (one implementation in the tree).

`rig --quiet COMMAND` (or RIG_QUIET=1 in the environment) silences every bar, for scripts and logs.
Bars go to stderr, so a command's own output on stdout stays clean either way.
"""

from __future__ import annotations

from inference.progress import Tracker, bar, quiet, set_quiet

__all__ = ["Tracker", "bar", "quiet", "set_quiet"]
