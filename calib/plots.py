"""Plots a person can judge at a glance: one PNG per calibration step (matplotlib, no display needed)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

__all__ = ["plot_calibration", "plot_coverage", "plot_homography", "plot_line_time", "plot_poses", "plot_sync"]


def _figure():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_calibration(result, rs_size: tuple[int, int], out: str | os.PathLike) -> list[Path]:
    """The plots of a `calib.calibrate.RigCalibration` beside the calibration file `out` (out.sync.png, ...)."""
    out = Path(out)
    written = []
    if result.sync is not None and result.sync.residuals_us:  # content estimates have no residuals to show
        plot_sync(result.sync, out.with_suffix(".sync.png"))
        written.append(out.with_suffix(".sync.png"))
    if result.line is not None and result.line.rows:  # a line time from the readout records has no points
        plot_line_time(result.line, out.with_suffix(".line_time.png"))
        written.append(out.with_suffix(".line_time.png"))
    if result.homography is not None:
        plot_homography(result.homography, rs_size, out.with_suffix(".homography.png"))
        written.append(out.with_suffix(".homography.png"))
    if result.quality is not None:
        plot_coverage(result.quality, result.board_views, out.with_suffix(".coverage.png"))
        written.append(out.with_suffix(".coverage.png"))
        if result.quality.poses:
            plot_poses(result.quality, out.with_suffix(".poses.png"))
            written.append(out.with_suffix(".poses.png"))
    return written


def plot_coverage(quality, views, path: str | os.PathLike) -> None:
    """Where the board's corners fell on each sensor, one colour per pose; an empty quarter is shaded red."""
    plt = _figure()
    sensors = list(quality.coverage.items())
    fig, axes = plt.subplots(1, len(sensors), figsize=(6 * len(sensors), 3.9))
    colours = plt.get_cmap("tab10")
    pose_of = _pose_of_views(quality, views)
    for ax, (sensor, coverage) in zip(np.atleast_1d(axes), sensors, strict=True):
        w, h = coverage["size"]
        for quarter, n in coverage["quarters"].items():
            if n == 0:
                x0 = w / 2 if quarter.endswith("right") else 0
                y0 = h / 2 if quarter.startswith("bottom") else 0
                ax.add_patch(plt.Rectangle((x0, y0), w / 2, h / 2, color="tab:red", alpha=0.25, lw=0))
                ax.text(x0 + w / 4, y0 + h / 4, "no corners", ha="center", va="center", color="tab:red")
        for view, pose in zip(views, pose_of, strict=True):
            xy = view.rs_xy if sensor == "RS camera" else view.event_xy
            ax.plot(xy[:, 0], xy[:, 1], ".", ms=2, color=colours(pose % 10))
        ax.axvline(w / 2, color="k", lw=0.5)
        ax.axhline(h / 2, color="k", lw=0.5)
        ax.set(xlim=(0, w), ylim=(h, 0), aspect="equal", xlabel="x (px)", ylabel="y (px)",
               title=f"{sensor}: {coverage['covered_pct']:.0f}% of a {len(coverage['grid'])}x"
                     f"{len(coverage['grid'])} grid has corners")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _pose_of_views(quality, views) -> list[int]:
    """Each view's pose index (poses are runs of consecutive views: `calib.quality`)."""
    out = []
    for pose in quality.poses:
        out += [pose.index] * pose.views
    return out[:len(views)] + [0] * (len(views) - len(out))


def plot_poses(quality, path: str | os.PathLike) -> None:
    """Transfer error per pose: the one to redo stands out."""
    plt = _figure()
    fig, ax = plt.subplots(figsize=(7, 3))
    rms = [p.rms_px for p in quality.poses]
    labels = [f"{p.index + 1}\n{p.where}" for p in quality.poses]
    ax.bar(range(len(rms)), rms, color="tab:blue")
    ax.set_xticks(range(len(rms)), labels, fontsize=7)
    ax.set(ylabel="RMS transfer (px)", title="homography transfer error per pose")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_sync(result, path: str | os.PathLike) -> None:
    """Residual per pair: against the event-clock time where known (a drift left shows as a slope)."""
    plt = _figure()
    fig, ax = plt.subplots(figsize=(7, 3.5))
    r = np.asarray(result.residuals_us)
    at = np.asarray(result.residual_times_us)
    if len(at) == len(r) and len(r):
        ax.plot((at - at.min()) / 1e6, r, ".", ms=4)
        xlabel = "event-clock time of the step (s from the first)"
    else:
        ax.plot(r, ".", ms=4)
        xlabel = "paired frame" if result.method == "triggers" else "paired light step (band and event burst)"
    ax.axhline(0, color="k", lw=0.5)
    steps = ", ".join(f"{v} {k}" for k, v in result.steps.items()) if result.steps else \
        f"{len(result.unpaired_frames)} unpaired frames"
    ax.set(xlabel=xlabel, ylabel="residual (us)")
    ax.set_title(f"time sync ({result.method}): drift {result.drift_ppm:.2f} ppm, RMS {result.residual_rms_us:.2f} us\n"
                 f"{result.pairs} pairs ({steps})", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_homography(result, rs_size: tuple[int, int], path: str | os.PathLike) -> None:
    plt = _figure()
    fig, ax = plt.subplots(figsize=(7, 7 * rs_size[1] / rs_size[0] + 0.6))
    p, d = result.points_rs, result.residuals
    scale = 20.0
    ax.quiver(p[:, 0], p[:, 1], d[:, 0] * scale, d[:, 1] * scale, angles="xy", scale_units="xy", scale=1,
              color="tab:red", width=0.003)
    ax.set(xlim=(0, rs_size[0]), ylim=(rs_size[1], 0), aspect="equal", xlabel="RS x (px)", ylabel="RS y (px)",
           title=f"homography residuals x{scale:.0f}: RMS {result.rms_px:.3f} px, {result.inliers}/"
                 f"{result.correspondences} inliers, mirrored={result.mirrored}")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_line_time(result, path: str | os.PathLike) -> None:
    """LED edge time against band row (the slope is the line time), and each point's residual in rows."""
    plt = _figure()
    fig, (ax, res) = plt.subplots(2, 1, figsize=(7, 5), sharex=True, gridspec_kw={"height_ratios": [3, 1]})
    rows, times = np.asarray(result.rows), np.asarray(result.times_us)
    fit = result.line_time_us * rows + result.row0_offset_us
    ax.plot(rows, times, ".", ms=4, label="LED edge vs band row")
    if len(rows):
        span = np.array([rows.min(), rows.max()])
        ax.plot(span, result.line_time_us * span + result.row0_offset_us, "k-", lw=0.8,
                label=f"fit: {result.line_time_us:.4f} us/row")
        if result.reported_line_time_us:
            ax.plot(span, result.reported_line_time_us * span + result.row0_offset_us, "--", color="tab:gray",
                    lw=0.8, label=f"reported: {result.reported_line_time_us:.4f} us/row")
    ax.set(ylabel="time after mid-exposure of row 0 (us)",
           title=f"line time {result.line_time_us:.4f} us from {result.edges_used} LED edges")
    ax.legend(loc="upper left", fontsize=8)
    res.plot(rows, (times - fit) / result.line_time_us, ".", ms=3)
    res.axhline(0, color="k", lw=0.5)
    res.set(xlabel="band row", ylabel="residual (rows)", title=f"RMS {result.residual_rms_rows:.3f} rows")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
