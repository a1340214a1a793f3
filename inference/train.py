"""Train the EvUnroll network on simulated samples: `python -m inference.train --data DIR --out RUN`.

Staged as in the paper: the flow and synthesis branches are trained on their own outputs, then the
refine module with them frozen, then (optionally) everything together. The loss is Charbonnier
plus an image-gradient term (no pretrained perceptual network is available offline, so gradients
stand in for it), plus total variation on the flow for the flow branch. Seeded and resumable:
`RUN/checkpoint.pt` holds the weights, optimiser, stage and step; `RUN/loss.png` plots the curves.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from drivers.errors import RigError
from inference.dataset import Sample, crop_sample
from inference.errors import ModelError
from inference.features import as_tensor, network_inputs
from inference.network import EvUnroll, EvUnrollConfig, with_floor
from inference.progress import Tracker, set_quiet
from inference.representations import RSTiming

__all__ = ["STAGES", "TrainConfig", "load_samples", "make_batch", "sample_tensors", "train"]

STAGES = ("flow", "synthesis", "refine", "joint")
_TRAINS = {"flow": ("deblur", "flow_net", "flow_refine"), "synthesis": ("deblur", "encoder", "lstm_forward",
           "lstm_backward", "attention", "fusion", "contrast"), "refine": ("refine",), "joint": None}


@dataclass(frozen=True)
class TrainConfig:
    steps_per_stage: tuple[int, int, int, int] = (1500, 1500, 800, 300)
    batch: int = 8
    crop: int = 64
    lr: float = 1e-3
    seed: int = 0
    width: int = 8
    depth: int = 3
    floor: bool = True  # Eq. 4 as a refine candidate (EvUnrollConfig.floor)
    checkpoint_every: int = 200
    device: str = "cpu"  # "cuda" on a GPU machine; batches are built on the CPU and moved


def load_samples(folders: Path | Sequence[Path]) -> list[Sample]:
    """Every sample in the .npz shards written by `inference.dataset`: one folder's, or several folders' in the
    order given (each folder's shards by name). A folder without shards is a FileNotFoundError naming it."""
    samples = []
    for folder in [folders] if isinstance(folders, str | Path) else folders:
        shards = sorted(Path(folder).glob("*.npz"))
        if not shards:
            raise FileNotFoundError(f"{folder}: no .npz samples (write them with python -m inference.dataset)")
        for shard in shards:
            data = np.load(shard)
            keys = sorted({k.split("_", 1)[0] for k in data.files}, key=int)
            for k in keys:
                t = data[f"{k}_timing"]
                samples.append(Sample(rs=data[f"{k}_rs"], events=data[f"{k}_events"],
                                      timing=RSTiming(float(t[0]), float(t[1]), float(t[2]), int(t[3])),
                                      targets_us=data[f"{k}_targets"], truth=data[f"{k}_truth"],
                                      **({"contrast": float(data[f"{k}_contrast"])} if f"{k}_contrast" in data
                                         else {})))
    return samples


def sample_tensors(sample: Sample, target_index: int, *, bins: int = EvUnrollConfig.bins) -> tuple[torch.Tensor, ...]:
    """Network inputs (built as `Unroller` builds them) and truth for one target time, each (1, C, H, W)."""
    inputs = network_inputs(sample.rs[None], sample.events, sample.timing, [sample.targets_us[target_index]], bins=bins)
    target = inputs.targets[0]
    return (as_tensor(inputs.image), as_tensor(inputs.stack), as_tensor(inputs.row_stack), as_tensor(target.split),
            as_tensor(target.time_map), as_tensor(target.integral), torch.tensor([target.t_norm], dtype=torch.float32),
            as_tensor(sample.truth[target_index][None]))


def make_batch(samples: list[Sample], rng: np.random.Generator, size: int, crop: int, *,
               bins: int = EvUnrollConfig.bins) -> tuple[torch.Tensor, ...]:
    """Random `crop`-wide strips of full height, randomly mirrored.

    Full height keeps every target time inside the strip's readout window (a shorter crop has a
    shorter window, which the frame's target times would fall outside of).
    """
    items = []
    for _ in range(size):
        s = samples[int(rng.integers(len(samples)))]
        h, w = s.rs.shape
        c = crop_sample(s, int(rng.integers(0, w - crop + 1)), 0, crop, h, flip=bool(rng.integers(2)))
        items.append(sample_tensors(c, int(rng.integers(len(c.targets_us))), bins=bins))
    return tuple(torch.cat(parts) for parts in zip(*items, strict=True))


def charbonnier(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return torch.sqrt((a - b) ** 2 + 1e-6).mean()


def gradient_loss(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    def grads(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return x[..., :, 1:] - x[..., :, :-1], x[..., 1:, :] - x[..., :-1, :]

    (ax, ay), (bx, by) = grads(a), grads(b)
    return (ax - bx).abs().mean() + (ay - by).abs().mean()


def total_variation(flow: torch.Tensor) -> torch.Tensor:
    return (flow[..., :, 1:] - flow[..., :, :-1]).abs().mean() + (flow[..., 1:, :] - flow[..., :-1, :]).abs().mean()


def stage_loss(model: EvUnroll, stage: str, batch: tuple[torch.Tensor, ...]) -> torch.Tensor:
    rs, stack, row_stack, split, tmap, integral, target, truth = batch
    if stage == "refine":
        with torch.no_grad():
            base, memory = model.prepare(rs, stack, row_stack)
    else:
        base, memory = model.prepare(rs, stack, row_stack)
    if stage == "flow":
        image, flow = model.flow_branch(base, split, tmap, target)
        return charbonnier(image, truth) + 0.5 * gradient_loss(image, truth) + 0.01 * total_variation(flow)
    if stage == "synthesis":
        image = model.synthesis_branch(base, memory, tmap, integral, target)
    elif stage == "refine":  # the branches are frozen: run them without building their graphs
        with torch.no_grad():
            i_flow = model.flow_branch(base, split, tmap, target)[0]
            i_syn = model.synthesis_branch(base, memory, tmap, integral, target)
        image = model.combine(i_flow, i_syn, base, tmap, integral)
    else:
        image, _, _ = model.at_time(base, memory, split, tmap, integral, target)
    return charbonnier(image, truth) + 0.5 * gradient_loss(image, truth)


def train(data: Path | Sequence[Path], out: Path, config: TrainConfig = TrainConfig(), *, log=print,  # noqa: B008
          init: Path | None = None, progress: Callable[[int, int], None] | None = None) -> Path:
    """Run (or resume) the staged training; returns the checkpoint path.

    `data`: one folder of shards or several (`load_samples`); a resume may name more than the run began with.
    `init`: start from another run's weights (fine-tuning on new data); ignored when resuming.
    `progress(done, total)`: steps over all stages, once before the first step (a resumed run's
    done so far) and after every step.
    """
    out.mkdir(parents=True, exist_ok=True)
    checkpoint = out / "checkpoint.pt"
    torch.manual_seed(config.seed)
    network = EvUnrollConfig(width=config.width, depth=config.depth, floor=config.floor)
    model = EvUnroll(network).to(config.device)
    state = {"stage": 0, "step": 0, "history": []}
    saved = (torch.load(checkpoint, weights_only=True, map_location=config.device)  # no pickle code
             if checkpoint.exists() else None)
    if saved is not None:
        model.load_state_dict(saved["model"])
        state = saved["state"]
    elif init is not None:
        weights, state["init"] = _starting_weights(init)
        if network.floor and weights["refine.tail.weight"].shape[0] == network.channels + 1:
            weights = with_floor(weights, network)  # a model from before the floor: same behaviour to start
        try:
            model.load_state_dict(weights)
        except RuntimeError:  # torch lists every mismatched tensor over many lines
            raise ModelError(f"{init}: its weights are not those of a width {config.width}, depth {config.depth} "
                             "EvUnroll (give --width and --depth of the model it came from)") from None
    samples = load_samples(data)
    state["samples"] = len(samples)
    started = time.perf_counter() - state.get("seconds", 0.0)  # wall time accumulates across resumes
    total_steps = sum(config.steps_per_stage)

    def done_steps() -> int:
        return sum(config.steps_per_stage[:state["stage"]]) + state["step"]

    # The campaign's log: one entry per invocation (a first run or a resume), so a card can count each run's steps.
    run = {"started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "from_step": done_steps(),
           "to_step": done_steps(), "seconds": 0.0, "threads": torch.get_num_threads(), "device": config.device}
    state.setdefault("runs", []).append(run)
    run_started = time.perf_counter()
    if progress:
        progress(done_steps(), total_steps)
    while state["stage"] < len(STAGES):
        stage = STAGES[state["stage"]]
        names = _TRAINS[stage]
        for name, param in model.named_parameters():
            param.requires_grad_(names is None or name.split(".")[0] in names)
        params = [p for p in model.parameters() if p.requires_grad]
        base_lr = config.lr if stage != "joint" else config.lr / 3
        optimiser = torch.optim.Adam(params, lr=base_lr)
        if saved is not None and saved.get("optimiser_stage", saved["state"]["stage"]) == state["stage"] \
                and "optimiser" in saved:
            try:
                optimiser.load_state_dict(saved["optimiser"])
            except ValueError:  # an older checkpoint saved at a stage's end holds the previous stage's optimiser
                pass
        saved = None
        steps = config.steps_per_stage[state["stage"]]
        while state["step"] < steps:
            rng = np.random.default_rng([config.seed, state["stage"], state["step"]])  # resumable batches
            for group in optimiser.param_groups:  # linear decay to a tenth within each stage
                group["lr"] = base_lr * (1.0 - 0.9 * state["step"] / max(steps, 1))
            batch = make_batch(samples, rng, config.batch, config.crop, bins=model.bins)
            loss = stage_loss(model, stage, tuple(t.to(config.device) for t in batch))
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            state["step"] += 1
            state["seconds"] = time.perf_counter() - started
            run["to_step"], run["seconds"] = done_steps(), round(time.perf_counter() - run_started, 1)
            state["history"].append([stage, state["step"], float(loss.detach())])
            if progress:
                progress(done_steps(), total_steps)
            if state["step"] % config.checkpoint_every == 0 or state["step"] == steps:
                _save(checkpoint, model, optimiser, state, config)
                log(f"{stage} step {state['step']}/{steps} loss {float(loss.detach()):.4f}")
        state["stage"] += 1
        state["step"] = 0
        _save(checkpoint, model, optimiser, state, config, optimiser_stage=state["stage"] - 1)
    _plot(state["history"], out / "loss.png")
    return checkpoint


def _starting_weights(init: Path) -> tuple[dict, dict]:
    """Weights to fine-tune from, and what they cost (earlier fine-tunes included) for the model card.

    `init` is a training run's checkpoint.pt, or an exported TorchScript model (the bundled one, say),
    whose card.json beside it tells what its training cost.
    """
    from inference.export import is_torchscript, network_from_torchscript, read_checkpoint

    if not is_torchscript(init):
        start = read_checkpoint(init)  # missing, unreadable or not inference.train's: one-line ModelError
        earlier = start["state"]
        steps, seconds = len(earlier["history"]), earlier.get("seconds", 0.0)
        before = earlier.get("init") or {}
    else:
        weights = network_from_torchscript(init).state_dict()  # a broken export: its own one-line ModelError
        training = _card_training(init.with_suffix(".card.json"))
        steps, seconds = training.get("steps", 0), training.get("wall_s") or 0.0
        before = training.get("init") or {}
        start, earlier = {"model": weights}, {"samples": training.get("samples"), "runs": training.get("runs")}
    # Every earlier run of the campaign (oldest first), so the next card still lists them.
    runs = [*(before.get("runs") or []), *(earlier.get("runs") or [])]
    info = {"from": str(init), "steps": steps + before.get("steps", 0), "samples": earlier.get("samples"),
            "seconds": seconds + before.get("seconds", 0.0), "runs": runs}
    return start["model"], info


def _card_training(card_path: Path) -> dict:
    """The `training` part of an exported model's card (empty without a card)."""
    if not card_path.is_file():
        return {}
    try:
        card = json.loads(card_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise ModelError(f"{card_path}: not a readable model card ({error})") from None
    training = card.get("training", {}) if isinstance(card, dict) else None
    if not isinstance(training, dict):
        raise ModelError(f"{card_path}: not a model card (no training record)")
    return training


def _save(path: Path, model, optimiser, state: dict, config: TrainConfig, *,
          optimiser_stage: int | None = None) -> None:
    """`optimiser_stage`: the stage the optimiser belongs to (at a stage's end, the one just finished)."""
    tmp = path.with_suffix(".tmp")
    torch.save({"model": model.state_dict(), "optimiser": optimiser.state_dict(), "state": state,
                "optimiser_stage": state["stage"] if optimiser_stage is None else optimiser_stage,
                "config": config.__dict__, "network": model.config_dict}, tmp)
    tmp.replace(path)


def _plot(history: list, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4))
    for stage in STAGES:
        losses = [h[2] for h in history if h[0] == stage]
        if losses:
            ax.plot(np.convolve(losses, np.ones(min(20, len(losses))) / min(20, len(losses)), mode="valid"),
                    label=stage)
    ax.set(xlabel="step within stage", ylabel="loss (smoothed)", yscale="log", title="EvUnroll training")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, nargs="+", required=True,
                        help="folder(s) of training .npz shards, their samples in the order given")
    parser.add_argument("--out", type=Path, required=True, help="run folder (resumed if it has a checkpoint)")
    parser.add_argument("--steps", type=int, nargs=4, help="steps for the flow, synthesis, refine, joint stages")
    parser.add_argument("--width", type=int, default=TrainConfig.width)
    parser.add_argument("--lr", type=float, default=TrainConfig.lr)
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--init", type=Path, help="start from this checkpoint's weights (fine-tune)")
    parser.add_argument("--depth", type=int, default=TrainConfig.depth)
    parser.add_argument("--no-floor", action="store_true",
                        help="the paper's two-way refine mask, without Eq. 4 as a third candidate")
    parser.add_argument("--crop", type=int, default=TrainConfig.crop)
    parser.add_argument("--device", default="cpu", help="cpu or cuda")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress bar (also RIG_QUIET=1)")
    args = parser.parse_args()
    config = TrainConfig(width=args.width, batch=args.batch, seed=args.seed, lr=args.lr, depth=args.depth,
                         crop=args.crop, device=args.device, floor=not args.no_floor,
                         **({"steps_per_stage": tuple(args.steps)} if args.steps else {}))
    set_quiet(args.quiet)
    try:
        with Tracker("training", unit="step") as bar:
            path = train(args.data, args.out, config, init=args.init, log=bar.write, progress=bar)
    except (RigError, FileNotFoundError) as error:  # a bad --init or --data: one line, no traceback
        raise SystemExit(f"inference.train: {error}") from None
    print(json.dumps({"checkpoint": str(path)}))


if __name__ == "__main__":
    main()
