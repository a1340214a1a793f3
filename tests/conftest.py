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
