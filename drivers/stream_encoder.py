"""Encode CD and trigger arrays as an EVT 3.0 or EVT 2.0 byte stream, packet after packet.

The simulator emits packets the way a sensor does and the recorder stores them untouched, so the
encoder keeps its state (time base, current row) between packets: the packets concatenated are
one valid stream, and decoding it gives back exactly the arrays that went in.
"""

from __future__ import annotations

import numpy as np

from drivers import evt2, evt3
from drivers.codecs import WRITABLE, codec_named
from drivers.events import EVENT_DTYPE, TRIGGER_DTYPE, empty_triggers

__all__ = ["StreamEncoder", "as_event_array"]



def as_event_array(events: np.ndarray, dtype: np.dtype, what: str) -> np.ndarray:
    """Return `events` as `dtype`, converting any structured array with the same field names."""
    if not isinstance(events, np.ndarray) or events.dtype.names is None:
        raise TypeError(f"{what} must be a numpy structured array with fields {dtype.names}")
    if events.dtype == dtype:
        return events
    missing = set(dtype.names) - set(events.dtype.names)
    if missing:
        raise ValueError(f"{what} lacks field(s) {sorted(missing)}; expected {dtype.names}")
    out = np.empty(len(events), dtype)
    for name in dtype.names:
        out[name] = events[name]
    return out


class StreamEncoder:
    """Stateful EVT 3.0 / EVT 2.0 encoder.

    Args:
        encoding: "EVT3" (default, what IMX636 sensors send) or "EVT2".
        width, height: sensor geometry; every event must lie inside it.
    """

    def __init__(self, encoding: str = "EVT3", *, width: int, height: int) -> None:
        entry = codec_named(encoding)
        if entry is None or not entry.writable:
            raise ValueError(f"StreamEncoder: can write {', '.join(WRITABLE)}, not {encoding!r}")
        if not (0 < width <= 2048 and 0 < height <= 2048):
            raise ValueError(f"StreamEncoder: geometry {width}x{height} must be within 1..2048")
        self.encoding = encoding
        self.max_trigger_id = entry.max_trigger_id
        self.width = int(width)
        self.height = int(height)
        self._state = evt3.new_encoder_state() if encoding == "EVT3" else evt2.new_encoder_state()
        self._last_t = 0

    def encode(self, cd: np.ndarray, triggers: np.ndarray | None = None) -> bytes:
        """Encode the next packet. Times must not go back, within or across packets.

        Raises:
            ValueError: events outside the geometry, decreasing or negative times, bad polarity
                or trigger channel.
        """
        cd = as_event_array(cd, EVENT_DTYPE, "cd")
        triggers = empty_triggers() if triggers is None else as_event_array(triggers, TRIGGER_DTYPE, "triggers")
        self._check(cd, triggers)
        if len(cd) == 0 and len(triggers) == 0:
            return b""
        t_max = max(int(cd["t"][-1]) if len(cd) else 0, int(triggers["t"][-1]) if len(triggers) else 0)
        n = len(cd) + len(triggers)
        # Contiguous columns keep the kernels simple and fast.
        cols = [np.ascontiguousarray(cd[k]) for k in ("x", "y", "p", "t")]
        tcols = [np.ascontiguousarray(triggers[k]) for k in ("p", "t", "id")]
        if self.encoding == "EVT3":
            out = np.empty(evt3.encode_capacity(n, t_max), np.uint16)
            used = evt3.encode_evt3_words(*cols, *tcols, self.width, self._state, out)
        else:
            out = np.empty(evt2.encode_capacity(n, t_max), np.uint32)
            used = evt2.encode_evt2_words(*cols, *tcols, self._state, out)
        self._last_t = t_max
        return out[:used].tobytes()

    def _check(self, cd: np.ndarray, triggers: np.ndarray) -> None:
        if len(cd):
            if int(cd["x"].max()) >= self.width or int(cd["y"].max()) >= self.height:
                raise ValueError(f"cd events lie outside the {self.width}x{self.height} geometry")
            if not np.isin(cd["p"], (0, 1)).all():
                raise ValueError("cd polarity must be 0 (OFF) or 1 (ON)")
        if len(triggers):
            if not np.isin(triggers["p"], (0, 1)).all():
                raise ValueError("trigger polarity must be 0 (falling) or 1 (rising)")
            top = self.max_trigger_id
            if int(triggers["id"].min()) < 0 or int(triggers["id"].max()) > top:
                raise ValueError(f"{self.encoding} trigger channel ids must be within 0..{top}")
        for name, arr in (("cd", cd), ("triggers", triggers)):
            if len(arr) == 0:
                continue
            t = arr["t"]
            if int(t[0]) < self._last_t:
                raise ValueError(f"{name} times go back: {int(t[0])} us after {self._last_t} us")
            if len(t) > 1 and bool((np.diff(t) < 0).any()):
                raise ValueError(f"{name} times must be sorted (non-decreasing)")
