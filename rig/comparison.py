"""RS input | corrected | GS truth, side by side: one panel per GS frame, as stills and as an H.264 video.

Each panel has three rows: the full frames; a 2x zoom on the region where the RS input is most
wrong (so the bend and its removal are visible at a glance); and error heat maps of the RS input
and of the corrected frame against the truth (black: exact; bright: 25% of full scale or more).
A session without truth gets two columns (RS | corrected) and the zoom, with no error row.
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from drivers.interface import LUMA_WEIGHTS
from drivers.session import messages
from drivers.session.reader import SessionReader
from drivers.session.stream import SessionStream
from inference.sinks import gs_png_path
from inference.video import VideoWriter
from inference.windows import rs_image_u8

__all__ = ["ComparisonFrame", "comparison_frames", "comparison_panel", "truth_label", "worst_region",
           "write_comparison_video"]

ERROR_FULL_SCALE = 0.25  # an error of a quarter of full scale shows at the top of the colour map
_GAP = 6
_LABEL_H = 26


@dataclass(frozen=True)
class ComparisonFrame:
    """One GS frame with its RS input and, for simulated sessions, the truth (all RGB uint8)."""

    frame: int
    k: int
    target_us: float
    rs: np.ndarray
    corrected: np.ndarray
    truth: np.ndarray | None


def _rgb(image: np.ndarray) -> np.ndarray:
    return np.repeat(image[..., None], 3, axis=2) if image.ndim == 2 else image


def _luma(image: np.ndarray) -> np.ndarray:
    return _rgb(image).astype(np.float32) @ LUMA_WEIGHTS / 255.0


def truth_u8(truth: np.ndarray) -> np.ndarray:
    """The simulator's linear float truth as uint8, on the same scale as the (linear) RS counts."""
    return _rgb(np.rint(np.clip(truth, 0, 1) * 255).astype(np.uint8))


def worst_region(rs: np.ndarray, reference: np.ndarray, size: tuple[int, int]) -> tuple[int, int, int, int]:
    """(x, y, w, h) of the `size` = (w, h) window where the RS input differs most from `reference`."""
    w, h = size
    error = cv2.boxFilter(np.abs(_luma(rs) - _luma(reference)), -1, (w, h), anchor=(0, 0), normalize=True,
                          borderType=cv2.BORDER_CONSTANT)
    valid = error[: rs.shape[0] - h + 1, : rs.shape[1] - w + 1]
    y, x = np.unravel_index(int(np.argmax(valid)), valid.shape)
    return int(x), int(y), w, h


def _heat(image: np.ndarray, truth: np.ndarray) -> np.ndarray:
    error = np.abs(_luma(image) - _luma(truth)) / ERROR_FULL_SCALE
    heat = cv2.applyColorMap(np.rint(np.clip(error, 0, 1) * 255).astype(np.uint8), cv2.COLORMAP_INFERNO)
    return cv2.cvtColor(heat, cv2.COLOR_BGR2RGB)


def _labelled(image: np.ndarray, text: str) -> np.ndarray:
    label = np.full((_LABEL_H, image.shape[1], 3), 24, np.uint8)
    cv2.putText(label, text, (8, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (235, 235, 235), 1, cv2.LINE_AA)
    return np.vstack([label, image])


def _row(tiles: list[np.ndarray]) -> np.ndarray:
    gap = np.full((tiles[0].shape[0], _GAP, 3), 255, np.uint8)
    out = [tiles[0]]
    for tile in tiles[1:]:
        out += [gap, tile]
    return np.hstack(out)


def _legend(item: ComparisonFrame, size: tuple[int, int]) -> np.ndarray:
    """The heat maps' colour scale and which frame this is, drawn at 640x360 and fitted to `size`."""
    legend = np.zeros((360, 640, 3), np.uint8)
    bar = cv2.applyColorMap(np.tile(np.linspace(0, 255, 600).astype(np.uint8), (24, 1)), cv2.COLORMAP_INFERNO)
    legend[60:84, 20:620] = cv2.cvtColor(bar, cv2.COLOR_BGR2RGB)
    for text, x, y in ((f"RS frame {item.frame}, GS frame {item.k}", 20, 40), ("0", 20, 108),
                       (f"{ERROR_FULL_SCALE:.0%} of full scale", 440, 108)):
        cv2.putText(legend, text, (x, y), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (235, 235, 235), 1, cv2.LINE_AA)
    return legend if size == (640, 360) else cv2.resize(legend, size, interpolation=cv2.INTER_AREA)


def comparison_panel(item: ComparisonFrame, region: tuple[int, int, int, int]) -> np.ndarray:
    """The three-row panel of one GS frame (RGB uint8); `region` (x, y, w, h) is the zoomed window."""
    rs, corrected = _rgb(item.rs), _rgb(item.corrected)
    x, y, w, h = region
    size = (rs.shape[1], rs.shape[0])

    def zoom(image: np.ndarray) -> np.ndarray:
        return cv2.resize(image[y:y + h, x:x + w], size, interpolation=cv2.INTER_NEAREST)

    def boxed(image: np.ndarray) -> np.ndarray:
        out = image.copy()
        cv2.rectangle(out, (x, y), (x + w - 1, y + h - 1), (255, 220, 0), 2)
        return out

    columns = [("RS input", rs), ("corrected (EvUnroll)", corrected)]
    if item.truth is not None:  # truth stored as luma says so beside a colour input
        columns.append((truth_label(item), item.truth))
    rows = [_row([_labelled(boxed(image), name) for name, image in columns]),
            _row([_labelled(zoom(image), f"{name}, 2x zoom") for name, image in columns])]
    if item.truth is not None:
        rows.append(_row([_labelled(_heat(rs, item.truth), "error of RS input"),
                          _labelled(_heat(corrected, item.truth), "error of corrected"),
                          _labelled(_legend(item, (rs.shape[1], rs.shape[0])), "error scale (luma)")]))
    gap = np.full((_GAP, rows[0].shape[1], 3), 255, np.uint8)
    return np.vstack([rows[0], gap, rows[1], gap, rows[2]] if len(rows) == 3 else [rows[0], gap, rows[1]])


class _NearestTruth:
    """The truth image nearest each asked time, read from the session's stream as the times advance.

    The recorder writes truth in time order, so only the images around the current RS frame are held:
    `drop_before(t)` forgets every image older than the last one at or before `t`.
    """

    def __init__(self, images: Iterator[tuple[int, np.ndarray]]) -> None:
        self._images = images
        self._held: list[tuple[int, np.ndarray]] = []
        self._exhausted = False

    def _read_until(self, t_ns: float) -> None:
        while not self._exhausted and (not self._held or self._held[-1][0] < t_ns):
            item = next(self._images, None)
            if item is None:
                self._exhausted = True
            else:
                self._held.append(item)

    def drop_before(self, t_ns: float) -> None:
        self._read_until(t_ns)
        while len(self._held) > 1 and self._held[1][0] <= t_ns:
            self._held.pop(0)

    def nearest(self, t_ns: float) -> np.ndarray | None:
        self._read_until(t_ns)
        if not self._held:
            return None
        return min(self._held, key=lambda item: abs(item[0] - t_ns))[1]


def comparison_frames(session_path: str | os.PathLike, report: dict) -> Iterator[ComparisonFrame]:
    """Every GS frame of a `rig correct` report (its PNG output) with its RS input and the nearest truth.

    Streams: frames and truth images are read as they are needed, so memory holds one RS frame's worth; the
    session stream starts at the first corrected frame (a late shard's page does not read the session's start).
    """
    png_dir = Path(report["outputs"]["png"])
    wanted = {r["frame"]: r["targets_us"] for r in report["per_frame"]}
    first = min(wanted, default=0)
    with SessionReader(session_path) as session:
        stream = SessionStream(session)
        has_truth = bool(session.topic_counts().get(messages.TRUTH_IMAGE_TOPIC))
        truth = _NearestTruth(stream.truth_images(first)) if has_truth else None
        for index, frame in enumerate(stream.frames(first), first):
            if index > max(wanted, default=-1):
                break
            if index not in wanted:
                continue
            rs = rs_image_u8(frame)
            if truth is not None and wanted[index]:
                truth.drop_before(min(wanted[index]) * 1000)
            for k, target in enumerate(wanted[index]):
                image = cv2.imread(str(gs_png_path(png_dir, index, k)), cv2.IMREAD_UNCHANGED)
                if image is None:
                    continue
                corrected = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
                nearest = truth.nearest(target * 1000) if truth is not None else None
                yield ComparisonFrame(index, k, target, rs, corrected,
                                      None if nearest is None else truth_u8(nearest))


def truth_label(item: ComparisonFrame) -> str | None:
    """What the truth column is: "GS truth", "GS truth (luma)" beside a colour input, None without truth."""
    if item.truth is None:
        return None
    grey = item.rs.ndim == 3 and np.array_equal(item.truth[..., 0], item.truth[..., 2])
    return "GS truth (luma)" if grey else "GS truth"


def write_comparison_video(session_path: str | os.PathLike, report: dict, out: str | os.PathLike, *,
                           fps: float = 8.0, still: str | os.PathLike | None = None,
                           max_frames: int | None = None) -> dict:
    """The comparison video of a corrected session (and, with `still`, the middle panel as a PNG).

    The zoomed window is fixed for the whole video: where the middle panel's RS input is most wrong
    (against the truth, or against the corrected frame when there is none). Frames stream through
    (two passes: one to the middle panel, one to write), so memory holds one panel; `max_frames`
    keeps the first that many GS frames. The result's "truth" is the truth column's label (None: no
    truth, and no error maps).
    """
    counts = [len(r["targets_us"]) for r in report["per_frame"]]
    total = min(sum(counts), max_frames) if max_frames else sum(counts)
    if not total:
        return {}
    # The still: the middle target of the middle RS frame shown, the GS frame taken at mid-readout.
    starts = np.cumsum([0, *counts])[:-1]
    mid = (int(np.sum(starts < total)) - 1) // 2
    middle_at = min(int(starts[mid] + counts[mid] // 2), total - 1)
    middle = next(itertools.islice(comparison_frames(session_path, report), middle_at, None), None)
    if middle is None:  # the PNGs are gone
        return {}
    h, w = middle.rs.shape[:2]
    region = worst_region(middle.rs, middle.truth if middle.truth is not None else middle.corrected,
                          (w // 2 - w // 2 % 2, h // 2 - h // 2 % 2))
    with VideoWriter(out, fps=fps) as video:
        for item in itertools.islice(comparison_frames(session_path, report), total):
            panel = comparison_panel(item, region)
            video.write(panel)
            if still is not None and (item.frame, item.k) == (middle.frame, middle.k):
                cv2.imwrite(str(still), cv2.cvtColor(panel, cv2.COLOR_RGB2BGR))
    return {"video": str(out), "frames": video.frames, "region": list(region), "truth": truth_label(middle),
            **({"still": str(still)} if still is not None else {})}
