"""Export a trained checkpoint as the bundled TorchScript model, with its model card.

`python -m inference.export --checkpoint RUN/checkpoint.pt [--out inference/models/evunroll-small.pt]`
writes the scripted model and `<name>.card.json` beside it: architecture and size, training
configuration and steps, the file's SHA-256, and (filled by `inference.evaluate`) the evaluation table.

The same weights also go out as a `torch.export` archive, `<name>.pt2` (`export_pt2`; `--pt2-from
MODEL.pt` makes one from an existing TorchScript file): two exported programs, `prepare` (per RS
frame) and `at_time` (per target time), with dynamic height and width, plus `config.json`.
`Unroller.load` takes either file. TorchScript stays the bundled format; torch 2.13 marks
`torch.jit` deprecated, and `torch.export` (with AOTInductor, `torch._inductor.aoti_compile_and_package`,
where a compiled artifact is wanted) is what replaces it.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import zipfile
from pathlib import Path

import torch

from drivers.errors import RigError, first_line
from inference.errors import ModelError
from inference.network import EvUnroll, EvUnrollConfig
from inference.unroller import BUNDLED_MODEL

__all__ = ["JIT_DEPRECATION", "PT2_PROGRAMS", "export_checkpoint", "export_pt2", "network_from_torchscript"]

PT2_PROGRAMS = ("prepare", "at_time")
JIT_DEPRECATION = ("torch 2.13 marks torch.jit (TorchScript) deprecated: the same weights are exported with "
                   "torch.export as a .pt2 archive beside this file, which Unroller.load also takes; new "
                   "deployments should use the .pt2 (or an AOTInductor package made from it).")


class _Method(torch.nn.Module):
    """One of EvUnroll's exported methods as a module's forward, which is what torch.export traces."""

    def __init__(self, model: EvUnroll, method: str) -> None:
        super().__init__()
        self.model = model
        self.method = method

    def forward(self, *args):
        return getattr(self.model, self.method)(*args)


def export_pt2(model: EvUnroll, out: Path) -> Path:
    """Write `model` as a torch.export archive (`prepare` and `at_time`, any padded height and width)."""
    from torch.export import Dim
    from torch.export.pt2_archive._package import package_pt2

    model = model.eval()
    config = model.config_dict
    c, n = int(config["channels"]), int(config["bins"])
    multiple = max(1 << model.depth, 4)  # the Unroller pads to this; the LSTM runs at a quarter
    h, w = Dim("h", min=1, max=4096), Dim("w", min=1, max=4096)
    size = (2 * multiple, 3 * multiple)
    image = {2: multiple * h, 3: multiple * w}
    with torch.no_grad():
        rs, stack, row_stack = torch.rand(1, c, *size), torch.randn(1, n, *size), torch.randn(1, n, *size)
        prepare = torch.export.export(_Method(model, "prepare"), (rs, stack, row_stack),
                                      dynamic_shapes=((image, image, image),))
        base, memory = model.prepare(rs, stack, row_stack)
        at_time_inputs = (base, memory, torch.randn(1, n, *size), torch.rand(1, 2, *size), torch.randn(1, 1, *size),
                          torch.tensor([0.4]))
        quarter = {3: multiple // 4 * h, 4: multiple // 4 * w}
        at_time = torch.export.export(_Method(model, "at_time"), at_time_inputs,
                                      dynamic_shapes=((image, quarter, image, image, image, None),))
    meta = {"config": dict(config), "format_version": int(model.format_version)}
    out.parent.mkdir(parents=True, exist_ok=True)
    package_pt2(str(out), exported_programs={"prepare": prepare, "at_time": at_time},
                extra_files={"config.json": json.dumps(meta)})
    return out


def _why(error: BaseException) -> str:
    """A torch error as one short clause (its messages run to many lines)."""
    return first_line(error, 200, typed=True)


def _existing(path: Path) -> Path:
    path = Path(path)
    if not path.is_file():
        raise ModelError(f"{path}: no such file")
    return path


def _network(source: Path, net, weights) -> EvUnroll:
    """An EvUnroll built from a saved config dict and holding `weights`.

    Raises:
        ModelError: the config or the weights are not an EvUnroll's (named after `source`).
    """
    try:
        model = EvUnroll(EvUnrollConfig(channels=net["channels"], width=net["width"], depth=net["depth"],
                                        bins=net["bins"], deblur=bool(net["deblur"]),
                                        floor=bool(net.get("floor", 0))))  # models before issue 28 have none
        model.load_state_dict(weights)
    except (KeyError, TypeError, ValueError, RuntimeError) as error:  # missing keys, wrong types, shapes
        raise ModelError(f"{source}: does not hold an EvUnroll network's config and weights ({_why(error)})") from None
    return model.eval()


def network_from_torchscript(path: Path) -> EvUnroll:
    """The EvUnroll network holding a TorchScript export's weights (to re-export them as .pt2).

    Raises:
        ModelError: the file is missing, not TorchScript (or cut short), or not an EvUnroll export.
    """
    path = _existing(path)
    try:
        scripted = torch.jit.load(str(path), map_location="cpu")
    except Exception as error:  # noqa: BLE001 - torch raises many types for a bad file
        raise ModelError(f"{path}: not a loadable TorchScript model ({_why(error)})") from None
    if not hasattr(scripted, "config_dict"):
        raise ModelError(f"{path}: not an EvUnroll export (no config_dict); export it with inference.export")
    return _network(path, dict(scripted.config_dict), scripted.state_dict())


def is_torchscript(path: Path) -> bool:
    """Whether the file is a TorchScript archive (a zip with code and constants.pkl, which checkpoints lack)."""
    try:
        with zipfile.ZipFile(path) as archive:
            return any(name.endswith("/constants.pkl") for name in archive.namelist())
    except (OSError, zipfile.BadZipFile):
        return False


def read_checkpoint(path: Path) -> dict:
    """A training checkpoint's contents, checked for what an export needs.

    Raises:
        ModelError: missing, not a torch file (or cut short), or not a checkpoint of inference.train.
    """
    path = _existing(path)
    if is_torchscript(path):
        raise ModelError(f"{path}: a TorchScript model, not a training checkpoint (--pt2-from takes a model)")
    try:
        saved = torch.load(path, map_location="cpu", weights_only=True)  # tensors and plain data only: no pickle code
    except Exception as error:  # noqa: BLE001 - torch raises many types for a bad file
        raise ModelError(f"{path}: not a checkpoint torch.load can read ({_why(error)})") from None
    needed = ("network", "model", "config", "state")
    missing = [k for k in needed if k not in saved] if isinstance(saved, dict) else list(needed)
    if not missing and not (isinstance(saved["state"], dict) and "history" in saved["state"]):
        missing = ["state.history"]
    if missing:
        raise ModelError(f"{path}: not a checkpoint of inference.train (no {', '.join(missing)})")
    return saved


def export_checkpoint(checkpoint: Path, out: Path = BUNDLED_MODEL, *, pt2: bool = False) -> Path:
    """TorchScript `out`, its card, and (with `pt2`, the CLI's default) the same weights as `out.pt2`.

    Raises:
        ModelError: the checkpoint is missing, unreadable, or not one inference.train wrote.
    """
    saved = read_checkpoint(checkpoint)
    net = saved["network"]
    model = _network(Path(checkpoint), net, saved["model"])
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
                     "init": saved["state"].get("init"), "runs": saved["state"].get("runs", [])},
        "evaluation": None,
        "trust": "TorchScript runs code when loaded: use the bundled file or files you made yourself.",
        "formats": {"torchscript": out.name, "torch_export": out.with_suffix(".pt2").name if pt2 else None,
                    "note": JIT_DEPRECATION},
    }
    if pt2:
        export_pt2(model, out.with_suffix(".pt2"))
    out.with_suffix(".card.json").write_text(json.dumps(card, indent=2) + "\n")
    return out


def _note_pt2_in_card(model: Path) -> None:
    """Record the .pt2 beside an existing model in its card (and re-render the card's page)."""
    card_path = model.with_suffix(".card.json")
    if not card_path.is_file():
        return
    try:
        card = json.loads(card_path.read_text())
    except ValueError as error:
        raise ModelError(f"{card_path}: not a model card (invalid JSON: {error}); the .pt2 was written") from None
    card["formats"] = {"torchscript": model.name, "torch_export": model.with_suffix(".pt2").name,
                       "note": JIT_DEPRECATION}
    card_path.write_text(json.dumps(card, indent=2) + "\n")
    if card.get("evaluation"):
        from inference.evaluate import write_card

        write_card(model, card["evaluation"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--checkpoint", type=Path, help="a training run's checkpoint.pt")
    source.add_argument("--pt2-from", type=Path, help="write only MODEL.pt2 from this TorchScript file's weights")
    parser.add_argument("--out", type=Path, default=BUNDLED_MODEL)
    parser.add_argument("--no-pt2", action="store_true", help="TorchScript only")
    args = parser.parse_args()
    try:
        if args.pt2_from:
            print(export_pt2(network_from_torchscript(args.pt2_from), args.pt2_from.with_suffix(".pt2")))
            _note_pt2_in_card(args.pt2_from)
            return
        print(export_checkpoint(args.checkpoint, args.out, pt2=not args.no_pt2))
    except RigError as error:
        parser.exit(1, f"{parser.prog}: error: {error}\n")
    except OSError as error:  # an output folder or file that cannot be written
        parser.exit(1, f"{parser.prog}: error: {error.filename or args.out}: {error.strerror or error}\n")


if __name__ == "__main__":
    main()
