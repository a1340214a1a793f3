"""The held-out evaluation's per-subset tables, and the photograph sets scored through the Unroller."""

from __future__ import annotations

import pytest

from inference import Unroller
from inference.dataset import PHOTO_TARGET_ROWS
from inference.errors import DataError
from inference.evaluate import (
    BENCHMARK_HELD_OUT,
    PHOTO_HELD_OUT,
    evaluate_sets,
    format_subset_table,
    held_out,
    split_motions,
    subset_table,
)
from inference.photos import photo_split


def _record(sample: int, target: int, motion: str, rs: float, physics: float, full: float) -> dict:
    scores = {"rs": rs, "physics": physics, "flow": 0.0, "synthesis": 0.0, "full": full}
    return {"sample": sample, "target": target, "tags": [motion],
            **{m: {"psnr": v, "ssim": 0.5} for m, v in scores.items()}}


def test_subsets_group_by_motion_and_row():
    records = [_record(0, k, "global", 20 + k, 25 + k, 28 + k) for k in range(3)]
    records += [_record(1, k, "object", 30, 33, 33.5) for k in range(3)]
    table = subset_table(records, rows=PHOTO_TARGET_ROWS)
    assert list(table) == ["all", "global", "object", "first row", "middle row", "last row"]
    assert table["all"]["frames"] == 6 and table["global"]["frames"] == 3 and table["last row"]["frames"] == 2
    assert table["global"]["gain"] == pytest.approx(3.0)
    assert table["object"]["gain"] == pytest.approx(0.5)
    assert table["first row"]["rs"] == pytest.approx(25.0)  # (20 + 30) / 2
    assert "| object | 3 | 30.00 | 33.00 | 33.50 | +0.50 |" in format_subset_table("set", table)
    assert "first row" not in subset_table(records)  # random target times: no row subsets


def test_photograph_sets_are_scored_per_subset(tmp_path):
    try:
        photo_split("eval")
    except DataError:  # installed by the set-up, never by a test
        pytest.skip("no photographs installed: Debian's mate-backgrounds and plasma-workspace-wallpapers "
                    "(as root: make system-packages)")
    logs = []
    sizes = {"test-clean": 0, "test-noisy": 0, "photos-clean": 1, "photos-noisy": 1, "bench-clean": 1,
             "bench-noisy": 1}
    scored = evaluate_sets(Unroller.load(), tmp_path, sizes=sizes, log=logs.append)
    assert set(scored["sets"]) == {*PHOTO_HELD_OUT, *BENCHMARK_HELD_OUT} and not logs
    plans = [(name, split, "photos") for name, (split, _) in PHOTO_HELD_OUT.items()]
    plans += [(name, split, "benchmark") for name, (split, _) in BENCHMARK_HELD_OUT.items()]
    for name, split, textures in plans:
        table = scored["subsets"][name]
        motion = split_motions(split, 1, textures=textures)[0][0]
        assert set(table) == {"all", motion, "first row", "middle row", "last row"}
        assert table["all"]["frames"] == 3 == scored["sets"][name]["frames"]
        assert {"rs", "physics", "full", "gain"} <= set(table["all"])
    # Generated once from fixed seeds: a second run reads the same files.
    assert sorted(p.name for p in (tmp_path / "photos-clean").glob("*.npz")) == ["photos-test-clean-000000.npz"]


def test_a_stored_set_the_generator_no_longer_makes_is_made_again(tmp_path, monkeypatch):
    """A held-out folder is scored only while its definition stamp matches the generator's configs."""
    import json

    import numpy as np

    from inference import evaluate

    folder = tmp_path / "test-clean"
    first = held_out(folder, "test-clean", samples=1)
    (folder / "notes.txt").write_text("mine")
    stamp = json.loads((folder / "definition.json").read_text())
    assert stamp["samples"] == 1

    def refuse(*args, **kwargs):
        raise AssertionError("a current set was generated again")

    monkeypatch.setattr(evaluate, "write_split", refuse)
    np.testing.assert_array_equal(held_out(folder, "test-clean", samples=1)[0].rs, first[0].rs)
    monkeypatch.undo()

    # The generator's draws changed since the set was stored (here: a stale stamp and a stale shard).
    shard = next(folder.glob("*.npz"))
    np.savez_compressed(shard, **{k: np.zeros_like(v) if k.endswith("_rs") else v for k, v in np.load(shard).items()})
    (folder / "definition.json").write_text(json.dumps({**stamp, "fingerprint": "0" * 64}))
    again = held_out(folder, "test-clean", samples=1)
    np.testing.assert_array_equal(again[0].rs, first[0].rs)
    assert (folder / "notes.txt").read_text() == "mine"
    assert json.loads((folder / "definition.json").read_text()) == stamp

    # A set that cannot be made here now (its photographs gone, say) keeps its stored shards.
    (folder / "definition.json").unlink()

    def no_photographs(*args, **kwargs):
        raise DataError("no photographs installed")

    monkeypatch.setattr(evaluate, "split_fingerprint", no_photographs)
    with pytest.raises(DataError):
        held_out(folder, "test-clean", samples=1)
    assert [p.name for p in folder.glob("*.npz")] == [shard.name]
