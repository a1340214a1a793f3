"""Installed photographs as scene textures: found, split by name for good, and turned into photograph samples."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

import inference.dataset as dataset
import inference.photos as photos
from inference.errors import DataError


def _photo(path, seed: int, size=(120, 200)) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.integers(0, 256, (*size, 3)).astype(np.uint8), (0, 0), 2)
    cv2.imwrite(str(path), img)


@pytest.fixture
def installed(tmp_path):
    """A fake mate nature folder and a Plasma wallpaper tree with two sizes of one image."""
    mate, plasma = tmp_path / "mate", tmp_path / "plasma"
    for k, name in enumerate(("Aqua", "Dune", "Storm", "Wood")):
        _photo(mate / f"{name}.jpg", k)
    _photo(plasma / "Path" / "contents" / "images" / "1280x800.jpg", 7)
    _photo(plasma / "Path" / "contents" / "images" / "2560x1600.jpg", 8)
    _photo(plasma / "Path" / "contents" / "images" / "1080x1920.jpg", 9)  # portrait: never chosen
    return {"mate-nature": mate, "plasma": plasma}


def test_found_photographs_split_by_name_for_good(installed, tmp_path):
    found = photos.find_photos(roots=installed)
    keys = [p.key for p in found]
    assert len(keys) == len(set(keys))
    assert {"mate-nature/Aqua", "mate-nature/Wood", "plasma/Path"} <= set(keys)
    path = next(p for p in found if p.key == "plasma/Path").texture
    assert path.endswith("2560x1600.jpg")  # the landscape size at least 1920 wide
    # The split depends on the name only: the same photograph elsewhere falls on the same side.
    moved = {"mate-nature": tmp_path / "elsewhere", "plasma": installed["plasma"]}
    _photo(moved["mate-nature"] / "Aqua.jpg", 0)
    again = {p.key: p.split for p in photos.find_photos(roots=moved)}
    assert again["mate-nature/Aqua"] == {p.key: p.split for p in found}["mate-nature/Aqua"]
    train, held = photos.photo_split("train", found), photos.photo_split("eval", found)
    assert train and not set(train) & set(held)
    assert {"astronaut", "chelsea", "coffee", "grass"} <= set(held)  # the simulated held-out sets' textures
    assert not set(dataset.HELD_OUT_TEXTURES) & set(train)


def test_photographs_read_from_a_copied_folder(installed, tmp_path, monkeypatch):
    # The layout copy_photos writes: <folder>/<collection>/..., found through RIG_PHOTOS.
    monkeypatch.setenv(photos.PHOTOS_ENV, str(tmp_path))
    (tmp_path / "mate").rename(tmp_path / "mate-nature")
    found = {p.key: p for p in photos.find_photos()}
    assert found["mate-nature/Dune"].texture == "file:" + str(tmp_path / "mate-nature" / "Dune.jpg")
    assert found["plasma/Path"].texture.endswith("2560x1600.jpg")


def test_no_photographs_is_one_clear_error(monkeypatch, capsys):
    with pytest.raises(DataError, match="no photographs for the train split are installed"):
        photos.photo_split("train", [])
    # scikit-image's alone are no photograph set: their eval side is the simulated held-out textures.
    only_skimage = [p for p in photos.find_photos(roots={}) if p.collection == "scikit-image"]
    assert {p.texture for p in only_skimage if p.split == "eval"} == set(dataset.HELD_OUT_TEXTURES)
    for side in ("train", "eval"):
        with pytest.raises(DataError, match=f"no photographs for the {side} split are installed"):
            photos.photo_split(side, only_skimage)
    monkeypatch.setattr(photos, "find_photos", lambda **_: [])
    monkeypatch.setattr("sys.argv", ["inference.dataset", "--split", "train", "--samples", "1", "--out", "x",
                                     "--textures", "photos"])
    with pytest.raises(SystemExit, match=r"inference.dataset: no photographs .*\(make system-packages\)"):
        dataset.main()


def test_photograph_sample_from_a_file_with_row_targets_and_fitted_noise(installed):
    texture = "file:" + str(installed["mate-nature"] / "Dune.jpg")
    config = dataset.photo_config(4_000_003, textures=(texture,), size=(64, 48))
    assert config.scene.texture == texture and config.events.hot_pixel_fraction > 0 and config.events.jitter_us > 0
    sample = dataset.make_sample(config, rows=dataset.PHOTO_TARGET_ROWS)
    t = sample.timing
    np.testing.assert_allclose(sample.targets_us, t.row_mid_us()[[0, 24, 47]])
    assert sample.truth.shape == (3, 48, 64) and len(sample.events) > 0
    assert dataset.motion_of(config) in ("global", "object", "mixed")
