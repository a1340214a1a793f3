"""Training: batches keep row timing, the loss goes down, a stopped run resumes where it was."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from inference.dataset import write_split
from inference.train import TrainConfig, load_samples, make_batch, train

TINY = TrainConfig(steps_per_stage=(6, 4, 3, 2), batch=2, crop=32, width=4, depth=2, checkpoint_every=2, lr=1e-3)


def test_batches_have_network_shapes(tmp_path):
    write_split(tmp_path, "train", 2)
    samples = load_samples(tmp_path)
    rs, stack, row_stack, split, tmap, integral, target, truth = make_batch(samples, np.random.default_rng(0), 3, 32)
    assert rs.shape == (3, 1, 128, 32) and stack.shape == (3, 16, 128, 32) and split.shape == (3, 16, 128, 32)
    assert integral.shape == (3, 1, 128, 32) and integral.abs().sum() > 0
    assert tmap.shape == (3, 2, 128, 32) and truth.shape == (3, 1, 128, 32) and ((target >= 0) & (target <= 1)).all()


def test_training_runs_all_stages_and_resumes(tmp_path):
    data, run = tmp_path / "data", tmp_path / "run"
    write_split(data, "train", 2)
    checkpoint = train(data, run, TINY, log=lambda s: None)
    saved = torch.load(checkpoint, weights_only=True)
    assert saved["state"]["stage"] == 4 and len(saved["state"]["history"]) == sum(TINY.steps_per_stage)
    assert (run / "loss.png").stat().st_size > 1000
    # A finished run resumed does nothing more; a run cut after stage 0 continues from its checkpoint.
    train(data, run, TINY, log=lambda s: None)
    assert len(torch.load(checkpoint, weights_only=True)["state"]["history"]) == sum(TINY.steps_per_stage)


def test_flow_stage_loss_decreases(tmp_path):
    data, run = tmp_path / "data", tmp_path / "run"
    write_split(data, "train", 2)
    config = TrainConfig(steps_per_stage=(40, 0, 0, 0), batch=2, crop=32, width=4, depth=2, checkpoint_every=40,
                         lr=2e-3)
    history = torch.load(train(data, run, config, log=lambda s: None), weights_only=True)["state"]["history"]
    losses = [h[2] for h in history]
    assert np.mean(losses[-10:]) < np.mean(losses[:10])


def test_export_then_unroller_on_any_size(tmp_path):
    import json

    from drivers.events import EVENT_DTYPE
    from inference.export import export_checkpoint
    from inference.representations import RSTiming
    from inference.unroller import Unroller

    data, run = tmp_path / "data", tmp_path / "run"
    write_split(data, "train", 1)
    config = TrainConfig(steps_per_stage=(1, 1, 1, 0), batch=1, crop=32, width=4, depth=2, checkpoint_every=1)
    model_file = export_checkpoint(train(data, run, config, log=lambda s: None), tmp_path / "m.pt")
    card = json.loads(model_file.with_suffix(".card.json").read_text())
    import hashlib

    assert card["sha256"] == hashlib.sha256(model_file.read_bytes()).hexdigest()
    assert card["architecture"]["width"] == 4 and card["training"]["steps"] == 3
    unroller = Unroller.load(model_file)
    cd = np.zeros(50, EVENT_DTYPE)
    rng = np.random.default_rng(0)
    cd["x"], cd["y"], cd["p"] = rng.integers(0, 37, 50), rng.integers(0, 23, 50), rng.integers(0, 2, 50)
    cd["t"] = np.sort(rng.integers(1000, 1000 + 22 * 10 + 100, 50))
    for image in (rng.integers(0, 255, (23, 37), dtype=np.uint8), rng.integers(0, 255, (23, 37, 3), dtype=np.uint8)):
        frames = unroller.correct(image, cd, RSTiming(1000, 10, 100, 23), [1000, 1100, 1320])
        assert len(frames) == 3 and all(f.shape == image.shape and f.dtype == np.uint8 for f in frames)


def test_unroller_refuses_bad_model_files(tmp_path):

    from inference.errors import ModelError
    from inference.unroller import Unroller

    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a model")
    with pytest.raises(ModelError, match="not a loadable TorchScript"):
        Unroller.load(bad)
    with pytest.raises(ModelError, match="no such file"):
        Unroller.load(tmp_path / "absent.pt")


def test_a_bad_init_file_is_one_line(tmp_path, monkeypatch):
    import sys

    from inference import train as train_module

    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"junk")
    monkeypatch.setattr(sys, "argv", ["inference.train", "--data", str(tmp_path), "--out", str(tmp_path / "run"),
                                      "--init", str(bad), "-q"])
    with pytest.raises(SystemExit) as exited:
        train_module.main()
    message = str(exited.value.code)
    assert message.startswith(f"inference.train: {bad}: not a checkpoint") and "\n" not in message


def test_fine_tuning_starts_from_a_checkpoint_or_an_export_and_counts_what_they_cost(tmp_path):
    from inference.export import export_checkpoint

    data = tmp_path / "data"
    write_split(data, "train", 1)
    config = TrainConfig(steps_per_stage=(2, 1, 0, 0), batch=1, crop=32, width=4, depth=2, checkpoint_every=1)
    first = train(data, tmp_path / "first", config, log=lambda s: None)
    exported = export_checkpoint(first, tmp_path / "first.pt")
    weights = torch.load(first, weights_only=True)["model"]
    for name, init in (("checkpoint", first), ("export", exported)):
        again = torch.load(train(data, tmp_path / f"from-{name}", config, init=init, log=lambda s: None),
                           weights_only=True)
        assert again["state"]["init"]["steps"] == 3 and again["state"]["init"]["from"] == str(init)
        assert set(again["model"]) == set(weights)  # the same network, trained on

    from inference.errors import ModelError

    exported.with_suffix(".card.json").write_text("{not json")
    with pytest.raises(ModelError, match="not a readable model card"):
        train(data, tmp_path / "from-bad-card", config, init=exported, log=lambda s: None)


def test_a_stopped_campaign_logs_each_run_and_counts_every_step(tmp_path):
    """Stop mid-stage (as a killed process would), resume: two runs, whose steps add up to the whole."""

    data, run = tmp_path / "data", tmp_path / "run"
    write_split(data, "train", 1)

    class Stop(Exception):
        pass

    def stop_after_7(done, total):
        if done == 7:
            raise Stop

    with pytest.raises(Stop):
        train(data, run, TINY, log=lambda s: None, progress=stop_after_7)
    saved = torch.load(train(data, run, TINY, log=lambda s: None), weights_only=True)
    runs = saved["state"]["runs"]
    assert [r["from_step"] for r in runs] == [0, 6]  # the last checkpoint before the stop: step 6
    assert runs[-1]["to_step"] == sum(TINY.steps_per_stage)
    assert all(r["seconds"] >= 0 and r["threads"] >= 1 for r in runs)


def test_a_two_way_model_fine_tunes_into_the_floor_network(tmp_path):
    from inference.export import export_checkpoint

    data = tmp_path / "data"
    write_split(data, "train", 1)
    two_way = TrainConfig(steps_per_stage=(1, 0, 0, 0), batch=1, crop=32, width=4, depth=2, floor=False)
    old = export_checkpoint(train(data, tmp_path / "old", two_way, log=lambda s: None), tmp_path / "old.pt")
    floor = TrainConfig(steps_per_stage=(0, 0, 1, 0), batch=1, crop=32, width=4, depth=2)
    saved = torch.load(train(data, tmp_path / "new", floor, init=old, log=lambda s: None), weights_only=True)
    assert saved["network"]["floor"] == 1 and saved["model"]["refine.tail.weight"].shape[0] == 1 + 3


def test_a_fine_tune_keeps_the_earlier_runs_of_the_campaign(tmp_path):
    from inference.export import export_checkpoint

    data = tmp_path / "data"
    write_split(data, "train", 1)
    config = TrainConfig(steps_per_stage=(2, 0, 0, 0), batch=1, crop=32, width=4, depth=2)
    first = export_checkpoint(train(data, tmp_path / "first", config, log=lambda s: None), tmp_path / "first.pt")
    second = torch.load(train(data, tmp_path / "second", config, init=first, log=lambda s: None), weights_only=True)
    assert [r["to_step"] for r in second["state"]["init"]["runs"]] == [2]  # the first model's run
    assert [r["to_step"] for r in second["state"]["runs"]] == [2]  # and its own


def test_several_data_folders_train_as_one_folder_of_their_shards(tmp_path):
    """`--data A B` is the samples of A then B: the same run as one folder holding both folders' shards."""
    write_split(tmp_path / "a", "train", 1)
    write_split(tmp_path / "b", "train", 1, first=1)
    write_split(tmp_path / "both", "train", 2, per_shard=1)
    config = TrainConfig(steps_per_stage=(3, 0, 0, 0), batch=2, crop=32, width=4, depth=2, checkpoint_every=3)
    apart = torch.load(train([tmp_path / "a", tmp_path / "b"], tmp_path / "run-apart", config, log=lambda s: None),
                       weights_only=True)
    together = torch.load(train(tmp_path / "both", tmp_path / "run-together", config, log=lambda s: None),
                          weights_only=True)
    assert apart["state"]["samples"] == 2
    for name, weights in together["model"].items():
        torch.testing.assert_close(apart["model"][name], weights, rtol=0, atol=0)
    changed = torch.load(train([tmp_path / "b", tmp_path / "a"], tmp_path / "run-swapped", config,
                               log=lambda s: None), weights_only=True)
    assert any(not torch.equal(changed["model"][n], w) for n, w in together["model"].items())  # order matters
    (tmp_path / "typo").mkdir()
    with pytest.raises(FileNotFoundError, match="typo: no .npz samples"):  # never a silently smaller run
        train([tmp_path / "a", tmp_path / "typo"], tmp_path / "run-typo", config, log=lambda s: None)
