"""Training samples from the simulator: truth and events line up, crops keep row timing, splits stay apart."""

from __future__ import annotations

import numpy as np
import pytest

from inference.dataset import HELD_OUT_TEXTURES, SPLITS, TRAIN_TEXTURES, crop_sample, make_sample, random_config
from inference.physics import physics_unroll


def test_sample_events_and_truth_belong_to_the_frame_window():
    s = make_sample(random_config(11, size=(96, 64)))
    t = s.timing
    assert s.rs.shape == (64, 96) and s.truth.shape == (3, 64, 96) and t.height == 64
    assert len(s.events) > 100
    assert s.events["t"].min() >= t.t0_us and s.events["t"].max() < t.t0_us + t.window_us
    assert (s.targets_us >= t.t0_us).all() and (s.targets_us <= t.t0_us + t.window_us).all()
    # The events carry the information the physics baseline needs: it gets closer to the truth.
    out = physics_unroll((s.rs * 255).astype(np.uint8), s.events, t, s.targets_us[:1])[0] / 255.0
    assert np.mean((out - s.truth[0]) ** 2) < np.mean((s.rs - s.truth[0]) ** 2)


def test_crop_recomputes_the_rows_times():
    s = make_sample(random_config(12, size=(96, 64)))
    c = crop_sample(s, x0=10, y0=20, width=48, height=32)
    assert c.timing.t0_us == s.timing.t0_us + 20 * s.timing.line_time_us
    np.testing.assert_allclose(c.timing.row_mid_us(), s.timing.row_mid_us()[20:52])
    np.testing.assert_array_equal(c.rs, s.rs[20:52, 10:58])
    assert c.events["x"].max() < 48 and c.events["y"].max() < 32
    inside = (s.events["x"] >= 10) & (s.events["x"] < 58) & (s.events["y"] >= 20) & (s.events["y"] < 52)
    assert len(c.events) == int(inside.sum())
    f = crop_sample(s, x0=10, y0=20, width=48, height=32, flip=True)
    np.testing.assert_array_equal(f.rs, c.rs[:, ::-1])
    np.testing.assert_array_equal(np.sort(f.events["x"]), np.sort(47 - c.events["x"]))


def test_same_seed_same_sample_and_held_out_splits_are_disjoint():
    a, b = make_sample(random_config(5, size=(64, 48))), make_sample(random_config(5, size=(64, 48)))
    np.testing.assert_array_equal(a.rs, b.rs)
    np.testing.assert_array_equal(a.events, b.events)
    assert not set(HELD_OUT_TEXTURES) & set(TRAIN_TEXTURES)
    ranges = sorted((lo, hi) for lo, hi, _, _ in SPLITS.values())
    assert all(hi <= lo2 for (_, hi), (lo2, _) in zip(ranges, ranges[1:], strict=False))
    noisy = random_config(SPLITS["test-noisy"][0], textures=HELD_OUT_TEXTURES, noisy=True)
    assert noisy.scene.texture in HELD_OUT_TEXTURES and noisy.events.background_hz >= 0.5


def _dataset_cli(monkeypatch, capsys, *argv) -> tuple[int, str]:
    """`python -m inference.dataset ARGV` in this process: (exit status, stderr)."""
    from inference import dataset

    monkeypatch.setattr("sys.argv", ["python -m inference.dataset", *map(str, argv)])
    with pytest.raises(SystemExit) as exited:
        dataset.main()
    code = exited.value.code
    if isinstance(code, str):  # SystemExit(message): Python prints it to stderr and exits 1
        return 1, code
    return code, capsys.readouterr().err.strip()


def test_bad_cli_arguments_are_one_line_errors_and_write_nothing(tmp_path, monkeypatch, capsys):
    out = tmp_path / "out"
    for argv, problem in [(("--samples", 2, "--per-shard", 0), "argument --per-shard: invalid integer of 1 or more"),
                          (("--samples", 0), "argument --samples: invalid integer of 1 or more value: '0'"),
                          (("--samples", -3), "argument --samples: invalid integer of 1 or more value: '-3'"),
                          (("--samples", 1, "--first", -1), "argument --first: invalid integer of 0 or more"),
                          (("--samples", 2, "--first", 999_999), "split train has only 1000000 seeds")]:
        code, err = _dataset_cli(monkeypatch, capsys, "--split", "train", "--out", out, *argv)
        assert code in (1, 2) and problem in err.splitlines()[-1], err  # argparse: usage line, then the error
    assert not out.exists()


def test_an_unwritable_out_is_one_line_naming_it(tmp_path, monkeypatch, capsys):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    code, err = _dataset_cli(monkeypatch, capsys, "--split", "train", "--samples", 1, "--out", blocker / "data")
    assert code == 1 and "\n" not in err and err.startswith(f"inference.dataset: {blocker}") and "cannot write" in err


def test_write_split_refuses_bad_counts_before_writing(tmp_path):
    from inference.dataset import write_split
    from inference.errors import DataError

    for kwargs in ({"samples": 1, "per_shard": 0}, {"samples": 0}, {"samples": -1}, {"samples": 1, "first": -1}):
        with pytest.raises(DataError, match="must be 1 or more"):
            write_split(tmp_path / "out", "test-clean", **kwargs)
    with pytest.raises(DataError, match="split test-clean has only 1000 seeds: samples 999 to 1000"):
        write_split(tmp_path / "out", "test-clean", 2, first=999)
    assert not (tmp_path / "out").exists()


def test_benchmark_motion_draws_skews_in_pixels_over_the_readout():
    """Issue 28's regime: skew (speed x readout) within BENCHMARK_SKEW_PX, exposures 0 to 2 ms, mixed sensors."""
    from inference.dataset import BENCHMARK_SKEW_PX, benchmark_config

    skews, exposures, noisy = [], [], []
    for seed in range(60):
        config = benchmark_config(seed, textures=TRAIN_TEXTURES, noisy=None)
        readout_s = (config.rs.height - 1) * config.rs.line_time_ns / 1e9
        skews.append(config.scene.speed * readout_s)
        exposures.append(config.rs.exposure_ns / 1e6)
        noisy.append(config.events.background_hz > benchmark_config(seed, textures=TRAIN_TEXTURES).events.background_hz)
    assert BENCHMARK_SKEW_PX[0] <= min(skews) and max(skews) <= BENCHMARK_SKEW_PX[1]
    assert max(skews) > 35 and min(skews) < 8 and 20 < np.mean(skews) < 30  # uniform over the range
    assert 0 < min(exposures) < 0.1 and 1.0 < max(exposures) <= 2.0
    assert 5 < sum(noisy) < 40  # about a third of the training rigs have the noisy sensor


def test_benchmark_objects_meet_inside_the_sample_frame():
    """The moving objects are at their drawn places during the sample frame's readout, every scene in the mix."""
    from drivers.sim.rig import frame_start_s
    from inference.dataset import BENCHMARK_SCENES, SAMPLE_FRAME, benchmark_config

    names = set()
    for seed in range(40):
        config = benchmark_config(seed, textures=TRAIN_TEXTURES, noisy=None)
        rs, names = config.rs, names | {config.scene.name}
        start = float(frame_start_s(rs, SAMPLE_FRAME))
        end = start + ((rs.height - 1) * rs.line_time_ns + rs.exposure_ns) / 1e9
        assert start < config.scene.meet_s < end
    assert names == set(BENCHMARK_SCENES)


def test_benchmark_objects_come_from_another_photograph_of_the_split():
    """Objects of the benchmark scenes are cut from a texture of the same split, never the background's own."""
    from inference.dataset import benchmark_config

    seen = 0
    for seed in range(40):
        scene = benchmark_config(seed, textures=TRAIN_TEXTURES, noisy=None).scene
        if scene.name in ("objects", "crossing"):
            seen += 1
            assert scene.sprite_texture in TRAIN_TEXTURES and scene.sprite_texture != scene.texture
        else:
            assert scene.sprite_texture == ""
    assert seen >= 10
