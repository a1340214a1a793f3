"""The correction plan: which session, with which calibration, which frames, at which target times.

    plan = plan_correction("scene.mcap", "calib.json", times=TargetTimes.parse("8"))
    shards = plan.split(16)          # frame ranges of 16: the unit a distributed run ships

Everything that can be refused is refused here, before any output is written: the session lacking
frames or events, a calibration missing a part or made for another rig. The session's own clock
(`calib.session_sync`) is folded into the plan's calibration, so a shard carries all a worker
needs. A plan is a small frozen dataclass (paths, numbers, the calibration): it pickles.
"""

from __future__ import annotations

import dataclasses
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from calib.calibration import Calibration
from calib.calibration import load as load_calibration
from calib.errors import CalibrationError
from drivers.errors import SessionError
from drivers.interface import RSFrame
from drivers.session import messages
from drivers.session.reader import SessionReader
from drivers.session.stream import SessionStream

__all__ = ["CorrectionPlan", "TargetTimes", "TargetTimesError", "check_calibration", "plan_correction"]


class TargetTimesError(ValueError):
    """Target times that cannot be parsed; `text` is what was given (the CLI names its own flag)."""

    def __init__(self, text: str, problem: str) -> None:
        super().__init__(f"target times {text!r}: {problem}")
        self.text, self.problem = text, problem


@dataclass(frozen=True)
class TargetTimes:
    """Where in each frame's readout window GS frames are made.

    `count` evenly spaced (window start to end), or `fractions` of the window, or `absolute_us`
    times on the RS clock (each goes to the frame whose window holds it).
    """

    count: int | None = None
    fractions: tuple[float, ...] | None = None
    absolute_us: tuple[float, ...] | None = None

    @classmethod
    def parse(cls, text: str, *, absolute: bool = False) -> TargetTimes:
        """'8' (eight evenly spaced), '0,0.5,1' (fractions), or with `absolute`, RS-clock microseconds."""
        parts = [p.strip() for p in str(text).split(",") if p.strip()]
        try:
            values = [float(p) for p in parts]
        except ValueError:
            raise TargetTimesError(text, "not a number or a comma-separated list of numbers") from None
        if not values:
            raise TargetTimesError(text, "give a count (8) or fractions (0,0.5,1)")
        if absolute:
            return cls(absolute_us=tuple(values))
        if len(values) == 1 and "." not in parts[0]:
            if values[0] < 1:
                raise TargetTimesError(text, f"a count must be at least 1, not {parts[0]}")
            return cls(count=int(values[0]))
        if not all(0.0 <= v <= 1.0 for v in values):
            raise TargetTimesError(text, "fractions of the readout window must lie in [0, 1]")
        return cls(fractions=tuple(values))

    def in_window(self, start_us: float, end_us: float) -> list[float]:
        span = end_us - start_us
        if self.absolute_us is not None:
            return [t for t in self.absolute_us if start_us <= t <= end_us]
        fractions = self.fractions if self.fractions is not None else (
            [0.5] if self.count == 1 else np.linspace(0.0, 1.0, self.count).tolist())
        return [start_us + f * span for f in fractions]


def check_calibration(calibration: Calibration, frame: RSFrame, event_size: tuple[int, int], source: str) -> None:
    """Refuse a calibration that cannot belong to this session, before anything is written."""
    if calibration.homography_event_to_rs is None or calibration.clock_scale is None:
        missing = "homography" if calibration.homography_event_to_rs is None else "clock (sync)"
        raise CalibrationError(f"{source}: the calibration has no {missing}; run `rig calibrate all` on a "
                               "calibration session first")
    if tuple(calibration.rs_size) != (frame.width, frame.height):
        raise CalibrationError(f"{source}: calibration is for a {calibration.rs_size[0]}x{calibration.rs_size[1]} "
                               f"RS camera but the session's frames are {frame.width}x{frame.height}: "
                               "calibrate this rig (or pick its calibration file)")
    if tuple(calibration.event_size) != tuple(event_size):
        raise CalibrationError(f"{source}: calibration is for a {calibration.event_size[0]}x"
                               f"{calibration.event_size[1]} event sensor but the session's is "
                               f"{event_size[0]}x{event_size[1]}")


@dataclass(frozen=True)
class CorrectionPlan:
    """What to correct: frames `frames` of `session`, at `times`, with `calibration` (this session's clock)."""

    session: Path
    calibration: Calibration
    frames: range
    times: TargetTimes
    line_time_us: float
    calibration_source: str = "calibration"
    clock: dict = field(default_factory=dict)  # where the clock came from, for the report
    session_losses: str | None = None  # what the session lost (salvaged by `rig recover`), for the report

    @property
    def name(self) -> str:
        """The shard's name in messages: session and frame range."""
        return f"{self.session.name}[{self.frames.start}:{self.frames.stop}]"

    def split(self, frames_per_shard: int) -> list[CorrectionPlan]:
        """The plan cut into consecutive frame ranges of at most `frames_per_shard` frames."""
        n = max(int(frames_per_shard), 1)
        return [dataclasses.replace(self, frames=self.frames[k:k + n]) for k in range(0, len(self.frames), n)]

    def provenance(self) -> dict:
        """What made an output from this plan (the MCAP's `correction` record)."""
        return {"session": str(self.session), "calibration": self.calibration_source, "clock": self.clock,
                "times": dataclasses.asdict(self.times)}


def plan_correction(session: str | os.PathLike, calibration: Calibration | str | os.PathLike, *,
                    times: TargetTimes, frames: slice = slice(None)) -> CorrectionPlan:
    """Check the session against the calibration, sync its clock, and plan frames `frames` at `times`.

    Raises:
        SessionError: the session is unreadable or lacks frames or events.
        CalibrationError: the calibration is missing a part or belongs to another rig.
    """
    session = Path(session)
    source = str(calibration) if not isinstance(calibration, Calibration) else "calibration"
    if not isinstance(calibration, Calibration):
        calibration = load_calibration(calibration)
    from calib.session_sync import session_clock

    with SessionReader(session) as reader:
        total, camera_line_time_us = _check_session(reader, calibration, source)
        selected = _selected_frames(session, total, frames)  # before the clock: that reads the session
        calibration, clock = session_clock(reader, calibration)
        losses = reader.losses()
    _warn_about_clock(session, clock)
    if losses:
        warnings.warn(f"{session} is incomplete ({losses}): frames that lost events are corrected from what "
                      "survived", stacklevel=2)
    line_time_us = calibration.line_time_us or camera_line_time_us
    if calibration.line_time_us is None:
        warnings.warn(f"{source}: no measured line time; using the camera's {line_time_us:.3f} us "
                      "(run `rig calibrate line-time`)", stacklevel=2)
    # A fresh copy: the calibration caches its pixel maps on first use, which a shipped shard need not carry.
    return CorrectionPlan(session=session, calibration=dataclasses.replace(calibration), frames=selected,
                          times=times, line_time_us=line_time_us, calibration_source=source, clock=clock,
                          session_losses=losses)


def _selected_frames(session: Path, total: int, frames: slice) -> range:
    selected = range(total)[frames]
    if not selected:
        asked = f"{'' if frames.start is None else frames.start}:{'' if frames.stop is None else frames.stop}"
        raise SessionError(f"{session}: frames {asked} select none of its {total} RS frames; give a range "
                           f"A:B with 0 <= A < B <= {total}")
    return selected


def _check_session(reader: SessionReader, calibration: Calibration, source: str) -> tuple[int, float]:
    """The session's frame count and camera line time (us), once its frames and events fit the calibration.

    The count comes from the summary and the first frame and packet from the first chunk of each: a
    long capture is not walked (drivers/session/stream.py).
    """
    stream = SessionStream(reader)
    counts = reader.topic_counts()
    if not stream.frame_count():
        raise SessionError(f"{reader.path}: the session has no RS frames to correct")
    if not counts.get(messages.EVENTS_TOPIC):
        raise SessionError(f"{reader.path}: the session has no events; correction needs both cameras")
    packet, frame = next(reader.packets()), next(stream.frames(0))
    check_calibration(calibration, frame, (packet.width, packet.height), source)
    return stream.frame_count(), frame.line_time_ns / 1000.0


def _warn_about_clock(session: Path, clock: dict) -> None:
    if abs(clock.get("calibration_off_by_us", 0.0)) > 1000:
        own = "trigger edges" if clock["source"] == "session triggers" else "content"
        warnings.warn(f"{session}: synced from its own {own}; the calibration's clock is "
                      f"{clock['calibration_off_by_us'] / 1000:+.1f} ms off for this recording (clocks restart "
                      "between recordings)", stacklevel=3)


