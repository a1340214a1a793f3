"""Natural photographs installed on this machine, split once and for all into training and evaluation.

The correction model must hold up on real scenes, not just our procedural textures, so training
draws scene textures from photographs. Nothing is downloaded: this module only looks for
collections that Debian packages and Python wheels put on disk, and uses whatever it finds
(`python -m inference.photos` lists them). Install the Debian ones with
`apt-get install mate-backgrounds plasma-workspace-wallpapers` (`make system-packages` does it as root).
For a machine that cannot install them (an offline GPU box), `python -m inference.photos --copy-to
DIR` copies the chosen files (13 MB) into DIR in the same layout, and `RIG_PHOTOS=DIR` there makes
this module read them from DIR instead of the system folders (same names, so the same split).

Sources (licences from each package's `/usr/share/doc/PKG/copyright`, the wallpapers' `metadata.json`
and the docstrings of `skimage.data`):

| source | what we take | licence |
|---|---|---|
| Debian `mate-backgrounds` 1.26 | the 12 photographs in `backgrounds/mate/nature/` | GPL-2+ |
| Debian `plasma-workspace-wallpapers` 5.27 | 11 photographic wallpapers, one size each | GPL-2+ (LGPL-3 per file) |
| scikit-image wheel (`skimage/data`) | its 15 photographs (`drivers.sim.textures.PHOTOS`) | CC0 / public domain |
| scikit-learn wheel, if installed | `datasets/images/china.jpg`, `flower.jpg` | CC BY 2.0 (unverified here) |

The MATE ones are flowers, grass, leaves, water drops, dunes, wood and a storm sky (authors per file
in the copyright file); the Plasma ones a lake, a pier in fog, cups, boats at dusk, fallen leaves,
an architectural facade, a kite in the sky, trees from above, a forest path and dusk over water.
scikit-image's are people, a cat, coffee, coins, grass, gravel, brick, text, a page, the moon, a
retina, a rocket, a galaxy field and a motorcycle (`moon`, `page`, `coins`, `motorcycle`: "no known
copyright restrictions" or no statement; the rest CC0 or public domain). scikit-learn is not a
dependency: its two images are used only where it is installed.

Checked and not used: `ukui-wallpapers` (CC-BY-SA-3.0) and `gnome-backgrounds` hold illustrations
and vector art, not photographs; `mate-backgrounds`' `abstract/` and `desktop/` folders likewise.
Rolling-shutter research datasets (Fastec, BS-RSC, Carla-RS, Gev-RS) are never used here: they are
kept for independent evaluation.

The split is by a hash of each photograph's stable name (collection and file name, not the path),
so an image never changes side when another collection is installed: about a fifth goes to the
photograph evaluation set. scikit-image's four held-out textures (`inference.dataset.HELD_OUT_TEXTURES`)
always go to evaluation, so a model trained on photographs has not seen the simulated held-out sets'
textures either.
"""

from __future__ import annotations

import argparse
import hashlib
import importlib.util
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

from drivers.sim.textures import FILE_TEXTURE, PHOTOS
from inference.errors import DataError

__all__ = ["COLLECTIONS", "EVAL_SHARE", "PHOTOS_ENV", "Photo", "PhotoCollection", "copy_photos", "find_photos",
           "photo_split"]

EVAL_SHARE = 0.2
PHOTOS_ENV = "RIG_PHOTOS"  # a folder made by copy_photos, read instead of the system folders
# The simulated held-out sets' textures (inference.dataset.HELD_OUT_TEXTURES; dataset imports this module).
_HELD_OUT = ("astronaut", "chelsea", "coffee", "grass")


@dataclass(frozen=True)
class PhotoCollection:
    """Photographs one package installs: `files` relative to `root` (a wallpaper folder may hold several sizes)."""

    name: str
    package: str
    licence: str
    root: str
    files: tuple[str, ...]


@dataclass(frozen=True)
class Photo:
    """One photograph: `texture` is what `drivers.sim` scenes take (`file:PATH` or a scikit-image name)."""

    key: str  # collection/name: stable across machines, decides the split
    texture: str
    collection: str
    licence: str

    @property
    def split(self) -> str:
        name = self.key.split("/", 1)[1]
        if self.collection == "scikit-image" and name in _HELD_OUT:
            return "eval"
        fraction = int.from_bytes(hashlib.sha256(self.key.encode()).digest()[:8], "big") / 2**64
        return "eval" if fraction < EVAL_SHARE else "train"


_MATE_NATURE = ("Aqua", "Blinds", "Dune", "FreshFlower", "Garden", "GreenMeadow", "LadyBird", "RainDrops", "Storm",
                "TwoWings", "Wood", "YellowFlower")
_PLASMA_PHOTOS = ("BytheWater", "ColdRipple", "ColorfulCups", "DarkestHour", "EveningGlow", "FallenLeaf", "Grey",
                  "Kite", "OneStandsOut", "Path", "summer_1am")

COLLECTIONS = (
    PhotoCollection("mate-nature", "mate-backgrounds", "GPL-2+", "/usr/share/backgrounds/mate/nature",
                    tuple(f"{n}.jpg" for n in _MATE_NATURE)),
    PhotoCollection("plasma", "plasma-workspace-wallpapers", "GPL-2+ (LGPL-3 per wallpaper)", "/usr/share/wallpapers",
                    _PLASMA_PHOTOS),
)
_MIN_WIDTH = 1920  # of a wallpaper's sizes, the smallest at least this wide: detail enough, quick to decode


def _wallpaper_file(folder: Path) -> Path | None:
    """One image of a Plasma wallpaper package (`NAME/contents/images/WxH.ext`), landscape, near 1920 wide."""
    sizes = []
    for path in (folder / "contents" / "images").glob("*x*.*"):
        try:
            w, h = (int(v) for v in path.stem.split("x"))
        except ValueError:
            continue
        if w >= h:
            sizes.append((w < _MIN_WIDTH, w if w >= _MIN_WIDTH else -w, path))
    return min(sizes)[2] if sizes else None


def _collection_photos(collection: PhotoCollection, root: Path) -> list[Photo]:
    photos = []
    for name in collection.files:
        path = root / name
        path = _wallpaper_file(path) if path.is_dir() else path
        if path is not None and path.is_file():
            photos.append(Photo(f"{collection.name}/{Path(name).stem}", FILE_TEXTURE + str(path), collection.name,
                                collection.licence))
    return photos


def find_photos(*, roots: dict[str, Path] | None = None) -> list[Photo]:
    """Every photograph installed here, in a fixed order.

    `roots` overrides a collection's folder (tests); without it, `$RIG_PHOTOS/<collection>` where
    that variable is set.
    """
    if roots is None and os.environ.get(PHOTOS_ENV):
        roots = {c.name: Path(os.environ[PHOTOS_ENV]) / c.name for c in COLLECTIONS}
    photos = [Photo(f"scikit-image/{name}", name, "scikit-image", "CC0 / public domain (skimage.data docs)")
              for name in PHOTOS]
    for collection in COLLECTIONS:
        root = Path((roots or {}).get(collection.name, collection.root))
        photos += _collection_photos(collection, root)
    spec = importlib.util.find_spec("sklearn")
    if spec is not None and spec.submodule_search_locations:
        images = Path(next(iter(spec.submodule_search_locations))) / "datasets" / "images"
        for name in ("china.jpg", "flower.jpg"):
            if (images / name).is_file():
                photos.append(Photo(f"scikit-learn/{Path(name).stem}", FILE_TEXTURE + str(images / name),
                                    "scikit-learn", "CC BY 2.0 (sklearn datasets/images README)"))
    return photos


def photo_split(split: str, photos: list[Photo] | None = None) -> tuple[str, ...]:
    """The textures of `split` ("train" or "eval") among the installed photographs.

    Raises:
        DataError: no installed photograph collection beyond scikit-image's has images in the split.
            scikit-image's alone are not a photograph set: their eval side is the simulated held-out
            sets' four textures, so a "photograph" score would repeat those sets.
    """
    if split not in ("train", "eval"):
        raise ValueError(f"photo_split: split must be train or eval, not {split!r}")
    photos = find_photos() if photos is None else photos
    chosen = tuple(p.texture for p in photos if p.split == split)
    if not any(p.collection != "scikit-image" for p in photos if p.split == split):
        raise DataError(f"no photographs for the {split} split are installed: install mate-backgrounds and "
                        "plasma-workspace-wallpapers (make system-packages), or use --textures builtin")
    return chosen


def copy_photos(out: Path) -> int:
    """Copy the installed collections' chosen files into `out/<collection>/...` (their layout); returns the count."""
    count = 0
    for collection in COLLECTIONS:
        root = Path(collection.root)
        for photo in _collection_photos(collection, root):
            source = Path(photo.texture[len(FILE_TEXTURE):])
            target = out / collection.name / source.relative_to(root)
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, target)
            count += 1
    return count


def main() -> None:
    parser = argparse.ArgumentParser(description="list the installed photographs and their split")
    parser.add_argument("--copy-to", type=Path, help=f"copy the chosen files here (then set {PHOTOS_ENV} to it)")
    args = parser.parse_args()
    if args.copy_to:
        print(f"{copy_photos(args.copy_to)} photographs copied to {args.copy_to}; use {PHOTOS_ENV}={args.copy_to}")
        return
    photos = find_photos()
    for photo in photos:
        print(f"{photo.split:5s}  {photo.collection:14s}  {photo.licence:32s}  {photo.texture}")
    counts = {s: sum(p.split == s for p in photos) for s in ("train", "eval")}
    print(f"{len(photos)} photographs: {counts['train']} train, {counts['eval']} eval")
    missing = [c.package for c in COLLECTIONS if not Path(c.root).is_dir()]
    if missing:
        print("not installed: " + ", ".join(missing) + " (apt-get install them; make system-packages)")


if __name__ == "__main__":
    main()
