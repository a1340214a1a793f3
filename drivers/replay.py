"""The file backend: a recorded session read back as a frame source and an event source.

As fast as possible by default; `pace=1.0` replays in real time (2.0 twice as fast), keyed on
the host receive times stored with each frame and packet, through the `paced` wrapper.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import TypeVar

from drivers.interface import Backend, DeviceInfo, EventPacket, RSFrame

__all__ = ["ReplayEventSource", "ReplayFrameSource", "paced"]

T = TypeVar("T")


def paced(items: Iterable[T], time_ns: Callable[[T], int], factor: float) -> Iterator[T]:
    """Yield items no faster than their timestamps allow, sped up by `factor`."""
    start_wall = None
    start_item = 0
    for item in items:
        t = time_ns(item)
        if start_wall is None:
            start_wall, start_item = time.monotonic(), t
        delay = (t - start_item) / 1e9 / factor - (time.monotonic() - start_wall)
        if delay > 0:
            time.sleep(delay)
        yield item


class _Replay(Backend):
    role = ""

    def __init__(self, path: str | os.PathLike, *, pace: float | None = None) -> None:
        from drivers.session.reader import (
            SessionReader,  # sessions are rig's format; imported late to keep drivers light
        )

        self.path = Path(path)
        self.pace = pace
        self._reader_type = SessionReader
        self._reader = None
        with SessionReader(self.path) as reader:  # fail early, with the file's own message
            devices = reader.metadata().get("devices", {})
        dev = devices.get(self.role, {}) if isinstance(devices, dict) else {}
        self.info = DeviceInfo(model=str(dev.get("model", "unknown")), serial=str(dev.get("serial", "")),
                               width=int(dev.get("width", 0)), height=int(dev.get("height", 0)), backend="replay",
                               extra={"file": str(self.path)})

    def open(self) -> None:
        self._reader = self._reader_type(self.path)
        super().open()

    def close(self) -> None:
        if self._reader is not None:
            self._reader.close()
            self._reader = None
        super().close()


class ReplayFrameSource(_Replay):
    """RS frames of a session file."""

    role = "rs"

    def frames(self) -> Iterator[RSFrame]:
        self._start_pass("frames")
        items = self._reader.frames()
        return paced(items, lambda f: f.host_time_ns, self.pace) if self.pace else items


class ReplayEventSource(_Replay):
    """Raw EVT 3.0 packets of a session file."""

    role = "events"

    def packets(self) -> Iterator[EventPacket]:
        self._start_pass("packets")
        items = self._reader.packets()
        return paced(items, lambda p: p.host_time_ns, self.pace) if self.pace else items
