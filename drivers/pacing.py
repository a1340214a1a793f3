"""Real-time pacing over any source: items come no faster than their host receive times allow.

A recorded session or a file-backed source then behaves like a live camera (for recorder tests
and benchmarks); `factor` 2.0 plays twice as fast. Live sources are already paced by their device.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Iterator
from typing import TypeVar

from drivers.interface import EventPacket, RSFrame

__all__ = ["PacedSource", "check_factor", "host_paced", "paced"]

T = TypeVar("T")


def check_factor(factor: float) -> float:
    """`factor`, when it is a speed-up pacing can keep (positive).

    Raises:
        ValueError: zero, negative or NaN.
    """
    if not factor > 0:
        raise ValueError(f"pacing factor must be positive, not {factor}")
    return factor


def paced(items: Iterable[T], time_ns: Callable[[T], int], factor: float) -> Iterator[T]:
    """Yield items no faster than their timestamps allow, sped up by `factor`."""
    check_factor(factor)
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


def host_paced(items: Iterable[T], factor: float | None) -> Iterable[T]:
    """Frames or packets no faster than their host receive times allow (`factor` x real time); None: unpaced.

    The one rule for sources that pace themselves (`PacedSource`, the replay backend's `pace`).
    """
    return items if factor is None else paced(items, _host_time, factor)


class PacedSource:
    """Wraps a frame or event source; `frames()` / `packets()` keyed on `host_time_ns`.

    Opening, closing and `info` go to the wrapped source, so it stays a backend of the interface.
    """

    def __init__(self, source, factor: float = 1.0) -> None:
        self.source, self.factor = source, check_factor(factor)

    @property
    def info(self):  # noqa: ANN201 - the wrapped source's DeviceInfo
        return self.source.info

    def open(self) -> None:
        self.source.open()

    def close(self) -> None:
        self.source.close()

    def __enter__(self) -> PacedSource:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def frames(self) -> Iterator[RSFrame]:
        return host_paced(self.source.frames(), self.factor)

    def packets(self) -> Iterator[EventPacket]:
        return host_paced(self.source.packets(), self.factor)


def _host_time(item: RSFrame | EventPacket) -> int:
    return item.host_time_ns
