"""Shared test fixtures: where the real Prophesee samples live, and a strict warnings policy."""

from __future__ import annotations

from pathlib import Path

import pytest

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "prophesee"


@pytest.fixture
def prophesee_dir() -> Path:
    """The directory of real recordings; tests that need it skip cleanly where it is absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"conformance samples not found at {SHARED_DATA}")
    return SHARED_DATA


@pytest.fixture(scope="session")
def tiny_model_path(tmp_path_factory) -> Path:
    """A tiny EvUnroll trained for a few steps and exported: exercises every code path in seconds."""
    from inference.dataset import write_split
    from inference.export import export_checkpoint
    from inference.train import TrainConfig, train

    root = tmp_path_factory.mktemp("tiny_model")
    write_split(root / "data", "train", 1)
    config = TrainConfig(steps_per_stage=(4, 4, 2, 0), batch=1, crop=32, width=4, depth=2, checkpoint_every=10)
    return export_checkpoint(train(root / "data", root / "run", config, log=lambda s: None), root / "tiny.pt")


def fuzz_budget(examples: int) -> int:
    """Hypothesis examples for a property: the suite's bounded budget, times RIG_FUZZ_SCALE (the long fuzz run)."""
    import os

    return max(1, int(examples * float(os.environ.get("RIG_FUZZ_SCALE", "1"))))
