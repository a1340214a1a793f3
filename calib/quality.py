"""How good a calibration session was, and what to redo: board coverage of each sensor, residuals per pose,
sync residuals over time, and one verdict.

The residuals alone do not say whether a calibration holds over the whole field: a homography fitted to
corners in three quarters of the view is extrapolated in the fourth. So the corners the fit used are
counted per quarter (and on a 4x4 grid, for the map) of each sensor, views of one held pose are grouped
(consecutive blinks whose corners stayed put), and each pose's transfer error is compared with the others'.
Each finding that calls for another take becomes one line of `redo`, saying where and what; no line means
the session was good. The same facts go into the calibration file (`quality`) and onto the quality page.

Some rigs cannot reach the targets whatever the take: an event sensor too coarse for the board's squares, a
homography target finer than an event pixel, too few board corners; light steps that time the clock or the
drift more loosely than the targets (a monitor that scans its blinks while few of them pair, a short board
phase, few board steps). Each is a `Limit`, named only where the session's own expectation misses a target,
with what in the session makes it so and the accuracy that rig can expect; a homography the session cannot
support at all is refused (`trust_homography`). The expectations are bounds the truth should rarely exceed:
the homography's at its 95th percentile, the clock's and drift's at 3 sigma with the steps of one frame or
blink counted as one.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from calib.homography import expected_transfer_px

__all__ = ["QUARTERS", "TARGETS", "BoardView", "CalibrationQuality", "HomographyTrust", "Limit", "assess_quality",
           "square_px", "trust_homography"]

QUARTERS = ("top-left", "top-right", "bottom-left", "bottom-right")
GRID = 4  # cells per side of the coverage map
MIN_POSES = 4  # a homography from fewer poses leans on too few board positions
_SAME_POSE_PX = 3.0  # median corner movement between two blinks of one held pose
_POSE_OUTLIER = 3.0  # a pose this many times the median transfer error (and over _POSE_FLOOR_PX) is off
_POSE_FLOOR_PX = 0.5
_SYNC_OUTLIER = 6.0  # robust standard deviations
_SYNC_FLOOR_US = 2.0

# What a calibration without the wire is to reach (issue 30): a rig that cannot is named by a Limit.
TARGETS = {"clock_us": 5.0, "drift_ppm": 0.5, "line_pct": 0.05, "homography_px": 0.2}
MIN_SQUARE_EVENT_PX = 20.0  # the 9x6 board is not found (or in few views) in the events below this
EVENT_CORNER_PX = 0.14  # how finely the event side's corners are found (0.08 to 0.2 event px in simulation)
INLIER_PX = 1.5  # fit_homography's RANSAC threshold: corners further off are the fit's outliers
REFUSE_PX = 1.0  # a homography expected worse than this over the RS frame is not written
MIN_TRUSTED_CORNERS = 12  # distinct (pose, corner) pairs: 8 parameters need more than a few
SCANNING_MONITOR_US = 10_000.0  # board bursts spanning this long: the monitor refreshes its blinks row by row
MIN_BOARD_PHASE_S = 5.0  # board blinks over a shorter span: named as the cause when the drift is expected over target
MIN_BOARD_STEPS = 8  # fewer board steps paired: the drift rests on the LED's last second (named as the cause)
_CLUSTER_GAP_US = 20_000.0  # steps closer than this share one frame or blink (and its errors)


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
class Limit:
    """A target this rig cannot meet, whatever the take: which part, why (the rig's own figures), what to expect."""

    name: str  # short: "coarse event sensor", "sub-event-pixel target", "scanning monitor", "short board phase", ...
    part: str  # the calibration part it limits: "homography", "clock", "drift"
    reason: str
    expect: str

    @property
    def line(self) -> str:
        return f"{self.name} ({self.part}): {self.reason}; expect {self.expect}"


@dataclass
class HomographyTrust:
    """What the board views support: the homography's expected error over the RS frame, the rig's event px per
    RS px and board square in event px, and why the homography is refused (None: it is kept)."""

    expected_px: float = float("nan")
    event_px_per_rs_px: float = float("nan")
    square_event_px: float = float("nan")
    poses: int = 0
    corners: int = 0
    refused: str | None = None
    fitted: np.ndarray | None = field(default=None, repr=False)  # a refused fit, for the quality page only


@dataclass
class CalibrationQuality:
    coverage: dict[str, dict]  # sensor -> {"quarters": {name: corners}, "grid": GRIDxGRID counts, "covered_pct"}
    poses: list[PoseQuality] = field(default_factory=list)
    sync: dict = field(default_factory=dict)  # rms_us, max_us, outliers, by_time [[t0_s, t1_s, rms_us, n], ...]
    redo: list[str] = field(default_factory=list)
    limits: list[Limit] = field(default_factory=list)
    refused: dict[str, str] = field(default_factory=dict)  # part -> why it was left out of the file
    expected: dict = field(default_factory=dict)  # figure -> what this session supports (the session's own estimate)

    @property
    def complete(self) -> bool:
        return not self.redo

    @property
    def verdict(self) -> str:
        refused = "".join(f"; {part} REFUSED ({why})" for part, why in self.refused.items())
        limited = f"; LIMITED by the rig: {' | '.join(lim.line for lim in self.limits)}" if self.limits else ""
        if self.redo:
            return "redo: " + "; ".join(self.redo) + refused + limited
        worst = max((p.rms_px for p in self.poses), default=0.0)
        return (f"complete: board corners in every quarter of both sensors, {len(self.poses)} poses (worst "
                f"{worst:.2f} px), sync residual RMS {self.sync.get('rms_us', 0.0):.2f} us" + refused + limited)

    def to_dict(self) -> dict:
        return {"verdict": self.verdict, "complete": self.complete, "redo": list(self.redo),
                "limits": [asdict(lim) for lim in self.limits], "refused": dict(self.refused),
                "expected": self.expected, "coverage": self.coverage, "poses": [asdict(p) for p in self.poses],
                "sync": self.sync}


def assess_quality(views: list[BoardView], homography: np.ndarray | None, rs_size: tuple[int, int],
                   event_size: tuple[int, int], sync=None, line=None, sync_notes: tuple[str, ...] = (), *,
                   trust: HomographyTrust | None = None, board_bursts: dict | None = None,
                   rs_square_px: float | None = None, span_us: tuple[float, float] | None = None,
                   homography_tried: bool = True) -> CalibrationQuality:
    """The session's quality from the board views the homography used, the fitted homography (event -> RS),
    the sync (`calib.time_sync.SyncResult`), the line time (`LineTimeResult` or None), and why a finer sync
    was not had (`sync_notes`, the calibration's own warnings about it).

    The rig's limits come from `trust` (`trust_homography`, computed here when not given), the board's
    bursts in the events (`board_bursts`: {"times": ..., "spans": (starts, ends)}, event clock, us) and the
    board's square in RS px (`rs_square_px`, for a session whose board the events never showed); the clock's
    expected error is the largest over `span_us` (the session's first and last event, event clock, us). Without
    `homography_tried` (the homography was not calibrated from this session) no limit of the board is named."""
    coverage = {"RS camera": _coverage([v.rs_xy for v in views], rs_size),
                "event sensor": _coverage([v.event_xy for v in views], event_size)}
    quality = CalibrationQuality(coverage=coverage)
    if views:
        quality.poses = _poses(views, homography, rs_size)
        quality.redo += _coverage_findings(coverage) + _pose_findings(quality.poses)
    else:
        quality.redo.append("no board view was seen by both cameras: show the blinking board where both see it")
    trust = trust or trust_homography(views, homography, rs_size)
    if trust.refused:
        quality.refused["homography"] = trust.refused
    if homography_tried:  # a sync-only calibration of a rig with its homography says nothing of the board
        quality.limits += _homography_limits(trust, rs_size, event_size, rs_square_px)
    quality.expected.update({k: _rounded(getattr(trust, k)) for k in ("expected_px", "event_px_per_rs_px",
                                                                       "square_event_px")})
    if sync is not None:
        quality.sync = _sync_summary(sync)
        quality.redo += _sync_findings(sync, quality.sync, sync_notes)
        quality.limits += _sync_limits(sync, board_bursts or {}, quality.expected, span_us)
    if line is None or not line.edges_used:  # none, or the camera's own figure from the readout records
        quality.redo.append("no line time was measured: end the session with the blinking LED (100 to 300 us "
                            "exposure)")
    return quality


def _rounded(value: float) -> float | None:
    return round(float(value), 4) if np.isfinite(value) else None


def trust_homography(views: list[BoardView], homography: np.ndarray | None, rs_size: tuple[int, int],
                     board_squares: tuple[int, int] = (9, 6)) -> HomographyTrust:
    """What the board views support, measured from them alone: the homography's expected RMS error over the
    RS frame (one corner per board corner and pose: the blinks of a held pose repeat the same corners), the
    event px per RS px at the frame's centre, the board's square in event px; and why it is refused, when
    the views cannot support it (too few corners, or an expected error over `REFUSE_PX`)."""
    trust = HomographyTrust()
    if not views or homography is None:
        return trust
    groups = _pose_groups(views)
    ev, rs, pose = _pose_corners(groups)
    # The corners the fit kept (its RANSAC threshold): a pose caught mid-move is the fit's outlier, not its error.
    inlier = _transfer_errors(homography, ev, rs) <= INLIER_PX
    ev, rs = ev[inlier], rs[inlier]
    trust.poses, trust.corners = len(np.unique(pose[inlier])), len(ev)
    trust.expected_px = expected_transfer_px(ev, rs, homography, rs_size)
    trust.event_px_per_rs_px = _event_px_per_rs_px(homography, rs_size)
    trust.square_event_px = square_px(views, board_squares[0] - 1)
    covered = _coverage([rs], rs_size)["covered_pct"]
    what = f"{trust.corners} board corners from {trust.poses} pose(s), covering {covered:.0f}% of the RS frame"
    if trust.corners < MIN_TRUSTED_CORNERS:
        trust.refused = f"only {what}; at least {MIN_TRUSTED_CORNERS} corners are needed"
    elif not trust.expected_px <= REFUSE_PX:
        trust.refused = f"{what}: expected {trust.expected_px:.2f} px off over the frame, over {REFUSE_PX:g} px"
    return trust


def _pose_corners(groups: list[list[BoardView]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each pose's corners, averaged over its blinks: (event xy, RS xy, pose index), one row per (pose, id)."""
    ev, rs, pose = [], [], []
    for k, group in enumerate(groups):
        ids = np.concatenate([v.ids for v in group])
        e, r = np.concatenate([v.event_xy for v in group]), np.concatenate([v.rs_xy for v in group])
        for i in np.unique(ids):
            ev.append(e[ids == i].mean(axis=0))
            rs.append(r[ids == i].mean(axis=0))
            pose.append(k)
    return np.array(ev).reshape(-1, 2), np.array(rs).reshape(-1, 2), np.array(pose, int)


def _event_px_per_rs_px(homography: np.ndarray, rs_size) -> float:
    """The event sensor's linear scale against the RS camera's, at the RS frame's centre."""
    inv = np.linalg.inv(homography)
    c = np.array([(rs_size[0] - 1) / 2, (rs_size[1] - 1) / 2, 1.0])
    w = inv[2] @ c
    e = (inv[:2] @ c) / w
    jac = (inv[:2, :2] - np.outer(e, inv[2, :2])) / w
    return float(np.sqrt(abs(np.linalg.det(jac))))


def square_px(views: list[BoardView], columns: int) -> float:
    """The board's square in event px: corner distances over their distances on the board (squares)."""
    per_view = []
    for v in views:
        grid = np.stack([v.ids % columns, v.ids // columns], axis=1).astype(float)
        i, j = np.triu_indices(len(v.ids), 1)
        on_board = np.linalg.norm(grid[i] - grid[j], axis=1)
        if len(i):
            per_view.append(np.median(np.linalg.norm(v.event_xy[i] - v.event_xy[j], axis=1) / on_board))
    return float(np.median(per_view)) if per_view else float("nan")


def _homography_limits(trust: HomographyTrust, rs_size, event_size, rs_square_px: float | None) -> list[Limit]:
    """A board too fine for the event sensor, a target finer than its corners can be found, too few corners."""
    rig = f"events {event_size[0]}x{event_size[1]} behind RS {rs_size[0]}x{rs_size[1]}"
    limits = []
    ratio = trust.event_px_per_rs_px
    bound = min(event_size[0] / rs_size[0], event_size[1] / rs_size[1])  # the events see all of the RS field
    square = trust.square_event_px if np.isfinite(trust.square_event_px) else (
        rs_square_px * bound if rs_square_px else float("nan"))
    unmet = trust.refused or not trust.corners or trust.expected_px > TARGETS["homography_px"]
    if unmet and (square < MIN_SQUARE_EVENT_PX or (not trust.corners and not rs_square_px and bound < 0.5)):
        size = f"board squares of {square:.0f} event px" if np.isfinite(square) else "board squares"
        ratio_text = f"{ratio:.2f}" if np.isfinite(ratio) else f"at most {bound:.2f}"
        limits.append(Limit("coarse event sensor", "homography",
                            f"{size} ({ratio_text} event px per RS px: {rig}), under the "
                            f"{MIN_SQUARE_EVENT_PX:.0f} the board needs to be found in the events",
                            "no homography from this board: show one with fewer, larger squares, or fill the "
                            "view with it" if trust.refused or not trust.corners else
                            f"about {trust.expected_px:.2f} px over the RS frame from the few views found"))
    elif np.isfinite(ratio) and TARGETS["homography_px"] * ratio < EVENT_CORNER_PX:
        floor_rs = EVENT_CORNER_PX / ratio
        expect = max(trust.expected_px, floor_rs)
        limits.append(Limit("sub-event-pixel target", "homography",
                            f"{ratio:.2f} event px per RS px ({rig}): {TARGETS['homography_px']:g} RS px is "
                            f"{TARGETS['homography_px'] * ratio:.2f} event px, finer than the "
                            f"{EVENT_CORNER_PX:g} event px the event side's corners are found to",
                            f"about {expect:.2f} RS px ({expect * ratio:.2f} event px) over the RS frame"))
    elif not trust.refused and trust.expected_px > TARGETS["homography_px"]:
        limits.append(Limit("few board corners", "homography",
                            f"{trust.corners} corners from {trust.poses} poses support no better",
                            f"about {trust.expected_px:.2f} px over the RS frame"))
    return limits


def _sync_limits(sync, bursts: dict, expected: dict, span_us) -> list[Limit]:
    """The clock or drift this session cannot time to the target, named from its own figures: what it expects
    (`_sync_expectation`), and what in the session makes it so (a monitor that scans its blinks, a short board
    phase, few board blinks paired, loose steps). A session whose expectation meets the targets names none."""
    clock_us, drift_ppm = _sync_expectation(sync, span_us)
    expected.update(clock_us=_rounded(clock_us), drift_ppm=_rounded(drift_ppm))
    times = np.asarray(bursts.get("times", ()), float)
    starts, ends = (np.asarray(a, float) for a in bursts.get("spans", ((), ())))
    scan_us = float(np.median(ends - starts)) if len(starts) else 0.0
    phase_s = float(np.ptp(times)) / 1e6 if len(times) > 1 else 0.0
    expected.update(monitor_scan_ms=round(scan_us / 1e3, 2), board_phase_s=round(phase_s, 3))
    method = str(getattr(sync.method, "value", sync.method))
    if method in ("triggers", "sync markers"):  # the wire (or a sync box) times the clock, not the light steps
        return []
    scanning = scan_us >= SCANNING_MONITOR_US
    if method not in _FINE_SYNC:
        name = "scanning monitor" if scanning else "no light-step sync"
        why = (f"the board's monitor scans each blink over {scan_us / 1e3:.0f} ms" if scanning else
               "the board blinks and LED edges in the frames did not pair with bursts in the events")
        return [Limit(name, "clock", f"{why}, and the light-step fit failed", "the clock to 0.2 ms at best")]
    clock_over, drift_over = clock_us > TARGETS["clock_us"], drift_ppm > TARGETS["drift_ppm"]
    if not (clock_over or drift_over):  # NaN (too few residuals to say) compares False: not named
        return []
    steps = getattr(sync, "steps", {}) or {}
    board = int(steps.get("board", 0))
    facts = [f"{board} board steps and {int(steps.get('led', 0))} LED edges paired, residual RMS "
             f"{sync.residual_rms_us:.2f} us"]
    if scanning:
        facts.append(f"the monitor scans each blink over {scan_us / 1e3:.0f} ms")
    if len(times) > 1:
        facts.append(f"board blinks over {phase_s:.1f} s")
    # The cause named first: what the session measured that most limits the steps' span and count.
    if scanning and board < MIN_BOARD_STEPS:
        name = "scanning monitor"
    elif len(times) > 1 and phase_s < MIN_BOARD_PHASE_S:
        name = "short board phase"
    elif board < MIN_BOARD_STEPS:
        name = "few board steps"
    else:
        name = "loose light steps"
    over = " and ".join(w for w, o in ((f"the clock to {clock_us:.1f} us", clock_over),
                                       (f"the drift to {drift_ppm:.2f} ppm", drift_over)) if o)
    return [Limit(name, "clock" if clock_over else "drift",
                  f"this session's light steps time {over} (3 sigma), over the {TARGETS['clock_us']:g} us / "
                  f"{TARGETS['drift_ppm']:g} ppm targets: " + ", ".join(facts),
                  f"the clock within about {clock_us:.1f} us and the drift within {drift_ppm:.2f} ppm")]


def _sync_expectation(sync, span_us=None) -> tuple[float, float]:
    """3 sigma of the clock (largest over `span_us`, else the residuals' span, us) and of the drift (ppm), from
    the residuals of a straight-line fit.

    The steps of one frame or one blink share its errors (one burst, one frame's timing), so the residuals are
    grouped into clusters (steps less than `_CLUSTER_GAP_US` apart) and the cluster-robust (sandwich) variance
    is taken where it exceeds the plain one, which counts every step as independent."""
    r = np.asarray(sync.residuals_us, float)
    t = np.asarray(sync.residual_times_us, float)
    if len(r) < 3 or len(t) != len(r) or np.ptp(t) <= 0:
        return float("nan"), float("nan")
    order = np.argsort(t)
    r, t = r[order], t[order]
    dt = t - t.mean()
    spread = float(np.sum(dt ** 2))
    s = float(np.sqrt(np.sum(r ** 2) / (len(r) - 2)))
    var_mean, var_slope = s ** 2 / len(r), s ** 2 / spread
    cluster = np.r_[0, np.cumsum(np.diff(t) > _CLUSTER_GAP_US)]
    n = int(cluster[-1]) + 1
    if n >= 3:
        correction = n / (n - 2)  # small-sample: the two fitted parameters
        var_mean = max(var_mean, correction * float(np.sum(np.bincount(cluster, r) ** 2)) / len(r) ** 2)
        var_slope = max(var_slope, correction * float(np.sum(np.bincount(cluster, dt * r) ** 2)) / spread ** 2)
    ends = np.asarray(span_us if span_us is not None else (t.min(), t.max()), float)
    clock = np.sqrt(var_mean + np.max((np.r_[ends, t] - t.mean()) ** 2) * var_slope)
    return 3 * float(clock), 3e6 * float(np.sqrt(var_slope))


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
    groups = _pose_groups(views)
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


def _pose_groups(views: list[BoardView]) -> list[list[BoardView]]:
    """Consecutive views of a board that did not move are one pose."""
    groups: list[list[BoardView]] = []
    for view in views:
        if groups and _moved_px(groups[-1][-1], view) <= _SAME_POSE_PX:
            groups[-1].append(view)
        else:
            groups.append([view])
    return groups


def _moved_px(a: BoardView, b: BoardView) -> float:
    common, ia, ib = np.intersect1d(a.ids, b.ids, return_indices=True)
    if len(common) < 4:
        return float("inf")
    return float(np.median(np.linalg.norm(a.rs_xy[ia] - b.rs_xy[ib], axis=1)))


def _transfer_rms(homography: np.ndarray, event_xy: np.ndarray, rs_xy: np.ndarray) -> float:
    return float(np.sqrt(np.mean(_transfer_errors(homography, event_xy, rs_xy) ** 2)))


def _transfer_errors(homography: np.ndarray, event_xy: np.ndarray, rs_xy: np.ndarray) -> np.ndarray:
    p = homography @ np.vstack([event_xy.T, np.ones(len(event_xy))])
    return np.linalg.norm(p[:2] / p[2] - rs_xy.T, axis=0)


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
