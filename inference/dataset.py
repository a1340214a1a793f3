"""Training and test samples for the correction network, made by the simulated rig.

A sample is one RS frame, the events of its readout window (already in RS pixels and on the RS clock,
through the rig's true homography and clock model), its readout timing, and sharp GS truth at a few
target times inside the window. The sensor is randomised (thresholds and their spread, background
activity, refractory period, line time, exposure, speed, scene, texture) so a model trained on it
depends on no single simulator setting.

Crops keep the row timing right: a crop starting at row y0 starts its readout y0 line times after
the frame's, so its t0 is recomputed, never copied. Horizontal flips are fine (rows keep their
times); vertical flips would reverse the readout order and are not used.

`python -m inference.dataset --split train --samples 2000 --out data/train` writes shards of
samples; the two held-out splits use textures and seeds never used for training.

`--textures photos` draws the scenes from the natural photographs installed on the machine
(`inference.photos`: its train / eval split of the images) with the sensor noise fitted to real
recordings (`drivers.sim.event_camera.NOISE_PRESETS["realistic"]`), event px per RS px from 0.4 to
1.2, and its own seed ranges (`PHOTO_SPLITS`); `test-clean` / `test-noisy` then name the photograph
held-out sets, whose target times are the first, middle and last row's (`PHOTO_TARGET_ROWS`).
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from calib.calibration import Calibration
from drivers.events import EVENT_DTYPE
from drivers.interface import decode_packets
from drivers.sim import ClockModel, EventCameraConfig, RSCameraConfig, SceneConfig, SimConfig, SimRig, SyncConfig
from drivers.sim.rig import frame_start_s
from drivers.sim.scenes import OBJECT_SCENES
from drivers.sim.textures import TEXTURES
from inference.errors import DataError
from inference.photos import photo_split
from inference.representations import RSTiming

__all__ = ["BENCHMARK_SPLITS", "HELD_OUT_TEXTURES", "MOTIONS", "PHOTO_SPLITS", "PHOTO_TARGET_ROWS", "SPLITS", "Sample",
           "benchmark_config", "crop_sample", "make_sample", "motion_of", "photo_config", "random_config",
           "split_configs", "split_fingerprint", "true_calibration"]

HELD_OUT_TEXTURES = ("astronaut", "chelsea", "coffee", "grass")
TRAIN_TEXTURES = tuple(t for t in TEXTURES if t not in HELD_OUT_TEXTURES)
# Seeds: training draws from [0, 1e6); the held-out sets from their own ranges, never overlapping.
SPLITS = {"train": (0, 1_000_000, TRAIN_TEXTURES, False),
          "test-clean": (2_000_000, 2_001_000, HELD_OUT_TEXTURES, False),
          "test-noisy": (3_000_000, 3_001_000, HELD_OUT_TEXTURES, True)}
# Photograph sets: (first seed, end, photos.photo_split side, noisy). Seeds apart from SPLITS' ranges.
PHOTO_SPLITS = {"train": (4_000_000, 5_000_000, "train", False),
                "test-clean": (5_000_000, 5_001_000, "eval", False),
                "test-noisy": (6_000_000, 6_001_000, "eval", True)}
# The same photographs at the public benchmarks' motion (issue 28): skews of 4 to 45 px over the readout and
# exposures of 0 to 2 ms. The RS input scores about 26 dB at 192x128 (rsgen and Fastec-RS: 21 dB at 640x360):
# the view shows a smaller part of each photograph than rsgen's, so the same skew in px changes fewer edges.
# Training mixes the sensors (noisy None): a third of its rigs have the noisy side's sensor.
BENCHMARK_SPLITS = {"train": (7_000_000, 8_000_000, "train", None),
                    "test-clean": (8_000_000, 8_001_000, "eval", False),
                    "test-noisy": (9_000_000, 9_001_000, "eval", True)}
BENCHMARK_SKEW_PX = (4.0, 45.0)
SAMPLE_FRAME = 2  # the frame a sample is cut from: its events start after the sensors' first frames
PHOTO_TARGET_ROWS = (0.0, 0.5, 1.0)  # held-out photograph targets: the first, middle and last row's time
# The motion subsets of the evaluation tables, by scene: the whole view moves (pan: shake, rotation, zoom),
# only an object moves (a fan in front of a still background), or both (objects over a slow pan).
MOTIONS = {"pan": "global", "blade": "object", "crossing": "object", "objects": "mixed"}
# The benchmarks' scene mix (rsgen's and the public sets' thirds of camera, object and both), by scene.
BENCHMARK_SCENES = {"pan": 0.35, "objects": 0.25, "crossing": 0.25, "blade": 0.15}


@dataclass
class Sample:
    """One training item. Times are microseconds on the RS clock; `events` use the CD dtype in RS pixels."""

    rs: np.ndarray  # (H, W) float32 in [0, 1]
    events: np.ndarray
    timing: RSTiming
    targets_us: np.ndarray  # (K,)
    truth: np.ndarray  # (K, H, W) float32 in [0, 1]
    contrast: float = 0.25  # the sensor's mean contrast threshold (what a physics baseline told the sensor gets)

    def to_arrays(self, prefix: str) -> dict[str, np.ndarray]:
        t = self.timing
        return {f"{prefix}rs": self.rs, f"{prefix}events": self.events, f"{prefix}targets": self.targets_us,
                f"{prefix}truth": self.truth, f"{prefix}contrast": np.float64(self.contrast),
                f"{prefix}timing": np.array([t.t0_us, t.line_time_us, t.exposure_us, t.height], np.float64)}


def random_config(seed: int, *, textures: tuple[str, ...] = TRAIN_TEXTURES, noisy: bool = False,
                  size: tuple[int, int] = (192, 128)) -> SimConfig:
    """A randomised rig: sensor, timing, motion and scene all drawn from `seed`."""
    rng = np.random.default_rng(seed)
    w, h = size
    line_ns = int(rng.uniform(20_000, 80_000))
    readout = (h - 1) * line_ns
    exposure_ns = int(rng.uniform(200_000, 3_000_000))
    fps = min(60.0, 0.9e9 / (readout + exposure_ns))
    c_mean = rng.uniform(0.15, 0.35)
    # Event px per RS px: half the rigs near 1:1, half down to 0.4 (a 1280x720 event sensor behind a 2880x1860
    # RS camera with the same field is about 0.44), so the model knows events shared by several RS pixels.
    scale = float(rng.uniform(0.9, 1.0) if rng.random() < 0.5 else np.exp(rng.uniform(np.log(0.4), np.log(0.9))))
    events = EventCameraConfig(
        width=int(np.ceil(w * scale)) + 8, height=int(np.ceil(h * scale)) + 8, mirror="horizontal", scale=scale,
        rotation_deg=float(rng.uniform(-1, 1)), offset_px=(float(rng.uniform(-2, 2)), float(rng.uniform(-2, 2))),
        c_pos=float(c_mean * rng.uniform(0.9, 1.1)), c_neg=float(c_mean * rng.uniform(0.9, 1.1)),
        c_sigma=float(rng.uniform(0.0, 0.08 if noisy else 0.03)),
        refractory_us=float(rng.uniform(0, 100)), background_hz=float(rng.uniform(0.5, 3.0) if noisy else 0.05))
    rs = RSCameraConfig(width=w, height=h, fps=fps, line_time_ns=line_ns, exposure_ns=exposure_ns,
                        read_noise_dn=float(rng.uniform(0.5, 3.0) if noisy else 0.8))
    scene = SceneConfig(name=str(rng.choice(["pan", "pan", "objects", "blade"])), texture=str(rng.choice(textures)),
                        speed=float(rng.uniform(100, 1500)))
    return SimConfig(scene=scene, rs=rs, events=events, clock=ClockModel(drift_ppm=float(rng.uniform(-50, 50))),
                     sync=SyncConfig(enabled=False), seed=seed)


def photo_config(seed: int, *, textures: tuple[str, ...], noisy: bool = False,
                 size: tuple[int, int] = (192, 128)) -> SimConfig:
    """`random_config` on photographs, with the fitted sensor noise and event px per RS px up to 1.2.

    The realistic preset is the centre: background activity and hot-pixel rates are scaled by a
    factor from 0.5 to 2 (and by 4 to 20 on the noisy side), the jitter from 0.5 to 1.5 of the fit; the
    refractory period keeps `random_config`'s spread, which covers every fitted recording's.
    """
    base = random_config(seed, textures=textures, noisy=noisy, size=size)
    rng = np.random.default_rng([seed, 13])  # its own stream: random_config's draws stay what they were
    ev = base.events
    if rng.random() < 0.25:  # a finer event sensor than the RS camera (up to 1.2 event px per RS px)
        scale = float(rng.uniform(1.0, 1.2))
        w, h = size
        ev = dataclasses.replace(ev, scale=scale, width=int(np.ceil(w * scale)) + 8, height=int(np.ceil(h * scale)) + 8)
    ev = ev.with_noise("realistic")
    rate = float(rng.uniform(4, 20) if noisy else np.exp(rng.uniform(np.log(0.5), np.log(2.0))))
    ev = dataclasses.replace(ev, background_hz=ev.background_hz * rate, hot_pixel_hz=ev.hot_pixel_hz * rate,
                             jitter_us=ev.jitter_us * float(rng.uniform(0.5, 1.5)),
                             refractory_us=base.events.refractory_us,  # 0-100 us: Gen3's 8-18 to Gen4's 101
                             c_sigma=max(ev.c_sigma, base.events.c_sigma) if noisy else ev.c_sigma)
    return dataclasses.replace(base, events=ev)


def benchmark_config(seed: int, *, textures: tuple[str, ...], noisy: bool | None = False,
                     size: tuple[int, int] = (192, 128)) -> SimConfig:
    """`photo_config` at the benchmarks' motion: the speed is drawn as a skew in pixels over the readout.

    The skew (speed x readout) is uniform in `BENCHMARK_SKEW_PX`: in pixels, because a convolutional
    model meets displacements in pixels whatever the frame size (40 px at 640x360 is 40 px here too). The
    exposure is near zero for a third of the rigs (sharp rows, rsgen's default) and up to 2 ms otherwise.
    The scene is drawn from `BENCHMARK_SCENES` (a still camera with objects crossing it, `crossing`, among
    them); their objects are cut from another photograph of the split. `noisy` None: the noisy sensor for a
    third of the seeds, drawn from the seed.
    """
    rng = np.random.default_rng([seed, 28])  # its own stream: photo_config's draws stay what they were
    if noisy is None:
        noisy = bool(rng.random() < 1 / 3)
    base = photo_config(seed, textures=textures, noisy=noisy, size=size)
    skew = float(rng.uniform(*BENCHMARK_SKEW_PX))
    exposure_ns = int(rng.uniform(10_000, 100_000) if rng.random() < 1 / 3 else rng.uniform(100_000, 2_000_000))
    rs = base.rs
    readout_s = (rs.height - 1) * rs.line_time_ns / 1e9
    fps = min(60.0, 0.9e9 / ((rs.height - 1) * rs.line_time_ns + exposure_ns))
    rs = dataclasses.replace(rs, exposure_ns=exposure_ns, fps=fps)
    name = str(rng.choice(list(BENCHMARK_SCENES), p=list(BENCHMARK_SCENES.values())))
    # The objects meet their drawn places while the sample's frame is read out: at these speeds they
    # would otherwise have left the view by then (frame 2 is 35 to 70 ms in; 200 px at 6000 px/s).
    meet_s = float(frame_start_s(rs, SAMPLE_FRAME)) + (readout_s + exposure_ns / 1e9) * float(rng.uniform(0.2, 0.8))
    scene = dataclasses.replace(base.scene, name=name, speed=skew / readout_s, meet_s=meet_s)
    others = [t for t in textures if t != scene.texture]
    if name in OBJECT_SCENES and others:  # objects cut from another photograph of the split, as rsgen's are
        pick = np.random.default_rng([seed, 29]).integers(len(others))  # own stream: the draws above stay
        scene = dataclasses.replace(scene, sprite_texture=others[pick])
    return dataclasses.replace(base, scene=scene, rs=rs)


def split_configs(split: str, textures: str = "builtin"):
    """(first seed, end, config maker, target rows) of a split; `textures` "builtin", "photos" or "benchmark".

    "benchmark" is the photographs at the public benchmarks' motion (`benchmark_config`).

    Raises:
        DataError: photographs asked for but none installed for that side of the split.
    """
    if textures == "builtin":
        lo, hi, names, noisy = SPLITS[split]
        return lo, hi, lambda seed: random_config(seed, textures=names, noisy=noisy), None
    if textures not in ("photos", "benchmark"):
        raise ValueError(f"textures must be builtin, photos or benchmark, not {textures!r}")
    lo, hi, side, noisy = (PHOTO_SPLITS if textures == "photos" else BENCHMARK_SPLITS)[split]
    names = photo_split(side)
    if side == "train":
        names = (*names, "dead_leaves")  # procedural natural-image statistics beside the photographs
    rows = None if side == "train" else PHOTO_TARGET_ROWS
    maker = photo_config if textures == "photos" else benchmark_config
    return lo, hi, lambda seed: maker(seed, textures=names, noisy=noisy), rows


def motion_of(config: SimConfig) -> str:
    """The evaluation subset of a sample's motion: "global", "object" or "mixed"."""
    return MOTIONS.get(config.scene.name, config.scene.name)


def true_calibration(rig: SimRig) -> Calibration:
    """The rig's exact calibration (homography and clock), from the simulator's truth."""
    clock, rs = rig.config.clock, rig.config.rs
    scale = 1 / (clock.ev_per_rs * 1000)
    return Calibration(rs_size=(rs.width, rs.height), event_size=(rig.config.events.width, rig.config.events.height),
                       homography_event_to_rs=np.linalg.inv(rig.event_from_rs), clock_scale=scale,
                       clock_offset_us=-clock.ev_at_rs_zero * scale, line_time_us=rs.line_time_ns / 1000)


def make_sample(config: SimConfig, *, frame: int = SAMPLE_FRAME, targets: int = 3,
                rows: tuple[float, ...] | None = None) -> Sample:
    """Simulate up to `frame` and return it with its window's events and GS truth at random target times.

    `rows`: instead, the target times of these rows (fractions of the height: 0 the first, 1 the last).
    """
    rig = SimRig(config)
    rng = np.random.default_rng([config.seed, 7])
    duration = float(rig.frame_start_tau(frame + 1))
    rs_frame = rig.render_frame(frame)
    cd = np.concatenate([d.cd for d in decode_packets(rig.event_packets(duration))] or [np.zeros(0, EVENT_DTYPE)])
    mapped = true_calibration(rig).map_events(cd)
    timing = RSTiming(rs_frame.exposure_start_ns / 1e3, rs_frame.line_time_ns / 1e3, rs_frame.exposure_ns / 1e3,
                      rs_frame.height)
    end = timing.t0_us + timing.window_us
    mapped = mapped[(mapped["t"] >= timing.t0_us) & (mapped["t"] < end)]
    if rows is None:
        target_us = np.sort(timing.t0_us + rng.uniform(0, 1, targets) * timing.window_us)
    else:
        target_us = timing.row_mid_us()[np.rint(np.asarray(rows) * (timing.height - 1)).astype(int)]
    truth = np.stack([rig.gs_image(int(t * 1000)) for t in target_us]).astype(np.float32)
    image = rs_frame.image.astype(np.float32) / 255.0
    contrast = (config.events.c_pos + config.events.c_neg) / 2
    return Sample(rs=image, events=mapped, timing=timing, targets_us=target_us, truth=np.clip(truth, 0, 1),
                  contrast=float(contrast))


def crop_sample(sample: Sample, x0: int, y0: int, width: int, height: int, *, flip: bool = False) -> Sample:
    """A window of the sample, with the crop's own readout timing (and optionally mirrored left-right)."""
    t = sample.timing
    ev = sample.events
    keep = (ev["x"] >= x0) & (ev["x"] < x0 + width) & (ev["y"] >= y0) & (ev["y"] < y0 + height)
    ev = ev[keep].copy()
    ev["x"] -= x0
    ev["y"] -= y0
    rs = sample.rs[y0:y0 + height, x0:x0 + width]
    truth = sample.truth[:, y0:y0 + height, x0:x0 + width]
    if flip:
        ev["x"] = (width - 1) - ev["x"]
        rs, truth = rs[:, ::-1], truth[:, :, ::-1]
    timing = dataclasses.replace(t, t0_us=t.t0_us + y0 * t.line_time_us, height=height)
    return Sample(rs=np.ascontiguousarray(rs), events=ev, timing=timing, targets_us=sample.targets_us,
                  truth=np.ascontiguousarray(truth), contrast=sample.contrast)


def write_split(out: Path, split: str, samples: int, *, first: int = 0, per_shard: int = 50,
                textures: str = "builtin") -> list[Path]:
    """Samples first .. first + samples - 1 of `split`, in shards of `per_shard` (same index, same sample).

    With `textures="photos"`, the shards are named `photos-SPLIT-*.npz` and use `PHOTO_SPLITS`.

    Raises:
        DataError: `samples` or `per_shard` under 1, `first` negative, or more samples than the split has
            seeds (all checked before anything is written); no photographs installed (see `split_configs`).
    """
    if samples < 1 or per_shard < 1 or first < 0:
        raise DataError(f"samples and per_shard must be 1 or more and first 0 or more, not samples={samples}, "
                        f"per_shard={per_shard}, first={first}")
    lo, hi, config_of, rows = split_configs(split, textures)
    end = first + samples
    if lo + end > hi:  # a seed past the split's range would be another split's sample
        raise DataError(f"split {split} has only {hi - lo} seeds: samples {first} to {end - 1} asked for")
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for shard in range(first, end, per_shard):
        arrays = {}
        for k in range(shard, min(end, shard + per_shard)):
            arrays.update(make_sample(config_of(lo + k), rows=rows).to_arrays(f"{k}_"))
        path = out / f"{'' if textures == 'builtin' else textures + '-'}{split}-{shard:06d}.npz"
        np.savez_compressed(path, **arrays)
        written.append(path)
    return written


def split_fingerprint(split: str, samples: int, *, textures: str = "builtin") -> str:
    """A digest of the first `samples` configs of `split`: it changes when a change to the generator's draws
    (or the installed photographs) redefines the set, so a stored copy of the old set is not scored as the new."""
    lo, _, config_of, rows = split_configs(split, textures)
    configs = [config_of(lo + k).to_dict() for k in range(samples)]
    text = json.dumps({"split": split, "textures": textures, "rows": rows, "configs": configs}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


def _at_least(low: int):
    """An argparse type: an integer of `low` or more (argparse then names the option in its one-line error)."""
    def parse(text: str) -> int:
        value = int(text)
        if value < low:
            raise ValueError(text)
        return value

    parse.__name__ = f"integer of {low} or more"  # argparse's message: "invalid integer of 1 or more value: '0'"
    return parse


def main() -> None:
    parser = argparse.ArgumentParser(description="write simulated samples for training or evaluation")
    parser.add_argument("--split", choices=sorted(SPLITS), required=True)
    parser.add_argument("--samples", type=_at_least(1), required=True)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--first", type=_at_least(0), default=0,
                        help="index of the first sample (to write a split in parts)")
    parser.add_argument("--textures", choices=("builtin", "photos", "benchmark"), default="builtin",
                        help="scene textures: scikit-image's and procedural ones, or the installed photographs "
                             "(python -m inference.photos lists them) with the fitted sensor noise, or those "
                             "photographs at the public benchmarks' motion (skews of 4 to 45 px, exposures 0-2 ms)")
    parser.add_argument("--per-shard", type=_at_least(1), default=50, help="samples per .npz file")
    args = parser.parse_args()
    try:
        paths = write_split(args.out, args.split, args.samples, first=args.first, textures=args.textures,
                            per_shard=args.per_shard)
    except DataError as error:
        raise SystemExit(f"inference.dataset: {error}") from None
    except OSError as error:  # an --out that cannot be made or written (a file, no permission, disk full)
        raise SystemExit(f"inference.dataset: {error.filename or args.out}: cannot write: "
                         f"{error.strerror or error}") from None
    for path in paths:
        print(path)


if __name__ == "__main__":
    main()
