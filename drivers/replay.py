"""The file backend: a recorded session read back as a frame source and an event source.

As fast as possible by default; `pace=1.0` replays in real time (2.0 twice as fast), keyed on
the host receive times stored with each frame and packet, by the same rule as
`drivers.pacing.PacedSource` (`host_paced`). The event source's encoding is the one the session's
packets carry.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

from drivers.interface import Backend, DeviceInfo, EventPacket, RSFrame
from drivers.pacing import check_factor, host_paced
from drivers.session.header import SessionHeader
from drivers.vocabulary import Role

__all__ = ["ReplayEventSource", "ReplayFrameSource", "open_replay_source"]


class _Replay(Backend):
    role: Role  # which `devices` entry of the session describes this source

    def __init__(self, path: str | os.PathLike, *, pace: float | None = None) -> None:
        from drivers.session.reader import (
            SessionReader,  # sessions are rig's format; imported late to keep drivers light
        )

        self.path = Path(path)
        self.pace = None if pace is None else check_factor(pace)
        self._reader_type = SessionReader
        self._reader = None
        with SessionReader(self.path) as reader:  # fail early, with the file's own message
            dev = SessionHeader.read(reader).device(self.role)
            encoding = self._encoding(reader)
        self.info = DeviceInfo(model=str(dev.get("model", "unknown")), serial=str(dev.get("serial", "")),
                               width=int(dev.get("width", 0)), height=int(dev.get("height", 0)), backend="replay",
                               encoding=encoding, extra={"file": str(self.path)})

    def _encoding(self, reader):  # noqa: ANN202 - RS sources have none
        return None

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

    role = Role.RS

    def frames(self) -> Iterator[RSFrame]:
        self._start_pass("frames")
        return host_paced(self._reader.frames(), self.pace)


class ReplayEventSource(_Replay):
    """Raw EVT packets of a session file, in the encoding they were stored in."""

    role = Role.EVENTS

    def _encoding(self, reader):  # noqa: ANN202
        packets = reader.packets()
        try:
            first = next(packets, None)
        finally:
            packets.close()
        return first.encoding if first is not None else None

    def packets(self) -> Iterator[EventPacket]:
        self._start_pass("packets")
        return host_paced(self._reader.packets(), self.pace)


def open_replay_source(arg: str, role: Role | str, options: None, context) -> ReplayFrameSource | ReplayEventSource:
    """The registry's `replay:PATH` backend (`drivers.backends`)."""
    return (ReplayFrameSource if Role(role) is Role.RS else ReplayEventSource)(arg)
