"""Batch correction: many sessions, each cut into frame-range shards, corrected in-process or on Ray.

    jobs = [Job(plan_correction(path, calib, times=times), out / path.stem) for path in sessions]
    result = correct_batch(jobs, InProcessRunner(Unroller.load()), RunSettings())

The work unit is a shard: a slice of one session's plan (`CorrectionPlan.split`). A runner
corrects shards and hands them back in any order (`InProcessRunner` here, one after another;
`inference.ray_runner.RayRunner` on a Ray cluster); the driver writes each session's outputs in
frame order, so PNGs, MP4, MCAP and rerun files are the same whichever runner made them. A shard
that fails is reported by name and the others' outputs are still written. When PNGs are written, a
finished shard leaves a marker (`DIR/shards/`) that a rerun with the same plan, model and tile
size trusts: that shard's GS frames are read back from its PNGs instead of being corrected again.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import cv2
import numpy as np

from drivers.errors import RigError
from inference.pipeline import RunSettings, SessionOutput, correct_window
from inference.plan import CorrectionPlan
from inference.sinks import gs_png_path
from inference.unroller import Unroller
from inference.windows import Corrected, windows

__all__ = ["BatchResult", "InProcessRunner", "Job", "correct_batch", "correct_shard"]

DEFAULT_SHARD_FRAMES = 8  # RS frames per shard: 64 GS frames at the default 8 target times


@dataclass(frozen=True)
class Job:
    """One session to correct, and where its outputs go."""

    plan: CorrectionPlan
    out_dir: Path


@dataclass
class BatchResult:
    reports: dict[str, dict] = field(default_factory=dict)  # output folder -> its session's report
    failed: list[tuple[str, str]] = field(default_factory=list)  # (shard or session name, one-line reason)
    resumed: list[str] = field(default_factory=list)  # shards read back from an earlier run


def correct_shard(unroller: Unroller, shard: CorrectionPlan, tile: int | None) -> list[Corrected]:
    """Every frame of the shard, corrected (a worker's whole job)."""
    return [correct_window(unroller, window, tile=tile) for window in windows(shard)]


class InProcessRunner:
    """Shards one after another in this process, with one model."""

    description = "in-process, one shard after another"

    def __init__(self, unroller: Unroller) -> None:
        self.unroller = unroller
        self.model, self.device = unroller.source, unroller.device

    def run(self, shards: list[CorrectionPlan], tile: int | None) -> Iterator[tuple[int, list | Exception]]:
        for k, shard in enumerate(shards):
            try:
                yield k, correct_shard(self.unroller, shard, tile)
            except Exception as error:  # noqa: BLE001 - as on Ray: this shard is reported, the others go on
                yield k, error

    def close(self) -> None:
        pass


def correct_batch(jobs: list[Job], runner, settings: RunSettings = RunSettings(), *,  # noqa: B008 - frozen
                  shard_frames: int = DEFAULT_SHARD_FRAMES, progress: Callable[[int], None] | None = None
                  ) -> BatchResult:
    """Correct every job's shards with `runner`, writing each session's outputs in frame order."""
    shards = [(j, shard) for j, job in enumerate(jobs) for shard in job.plan.split(shard_frames)]
    writer = _OrderedWriter(jobs, shards, settings, runner)
    todo = []
    for k, (j, shard) in enumerate(shards):
        marker = _complete_marker(jobs[j], shard, settings, runner.model)
        if marker is None:
            todo.append(k)
        else:
            writer.ready(k, lambda s=shard, j=j: _read_back(s, jobs[j].out_dir))
            writer.result.resumed.append(shard.name)
            progress and progress(len(shard.frames))
    try:
        for position, outcome in runner.run([shards[k][1] for k in todo], settings.tile):
            k = todo[position]
            writer.ready(k, outcome)
            progress and progress(len(shards[k][1].frames))
    except BaseException:  # Ctrl-C or a runner that breaks: what was written stays a valid file
        writer.abandon()
        raise
    return writer.finish()


class _OrderedWriter:
    """Feeds each session's outputs shard after shard in frame order, whatever order shards finish in."""

    def __init__(self, jobs: list[Job], shards: list[tuple[int, CorrectionPlan]], settings: RunSettings,
                 runner) -> None:
        self.jobs, self.shards, self.settings, self.runner = jobs, [s for _, s in shards], settings, runner
        self.outputs = {j: SessionOutput(job.plan, job.out_dir, replace(settings, device=runner.device),
                                         model=runner.model) for j, job in enumerate(jobs)}
        self.order = {j: [k for k, (owner, _) in enumerate(shards) if owner == j] for j in range(len(jobs))}
        self.pending: dict[int, object] = {}
        self.result = BatchResult()

    def ready(self, k: int, outcome) -> None:
        self.pending[k] = outcome
        for j, order in self.order.items():
            while order and order[0] in self.pending:
                self._write(j, order.pop(0))

    def _write(self, j: int, k: int) -> None:
        outcome, shard = self.pending.pop(k), self.shards[k]
        if callable(outcome):
            outcome = outcome()
        if isinstance(outcome, BaseException):
            self.result.failed.append((shard.name, _one_line(outcome)))
            return
        output = self.outputs[j]
        for corrected in outcome:
            output.add(corrected)
        if "png" in self.settings.outputs:
            _write_marker(self.jobs[j], shard, self.settings, self.runner.model, outcome)

    def abandon(self) -> None:
        """Close every session's outputs (valid up to the last frame written) on the way out of a failure."""
        for output in self.outputs.values():
            try:
                output.close()
            except Exception:  # noqa: BLE001, S110 - the failure being raised matters more than a close error
                pass

    def finish(self) -> BatchResult:
        for j, output in self.outputs.items():
            try:
                self.result.reports[str(self.jobs[j].out_dir)] = output.finish()
            except RigError as error:
                self.result.failed.append((self.jobs[j].plan.session.name, _one_line(error)))
        return self.result


def _one_line(error: BaseException) -> str:
    text = str(error).strip().splitlines()
    if isinstance(error, RigError) and text:
        return text[0]
    return f"{type(error).__name__}: {text[-1] if text else ''}"


# --- markers of finished shards ------------------------------------------------------------------

def _fingerprint(shard: CorrectionPlan, settings: RunSettings, model: str) -> str:
    """What a shard's outputs depend on: the plan (calibration and clock included), the model and the tile size."""
    model_path = Path(model)
    stat = model_path.stat() if model_path.is_file() else None
    values = {f.name: getattr(shard.calibration, f.name) for f in fields(shard.calibration)}  # not its caches
    calibration = {k: v.tolist() if isinstance(v, np.ndarray) else v for k, v in values.items()}
    described = {"plan": shard.provenance(), "frames": [shard.frames.start, shard.frames.stop, shard.frames.step],
                 "calibration": calibration, "line_time_us": shard.line_time_us, "tile": settings.tile,
                 "model": [model, stat.st_size if stat else None, stat.st_mtime_ns if stat else None]}
    return hashlib.sha256(json.dumps(described, sort_keys=True, default=str).encode()).hexdigest()


def _marker_path(job: Job, shard: CorrectionPlan) -> Path:
    return job.out_dir / "shards" / f"{shard.frames.start:06d}-{shard.frames.stop:06d}.json"


def _write_marker(job: Job, shard: CorrectionPlan, settings: RunSettings, model: str, results: list) -> None:
    path = _marker_path(job, shard)
    path.parent.mkdir(parents=True, exist_ok=True)
    frames = {r.window.index: len(r.gs) for r in results if r.gs}
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps({"shard": shard.name, "fingerprint": _fingerprint(shard, settings, model),
                               "gs_frames": frames}) + "\n")
    tmp.replace(path)  # a marker is whole or absent


def _complete_marker(job: Job, shard: CorrectionPlan, settings: RunSettings, model: str) -> dict | None:
    """The shard's marker when its outputs are complete for this very plan, model and tile; else None."""
    path = _marker_path(job, shard)
    if "png" not in settings.outputs or not path.is_file():
        return None
    try:
        marker = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if (not isinstance(marker, dict) or not isinstance(marker.get("gs_frames"), dict)
            or marker.get("fingerprint") != _fingerprint(shard, settings, model)):
        return None  # not a marker we wrote for this plan: the shard is corrected again
    frames_dir = job.out_dir / "frames"
    pngs = all(gs_png_path(frames_dir, int(i), k).is_file() for i, n in marker["gs_frames"].items() for k in range(n))
    return marker if pngs else None


def _read_back(shard: CorrectionPlan, out_dir: Path) -> list[Corrected]:
    """A finished shard's results from its PNGs and the session (no model run), for the other outputs."""
    results = []
    for window in windows(shard):
        gs = []
        for k in range(len(window.targets_us)):
            image = cv2.imread(str(gs_png_path(out_dir / "frames", window.index, k)), cv2.IMREAD_UNCHANGED)
            if image is None:
                break
            gs.append(image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2RGB))
        results.append(Corrected(window, tuple(gs)))
    return results
