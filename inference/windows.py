"""A plan's frames as correction windows: the RS image, its readout's events and timing, and any truth.

    for window in windows(plan):     # opens the session once, reads frames and events side by side
        ...

A frame's window runs from the exposure start of row 0 to the exposure end of the last row; its
events (plus a margin either side, for decoding and clock slack) are mapped into RS pixels and onto
the RS clock with the plan's calibration. The session is read through its stream
(drivers/session/stream.py): the plan's first frame is found from the index, and the events are
decoded from a packet just before its window, so a shard late in a long capture costs what an
early one costs. Events are decoded as the frames need them, so memory holds about one window; a
packet wholly before the current window is skipped without mapping. A shard that starts
mid-session sees exactly the events a whole-session run gives its frames. Simulated sessions carry
GS truth; a window holds the truth images stamped inside it.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import cv2
import numpy as np

from drivers.events import EVENT_DTYPE
from drivers.interface import DecodedPacket, ReadoutDirection, RSFrame
from drivers.session import messages
from drivers.session.reader import SessionReader
from drivers.session.stream import SessionStream
from inference.plan import CorrectionPlan
from inference.representations import RSTiming

__all__ = ["WINDOW_MARGIN_US", "Corrected", "Window", "rs_image_u8", "windows"]

WINDOW_MARGIN_US = 1000.0  # events kept either side of a frame's window (decoding and clock slack)
TRUTH_TOLERANCE = 0.01  # of the window: how far a truth image's stamp may be from a target time


@dataclass(frozen=True)
class Window:
    """One RS frame ready for the model, in the sensor's orientation (the correction step turns it if needed)."""

    index: int  # frame index in the session
    rs: np.ndarray  # HxW or HxWx3 uint8
    events: np.ndarray  # CD dtype, RS pixels, RS-clock us, within the window +- the margin
    timing: RSTiming
    targets_us: tuple[float, ...]  # the plan's target times inside this window
    host_time_ns: int  # when the frame arrived (0: unknown), for the outputs' log times
    bottom_to_top: bool  # the sensor reads its last row first
    truth: tuple[tuple[int, np.ndarray], ...] = ()  # (RS-clock ns, float32 GS image in [0, 1])

    @property
    def end_us(self) -> float:
        return self.timing.t0_us + self.timing.window_us

    def readout_events(self) -> np.ndarray:
        """The events inside the readout window itself (no margin)."""
        t = self.events["t"]
        return self.events[(t >= self.timing.t0_us) & (t <= self.end_us)]


@dataclass(frozen=True)
class Corrected:
    """A window and what the model made of it: one GS frame per target time (empty: skipped, no events)."""

    window: Window
    gs: tuple[np.ndarray, ...]

    @property
    def skipped(self) -> bool:
        return bool(self.window.targets_us) and not self.gs


def rs_image_u8(frame: RSFrame) -> np.ndarray:
    """The frame as HxW mono or HxWx3 RGB uint8 (high bits of 12/16-bit data, Bayer demosaiced)."""
    image = frame.image
    if image.dtype != np.uint8:
        image = (image >> max(frame.bit_depth - 8, 0)).clip(0, 255).astype(np.uint8)
    if frame.pixel_format.startswith("bayer_"):
        codes = {"rggb": cv2.COLOR_BayerRG2RGB, "bggr": cv2.COLOR_BayerBG2RGB, "gbrg": cv2.COLOR_BayerGB2RGB,
                 "grbg": cv2.COLOR_BayerGR2RGB}
        pattern = frame.pixel_format.split("_")[1][:4]
        # OpenCV names Bayer patterns by the second row; its "BayerBG" is our RGGB.
        opencv_name = {"rggb": "bggr", "bggr": "rggb", "gbrg": "grbg", "grbg": "gbrg"}[pattern]
        image = cv2.cvtColor(image, codes[opencv_name])
    return image


def windows(plan: CorrectionPlan) -> Iterator[Window]:
    """The plan's frames, in order, each with its window's events and truth; the session is opened once."""
    with SessionReader(plan.session) as session:
        stream = SessionStream(session)
        first = plan.frames.start if len(plan.frames) else 0
        frames = itertools.islice(stream.frames(first), 0, len(plan.frames) * plan.frames.step, plan.frames.step)
        calibration = plan.calibration
        # Decoding starts just before the first window's events (the clock's inverse, a microsecond early).
        events = _EventWindows(lambda start_rs_us: stream.packets_from(
            float(calibration.rs_time_to_event_us(start_rs_us)) - 1.0), calibration)
        truth = _TruthWindows(session, stream.truth_images(first))
        for index, frame in zip(plan.frames, frames, strict=False):
            timing = RSTiming(frame.exposure_start_ns / 1000.0, plan.line_time_us, frame.exposure_ns / 1000.0,
                              frame.height)
            end = timing.t0_us + timing.window_us
            tolerance_us = TRUTH_TOLERANCE * timing.window_us
            yield Window(index=index, rs=rs_image_u8(frame), events=events.between(timing.t0_us, end),
                         timing=timing, targets_us=tuple(plan.times.in_window(timing.t0_us, end)),
                         host_time_ns=int(frame.host_time_ns or 0),
                         bottom_to_top=frame.readout is ReadoutDirection.BOTTOM_TO_TOP,
                         truth=truth.between(timing.t0_us - tolerance_us, end + tolerance_us))


class _EventWindows:
    """The session's events, mapped, handed out window by window (windows start later and later)."""

    def __init__(self, packets_from, calibration) -> None:
        self._packets_from = packets_from  # start time (RS clock, us) -> decoded packets from just before it
        self._decoded: Iterator[DecodedPacket] | None = None
        self._calibration = calibration
        self._buffer: list[np.ndarray] = []
        self._latest = -np.inf
        self._exhausted = False

    def between(self, start_us: float, end_us: float) -> np.ndarray:
        first, last = start_us - WINDOW_MARGIN_US, end_us + WINDOW_MARGIN_US
        if self._decoded is None:
            self._decoded = iter(self._packets_from(first))
        while not self._exhausted and self._latest < last:
            d = next(self._decoded, None)
            if d is None:
                self._exhausted = True
            elif len(d.cd) and self._calibration.event_time_to_rs_us(float(d.cd["t"].max())) >= first:
                mapped = self._calibration.map_events(d.cd)
                if len(mapped):
                    self._buffer.append(mapped)
                    self._latest = max(self._latest, float(mapped["t"][-1]))
        events = np.concatenate(self._buffer) if self._buffer else np.zeros(0, EVENT_DTYPE)
        # Keep what a later window (which starts later) may still need; drop the rest.
        self._buffer = [events[events["t"] >= first]] if len(events) else []
        return events[(events["t"] >= first) & (events["t"] <= last)]


class _TruthWindows:
    """Simulated GS truth, handed out window by window like the events (none for a real recording)."""

    def __init__(self, session: SessionReader, images: Iterable[tuple[int, np.ndarray]]) -> None:
        has_truth = session.topic_counts().get(messages.TRUTH_IMAGE_TOPIC, 0) > 0
        self._images = iter(images) if has_truth else iter(())
        self._buffer: list[tuple[int, np.ndarray]] = []
        self._exhausted = not has_truth

    def between(self, start_us: float, end_us: float) -> tuple[tuple[int, np.ndarray], ...]:
        while not self._exhausted and (not self._buffer or self._buffer[-1][0] <= end_us * 1000):
            item = next(self._images, None)
            if item is None:
                self._exhausted = True
            else:
                self._buffer.append(item)
        self._buffer = [(t, image) for t, image in self._buffer if t >= start_us * 1000]
        return tuple(sorted(((t, image) for t, image in self._buffer if t <= end_us * 1000), key=lambda x: x[0]))
