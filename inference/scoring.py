"""Scores against ground truth: PSNR, and per corrected frame PSNR and SSIM of the RS input and the output.

Simulated sessions carry GS truth (`/truth/gs_image`); a window holds the truth images stamped in
it, and each target time is scored against the nearest one within 1% of the window (a target time
without truth nearby is not scored). Colour images are compared by their luma.
"""

from __future__ import annotations

import numpy as np

from drivers.interface import LUMA_WEIGHTS
from inference.windows import TRUTH_TOLERANCE, Corrected

__all__ = ["SCORE_KEYS", "psnr", "score_frame"]

SCORE_KEYS = ("psnr_rs", "psnr_corrected", "ssim_rs", "ssim_corrected")


def psnr(image: np.ndarray, truth: np.ndarray) -> float:
    """Peak signal-to-noise ratio in dB, both in [0, 1]."""
    mse = float(np.mean((np.asarray(image, np.float64) - np.asarray(truth, np.float64)) ** 2))
    return float(10 * np.log10(1.0 / max(mse, 1e-12)))


def _luma(image_u8: np.ndarray) -> np.ndarray:
    unit = image_u8.astype(np.float64) / 255.0
    return unit if unit.ndim == 2 else unit @ LUMA_WEIGHTS


def _nearest_truth(truth, t_ns: float, tolerance_ns: float) -> np.ndarray | None:
    if not truth:
        return None
    stamps = np.array([s for s, _ in truth], np.float64)
    k = int(np.argmin(np.abs(stamps - t_ns)))
    return truth[k][1] if abs(stamps[k] - t_ns) <= tolerance_ns else None


def score_frame(result: Corrected) -> dict:
    """Mean PSNR/SSIM of the RS input and of the GS frames against the truth ({} without truth)."""
    from skimage.metrics import structural_similarity

    window = result.window
    tolerance_ns = TRUTH_TOLERANCE * window.timing.window_us * 1000.0
    scores = []
    for t, gs in zip(window.targets_us, result.gs, strict=True):
        reference = _nearest_truth(window.truth, t * 1000.0, tolerance_ns)
        if reference is not None:
            if reference.ndim == 3:  # colour truth is scored on luma, as the RS input and GS frames are
                reference = reference @ LUMA_WEIGHTS
            ref = np.clip(reference, 0, 1).astype(np.float64)
            rs_l, gs_l = _luma(window.rs), _luma(gs)
            scores.append((psnr(rs_l, ref), psnr(gs_l, ref), structural_similarity(rs_l, ref, data_range=1.0),
                           structural_similarity(gs_l, ref, data_range=1.0)))
    if not scores:
        return {}
    m = np.mean(scores, axis=0)
    return {"psnr_rs": round(m[0], 3), "psnr_corrected": round(m[1], 3), "ssim_rs": round(m[2], 4),
            "ssim_corrected": round(m[3], 4)}
