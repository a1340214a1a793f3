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
        frames = unroller.correct(rs, sample.events, t0_us=t.t0_us, line_time_us=t.line_time_us,
                                  exposure_us=t.exposure_us, target_times_us=sample.targets_us)
        for frame, truth in zip(frames, sample.truth, strict=True):
            gains.append(psnr(frame / 255.0, truth) - psnr(sample.rs, truth))
    print(f"\n{split}: bundled model gains {np.mean(gains):+.2f} dB PSNR over the RS input "
          f"(min {np.min(gains):+.2f} dB, {len(gains)} GS frames)")
    assert np.mean(gains) >= 2.0 and np.median(gains) > 0
