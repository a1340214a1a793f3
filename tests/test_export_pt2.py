"""The torch.export archive (.pt2) of a model gives what its TorchScript file gives, through Unroller.load."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from inference import Unroller
from inference.errors import ModelError
from inference.evaluate import timing_frame
from inference.export import JIT_DEPRECATION, export_pt2, network_from_torchscript
from inference.features import as_tensor, network_inputs
from inference.network import EvUnroll, EvUnrollConfig


@pytest.fixture(scope="module")
def both(tmp_path_factory):
    """One tiny untrained network, scripted and exported (the .pt2 from the scripted file's weights)."""
    root = tmp_path_factory.mktemp("pt2")
    torch.manual_seed(3)
    model = EvUnroll(EvUnrollConfig(width=4, depth=2, bins=4)).eval()
    with torch.no_grad():  # a visible learned contrast, so the synthesis branch is not the identity
        model.contrast.fill_(0.3)
    script = root / "tiny.pt"
    torch.jit.script(model).save(str(script))
    return script, export_pt2(network_from_torchscript(script), root / "tiny.pt2")


def _largest_difference(a: Unroller, b: Unroller, image, events, timing, targets) -> float:
    """Largest |difference| of the raw float outputs (per-frame state and every branch at every target)."""
    inputs = network_inputs(image[None] / 255.0, events, timing, targets, bins=a.bins)
    with torch.no_grad():
        tensors = [as_tensor(x, multiple=a.multiple) for x in (inputs.image, inputs.stack, inputs.row_stack)]
        (base_a, mem_a), (base_b, mem_b) = a.module.prepare(*tensors), b.module.prepare(*tensors)
        worst = max(float((base_a - base_b).abs().max()), float((mem_a - mem_b).abs().max()))
        for t in inputs.targets:
            per = [as_tensor(x, multiple=a.multiple) for x in (t.split, t.time_map, t.integral)]
            target = torch.tensor([t.t_norm], dtype=torch.float32)
            made_a = a.module.at_time(base_a, mem_a, *per, target)
            made_b = b.module.at_time(base_b, mem_b, *per, target)
            worst = max(worst, *(float((x - y).abs().max()) for x, y in zip(made_a, made_b, strict=True)))
    return worst


@pytest.mark.slow
def test_torchscript_and_pt2_give_the_same_output(both):
    script, archive = both
    a, b = Unroller.load(script), Unroller.load(archive)
    assert a.bins == b.bins == 4 and a.multiple == b.multiple
    for size in ((56, 40), (72, 33)):  # two sizes: the archive's height and width are dynamic
        image, events, timing = timing_frame(*size, events_per_pixel=2.0, seed=1)
        targets = [timing.t0_us + 0.2 * timing.window_us, timing.t0_us + 0.9 * timing.window_us]
        assert _largest_difference(a, b, image, events, timing, targets) <= 1e-4
        made_a, made_b = a.correct(image, events, timing, targets), b.correct(image, events, timing, targets)
        for x, y in zip(made_a, made_b, strict=True):
            assert np.abs(x.astype(int) - y.astype(int)).max() <= 1  # uint8 rounding of values 1e-4 apart


def test_a_broken_pt2_is_one_clear_error(tmp_path):
    bad = tmp_path / "bad.pt2"
    bad.write_bytes(b"PK\x03\x04 not really a zip")
    with pytest.raises(ModelError, match=r"bad.pt2: not a loadable torch.export archive"):
        Unroller.load(bad)


def test_card_says_torchscript_is_deprecated_and_what_replaces_it(tiny_model_path):
    card = json.loads(tiny_model_path.with_suffix(".card.json").read_text())
    assert card["formats"]["note"] == JIT_DEPRECATION


@pytest.mark.slow
def test_the_bundled_pt2_gives_the_bundled_models_output():
    from inference.unroller import BUNDLED_MODEL

    archive = BUNDLED_MODEL.with_suffix(".pt2")
    if not archive.is_file():
        pytest.skip("no .pt2 bundled beside the TorchScript model")
    a, b = Unroller.load(BUNDLED_MODEL), Unroller.load(archive)
    image, events, timing = timing_frame(64, 48, events_per_pixel=1.0, seed=2)
    targets = [timing.t0_us + 0.5 * timing.window_us]
    assert _largest_difference(a, b, image, events, timing, targets) <= 1e-4


def _checkpoint(path, **change):
    """A checkpoint as inference.train saves one (untrained weights), with entries replaced or removed (None)."""
    model = EvUnroll(EvUnrollConfig(width=4, depth=2, bins=4))
    saved = {"model": model.state_dict(), "optimiser": {}, "network": model.config_dict, "config": {"steps": 1},
             "state": {"history": [["stage1", 0, 0.5]], "stage": 0}}
    saved.update(change)
    torch.save({k: v for k, v in saved.items() if v is not None}, path)
    return path


def _export_cli(monkeypatch, capsys, *argv) -> str:
    """`python -m inference.export ARGV` in this process: its one-line error (asserting exit 1)."""
    from inference import export

    monkeypatch.setattr("sys.argv", ["python -m inference.export", *map(str, argv)])
    with pytest.raises(SystemExit) as exited:
        export.main()
    err = capsys.readouterr().err.strip()
    assert exited.value.code == 1 and "\n" not in err and err.startswith("python -m inference.export: error: "), err
    return err


@pytest.fixture(scope="module")
def scripted(tmp_path_factory):
    """A tiny untrained EvUnroll as TorchScript (without `both`'s slow torch.export)."""
    path = tmp_path_factory.mktemp("scripted") / "tiny.pt"
    torch.jit.script(EvUnroll(EvUnrollConfig(width=4, depth=2, bins=4)).eval()).save(str(path))
    return path


def _bad_model_files(root, script) -> dict:
    linear = root / "linear.pt"
    torch.jit.script(torch.nn.Linear(2, 2)).save(str(linear))
    files = {"missing": (root / "missing.pt", "no such file"),
             "random bytes": (root / "random.pt", "not a loadable TorchScript model"),
             "truncated": (root / "cut.pt", "not a loadable TorchScript model"),
             "not EvUnroll": (linear, "not an EvUnroll export")}
    files["random bytes"][0].write_bytes(np.random.default_rng(0).bytes(5000))
    files["truncated"][0].write_bytes(script.read_bytes()[: script.stat().st_size // 2])
    return files


def test_pt2_from_a_bad_file_is_one_line_naming_it(scripted, tmp_path, monkeypatch, capsys):
    for name, (path, problem) in _bad_model_files(tmp_path, scripted).items():
        err = _export_cli(monkeypatch, capsys, "--pt2-from", path)
        assert f"{path}: {problem}" in err, (name, err)
        assert not path.with_suffix(".pt2").exists()


def test_checkpoint_that_is_bad_is_one_line_naming_it(scripted, tmp_path, monkeypatch, capsys):
    good = _checkpoint(tmp_path / "good.pt")
    cut = tmp_path / "cut.pt"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    cases = [(tmp_path / "missing.pt", "no such file"), (cut, "not a checkpoint torch.load can read"),
             (scripted, "a TorchScript model, not a training checkpoint"),
             (_checkpoint(tmp_path / "nomodel.pt", model=None), "not a checkpoint of inference.train (no model)"),
             (_checkpoint(tmp_path / "list.pt", state=[1]), "not a checkpoint of inference.train (no state.history)"),
             (_checkpoint(tmp_path / "other.pt", network={"channels": 1, "width": 8, "depth": 2, "bins": 4,
                                                          "deblur": 0}),
              "does not hold an EvUnroll network's config and weights (RuntimeError")]
    for path, problem in cases:
        err = _export_cli(monkeypatch, capsys, "--checkpoint", path, "--out", tmp_path / "out" / "m.pt", "--no-pt2")
        assert f"{path}: {problem}" in err, err
    assert not (tmp_path / "out").exists()
    # A good checkpoint still exports, and the file loads.
    from inference import export

    monkeypatch.setattr("sys.argv", ["x", "--checkpoint", str(good), "--out", str(tmp_path / "out" / "m.pt"),
                                     "--no-pt2"])
    export.main()
    assert Unroller.load(tmp_path / "out" / "m.pt").bins == 4


def test_export_module_on_a_missing_file_exits_1_without_traceback(tmp_path):
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-m", "inference.export", "--pt2-from", str(tmp_path / "none.pt")],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 1 and done.stderr.strip().endswith(f"{tmp_path / 'none.pt'}: no such file"), done.stderr
    assert "Traceback" not in done.stderr
