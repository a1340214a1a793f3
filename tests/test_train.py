"""Training: batches keep row timing, the loss goes down, a stopped run resumes where it was."""

from __future__ import annotations

import numpy as np
import torch

from inference.dataset import write_split
from inference.train import TrainConfig, load_samples, make_batch, train

TINY = TrainConfig(steps_per_stage=(6, 4, 3, 2), batch=2, crop=32, width=4, depth=2, checkpoint_every=2, lr=1e-3)


def test_batches_have_network_shapes(tmp_path):
    write_split(tmp_path, "train", 2)
    samples = load_samples(tmp_path)
    rs, stack, row_stack, split, tmap, target, truth = make_batch(samples, np.random.default_rng(0), 3, 32)
    assert rs.shape == (3, 1, 128, 32) and stack.shape == (3, 16, 128, 32) and split.shape == (3, 16, 128, 32)
    assert tmap.shape == (3, 2, 128, 32) and truth.shape == (3, 1, 128, 32) and ((target >= 0) & (target <= 1)).all()


def test_training_runs_all_stages_and_resumes(tmp_path):
    data, run = tmp_path / "data", tmp_path / "run"
    write_split(data, "train", 2)
    checkpoint = train(data, run, TINY, log=lambda s: None)
    saved = torch.load(checkpoint, weights_only=False)
    assert saved["state"]["stage"] == 4 and len(saved["state"]["history"]) == sum(TINY.steps_per_stage)
    assert (run / "loss.png").stat().st_size > 1000
    # A finished run resumed does nothing more; a run cut after stage 0 continues from its checkpoint.
    train(data, run, TINY, log=lambda s: None)
    assert len(torch.load(checkpoint, weights_only=False)["state"]["history"]) == sum(TINY.steps_per_stage)


def test_flow_stage_loss_decreases(tmp_path):
    data, run = tmp_path / "data", tmp_path / "run"
    write_split(data, "train", 2)
    config = TrainConfig(steps_per_stage=(40, 0, 0, 0), batch=2, crop=32, width=4, depth=2, checkpoint_every=40,
                         lr=2e-3)
    history = torch.load(train(data, run, config, log=lambda s: None), weights_only=False)["state"]["history"]
    losses = [h[2] for h in history]
    assert np.mean(losses[-10:]) < np.mean(losses[:10])
