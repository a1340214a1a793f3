"""Beam-splitter homography (event pixels -> RS pixels) from a blinking ChArUco board.

The board is shown on a monitor, alternating with a black screen a few times per second, and held
in several poses. RS frames show it directly. The event camera sees each blink as bursts of
events; summing the ON events of a rising burst and the OFF events of the next falling burst
gives an image in which white squares (bigger log-intensity change) are brighter than black ones.
The reflected path mirrors that image, and ArUco markers are not mirror-invariant, so the board
is looked for in both the image and its mirror; corners found in the mirror are mapped back.
Corner pairs from all poses are pooled, and RANSAC (not OpenCV's USAC estimators, which reject
orientation-reversing samples) then a least-squares refit on the inliers give the homography.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import cv2
import numpy as np

from calib.errors import CalibrationError
from calib.line_time import led_edges

__all__ = ["BoardSpec", "HomographyResult", "blink_views", "detect_board", "expected_transfer_px", "fit_homography"]


@dataclass(frozen=True)
class BoardSpec:
    """A ChArUco board: squares (x, y), ArUco dictionary, marker side as a fraction of the square."""

    squares: tuple[int, int] = (9, 6)
    dictionary: str = "DICT_4X4_50"
    marker_ratio: float = 0.75

    @classmethod
    def parse(cls, text: str) -> BoardSpec:
        """`charuco:9x6:DICT_4X4_50:0.75` (the default board)."""
        m = re.fullmatch(r"charuco:(\d+)x(\d+):(DICT_\w+):([0-9.]+)", text.strip())
        if not m or not hasattr(cv2.aruco, m.group(3)):
            raise CalibrationError(f"board {text!r}: expected charuco:COLSxROWS:DICT_NAME:MARKER_RATIO, "
                                   "e.g. charuco:11x8:DICT_5X5_100:0.7")
        ratio = float(m.group(4))
        if not 0.2 < ratio < 0.95:
            raise CalibrationError(f"board {text!r}: marker ratio must be between 0.2 and 0.95")
        return cls((int(m.group(1)), int(m.group(2))), m.group(3), ratio)

    def board(self):
        aruco = cv2.aruco
        return aruco.CharucoBoard(self.squares, 1.0, self.marker_ratio,
                                  aruco.getPredefinedDictionary(getattr(aruco, self.dictionary)))

    def image(self, size: tuple[int, int]) -> np.ndarray:
        """The board as an 8-bit image of `size` = (width, height) to show on the monitor."""
        return self.board().generateImage(size, marginSize=max(size) // 40, borderBits=1)


def detect_board(gray: np.ndarray, spec: BoardSpec, *, mirrored: bool | None = None, refine_sigma: float = 2.0,
                 refine_window: int = 5) -> tuple[np.ndarray, np.ndarray, bool]:
    """ChArUco corners in an 8-bit image: (ids (N,), corners (N, 2) in this image's pixels, mirrored).

    With `mirrored=None` both the image and its left-right mirror are tried; corners found in the
    mirror are mapped back to the original pixel coordinates. Corners are then refined on a
    smoothed copy (`refine_sigma` px): on the event cameras' nearly binary images this averages the
    pixel staircase along each edge, which cut the transfer error about four-fold in simulation.
    """
    if gray.ndim == 3:
        gray = cv2.cvtColor(gray, cv2.COLOR_RGB2GRAY)
    if gray.dtype != np.uint8:
        gray = (gray / max(float(gray.max()), 1.0) * 255).astype(np.uint8)
    detector = cv2.aruco.CharucoDetector(spec.board())
    params = detector.getDetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    detector.setDetectorParameters(params)
    best = (np.zeros(0, np.int32), np.zeros((0, 2), np.float32), False)
    for flip in ((False, True) if mirrored is None else (mirrored,)):
        img = cv2.flip(gray, 1) if flip else gray
        corners, ids, _, _ = detector.detectBoard(img)
        if ids is None or len(ids) <= len(best[0]):
            continue
        corners = corners.reshape(-1, 2).astype(np.float64)
        if flip:
            corners[:, 0] = (gray.shape[1] - 1) - corners[:, 0]
        best = (ids.reshape(-1), corners, flip)
    if len(best[0]) and refine_sigma > 0:
        smooth = cv2.GaussianBlur(gray.astype(np.float32), (0, 0), refine_sigma)
        criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 0.001)
        refined = cv2.cornerSubPix(smooth, best[1].astype(np.float32).reshape(-1, 1, 2),
                                   (refine_window, refine_window), (-1, -1), criteria)
        best = (best[0], refined.reshape(-1, 2).astype(np.float64), best[2])
    return best


def blink_views(cd: np.ndarray, width: int, height: int, *, edges: tuple[np.ndarray, np.ndarray] | None = None,
                spans: tuple[np.ndarray, np.ndarray] | None = None,
                burst_us: int = 3000) -> list[tuple[float, np.ndarray]]:
    """One 8-bit image per blink of the board: (time of the rising burst in us, image).

    Args:
        edges: (times, polarities) of the board's blink bursts; found in `cd` when not given.
        spans: (starts, ends) of those bursts: a refreshing monitor's blink lasts as long as its scan,
            and each view takes all of it. Without spans, `burst_us` either side of each burst's time.
    """
    times, polarity = edges if edges is not None else led_edges(cd, bin_us=200, min_fraction=0.2)
    starts, ends = spans if spans is not None else (times - burst_us, times + burst_us)
    views = []
    t = cd["t"]
    for k in np.flatnonzero(polarity == 1):
        t_on = times[k]
        later_off = np.flatnonzero((polarity == 0) & (times > t_on))
        img = np.zeros((height, width), np.float32)
        for j, pol in [(k, 1)] + ([(later_off[0], 0)] if len(later_off) else []):
            lo, hi = np.searchsorted(t, [starts[j], ends[j]])
            sel = cd[lo:hi]
            sel = sel[sel["p"] == pol]
            np.add.at(img, (sel["y"], sel["x"]), 1.0)
        img = cv2.GaussianBlur(img, (0, 0), 0.7)
        top = np.percentile(img, 99.5)
        if top <= 0:
            continue
        views.append((float(t_on), np.clip(img / top * 255, 0, 255).astype(np.uint8)))
    return views


@dataclass
class HomographyResult:
    homography_event_to_rs: np.ndarray
    mirrored: bool
    correspondences: int
    inliers: int
    rms_px: float
    poses: int
    residuals: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 2)))
    points_rs: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 2)))

    def to_dict(self) -> dict:
        return {"mirrored": self.mirrored, "correspondences": self.correspondences, "inliers": self.inliers,
                "rms_px": self.rms_px, "poses": self.poses}


def fit_homography(pairs: list[tuple[np.ndarray, np.ndarray]], *, method: str = "ransac",
                   threshold_px: float = 1.5) -> HomographyResult:
    """Fit event -> RS from per-view corner pairs [(event_xy (N, 2), rs_xy (N, 2)), ...]."""
    pairs = [p for p in pairs if len(p[0])]
    if not pairs:
        raise CalibrationError("the board was not found in both cameras at the same time: check that the "
                               "monitor is in both views and blinking")
    ev = np.concatenate([p[0] for p in pairs]).astype(np.float64)
    rs = np.concatenate([p[1] for p in pairs]).astype(np.float64)
    if len(ev) < 8:
        raise CalibrationError(f"only {len(ev)} board corners matched between the cameras; at least 8 are needed")
    mirrored = False
    # Estimate on the un-mirrored view (x -> -x), then compose the flip back in.
    flip = np.diag([-1.0, 1.0, 1.0])
    flipped_ev = ev * np.array([-1.0, 1.0])
    methods = {"ransac": cv2.RANSAC, "lmeds": cv2.LMEDS}
    if method not in methods:
        raise CalibrationError(f"homography method must be ransac or lmeds, not {method!r}")
    best = None
    for use_flip, src in ((False, ev), (True, flipped_ev)):
        h, mask = cv2.findHomography(src, rs, methods[method], threshold_px)
        if h is None:
            continue
        inl = mask.ravel().astype(bool)
        if best is None or inl.sum() > best[2].sum():
            best = (use_flip, h, inl)
    if best is None:
        raise CalibrationError("no homography fits the board corners (are both cameras seeing the same board?)")
    use_flip, _, inliers = best
    src = flipped_ev if use_flip else ev
    h_ls, _ = cv2.findHomography(src[inliers], rs[inliers], 0)  # least squares on the inliers
    h_final = h_ls @ flip if use_flip else h_ls
    mirrored = bool(np.linalg.det(h_final[:2, :2]) < 0)
    mapped = cv2.perspectiveTransform(ev[None], h_final)[0]
    residuals = mapped - rs
    rms = float(np.sqrt(np.mean(np.sum(residuals[inliers] ** 2, axis=1))))
    return HomographyResult(homography_event_to_rs=h_final / h_final[2, 2], mirrored=mirrored,
                            correspondences=len(ev), inliers=int(inliers.sum()), rms_px=rms, poses=len(pairs),
                            residuals=residuals, points_rs=rs)


def expected_transfer_px(event_xy: np.ndarray, rs_xy: np.ndarray, homography_event_to_rs: np.ndarray,
                         rs_size: tuple[int, int], *, floor_px: float = 0.05, quantile: float = 0.95) -> float:
    """The RMS transfer error over the whole RS frame that a homography fitted to these corners stays under,
    at `quantile` (a bound the truth rarely exceeds, not the mean: one fit's error is one draw of it).

    First-order error propagation: the corners' own scatter about the fit (RS px; at least `floor_px`)
    through the fit's 8 parameters to a grid over the frame. A fit to few corners, or to corners bunched
    in one part of the frame, extrapolates the rest, and this says by how much (inf: fewer corners than
    the fit needs). The corners should be independent (one per board corner and pose, not per blink).
    The frame's mean squared error is a quadratic form in the parameters' error, a weighted sum of chi-square
    terms (the eigenvalues below), and the scatter itself is known only to its degrees of freedom: both are
    drawn (seeded, so the figure is the same for the same corners) and the quantile taken.
    """
    ev, rs = np.asarray(event_xy, np.float64), np.asarray(rs_xy, np.float64)
    dof = 2 * len(ev) - 8
    if dof <= 0:
        return float("inf")
    # In coordinates centred and scaled to about 1 (the linearisation is then well conditioned).
    te, tr = _normaliser(ev), _normaliser(rs)
    h = tr @ homography_event_to_rs @ np.linalg.inv(te)
    h = h / h[2, 2]
    mapped = cv2.perspectiveTransform(ev[None], homography_event_to_rs)[0]
    scatter = max(float(np.sqrt(np.sum((mapped - rs) ** 2) / dof)), floor_px) * tr[0, 0]
    jac = _jacobian(h, _apply(te, ev))
    try:
        cov = scatter ** 2 * np.linalg.inv(jac.T @ jac)
    except np.linalg.LinAlgError:
        return float("inf")
    gx, gy = np.meshgrid(np.linspace(0, rs_size[0] - 1, 17), np.linspace(0, rs_size[1] - 1, 11))
    grid = np.stack([gx.ravel(), gy.ravel()], axis=1)
    grid_ev = cv2.perspectiveTransform(grid[None], np.linalg.inv(homography_event_to_rs))[0]
    jg = _jacobian(h, _apply(te, grid_ev))
    if not (np.isfinite(cov).all() and np.isfinite(jg).all()):
        return float("inf")
    # Mean squared error over the grid points = d' A d for the parameters' error d ~ N(0, cov).
    a = 2 * (jg.T @ jg) / len(jg)
    root = np.linalg.cholesky(cov + 1e-18 * np.eye(len(cov)))
    weights = np.clip(np.linalg.eigvalsh(root.T @ a @ root), 0.0, None)
    draws = np.random.default_rng(0)
    chi = draws.chisquare(1, (_DRAWS, len(weights))) @ weights
    chi *= dof / draws.chisquare(dof, _DRAWS)  # the scatter's own uncertainty, from 2n - 8 residuals
    return float(np.sqrt(np.quantile(chi, quantile)) / tr[0, 0])


_DRAWS = 4000  # draws for the quantile: its figure to about 2%


def _normaliser(xy: np.ndarray) -> np.ndarray:
    centre = xy.mean(axis=0)
    scale = 1.0 / max(float(np.sqrt(np.mean(np.sum((xy - centre) ** 2, axis=1)))), 1e-9)
    return np.array([[scale, 0, -scale * centre[0]], [0, scale, -scale * centre[1]], [0, 0, 1]])


def _apply(t: np.ndarray, xy: np.ndarray) -> np.ndarray:
    return xy * t[0, 0] + t[:2, 2]


def _jacobian(h: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """d(mapped u, v)/d(h00..h21) for each point: rows u0, v0, u1, v1, ..."""
    x, y = xy[:, 0], xy[:, 1]
    w = h[2, 0] * x + h[2, 1] * y + 1.0
    u = (h[0, 0] * x + h[0, 1] * y + h[0, 2]) / w
    v = (h[1, 0] * x + h[1, 1] * y + h[1, 2]) / w
    one, zero = np.ones_like(x), np.zeros_like(x)
    ju = np.stack([x, y, one, zero, zero, zero, -u * x, -u * y], axis=1) / w[:, None]
    jv = np.stack([zero, zero, zero, x, y, one, -v * x, -v * y], axis=1) / w[:, None]
    return np.stack([ju, jv], axis=1).reshape(-1, 8)
