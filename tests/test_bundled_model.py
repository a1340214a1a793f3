"""The bundled model: loads with no download, its card matches the file, it beats the RS input on held-out data."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

from inference import Unroller
from inference.dataset import SPLITS, make_sample, random_config
from inference.evaluate import psnr
from inference.unroller import BUNDLED_MODEL


def test_the_bundled_model_is_a_named_size_within_the_cpu_budget():
    from inference.network import MODEL_SIZES, EvUnroll

    card = json.loads(BUNDLED_MODEL.with_suffix(".card.json").read_text())
    net = card["architecture"]
    sizes = {name: (c.width, c.depth) for name, c in MODEL_SIZES.items()}
    assert (net["width"], net["depth"]) in sizes.values()
    assert card["evaluation"]["ms_per_gs_frame_cpu"] <= 600.0  # issue 28's bundling rule (2 cores, 640x360, 8 targets)
    parameters = {name: sum(p.numel() for p in EvUnroll(c).parameters()) for name, c in MODEL_SIZES.items()}
    assert parameters["small"] < 1e6 < 2e6 < parameters["large"] < 6e6  # a CPU size and one of a few million


def test_card_describes_the_bundled_file():
    card = json.loads(BUNDLED_MODEL.with_suffix(".card.json").read_text())
    assert card["sha256"] == hashlib.sha256(BUNDLED_MODEL.read_bytes()).hexdigest()
    assert BUNDLED_MODEL.stat().st_size <= 20e6
    sets = card["evaluation"]["sets"]
    assert {"test-clean", "test-noisy"} <= set(sets)
    for result in sets.values():
        assert {"rs", "physics", "flow", "synthesis", "full"} <= set(result)


@pytest.mark.parametrize("split", ["test-clean", "test-noisy"])
def test_bundled_model_beats_the_rs_input_on_held_out_samples(split):
    unroller = Unroller.load()
    first, _, textures, noisy = SPLITS[split]
    gains = []
    for k in range(3):  # seeds and textures never used in training
        sample = make_sample(random_config(first + 900 + k, textures=textures, noisy=noisy))
        rs = np.rint(sample.rs * 255).astype(np.uint8)
        t = sample.timing
        frames = unroller.correct(rs, sample.events, t, sample.targets_us)
        for frame, truth in zip(frames, sample.truth, strict=True):
            gains.append(psnr(frame / 255.0, truth) - psnr(sample.rs, truth))
    print(f"\n{split}: bundled model gains {np.mean(gains):+.2f} dB PSNR over the RS input "
          f"(min {np.min(gains):+.2f} dB, {len(gains)} GS frames)")
    assert np.mean(gains) >= 2.0 and np.median(gains) > 0


def test_tiled_run_matches_the_whole_frame():
    # The bundled model's receptive field is what the default overlap has to hide.
    from inference.unroller import DEFAULT_OVERLAP

    unroller = Unroller.load()
    _, _, textures, _ = SPLITS["test-clean"]
    sample = make_sample(random_config(2_000_950, textures=textures, size=(320, 192)))
    rs = np.rint(sample.rs * 255).astype(np.uint8)
    whole = unroller.correct(rs, sample.events, sample.timing, sample.targets_us[:1], tile=None)[0]
    tiled = unroller.correct(rs, sample.events, sample.timing, sample.targets_us[:1], tile=128,
                             overlap=DEFAULT_OVERLAP)[0]
    diff = np.abs(whole.astype(int) - tiled.astype(int))
    print(f"\ntiled (128 px, overlap {DEFAULT_OVERLAP}) vs whole: mean {diff.mean():.3f} DN, max {diff.max()} DN")
    assert diff.mean() < 0.2 and diff.max() <= 3
