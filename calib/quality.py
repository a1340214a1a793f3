"""How good a calibration session was, and what to redo: board coverage of each sensor, residuals per pose,
sync residuals over time, and one verdict.

The residuals alone do not say whether a calibration holds over the whole field: a homography fitted to
corners in three quarters of the view is extrapolated in the fourth. So the corners the fit used are
counted per quarter (and on a 4x4 grid, for the map) of each sensor, views of one held pose are grouped
(consecutive blinks whose corners stayed put), and each pose's transfer error is compared with the others'.
Each finding that calls for another take becomes one line of `redo`, saying where and what; no line means
the session was good. The same facts go into the calibration file (`quality`) and onto the quality page.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

__all__ = ["QUARTERS", "BoardView", "CalibrationQuality", "assess_quality"]

QUARTERS = ("top-left", "top-right", "bottom-left", "bottom-right")
GRID = 4  # cells per side of the coverage map
MIN_POSES = 4  # a homography from fewer poses leans on too few board positions
_SAME_POSE_PX = 3.0  # median corner movement between two blinks of one held pose
_POSE_OUTLIER = 3.0  # a pose this many times the median transfer error (and over _POSE_FLOOR_PX) is off
_POSE_FLOOR_PX = 0.5
_SYNC_OUTLIER = 6.0  # robust standard deviations
_SYNC_FLOOR_US = 2.0


@dataclass
class BoardView:
    """One blink of the board seen by both cameras: its rising burst (event clock, us), the RS frames paired
    with it, and the corners both found (ids, event pixels, RS pixels)."""

    t_on_us: float
    frames: list[int]
    ids: np.ndarray
    event_xy: np.ndarray
    rs_xy: np.ndarray

    @property
    def corners(self) -> int:
        return len(self.ids)


@dataclass
class PoseQuality:
    index: int
    t_s: tuple[float, float]  # first and last blink, s from the first board view
    views: int
    corners: int
    rms_px: float  # transfer error (event -> RS through the fitted homography) over the pose's corners
    where: str  # the RS quarter of the board's centre


@dataclass
class CalibrationQuality:
    coverage: dict[str, dict]  # sensor -> {"quarters": {name: corners}, "grid": GRIDxGRID counts, "covered_pct"}
    poses: list[PoseQuality] = field(default_factory=list)
    sync: dict = field(default_factory=dict)  # rms_us, max_us, outliers, by_time [[t0_s, t1_s, rms_us, n], ...]
    redo: list[str] = field(default_factory=list)

    @property
    def complete(self) -> bool:
        return not self.redo

    @property
    def verdict(self) -> str:
        if self.redo:
            return "redo: " + "; ".join(self.redo)
        worst = max((p.rms_px for p in self.poses), default=0.0)
        return (f"complete: board corners in every quarter of both sensors, {len(self.poses)} poses (worst "
                f"{worst:.2f} px), sync residual RMS {self.sync.get('rms_us', 0.0):.2f} us")

    def to_dict(self) -> dict:
        return {"verdict": self.verdict, "complete": self.complete, "redo": list(self.redo),
                "coverage": self.coverage, "poses": [asdict(p) for p in self.poses], "sync": self.sync}


def assess_quality(views: list[BoardView], homography: np.ndarray | None, rs_size: tuple[int, int],
                   event_size: tuple[int, int], sync=None, line=None,
                   sync_notes: tuple[str, ...] = ()) -> CalibrationQuality:
    """The session's quality from the board views the homography used, the fitted homography (event -> RS),
    the sync (`calib.time_sync.SyncResult`), the line time (`LineTimeResult` or None), and why a finer sync
    was not had (`sync_notes`, the calibration's own warnings about it)."""
    coverage = {"RS camera": _coverage([v.rs_xy for v in views], rs_size),
                "event sensor": _coverage([v.event_xy for v in views], event_size)}
    quality = CalibrationQuality(coverage=coverage)
    if views:
        quality.poses = _poses(views, homography, rs_size)
        quality.redo += _coverage_findings(coverage) + _pose_findings(quality.poses)
    else:
        quality.redo.append("no board view was seen by both cameras: show the blinking board where both see it")
    if sync is not None:
        quality.sync = _sync_summary(sync)
        quality.redo += _sync_findings(sync, quality.sync, sync_notes)
    if line is None or not line.edges_used:  # none, or the camera's own figure from the readout records
        quality.redo.append("no line time was measured: end the session with the blinking LED (100 to 300 us "
                            "exposure)")
    return quality


def _coverage(points: list[np.ndarray], size: tuple[int, int]) -> dict:
    w, h = size
    xy = np.concatenate(points) if points else np.zeros((0, 2))
    right, low = xy[:, 0] >= w / 2, xy[:, 1] >= h / 2
    masks = {"top-left": ~right & ~low, "top-right": right & ~low, "bottom-left": ~right & low,
             "bottom-right": right & low}
    gx = np.clip((xy[:, 0] / w * GRID).astype(int), 0, GRID - 1)
    gy = np.clip((xy[:, 1] / h * GRID).astype(int), 0, GRID - 1)
    grid = np.zeros((GRID, GRID), int)
    np.add.at(grid, (gy, gx), 1)
    return {"size": [int(w), int(h)], "quarters": {q: int(masks[q].sum()) for q in QUARTERS},
            "grid": grid.tolist(), "covered_pct": round(100.0 * float((grid > 0).mean()), 1)}


def _poses(views: list[BoardView], homography: np.ndarray | None, rs_size) -> list[PoseQuality]:
    """Consecutive views of a board that did not move are one pose."""
    groups: list[list[BoardView]] = []
    for view in views:
        if groups and _moved_px(groups[-1][-1], view) <= _SAME_POSE_PX:
            groups[-1].append(view)
        else:
            groups.append([view])
    t0 = views[0].t_on_us
    poses = []
    for k, group in enumerate(groups):
        ev = np.concatenate([v.event_xy for v in group])
        rs = np.concatenate([v.rs_xy for v in group])
        rms = _transfer_rms(homography, ev, rs) if homography is not None else float("nan")
        centre = rs.mean(axis=0)
        poses.append(PoseQuality(index=k, t_s=(round((group[0].t_on_us - t0) / 1e6, 3),
                                               round((group[-1].t_on_us - t0) / 1e6, 3)),
                                 views=len(group), corners=int(len(rs)), rms_px=round(rms, 4),
                                 where=_quarter(centre, rs_size)))
    return poses


def _moved_px(a: BoardView, b: BoardView) -> float:
    common, ia, ib = np.intersect1d(a.ids, b.ids, return_indices=True)
    if len(common) < 4:
        return float("inf")
    return float(np.median(np.linalg.norm(a.rs_xy[ia] - b.rs_xy[ib], axis=1)))


def _transfer_rms(homography: np.ndarray, event_xy: np.ndarray, rs_xy: np.ndarray) -> float:
    p = homography @ np.vstack([event_xy.T, np.ones(len(event_xy))])
    return float(np.sqrt(np.mean(np.sum((p[:2] / p[2] - rs_xy.T) ** 2, axis=0))))


def _quarter(xy: np.ndarray, size) -> str:
    return f"{'bottom' if xy[1] >= size[1] / 2 else 'top'}-{'right' if xy[0] >= size[0] / 2 else 'left'}"


def _coverage_findings(coverage: dict) -> list[str]:
    return [f"no board corners in the {quarter} quarter of the {sensor}: add a pose there"
            for sensor, c in coverage.items() for quarter in QUARTERS if c["quarters"][quarter] == 0]


def _pose_findings(poses: list[PoseQuality]) -> list[str]:
    found = []
    if len(poses) < MIN_POSES:
        found.append(f"only {len(poses)} board poses: hold the board still in at least {MIN_POSES} (better 6) "
                     "poses over the whole field")
    rms = np.array([p.rms_px for p in poses])
    if len(poses) >= 3 and np.isfinite(rms).all():
        for pose in poses:
            others = np.median([p.rms_px for p in poses if p is not pose])
            if pose.rms_px > max(_POSE_OUTLIER * others, _POSE_FLOOR_PX):
                found.append(f"pose {pose.index + 1} ({pose.where}, {pose.t_s[0]:.1f} to {pose.t_s[1]:.1f} s into "
                             f"the board views) is off: {pose.rms_px:.2f} px against {others:.2f} px for the "
                             "others; redo it, holding the board still while it blinks")
    return found


def _sync_summary(sync) -> dict:
    r = np.asarray(sync.residuals_us, float)
    at = np.asarray(sync.residual_times_us, float)
    summary = {"method": str(getattr(sync.method, "value", sync.method)), "pairs": int(len(r)),
               "rms_us": round(float(np.sqrt(np.mean(r ** 2))), 4) if len(r) else 0.0,
               "max_us": round(float(np.abs(r).max()), 4) if len(r) else 0.0, "outliers": 0, "by_time": []}
    if len(r) >= 3:
        centre = np.median(r)
        spread = 1.4826 * np.median(np.abs(r - centre))
        outlying = np.abs(r - centre) > max(_SYNC_OUTLIER * spread, _SYNC_FLOOR_US)
        summary["outliers"] = int(outlying.sum())
    if len(at) == len(r) and len(r):
        edges = np.linspace(at.min(), at.max() + 1e-6, min(10, len(r)) + 1)
        for lo, hi in zip(edges[:-1], edges[1:], strict=True):
            inside = (at >= lo) & (at < hi)
            if inside.any():
                summary["by_time"].append([round((lo - at.min()) / 1e6, 3), round((hi - at.min()) / 1e6, 3),
                                           round(float(np.sqrt(np.mean(r[inside] ** 2))), 4), int(inside.sum())])
    return summary


_FINE_SYNC = ("triggers", "sync markers", "light steps")  # microseconds; the others are 0.2 ms to tens of ms


def _sync_findings(sync, summary: dict, notes: tuple[str, ...]) -> list[str]:
    found = []
    if summary["method"] not in _FINE_SYNC:
        why = f" ({'; '.join(notes)})" if notes else ""
        found.append(f"the clock is from {summary['method']} only, good to 0.2 ms at best, not microseconds{why}: "
                     "wire ExposureActive to Trigger In, or record the blinking board and LED again")
    if summary["outliers"]:
        worst = next((b for b in summary["by_time"] if b[2] == max(x[2] for x in summary["by_time"])), None)
        when = f", worst {worst[0]:.1f} to {worst[1]:.1f} s into the pairs" if worst else ""
        found.append(f"{summary['outliers']} of {summary['pairs']} sync pairs are outliers (up to "
                     f"{summary['max_us']:.1f} us{when}): check the trigger wiring for noise, or re-record")
    return found
