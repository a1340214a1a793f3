"""One session's correction, as small steps: plan -> windows -> Unroller -> its outputs and report.

    plan = plan_correction("scene.mcap", "calib.json", times=TargetTimes.parse("8"))   # checks, clock
    report = correct_session(plan, Unroller.load(), "out/")                            # report.json's content

    output = SessionOutput(plan, "out/", RunSettings(), model=unroller.source)        # the steps it drives
    for window in windows(plan):
        output.add(correct_window(unroller, window))
    report = output.finish()                                                           # a SessionReport

For each RS frame, the model makes one GS frame per target time inside its readout window. A frame
without events in its window is skipped with a warning, never passed on uncorrected. Simulated
sessions carry GS truth; then the report has PSNR and SSIM of the RS input and of the output
against it. `inference.batch.correct_batch` is the one driver of these steps (one session or many,
in-process or on Ray); `correct_session` is its one-session, in-process form.
"""

from __future__ import annotations

import json
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from drivers.errors import SessionError, first_line
from inference.plan import CorrectionPlan, TargetTimes, check_calibration, plan_correction
from inference.scoring import SCORE_KEYS, score_frame
from inference.sinks import OUTPUT_KINDS, SinkContext, open_sinks
from inference.unroller import DEFAULT_TILE, Unroller
from inference.windows import Corrected, Window, rs_image_u8, windows

__all__ = ["Corrected", "CorrectionPlan", "RunSettings", "SessionOutput", "SessionReport", "TargetTimes",
           "check_calibration", "correct_session", "correct_window", "plan_correction", "rs_image_u8", "windows"]


@dataclass(frozen=True)
class RunSettings:
    """How a plan is run and written: tile size, which outputs, the MP4's frame rate, the device (for the report)."""

    tile: int | None = DEFAULT_TILE
    outputs: tuple[str, ...] = OUTPUT_KINDS
    video_fps: float = 30.0
    device: str = "cpu"


@dataclass(frozen=True, kw_only=True)
class SessionReport:
    """What one session's correction made (report.json holds the same, as `as_dict()`)."""

    session: str
    calibration: str  # the calibration file (or "calibration" when given as an object)
    model: str
    device: str
    frames: int  # RS frames corrected
    skipped_frames: tuple[int, ...]  # frames without events in their window
    gs_frames: int
    seconds: float
    gs_frames_per_s: float
    line_time_us: float
    clock: dict  # where this session's clock came from (inference.session_clock)
    outputs: dict[str, str]  # output kind -> its file or folder
    per_frame: tuple[dict, ...]  # report.json's record of each corrected frame: frame, targets_us, scores
    session_losses: str | None = None  # what a salvaged session lost
    psnr_rs: float | None = None  # the means over frames with truth (simulated sessions); else None
    psnr_corrected: float | None = None
    ssim_rs: float | None = None
    ssim_corrected: float | None = None
    path: Path  # report.json

    @property
    def out_dir(self) -> Path:
        return self.path.parent

    @property
    def scored(self) -> bool:
        return self.psnr_rs is not None

    def as_dict(self) -> dict:
        """report.json's content (what `rig.report`'s page and comparison video read)."""
        report = {"session": self.session, "calibration": self.calibration, "model": self.model,
                  "device": self.device, "frames": self.frames, "skipped_frames": list(self.skipped_frames),
                  "gs_frames": self.gs_frames, "seconds": self.seconds, "gs_frames_per_s": self.gs_frames_per_s,
                  "line_time_us": self.line_time_us, "clock": self.clock, "outputs": dict(self.outputs),
                  "per_frame": list(self.per_frame)}
        if self.session_losses:
            report["session_losses"] = self.session_losses
        if self.scored:
            report.update({key: getattr(self, key) for key in SCORE_KEYS})
        report["report"] = str(self.path)
        return report


def correct_window(unroller: Unroller, window: Window, *, tile: int | None = DEFAULT_TILE) -> Corrected:
    """The window's GS frames (none when it has no target time, or no events: then it is skipped)."""
    if not window.targets_us or not len(window.readout_events()):
        return Corrected(window, ())
    rs, events = window.rs, window.events
    if window.bottom_to_top:  # the model reads top to bottom: turn the frame and its events over
        rs, events = rs[::-1].copy(), events.copy()
        events["y"] = window.timing.height - 1 - events["y"]
    gs = unroller.correct(rs, events, window.timing, list(window.targets_us), tile=tile)
    return Corrected(window, tuple(g[::-1] if window.bottom_to_top else g for g in gs))


class SessionOutput:
    """Everything one plan writes, fed corrected frames in frame order: the sinks, the scores, report.json."""

    def __init__(self, plan: CorrectionPlan, out_dir: str | Path, settings: RunSettings, *, model: str) -> None:
        self.plan, self.out_dir, self.settings, self.model = plan, Path(out_dir), settings, model
        provenance = {**plan.provenance(), "model": model}
        self._sinks = open_sinks(settings.outputs, self.out_dir, SinkContext(settings.video_fps, provenance,
                                                                                self.out_dir.name))
        self.records: list[dict] = []
        self.skipped: list[int] = []
        self._span = (np.inf, -np.inf)
        self._started = time.perf_counter()

    def add(self, result: Corrected) -> dict | None:
        """Write one frame's results; its report record (None for a frame without target times or events)."""
        window = result.window
        self._span = (min(self._span[0], window.timing.t0_us), max(self._span[1], window.end_us))
        if result.skipped:
            self.skip(window.index)
            return None
        if not result.gs:
            return None
        record = {"frame": window.index, "targets_us": [round(t, 3) for t in window.targets_us], **score_frame(result)}
        for sink in self._sinks:
            sink.add(result)
        self.records.append(record)
        return record

    def skip(self, index: int) -> None:
        self.skipped.append(index)
        warnings.warn(f"{self.plan.session}: frame {index} has no events in its readout window; skipped "
                      "(event stream ended, or the clock calibration is wrong)", stacklevel=3)

    def finish(self) -> SessionReport:
        """Close the outputs and write report.json; the report.

        Raises:
            SessionError: no selected frame could be corrected (no target time or no events in any).
        """
        written = self.close()
        if not self.records and not self.skipped:
            raise SessionError(f"{self.plan.session}: no target time lies inside a selected frame's readout window "
                               f"(the frames span {self._span[0]:.0f} to {self._span[1]:.0f} us on the RS clock)")
        if not self.records:
            raise SessionError(f"{self.plan.session}: no frame could be corrected (no events in any selected frame's "
                               "window: is this the calibration for this session?)")
        report = self._report(written, time.perf_counter() - self._started)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        report.path.write_text(json.dumps(report.as_dict(), indent=2) + "\n")
        return report

    def close(self) -> dict:
        """Finish every sink's file (each one even when another fails to close); {kind: path} of those written.

        Raises:
            Exception: the first sink's failure to close, once every sink was tried.
        """
        written, failures = self._close_sinks()
        if failures:
            raise failures[0][1]
        return written

    def abandon(self) -> None:
        """Close every sink on the way out of a failed run: each file stays valid, holding the frames before it.

        The one failure policy of every correction: a sink that cannot close is a warning (one line, naming the
        output folder and the output), never an error, since the run's own error is the one to raise.
        """
        for kind, error in self._close_sinks()[1]:
            warnings.warn(f"{self.out_dir}: the {kind} output could not be closed after the failure: "
                          f"{first_line(error)}", stacklevel=2)

    def _close_sinks(self) -> tuple[dict, list[tuple[str, Exception]]]:
        written, failures = {}, []
        for sink in self._sinks:
            try:
                if (path := sink.close()) is not None:
                    written[sink.kind] = path
            except Exception as error:  # noqa: BLE001 - every other sink is still closed; the caller decides
                failures.append((sink.kind, error))
        return written, failures

    def _report(self, written: dict, seconds: float) -> SessionReport:
        plan, records = self.plan, sorted(self.records, key=lambda r: r["frame"])
        gs_frames = sum(len(r["targets_us"]) for r in records)
        scored = [r for r in records if "psnr_rs" in r]
        scores = {key: round(float(np.mean([r[key] for r in scored])), 4) for key in SCORE_KEYS} if scored else {}
        return SessionReport(session=str(plan.session), calibration=plan.calibration_source, model=self.model,
                             device=self.settings.device, frames=len(records),
                             skipped_frames=tuple(sorted(self.skipped)), gs_frames=gs_frames, seconds=round(seconds, 2),
                             gs_frames_per_s=round(gs_frames / seconds, 3), line_time_us=plan.line_time_us,
                             clock=plan.clock, outputs={k: str(v) for k, v in written.items()},
                             per_frame=tuple(records), session_losses=plan.session_losses,
                             path=self.out_dir / "report.json", **scores)


def correct_session(plan: CorrectionPlan, unroller: Unroller, out_dir: str | Path,
                    settings: RunSettings = RunSettings(), *,  # noqa: B008 - frozen, so sharing it is safe
                    progress: Callable[[int, int], None] | None = None) -> dict:
    """Correct the plan's frames into `out_dir` in this process: `correct_batch` with one job that stops at
    its first failure; returns report.json's content.

    Raises:
        RigError: as `plan`, `windows` and `SessionOutput.finish` raise; a frame whose correction fails
            otherwise is a one-line `ModelError` naming the session and the frame. Either way the outputs
            are closed first, so the MP4 and MCAP are valid files holding every frame before the failure.
    """
    from inference.batch import InProcessRunner, Job, correct_batch  # the driver imports this module

    result = correct_batch([Job(plan, Path(out_dir))], InProcessRunner(unroller), settings,
                           shard_frames=max(len(plan.frames), 1), progress=progress, resume=False,
                           stop_at_failure=True)
    return result.reports[0].as_dict()
