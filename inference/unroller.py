"""`Unroller`: the bundled (or any exported) EvUnroll TorchScript model behind one call.

    from inference import Unroller
    u = Unroller.load()                      # bundled model; Unroller.load(path) for another
    frames = u.correct(rs_image, events, t0_us=..., line_time_us=..., exposure_us=..., target_times_us=[...])

`rs_image` is HxW or HxWx3 uint8; `events` use the CD dtype, already in RS pixels and on the RS clock
(`calib.Calibration.map_events`); one uint8 image per target time comes back, same shape as the
input. The per-frame work is done once for all target times. TorchScript files run code: load only
the bundled model or files you trust.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from inference.physics import signed_event_sum
from inference.representations import RSTiming, row_aligned_stack, split_stack, time_map, voxel_stack
from rig.errors import ModelError

__all__ = ["BUNDLED_MODEL", "Unroller"]

BUNDLED_MODEL = Path(__file__).parent / "models" / "evunroll-small.pt"


class Unroller:
    def __init__(self, module, *, device: str = "cpu", source: str = "") -> None:
        self.module = module
        self.device = device
        self.source = source
        config = dict(module.config_dict)
        self.channels, self.depth, self.bins = int(config["channels"]), int(config["depth"]), int(config["bins"])

    @classmethod
    def load(cls, path: str | os.PathLike | None = None, *, device: str = "cpu") -> Unroller:
        """Load a TorchScript EvUnroll file (default: the bundled model).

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
            module = torch.jit.load(str(path), map_location=device)
        except Exception as error:  # noqa: BLE001 - torch raises many types for a bad file
            raise ModelError(f"{path}: not a loadable TorchScript model ({type(error).__name__})") from None
        for needed in ("prepare", "at_time", "config_dict"):
            if not hasattr(module, needed):
                raise ModelError(f"{path}: not an EvUnroll export (no {needed}); export it with inference.export")
        module.eval()
        return cls(module, device=device, source=str(path))

    def correct(self, rs_image: np.ndarray, events: np.ndarray, *, t0_us: float, line_time_us: float,
                exposure_us: float, target_times_us) -> list[np.ndarray]:
        import torch

        if rs_image.dtype != np.uint8 or rs_image.ndim not in (2, 3):
            raise ValueError("Unroller.correct: rs_image must be HxW or HxWx3 uint8")
        h, w = rs_image.shape[:2]
        timing = RSTiming(float(t0_us), float(line_time_us), float(exposure_us), h)
        image = rs_image.astype(np.float32) / 255.0
        planes = [image] if image.ndim == 2 else [image[..., k] for k in range(image.shape[2])]
        if self.channels == 3:
            planes = [np.stack(planes * (3 if len(planes) == 1 else 1), axis=0)]
        else:
            planes = [p[None] for p in planes]  # a mono model corrects each colour plane on its own
        multiple = max(1 << self.depth, 4)
        ph, pw = (-h) % multiple, (-w) % multiple

        def tensor(a: np.ndarray) -> torch.Tensor:
            a = np.pad(a, ((0, 0), (0, ph), (0, pw)), mode="edge")
            return torch.from_numpy(np.ascontiguousarray(a, np.float32))[None].to(self.device)

        stack = tensor(voxel_stack(events, timing, w, bins=self.bins))
        row_stack = tensor(row_aligned_stack(events, timing, w, bins=self.bins))
        targets = [float(t) for t in np.atleast_1d(target_times_us)]
        outputs = [[] for _ in targets]
        per_target = [(tensor(split_stack(events, timing, w, target, bins=self.bins // 2)),
                       tensor(time_map(timing, w, target)), tensor(signed_event_sum(events, timing, w, target)[None]),
                       torch.tensor([(target - timing.t0_us) / timing.window_us], device=self.device))
                      for target in targets]
        with torch.no_grad():
            for plane in planes:
                base, memory = self.module.prepare(tensor(plane), stack, row_stack)
                for k, (split, tmap, integral, t_norm) in enumerate(per_target):
                    out, _, _ = self.module.at_time(base, memory, split, tmap, integral, t_norm)
                    outputs[k].append(out[0, :, :h, :w].cpu().numpy())
        frames = []
        for parts in outputs:
            arr = np.concatenate(parts, axis=0)
            arr = arr[0] if rs_image.ndim == 2 else np.moveaxis(arr, 0, -1)
            frames.append(np.rint(np.clip(arr, 0, 1) * 255).astype(np.uint8))
        return frames
