"""Offline RS correction of a recorded session, as small steps: plan -> windows -> Unroller -> sinks.

    plan = plan_correction("scene.mcap", "calib.json", times=TargetTimes.parse("8"))   # checks, clock
    report = correct_session(plan, Unroller.load(), "out/")                            # or step by step:

    output = SessionOutput(plan, "out/", RunSettings(), model=unroller.source)
    for window in windows(plan):
        output.add(correct_window(unroller, window))
    report = output.finish()

For each RS frame, the model makes one GS frame per target time inside its readout window. A frame
without events in its window is skipped with a warning, never passed on uncorrected. Simulated
sessions carry GS truth; then the report has PSNR and SSIM of the RS input and of the output
against it. `inference.batch` runs the same steps over many sessions and shards (on Ray or not).
"""

from __future__ import annotations

import dataclasses
import json
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from drivers.errors import RigError, SessionError, first_line
from inference.errors import ModelError
from inference.plan import CorrectionPlan, TargetTimes, check_calibration, plan_correction
from inference.scoring import SCORE_KEYS, score_frame
from inference.sinks import OUTPUT_KINDS, SinkContext, open_sinks
from inference.unroller import DEFAULT_TILE, Unroller
from inference.windows import Corrected, Window, rs_image_u8, windows

__all__ = ["Corrected", "CorrectionPlan", "RunSettings", "SessionOutput", "TargetTimes", "check_calibration",
           "correct_session", "correct_window", "plan_correction", "rs_image_u8", "windows"]


@dataclass(frozen=True)
class RunSettings:
    """How a plan is run and written: tile size, which outputs, the MP4's frame rate, the device (for the report)."""

    tile: int | None = DEFAULT_TILE
    outputs: tuple[str, ...] = OUTPUT_KINDS
    video_fps: float = 30.0
    device: str = "cpu"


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

    def finish(self) -> dict:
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
        return self._write_report(written, time.perf_counter() - self._started)

    def close(self) -> dict:
        """Finish every sink's file (each one even when another fails to close); {kind: path} of those written.

        Also the way out of a failed run: an MP4 or MCAP closed here is valid up to the last frame added.
        """
        written, failure = {}, None
        for sink in self._sinks:
            try:
                if (path := sink.close()) is not None:
                    written[sink.kind] = path
            except Exception as error:  # noqa: BLE001 - the other sinks are closed first, then it is raised
                failure = failure or error
        if failure is not None:
            raise failure
        return written

    def _write_report(self, written: dict, seconds: float) -> dict:
        plan, records = self.plan, sorted(self.records, key=lambda r: r["frame"])
        gs_frames = sum(len(r["targets_us"]) for r in records)
        report = {"session": str(plan.session), "calibration": plan.calibration_source, "model": self.model,
                  "device": self.settings.device, "frames": len(records), "skipped_frames": sorted(self.skipped),
                  "gs_frames": gs_frames, "seconds": round(seconds, 2),
                  "gs_frames_per_s": round(gs_frames / seconds, 3),
                  "line_time_us": plan.line_time_us, "clock": plan.clock,
                  "outputs": {k: str(v) for k, v in written.items()}, "per_frame": records}
        if plan.session_losses:
            report["session_losses"] = plan.session_losses
        scored = [r for r in records if "psnr_rs" in r]
        for key in SCORE_KEYS if scored else ():
            report[key] = round(float(np.mean([r[key] for r in scored])), 4)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        report["report"] = str(self.out_dir / "report.json")
        (self.out_dir / "report.json").write_text(json.dumps(report, indent=2) + "\n")
        return report


def correct_session(plan: CorrectionPlan, unroller: Unroller, out_dir: str | Path,
                    settings: RunSettings = RunSettings(), *,  # noqa: B008 - frozen, so sharing it is safe
                    progress: Callable[[int, int], None] | None = None) -> dict:
    """Correct the plan's frames into `out_dir` in this process; returns the report (also report.json).

    Raises:
        RigError: as `plan`, `windows` and `SessionOutput.finish` raise; a frame whose correction fails
            otherwise is a one-line `ModelError` naming the session and the frame. Either way the outputs
            are closed first, so the MP4 and MCAP are valid files holding every frame before the failure.
    """
    output = SessionOutput(plan, out_dir, dataclasses.replace(settings, device=unroller.device),
                           model=unroller.source)
    try:
        for done, window in enumerate(windows(plan)):
            output.add(_correct_frame(unroller, window, plan, settings.tile))
            if progress:
                progress(done + 1, len(plan.frames))
    except BaseException:  # Ctrl-C too: what was written stays a valid file
        _close_after_failure(output)
        raise
    return output.finish()


def _correct_frame(unroller: Unroller, window: Window, plan: CorrectionPlan, tile: int | None) -> Corrected:
    """`correct_window`, with a failure that is not already a RigError as one line naming the session and frame."""
    try:
        return correct_window(unroller, window, tile=tile)
    except RigError:
        raise
    except Exception as error:
        raise ModelError(f"{plan.session}: frame {window.index}: correction failed ({type(error).__name__}: "
                         f"{first_line(error)}); the outputs hold the frames before it") from error


def _close_after_failure(output: SessionOutput) -> None:
    """Close the outputs of a run that failed (a sink that cannot close is warned about: the run's error is raised)."""
    try:
        output.close()
    except Exception as error:  # noqa: BLE001 - the run's own error is the one to raise
        warnings.warn(f"{output.out_dir}: an output could not be closed after the failure: {first_line(error)}",
                      stacklevel=3)
