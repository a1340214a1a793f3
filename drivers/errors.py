"""The root of the project's exception hierarchy and the errors of the data layer.

Every error the user can cause (a bad file, a missing device, a calibration from another rig)
is a subclass of `RigError` whose message names the thing at fault and, where we know it, the
fix. The CLI prints `str(error)` on one line and exits non-zero; it never shows a traceback.
Each layer adds its own subclasses beside its code: `calib.errors.CalibrationError`,
`inference.errors.ModelError`.
"""

from __future__ import annotations

from pathlib import Path

__all__ = [
    "first_line",
    "DecodeError",
    "DeviceError",
    "RigError",
    "SessionError",
    "TruncatedDataWarning",
]


class RigError(Exception):
    """Root of every error this project raises on purpose."""


class DecodeError(RigError):
    """An event file or stream cannot be decoded (unknown encoding, garbage, missing geometry)."""

    def __init__(self, source: str | Path | None, problem: str) -> None:
        self.source = str(source) if source is not None else None
        self.problem = problem
        super().__init__(f"{self.source}: {problem}" if self.source else problem)


class SessionError(RigError):
    """A recorded session cannot be read or written."""


class SessionInProgressError(SessionError):
    """The session is still being recorded: it has no summary (index) until the recording ends."""


class DeviceError(RigError):
    """A camera or sync box is absent, busy, or its SDK is not installed."""


class TruncatedDataWarning(UserWarning):
    """A file ended mid-record: every complete event was kept, the tail bytes were not."""


def first_line(error: BaseException, limit: int | None = None, *, typed: bool = False) -> str:
    """An exception as one line: its message's first, cut to `limit` characters; its type name when it says nothing.

    `typed` puts the type name in front ("KeyError: 'x'"), for errors of other libraries whose type says what
    went wrong; the one helper that every "cannot read X (reason)" message uses.
    """
    text = str(error).strip()
    line = text.splitlines()[0].strip()[:limit] if text else ""
    name = type(error).__name__
    if typed:
        return f"{name}: {line}" if line else name
    return line or name
