"""Plots a person can judge at a glance: one PNG per calibration step (matplotlib, no display needed)."""

from __future__ import annotations

import os

import numpy as np

__all__ = ["plot_homography", "plot_line_time", "plot_sync"]


def _figure():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_sync(result, path: str | os.PathLike) -> None:
    plt = _figure()
    fig, ax = plt.subplots(figsize=(7, 3.5))
    r = np.asarray(result.residuals_us)
    ax.plot(r, ".", ms=4)
    ax.axhline(0, color="k", lw=0.5)
    paired = "paired frame" if result.method == "triggers" else "paired light step (band and event burst)"
    ax.set(xlabel=paired, ylabel="residual (us)",
           title=f"time sync ({result.method}): drift {result.drift_ppm:.2f} ppm, RMS {result.residual_rms_us:.2f} us, "
                 f"{len(result.unpaired_frames)} unpaired frames")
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
    plt = _figure()
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.bar(["measured", "reported"], [result.line_time_us, result.reported_line_time_us or 0.0],
           color=["tab:blue", "tab:gray"])
    ax.set(ylabel="line time (us)", title=f"line time {result.line_time_us:.4f} us from {result.edges_used} LED "
                                          f"edges, residual {result.residual_rms_rows:.3f} rows")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
