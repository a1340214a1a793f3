"""Export a trained checkpoint as the bundled TorchScript model, with its model card.

`python -m inference.export --checkpoint RUN/checkpoint.pt [--out inference/models/evunroll-small.pt]`
writes the scripted model and `<name>.card.json` beside it: architecture and size, training
configuration and steps, the file's SHA-256, and (filled by `inference.evaluate`) the evaluation table.
"""

from __future__ import annotations

import argparse
import hashlib
import json
from pathlib import Path

import torch

from inference.network import EvUnroll, EvUnrollConfig
from inference.unroller import BUNDLED_MODEL

__all__ = ["export_checkpoint"]


def export_checkpoint(checkpoint: Path, out: Path = BUNDLED_MODEL) -> Path:
    saved = torch.load(checkpoint, map_location="cpu", weights_only=True)  # tensors and plain data only: no pickle code
    net = saved["network"]
    model = EvUnroll(EvUnrollConfig(channels=net["channels"], width=net["width"], depth=net["depth"],
                                    bins=net["bins"], deblur=bool(net["deblur"])))
    model.load_state_dict(saved["model"])
    model.eval()
    out.parent.mkdir(parents=True, exist_ok=True)
    torch.jit.script(model).save(str(out))
    digest = hashlib.sha256(out.read_bytes()).hexdigest()
    history = saved["state"]["history"]
    final_loss = {}
    for stage, _, loss in history:
        final_loss[stage] = loss  # the last step's loss of each stage
    card = {
        "model": out.name, "sha256": digest, "bytes": out.stat().st_size,
        "architecture": {**net, "parameters": sum(p.numel() for p in model.parameters())},
        "training": {"config": saved["config"], "steps": len(history), "final_loss": final_loss,
                     "samples": saved["state"].get("samples"), "wall_s": saved["state"].get("seconds"),
                     "init": saved["state"].get("init")},
        "evaluation": None,
        "trust": "TorchScript runs code when loaded: use the bundled file or files you made yourself.",
    }
    out.with_suffix(".card.json").write_text(json.dumps(card, indent=2) + "\n")
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", type=Path, required=True)
    parser.add_argument("--out", type=Path, default=BUNDLED_MODEL)
    args = parser.parse_args()
    print(export_checkpoint(args.checkpoint, args.out))


if __name__ == "__main__":
    main()
