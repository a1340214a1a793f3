"""The network's inputs, built in one place for training, evaluation and correction.

EvUnroll takes, per RS frame, the image and two event stacks (`bins` equal time bins over the
readout window, and `bins` over each row's own exposure), and per target time a split stack
(`bins // 2` before the target, `bins // 2` after), the time map, the signed event sum between
each row's time and the target, and the target's place in the window. `network_inputs` builds them
all from events already in RS pixels on the RS clock, and refuses inputs whose shapes disagree
(an image whose height is not the timing's, events outside the image, an odd bin count), because
the network would run on them and quietly return nonsense.

A tile of a frame passes the whole frame's `window`, so it sees the times an untiled run would.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from inference.physics import signed_event_sum
from inference.representations import RSTiming, row_aligned_stack, split_stack, time_map, voxel_stack

__all__ = ["NetworkInputs", "TargetInputs", "as_tensor", "network_inputs"]


@dataclass(frozen=True)
class TargetInputs:
    """What the network needs for one target time: all (C, H, W) float32, plus the normalised time."""

    split: np.ndarray  # (bins, H, W): bins // 2 before the target, bins // 2 after
    time_map: np.ndarray  # (2, H, W)
    integral: np.ndarray  # (1, H, W)
    t_norm: float  # the target's place in the window, 0 at its start and 1 at its end


@dataclass(frozen=True)
class NetworkInputs:
    """One frame's (or tile's) inputs: the per-frame part shared by every target time, and one per target."""

    image: np.ndarray  # (C, H, W) in [0, 1]
    stack: np.ndarray  # (bins, H, W) over the window
    row_stack: np.ndarray  # (bins, H, W) over each row's exposure
    targets: tuple[TargetInputs, ...]


def network_inputs(image: np.ndarray, events: np.ndarray, timing: RSTiming, targets_us, *, bins: int,
                   window: tuple[float, float] | None = None) -> NetworkInputs:
    """The inputs for `image` (C, H, W float in [0, 1]) and its events, at each of `targets_us`.

    Raises:
        ValueError: the image is not (C, H, W) with H the timing's height, events fall outside it,
            or `bins` is not a positive even number.
    """
    _check(image, events, timing, bins)
    width = image.shape[2]
    start, end = window if window is not None else (timing.t0_us, timing.t0_us + timing.window_us)
    per_target = tuple(
        TargetInputs(split=split_stack(events, timing, width, t, bins=bins // 2, window=(start, end)),
                     time_map=time_map(timing, width, t, window=(start, end)),
                     integral=signed_event_sum(events, timing, width, t)[None],
                     t_norm=(t - start) / (end - start))
        for t in (float(t) for t in np.atleast_1d(targets_us)))
    return NetworkInputs(image=np.asarray(image, np.float32),
                         stack=voxel_stack(events, timing, width, bins=bins, start_us=start, end_us=end),
                         row_stack=row_aligned_stack(events, timing, width, bins=bins), targets=per_target)


def _check(image: np.ndarray, events: np.ndarray, timing: RSTiming, bins: int) -> None:
    if image.ndim != 3 or image.shape[0] not in (1, 3):
        raise ValueError(f"network inputs: the image must be (C, H, W) with C 1 or 3, not {image.shape}")
    if image.shape[1] != timing.height:
        raise ValueError(f"network inputs: the image has {image.shape[1]} rows but its readout timing "
                         f"{timing.height}")
    if bins < 2 or bins % 2:
        raise ValueError(f"network inputs: bins must be a positive even number (split in halves), not {bins}")
    if len(events) and (int(events["x"].max()) >= image.shape[2] or int(events["y"].max()) >= image.shape[1]):
        raise ValueError(f"network inputs: events outside the {image.shape[2]}x{image.shape[1]} image "
                         "(crop or filter them first)")


def as_tensor(array: np.ndarray, *, multiple: int = 1, device: str = "cpu"):
    """(1, C, H', W') float32 tensor, edge-padded so H' and W' are multiples of `multiple`."""
    import torch

    h, w = array.shape[-2:]
    padded = np.pad(array, ((0, 0), (0, (-h) % multiple), (0, (-w) % multiple)), mode="edge")
    return torch.from_numpy(np.ascontiguousarray(padded, np.float32))[None].to(device)
