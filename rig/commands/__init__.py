"""One module per `rig` subcommand: each has `add_parser(subparsers)` and a `run(args)` it sets as default."""

from __future__ import annotations

import os
from pathlib import Path

from drivers.errors import RigError


def require_file(path: str | os.PathLike, what: str) -> Path:
    """`path` if it exists; else the one-line error, before any heavy import or slow work starts."""
    path = Path(path)
    if not path.exists():
        raise RigError(f"{path}: no such {what}")
    return path
