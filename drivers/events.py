"""The event types every module shares, defined once.

CD (change detection) events use Metavision's numpy layout so arrays pass unchanged to and from
Metavision tools: `x <u2, y <u2, p <i2, t <i8`, 16 bytes, t in microseconds, p 1 = ON, 0 = OFF.
External trigger events use `p <i2, t <i8, id <i2` (24 bytes, p 1 = rising edge, 0 = falling).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "EVENT_DTYPE",
    "TRIGGER_DTYPE",
    "EventData",
    "empty_events",
    "event_image",
    "empty_triggers",
]

EVENT_DTYPE = np.dtype(
    {"names": ["x", "y", "p", "t"], "formats": ["<u2", "<u2", "<i2", "<i8"], "offsets": [0, 2, 4, 8],
     "itemsize": 16}
)
TRIGGER_DTYPE = np.dtype(
    {"names": ["p", "t", "id"], "formats": ["<i2", "<i8", "<i2"], "offsets": [0, 8, 16], "itemsize": 24}
)


def empty_events(n: int = 0) -> np.ndarray:
    """A CD array of `n` zeroed events."""
    return np.zeros(n, EVENT_DTYPE)


def empty_triggers(n: int = 0) -> np.ndarray:
    """A trigger array of `n` zeroed events."""
    return np.zeros(n, TRIGGER_DTYPE)


@dataclass
class EventData:
    """Decoded events of one file or one chunk of a stream.

    Attributes:
        cd: CD events, dtype `EVENT_DTYPE`, in stream order.
        triggers: external trigger events, dtype `TRIGGER_DTYPE`, in stream order.
        width, height: sensor geometry in pixels.
        encoding: "EVT3", "EVT2", "EVT21" or "DAT".
        header: the file's text header as key -> value (empty for a bare stream).
        dropped: events outside the declared geometry, dropped and counted here.
        trailing_bytes: bytes at the end that did not form a complete word (truncated file).
    """

    cd: np.ndarray
    triggers: np.ndarray
    width: int
    height: int
    encoding: str
    header: dict[str, str] = field(default_factory=dict)
    dropped: int = 0
    trailing_bytes: int = 0

    def __len__(self) -> int:
        return len(self.cd)


def event_image(cd: np.ndarray, width: int, height: int, step: int = 1) -> np.ndarray:
    """RGB picture of a window's events: ON red, OFF blue (both: magenta), on black; with `step`, pixels are
    binned `step` x `step` (a smaller picture: the live view's). One scattered write per event."""
    w, h = -(-width // step), -(-height // step)
    img = np.zeros(h * w * 3, np.uint8)
    pixel = (cd["y"] // step).astype(np.intp) * w + cd["x"] // step
    img[pixel * 3 + np.where(cd["p"] == 1, 0, 2)] = 255
    return img.reshape(h, w, 3)
