"""`Unroller`: the bundled (or any exported) EvUnroll TorchScript model behind one call.

    from inference import Unroller
    u = Unroller.load()                      # bundled model; Unroller.load(path) for another
    frames = u.correct(rs_image, events, RSTiming(t0_us, line_time_us, exposure_us, height), target_times_us)

`rs_image` is HxW or HxWx3 uint8; `events` use the CD dtype, already in RS pixels and on the RS clock
(`calib.Calibration.map_events`); one uint8 image per target time comes back, same shape as the
input. The per-frame work is done once for all target times. TorchScript files run code: load only
the bundled model or files you trust. A `.pt2` file (the same weights exported with `torch.export`
by `inference.export`) loads the same way and gives the same output.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np

from inference.errors import ModelError
from inference.features import NetworkInputs, as_tensor, network_inputs
from inference.network import MODEL_FORMAT
from inference.representations import RSTiming

__all__ = ["BRANCHES", "BUNDLED_MODEL", "Unroller", "tile_grid"]

BUNDLED_MODEL = Path(__file__).parent / "models" / "evunroll-small.pt"
DEFAULT_TILE = 1024  # px: about 1 GB of activations for the small model on CPU; 640x360 runs whole
DEFAULT_OVERLAP = 64  # px of overlap between tiles, blended linearly
BRANCHES = ("full", "flow", "synthesis")  # what the network's at_time returns, in its order


class Unroller:
    def __init__(self, module, *, device: str = "cpu", source: str = "") -> None:
        self.module = module
        self.device = device
        self.source = source
        config = dict(module.config_dict)
        self.channels, self.depth, self.bins = int(config["channels"]), int(config["depth"]), int(config["bins"])
        # Inputs are padded to this: the U-Nets halve `depth` times, the LSTM runs at quarter resolution.
        self.multiple = max(1 << self.depth, 4)

    @classmethod
    def load(cls, path: str | os.PathLike | None = None, *, device: str = "cpu") -> Unroller:
        """Load a TorchScript EvUnroll file (default: the bundled model), or its `.pt2` torch.export archive.

        Raises:
            ModelError: missing, corrupt, or not an EvUnroll export; or the device is unavailable.
        """
        import torch

        path = Path(path) if path is not None else BUNDLED_MODEL
        if not path.is_file():
            hint = ("no model is bundled yet: train one (python -m inference.train) and export it "
                    "(python -m inference.export)") if path == BUNDLED_MODEL else "no such file"
            raise ModelError(f"{path}: {hint}")
        if device.startswith("cuda") and not torch.cuda.is_available():
            raise ModelError(f"device {device!r} requested but no CUDA device is available; use --device cpu")
        try:
            module = _ExportedEvUnroll.load(path, device) if path.suffix == ".pt2" else torch.jit.load(
                str(path), map_location=device)
        except Exception as error:  # noqa: BLE001 - torch raises many types for a bad file
            kind = "torch.export archive" if path.suffix == ".pt2" else "TorchScript model"
            raise ModelError(f"{path}: not a loadable {kind} ({type(error).__name__})") from None
        for needed in ("prepare", "at_time", "config_dict"):
            if not hasattr(module, needed):
                raise ModelError(f"{path}: not an EvUnroll export (no {needed}); export it with inference.export")
        version = int(getattr(module, "format_version", 1))
        if version != MODEL_FORMAT:
            raise ModelError(f"{path}: model format {version}, but this software runs format {MODEL_FORMAT}: "
                             "re-export the checkpoint with this version's inference.export (or use the bundled model)")
        module.eval()
        return cls(module, device=device, source=str(path))

    def correct(self, rs_image: np.ndarray, events: np.ndarray, timing: RSTiming, target_times_us, *,
                tile: int | None = DEFAULT_TILE, overlap: int = DEFAULT_OVERLAP) -> list[np.ndarray]:
        """One uint8 GS image per target time (RS-clock microseconds), same shape as `rs_image`.

        `timing` is the frame's readout (`RSTiming(t0_us, line_time_us, exposure_us, height)`).
        Images larger than `tile` run in overlapping tiles blended at the seams, so memory stays
        bounded at any resolution. Each tile keeps its rows' true times and the whole frame's
        window, so it sees exactly the inputs an untiled run would; only the receptive field at
        the tile's edge differs, which the overlap hides. `tile=None` runs the frame in one piece.
        """
        return self._run(rs_image, events, timing, target_times_us, (tile, overlap), ("full",))["full"]

    def correct_branches(self, rs_image: np.ndarray, events: np.ndarray, timing: RSTiming, target_times_us, *,
                         tile: int | None = DEFAULT_TILE, overlap: int = DEFAULT_OVERLAP) -> dict[str, list]:
        """`correct`, also returning what the flow and synthesis branches make on their own (for evaluation)."""
        return self._run(rs_image, events, timing, target_times_us, (tile, overlap), BRANCHES)

    def _run(self, rs_image: np.ndarray, events: np.ndarray, timing: RSTiming, target_times_us,
             tiling: tuple[int | None, int], branches: tuple[str, ...]) -> dict[str, list[np.ndarray]]:
        if rs_image.dtype != np.uint8 or rs_image.ndim not in (2, 3):
            raise ValueError("Unroller.correct: rs_image must be HxW or HxWx3 uint8")
        h, w = rs_image.shape[:2]
        if timing.height != h:
            raise ValueError(f"Unroller.correct: the image has {h} rows but its timing {timing.height}")
        tile, overlap = tiling
        window = (timing.t0_us, timing.t0_us + timing.window_us)
        targets = [float(t) for t in np.atleast_1d(target_times_us)]
        image = rs_image.astype(np.float32) / 255.0
        planes = image[None] if image.ndim == 2 else np.moveaxis(image, -1, 0)  # (C, H, W)
        events = events[(events["x"] < w) & (events["y"] < h)]
        keep = [BRANCHES.index(b) for b in branches]
        out = np.zeros((len(keep), len(targets), planes.shape[0], h, w), np.float32)
        weight = np.zeros((h, w), np.float32)
        for y0, y1, x0, x1 in tile_grid(h, w, tile, overlap):
            inside = (events["x"] >= x0) & (events["x"] < x1) & (events["y"] >= y0) & (events["y"] < y1)
            ev = events[inside].copy()
            ev["x"] -= x0
            ev["y"] -= y0
            part_timing = dataclasses.replace(timing, t0_us=timing.t0_us + y0 * timing.line_time_us, height=y1 - y0)
            inputs = network_inputs(planes[:, y0:y1, x0:x1], ev, part_timing, targets, bins=self.bins, window=window)
            part = self._correct_region(inputs, keep)
            feather = _feather(y1 - y0, y0 > 0, y1 < h, overlap)[:, None] * _feather(x1 - x0, x0 > 0, x1 < w,
                                                                                     overlap)[None, :]
            out[..., y0:y1, x0:x1] += part * feather
            weight[y0:y1, x0:x1] += feather
        out /= weight
        return {name: [_to_u8(arr, rs_image.ndim) for arr in out[k]] for k, name in enumerate(branches)}

    def _correct_region(self, inputs: NetworkInputs, keep: list[int]) -> np.ndarray:
        """(branches kept, K, C, h, w) float outputs for one region; target times share the per-frame work."""
        import torch

        planes = inputs.image
        h, w = planes.shape[1:]

        def tensor(a: np.ndarray) -> torch.Tensor:
            return as_tensor(a, multiple=self.multiple, device=self.device)

        if self.channels == 3:  # a colour model takes all planes (a mono image as three equal ones)
            runs = [planes if planes.shape[0] == 3 else np.repeat(planes, 3, axis=0)]
        else:  # a mono model corrects each colour plane on its own
            runs = [p[None] for p in planes]
        with torch.no_grad():
            stack, row_stack = tensor(inputs.stack), tensor(inputs.row_stack)
            per_target = [(tensor(t.split), tensor(t.time_map), tensor(t.integral),
                           torch.tensor([t.t_norm], dtype=torch.float32, device=self.device)) for t in inputs.targets]
            outputs = np.zeros((len(keep), len(per_target), planes.shape[0], h, w), np.float32)
            for c, plane in enumerate(runs):
                base, memory = self.module.prepare(tensor(plane), stack, row_stack)
                for k, (split, tmap, integral, t_norm) in enumerate(per_target):
                    made = self.module.at_time(base, memory, split, tmap, integral, t_norm)
                    for b, branch in enumerate(keep):
                        result = made[branch][0, :, :h, :w].cpu().numpy()
                        if self.channels == 3:
                            outputs[b, k] = result if planes.shape[0] == 3 else result.mean(0, keepdims=True)
                        else:
                            outputs[b, k, c] = result[0]
        return outputs


class _ExportedEvUnroll:
    """A `.pt2` export's two programs behind the TorchScript module's interface (prepare, at_time, config)."""

    def __init__(self, programs: dict, meta: dict) -> None:
        self._prepare, self._at_time = programs["prepare"], programs["at_time"]
        self.config_dict = meta["config"]
        self.format_version = meta["format_version"]

    @classmethod
    def load(cls, path: Path, device: str) -> _ExportedEvUnroll:
        import json

        from torch.export.passes import move_to_device_pass
        from torch.export.pt2_archive._package import load_pt2

        contents = load_pt2(str(path))
        meta = json.loads(contents.extra_files["config.json"])
        programs = {name: move_to_device_pass(contents.exported_programs[name], device).module()
                    for name in ("prepare", "at_time")}
        return cls(programs, meta)

    def prepare(self, rs, stack, row_stack):
        return self._prepare(rs, stack, row_stack)

    def at_time(self, rs, memory, split, tmap, integral, target):
        return self._at_time(rs, memory, split, tmap, integral, target)

    def eval(self) -> _ExportedEvUnroll:
        return self  # exported programs are already in inference mode


def _to_u8(planes: np.ndarray, ndim: int) -> np.ndarray:
    """(C, H, W) float -> HxW or HxWx3 uint8, as the input was."""
    arr = planes[0] if ndim == 2 else np.moveaxis(planes, 0, -1)
    return np.rint(np.clip(arr, 0, 1) * 255).astype(np.uint8)


def tile_grid(height: int, width: int, tile: int | None, overlap: int) -> list[tuple[int, int, int, int]]:
    """(y0, y1, x0, x1) of overlapping tiles covering the image (one tile when it fits)."""

    def starts(size: int) -> list[int]:
        if tile is None or size <= tile:
            return [0]
        step = max(tile - overlap, 1)
        out = list(range(0, size - tile, step))
        return [*out, size - tile]

    return [(y, min(y + (tile or height), height), x, min(x + (tile or width), width))
            for y in starts(height) for x in starts(width)]


def _feather(size: int, ramp_start: bool, ramp_end: bool, overlap: int) -> np.ndarray:
    """Blend weights along one axis: ramps over the overlap at edges shared with a neighbouring tile."""
    ramp = np.minimum(1.0, (np.arange(size) + 0.5) / max(overlap, 1)).astype(np.float32)
    weight = np.ones(size, np.float32)
    if ramp_start:
        weight *= ramp
    if ramp_end:
        weight *= ramp[::-1]
    return weight
