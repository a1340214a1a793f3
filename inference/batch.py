"""The one correction driver: sessions cut into frame-range shards, corrected by a runner, written in order.

    jobs = [Job(plan_correction(path, calib, times=times), out / path.stem) for path in sessions]
    result = correct_batch(jobs, InProcessRunner(Unroller.load()), RunSettings())
    for report in result.reports: ...                  # SessionReport; result.failed: ShardFailure

`rig correct` (in-process or on Ray), `rig demo` and `inference.pipeline.correct_session` all run here.
The work unit is a shard: a slice of one session's plan (`CorrectionPlan.split`). A `Runner` loads the
model once per process that runs it and hands shards back in any order, each whole or in pieces in
frame order (`InProcessRunner` here: frame by frame, one shard after another; `inference.ray_runner.
RayRunner`: whole shards from Ray workers). The driver writes each session's outputs in frame order, so
PNGs, MP4, MCAP and rerun files are the same whichever runner made them.

Failures: a shard that fails is reported by name and the others' outputs are still written (with
`stop_at_failure`, its error is raised instead). On any failure raised, Ctrl-C included, every output is
closed first and keeps the frames written before it; one that cannot be closed is a warning
(`SessionOutput.abandon`). Resume: when PNGs are written, a finished shard leaves a marker
(`DIR/shards/`) that a rerun with the same plan, model and tile size trusts: that shard's GS frames are
read back from its PNGs instead of being corrected again.
"""

from __future__ import annotations

import hashlib
import json
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

from drivers.errors import RigError, first_line
from inference.errors import ModelError
from inference.pipeline import RunSettings, SessionOutput, SessionReport, correct_window
from inference.plan import CorrectionPlan
from inference.sinks import gs_png_path
from inference.unroller import Unroller
from inference.windows import Corrected, Window, windows

__all__ = ["BatchResult", "InProcessRunner", "Job", "Runner", "ShardFailure", "ShardOutput", "correct_batch",
           "correct_shard", "corrected_frames"]

DEFAULT_SHARD_FRAMES = 8  # RS frames per shard: 64 GS frames at the default 8 target times


@dataclass(frozen=True)
class Job:
    """One session to correct, and where its outputs go."""

    plan: CorrectionPlan
    out_dir: Path


@dataclass(frozen=True)
class ShardOutput:
    """A piece of a shard as a runner hands it back: its next corrected frames, in frame order.

    A shard comes back in one piece or several; its last piece carries the error that ended it early, if
    any (the frames handed back before it are still written).
    """

    index: int  # the shard's position in the list given to `Runner.run`
    corrected: tuple[Corrected, ...] = ()
    last: bool = True
    error: BaseException | None = None


class Runner(Protocol):
    """What corrects shards: `InProcessRunner` (this process) or `inference.ray_runner.RayRunner` (Ray workers).

    A runner is made with its model loaded (a broken model is refused then, before any session is read),
    once in each process that corrects: this one in-process, each worker's on Ray (this process loads none).
    """

    model: str  # the model file, for the outputs' provenance and the resume markers
    device: str  # where the model runs, for the report
    description: str  # for the command's summary: "in-process, ...", "on Ray, 2 workers (...)"

    def run(self, shards: list[CorrectionPlan], tile: int | None) -> Iterator[ShardOutput]:
        """Every shard's pieces, shards in any order; a shard's failure ends it as its last piece's `error`."""
        ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class ShardFailure:
    name: str  # the shard (`scene.mcap[8:16]`), or the session when its outputs could not be finished
    reason: str  # one line


@dataclass(frozen=True)
class BatchResult:
    reports: tuple[SessionReport, ...] = ()  # in job order: each session whose outputs were finished
    failed: tuple[ShardFailure, ...] = ()
    resumed: tuple[str, ...] = ()  # shards read back from an earlier run


def corrected_frames(unroller: Unroller, shard: CorrectionPlan, tile: int | None) -> Iterator[Corrected]:
    """Every frame of the shard, corrected, in frame order.

    Raises:
        RigError: as `windows` raises; a frame whose correction fails otherwise is a one-line `ModelError`
            naming the session and the frame.
    """
    for window in windows(shard):
        yield _correct_frame(unroller, window, shard, tile)


def correct_shard(unroller: Unroller, shard: CorrectionPlan, tile: int | None) -> list[Corrected]:
    """Every frame of the shard, corrected (a Ray worker's whole job)."""
    return list(corrected_frames(unroller, shard, tile))


def _correct_frame(unroller: Unroller, window: Window, plan: CorrectionPlan, tile: int | None) -> Corrected:
    try:
        return correct_window(unroller, window, tile=tile)
    except RigError:
        raise
    except Exception as error:
        raise ModelError(f"{plan.session}: frame {window.index}: correction failed ({type(error).__name__}: "
                         f"{first_line(error)}); the outputs hold the frames before it") from error


class InProcessRunner:
    """Shards one after another in this process, with one model, handed back frame by frame (so memory holds
    one frame's results, whatever the shard size)."""

    description = "in-process, one shard after another"

    def __init__(self, unroller: Unroller) -> None:
        self.unroller = unroller
        self.model, self.device = unroller.source, unroller.device

    def run(self, shards: list[CorrectionPlan], tile: int | None) -> Iterator[ShardOutput]:
        for k, shard in enumerate(shards):
            try:
                for corrected in corrected_frames(self.unroller, shard, tile):
                    yield ShardOutput(k, (corrected,), last=False)
            except Exception as error:  # noqa: BLE001 - as on Ray: this shard is reported, the others go on
                yield ShardOutput(k, error=error)
            else:
                yield ShardOutput(k)

    def close(self) -> None:
        pass


def correct_batch(jobs: list[Job], runner: Runner, settings: RunSettings = RunSettings(), *,  # noqa: B008 - frozen
                  shard_frames: int = DEFAULT_SHARD_FRAMES, progress: Callable[[int, int], None] | None = None,
                  resume: bool = True, stop_at_failure: bool = False) -> BatchResult:
    """Correct every job's shards with `runner`, writing each session's outputs in frame order.

    `progress(done, total)` counts RS frames. `resume`: trust the markers of shards an earlier run finished,
    and leave markers (PNG outputs only). `stop_at_failure`: raise a shard's error instead of reporting it.

    Raises:
        RigError: with `stop_at_failure`, the first failed shard's error (in-process, a `ModelError` naming
            the frame, or the `RigError` it raised), or a session none of whose frames could be corrected.
        BaseException: whatever the runner or an output raises (Ctrl-C too), as it is. Either way every
            output is closed first, holding the frames written before the failure.
    """
    shards = [(j, shard) for j, job in enumerate(jobs) for shard in job.plan.split(shard_frames)]
    writer = _OrderedWriter(jobs, shards, settings, runner, markers=resume and "png" in settings.outputs,
                            stop_at_failure=stop_at_failure)
    count = _FrameCount([len(shard.frames) for _, shard in shards], progress)
    pieces = None
    try:
        todo = writer.queue_finished_shards()
        count.start(todo)
        pieces = runner.run([shards[k][1] for k in todo], settings.tile)
        for piece in pieces:
            k = todo[piece.index]
            count.add(k, piece)
            writer.ready(k, piece)
        return writer.finish()
    except BaseException:  # Ctrl-C, a runner that breaks, a failure to stop at: what was written stays valid
        writer.abandon()
        raise
    finally:
        if pieces is not None and hasattr(pieces, "close"):
            pieces.close()  # a runner's generator cut short lets go of its shard


class _FrameCount:
    """RS frames done, for `progress(done, total)`: a shard's frames as they come, all of them when it ends."""

    def __init__(self, sizes: list[int], progress: Callable[[int, int], None] | None) -> None:
        self.sizes, self.progress = sizes, progress
        self.total, self.done, self.seen = sum(sizes), 0, {}

    def start(self, todo: list[int]) -> None:
        self.done = self.total - sum(self.sizes[k] for k in todo)  # shards read back count as done
        self._show()

    def add(self, k: int, piece: ShardOutput) -> None:
        seen = self.seen.get(k, 0)
        n = self.sizes[k] - seen if piece.last else len(piece.corrected)
        self.seen[k], self.done = seen + n, self.done + n
        self._show()

    def _show(self) -> None:
        if self.progress is not None:
            self.progress(self.done, self.total)


class _OrderedWriter:
    """Feeds each session's outputs shard after shard in frame order, whatever order shards finish in."""

    def __init__(self, jobs: list[Job], shards: list[tuple[int, CorrectionPlan]], settings: RunSettings,
                 runner: Runner, *, markers: bool, stop_at_failure: bool) -> None:
        self.jobs, self.settings, self.model = jobs, settings, runner.model
        self.markers, self.stop_at_failure = markers, stop_at_failure
        self.owner, self.shards = [j for j, _ in shards], [shard for _, shard in shards]
        self.outputs = [SessionOutput(job.plan, job.out_dir, replace(settings, device=runner.device),
                                      model=runner.model) for job in jobs]
        self.order = [deque(k for k, owner in enumerate(self.owner) if owner == j) for j in range(len(jobs))]
        self.pending: dict[int, list] = {}  # shard -> its pieces (or read-backs) not yet written
        self.made: dict[int, dict[int, int]] = {}  # shard -> GS frames of each RS frame written (its marker)
        self.failed: list[ShardFailure] = []
        self.resumed: list[str] = []

    def queue_finished_shards(self) -> list[int]:
        """Queue the shards an earlier run finished (read back from their PNGs in their turn); the rest, to do."""
        todo = []
        for k, shard in enumerate(self.shards):
            job = self.jobs[self.owner[k]]
            if self.markers and _complete_marker(job, shard, self.settings, self.model) is not None:
                self.resumed.append(shard.name)
                self.ready(k, lambda shard=shard, job=job: ShardOutput(-1, tuple(_read_back(shard, job.out_dir))))
            else:
                todo.append(k)
        return todo

    def ready(self, k: int, piece: ShardOutput | Callable[[], ShardOutput]) -> None:
        """Take a piece of shard k; write every piece that is now next in its session's frame order."""
        self.pending.setdefault(k, []).append(piece)
        order = self.order[self.owner[k]]
        while order and self.pending.get(order[0]):
            ended = False
            for waiting in self.pending.pop(order[0]):
                ended = self._write(order[0], waiting() if callable(waiting) else waiting)
            if ended:
                order.popleft()

    def _write(self, k: int, piece: ShardOutput) -> bool:
        """Write a piece of shard k; True when it was the shard's last."""
        output, made = self.outputs[self.owner[k]], self.made.setdefault(k, {})
        for corrected in piece.corrected:
            output.add(corrected)
            if corrected.gs:
                made[corrected.window.index] = len(corrected.gs)
        if not piece.last:
            return False
        del self.made[k]
        if piece.error is not None:
            self.failed.append(ShardFailure(self.shards[k].name, _one_line(piece.error)))
            if self.stop_at_failure:
                raise piece.error
        elif self.markers:
            _write_marker(self.jobs[self.owner[k]], self.shards[k], self.settings, self.model, made)
        return True

    def abandon(self) -> None:
        """Close every session's outputs (valid up to the last frame written) on the way out of a failure."""
        for output in self.outputs:
            output.abandon()

    def finish(self) -> BatchResult:
        reports = []
        for job, output in zip(self.jobs, self.outputs, strict=True):
            try:
                reports.append(output.finish())
            except RigError as error:
                if self.stop_at_failure:
                    raise
                self.failed.append(ShardFailure(job.plan.session.name, _one_line(error)))
        return BatchResult(tuple(reports), tuple(self.failed), tuple(self.resumed))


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


def _write_marker(job: Job, shard: CorrectionPlan, settings: RunSettings, model: str, made: dict[int, int]) -> None:
    path = _marker_path(job, shard)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps({"shard": shard.name, "fingerprint": _fingerprint(shard, settings, model),
                               "gs_frames": made}) + "\n")
    tmp.replace(path)  # a marker is whole or absent


def _complete_marker(job: Job, shard: CorrectionPlan, settings: RunSettings, model: str) -> dict | None:
    """The shard's marker when its outputs are complete for this very plan, model and tile; else None."""
    path = _marker_path(job, shard)
    if not path.is_file():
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
