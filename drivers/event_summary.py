"""Summaries of event files for `rig info`: counts, geometry, time range, rates, triggers."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from drivers.event_files import iter_events

__all__ = ["summarize_event_file"]


def summarize_event_file(path: str | os.PathLike, *, chunk_bytes: int = 1 << 24) -> dict:
    """Stream a RAW or DAT file once and return its summary as plain JSON-ready values.

    Keys: file, encoding, width, height, events, on, off, t_min, t_max (us, None when empty),
    duration_s, rate_ev_per_s, triggers (count), triggers_by_channel {id: {rising, falling}},
    dropped_outside_geometry, trailing_bytes, header.
    """
    path = Path(path)
    n = on = dropped = n_tr = 0
    t_min = t_max = None
    channels: dict[int, dict[str, int]] = {}
    first = None
    trailing = 0
    for chunk in iter_events(path, chunk_bytes=chunk_bytes):
        first = first or chunk
        dropped += chunk.dropped
        trailing += chunk.trailing_bytes
        if len(chunk.cd):
            n += len(chunk.cd)
            on += int(np.count_nonzero(chunk.cd["p"] == 1))
            lo, hi = int(chunk.cd["t"].min()), int(chunk.cd["t"].max())
            t_min = lo if t_min is None else min(t_min, lo)
            t_max = hi if t_max is None else max(t_max, hi)
        n_tr += len(chunk.triggers)
        for cid, p in zip(chunk.triggers["id"].tolist(), chunk.triggers["p"].tolist(), strict=True):
            edges = channels.setdefault(cid, {"rising": 0, "falling": 0})
            edges["rising" if p == 1 else "falling"] += 1
    duration = (t_max - t_min) / 1e6 if t_min is not None else 0.0
    return {
        "file": str(path),
        "encoding": first.encoding if first else None,
        "width": first.width if first else None,
        "height": first.height if first else None,
        "events": n,
        "on": on,
        "off": n - on,
        "t_min": t_min,
        "t_max": t_max,
        "duration_s": duration,
        "rate_ev_per_s": n / duration if duration > 0 else None,
        "triggers": n_tr,
        "triggers_by_channel": {str(k): v for k, v in sorted(channels.items())},
        "dropped_outside_geometry": dropped,
        "trailing_bytes": trailing,
        "header": dict(first.header) if first else {},
    }
