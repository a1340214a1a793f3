"""A session being recorded holds an advisory lock on its file, so readers can tell "still being written"
from "cut short".

Both look the same on disk (no summary yet, a chunk half written at the end). The writer takes an
exclusive `flock` for as long as it has the file open; the kernel drops it when the process ends, however
it ends, so a crashed recording reads as cut short (for `rig recover`) and a running one as in progress.
Where `flock` does not exist (Windows) nothing is locked and every such file reads as cut short.
"""

from __future__ import annotations

import os

try:
    import fcntl
except ImportError:  # Windows
    fcntl = None

__all__ = ["hold_write_lock", "is_being_written"]


def hold_write_lock(fd: int) -> None:
    """Mark the session open on `fd` as being written (until `fd` is closed). Best effort: never fails."""
    if fcntl is None:
        return
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:  # a file system without locks (some network mounts): readers see a cut-short file
        pass


def is_being_written(path: str | os.PathLike) -> bool:
    """Whether a writer (in any process on this machine) holds the session at `path` open now."""
    if fcntl is None:
        return False
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    except OSError:
        return False
    finally:
        os.close(fd)  # closing drops a lock taken here
    return False
