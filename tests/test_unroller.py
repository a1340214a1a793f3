"""Unroller: tiles blend into what an untiled run gives, the tile grid covers every pixel, bad input is refused."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.events import EVENT_DTYPE
from inference.dataset import make_sample, random_config
from inference.representations import RSTiming
from inference.unroller import Unroller, tile_grid


@pytest.fixture(scope="module")
def tiny_model(tiny_model_path):
    return Unroller.load(tiny_model_path)


@pytest.mark.parametrize("h, w, tile, overlap", [(100, 37, 64, 16), (1860, 2880, 512, 48), (8, 8, 512, 48)])
def test_tile_grid_covers_every_pixel(h, w, tile, overlap):
    covered = np.zeros((h, w), int)
    for y0, y1, x0, x1 in tile_grid(h, w, tile, overlap):
        assert 0 <= y0 < y1 <= h and 0 <= x0 < x1 <= w and y1 - y0 <= tile and x1 - x0 <= tile
        covered[y0:y1, x0:x1] += 1
    assert covered.min() >= 1


def test_tiled_interior_matches_untiled(tiny_model):
    sample = make_sample(random_config(2_000_500, size=(192, 128)))
    rs = np.rint(sample.rs * 255).astype(np.uint8)
    whole = tiny_model.correct(rs, sample.events, sample.timing, sample.targets_us[:2], tile=None)
    tiled = tiny_model.correct(rs, sample.events, sample.timing, sample.targets_us[:2], tile=64, overlap=24)
    for a, b in zip(whole, tiled, strict=True):
        diff = np.abs(a.astype(int) - b.astype(int))[8:-8, 8:-8]
        assert diff.mean() < 0.5 and np.percentile(diff, 99) <= 3, (diff.mean(), np.percentile(diff, 99))
    # Tiling must not be a no-op for this test to mean anything: the tiles really differ at their seams.
    assert len(tile_grid(128, 192, 64, 24)) > 4


def test_colour_and_mono_inputs_keep_their_shape(tiny_model):
    rng = np.random.default_rng(0)
    cd = np.zeros(40, EVENT_DTYPE)
    cd["x"], cd["y"], cd["p"] = rng.integers(0, 30, 40), rng.integers(0, 20, 40), rng.integers(0, 2, 40)
    cd["t"] = np.sort(rng.integers(0, 300, 40))
    for image in (rng.integers(0, 255, (20, 30), dtype=np.uint8), rng.integers(0, 255, (20, 30, 3), dtype=np.uint8)):
        frames = tiny_model.correct(image, cd, RSTiming(0, 10, 100, 20), [0, 150], tile=16, overlap=4)
        assert [f.shape for f in frames] == [image.shape] * 2 and all(f.dtype == np.uint8 for f in frames)
    with pytest.raises(ValueError, match="uint8"):
        tiny_model.correct(np.zeros((4, 4), np.float32), cd, RSTiming(0, 1, 1, 4), [0])
    with pytest.raises(ValueError, match="20 rows but its timing 30"):  # a timing for another frame
        tiny_model.correct(image, cd, RSTiming(0, 10, 100, 30), [0])


def test_an_export_of_another_format_is_refused(tmp_path):
    import torch

    from inference.errors import ModelError
    from inference.network import EvUnroll, EvUnrollConfig

    model = EvUnroll(EvUnrollConfig(width=4, depth=2)).eval()
    model.format_version = 1  # as a file from an older release would say
    path = tmp_path / "old.pt"
    torch.jit.script(model).save(str(path))
    with pytest.raises(ModelError, match="model format 1, but this software runs format 2"):
        Unroller.load(path)
