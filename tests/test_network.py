"""The EvUnroll network: shapes for any size and batch, TorchScript equals eager, gradients, per-frame caching."""

from __future__ import annotations

import pytest
import torch

from inference.layers import backward_warp
from inference.network import EvUnroll, EvUnrollConfig

CONFIG = EvUnrollConfig(channels=1, width=4, depth=2, bins=16)


def _inputs(b: int, h: int, w: int, c: int = 1, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    rand = lambda k: torch.rand(b, k, h, w, generator=g)  # noqa: E731
    return rand(c), rand(16), rand(16), rand(16), rand(2), rand(1) - 0.5, torch.rand(b, generator=g)


@pytest.mark.parametrize("b, h, w", [(1, 16, 16), (2, 13, 29), (1, 7, 5)])
def test_any_size_and_batch(b, h, w):
    torch.manual_seed(0)
    model = EvUnroll(CONFIG).eval()
    with torch.no_grad():
        out = model(*_inputs(b, h, w))
    assert out.shape == (b, 1, h, w) and torch.isfinite(out).all() and out.min() >= 0 and out.max() <= 1


def test_colour_images():
    model = EvUnroll(EvUnrollConfig(channels=3, width=4, depth=2)).eval()
    with torch.no_grad():
        assert model(*_inputs(1, 12, 20, c=3)).shape == (1, 3, 12, 20)


def test_torchscript_matches_eager_and_reloads(tmp_path):
    torch.manual_seed(1)
    model = EvUnroll(CONFIG).eval()
    scripted = torch.jit.script(model)
    path = tmp_path / "m.pt"
    scripted.save(str(path))
    loaded = torch.jit.load(str(path))
    args = _inputs(2, 10, 18)
    with torch.no_grad():
        torch.testing.assert_close(loaded(*args), model(*args))


def test_gradients_reach_every_branch():
    torch.manual_seed(2)
    model = EvUnroll(CONFIG)
    out = model(*_inputs(1, 16, 16))
    out.mean().backward()
    for name in ("deblur", "flow_net", "flow_refine", "encoder", "lstm_forward", "lstm_backward", "attention", "fusion",
                 "refine"):
        grads = [p.grad for p in getattr(model, name).parameters()]
        assert all(g is not None and torch.isfinite(g).all() for g in grads), name
        assert any(g.abs().sum() > 0 for g in grads), name


def test_per_frame_work_is_shared_across_target_times():
    torch.manual_seed(3)
    model = EvUnroll(CONFIG).eval()
    rs, stack, row_stack, split, tmap, integral, _ = _inputs(1, 16, 16)
    with torch.no_grad():
        base, memory = model.prepare(rs, stack, row_stack)
        for t in (0.0, 0.4, 1.0):
            target = torch.tensor([t])
            cached, _, _ = model.at_time(base, memory, split, tmap, integral, target)
            torch.testing.assert_close(cached, model(rs, stack, row_stack, split, tmap, integral, target))


def test_backward_warp_moves_content_by_the_flow():
    image = torch.zeros(1, 1, 5, 7)
    image[0, 0, 2, 3] = 1.0
    flow = torch.zeros(1, 2, 5, 7)
    flow[:, 0] = 1.0  # each output pixel samples one pixel to its right
    out = backward_warp(image, flow)
    assert out[0, 0, 2, 2] == 1.0 and out[0, 0, 2, 3] == 0.0


def test_a_new_network_starts_as_eq4():
    """The floor (issue 28): before training, the output is Eq. 4's image, not the untrained branches'."""
    torch.manual_seed(4)
    model = EvUnroll(CONFIG).eval()
    rs, stack, row_stack, split, tmap, integral, target = _inputs(2, 16, 24)
    with torch.no_grad():
        base, memory = model.prepare(rs, stack, row_stack)
        out, i_flow, _ = model.at_time(base, memory, split, tmap, integral, target)
        physics = model.physics(base, integral)
    assert (out - physics).abs().mean() < 0.1 * (i_flow - physics).abs().mean()


def test_a_two_way_model_converts_to_the_floor_unchanged():
    """with_floor keeps an older model's output when its physics weight is switched off (bias -> -inf)."""
    from inference.network import with_floor

    torch.manual_seed(5)
    two_way = EvUnroll(EvUnrollConfig(channels=1, width=4, depth=2, floor=False)).eval()
    weights = with_floor(two_way.state_dict(), CONFIG)
    floor = EvUnroll(CONFIG).eval()
    floor.load_state_dict(weights)
    args = _inputs(1, 16, 16)
    with torch.no_grad():
        close = (floor(*args) - two_way(*args)).abs()
        assert close.max() < 0.2 and close.mean() < 0.02  # the physics logit's -2 start: a small share
        floor.refine.tail.bias[2] = -1e4
        torch.testing.assert_close(floor(*args), two_way(*args))
    assert floor.config_dict["floor"] == 1 and two_way.config_dict["floor"] == 0


def test_the_export_rebuilds_either_refine(tmp_path):
    from inference.export import network_from_torchscript

    for floor in (True, False):
        model = EvUnroll(EvUnrollConfig(channels=1, width=4, depth=2, floor=floor)).eval()
        path = tmp_path / f"floor-{floor}.pt"
        torch.jit.script(model).save(str(path))
        assert network_from_torchscript(path).use_floor is floor
