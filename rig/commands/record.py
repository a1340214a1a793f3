"""`rig record` and `rig simulate`: capture a session from camera backends into one MCAP file.

Backends: `sim` (the simulated rig, configured by the scene options or `--config rig.toml`),
`replay:FILE` (a recorded session), and the live `lucid`, `genicam`, `prophesee` backends.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tomllib
from pathlib import Path

from drivers.errors import RigError

SCENE_HELP = """scenes:
  pan        textured plane: translation, rotation, zoom, hand shake (RS skew; training data)
  translate  textured plane in pure horizontal translation (analytic skew check)
  objects    slow pan behind independently moving round objects (intra-frame occlusion)
  blade      fast rotating fan in front of a still background (non-rigid RS distortion)
  static     nothing moves (zero-event check)
  charuco    blinking ChArUco board on a monitor, six poses of 1 s (homography calibration)
  led        a stripe of wall lit by a blinking LED (line-time calibration)
  calibration  the charuco board for 6 s, then the LED: one session for `rig calibrate all`
textures: dead_leaves (procedural), checker, and the photographs bundled with scikit-image:
  astronaut brick camera chelsea coffee coins grass gravel hubble moon page retina rocket text motorcycle

--config takes a TOML file with optional tables [scene], [rs], [events], [clock], [sync] and a
top-level seed, whose keys are the fields of drivers.sim's SceneConfig, RSCameraConfig,
EventCameraConfig, ClockModel and SyncConfig; options given on the command line win. For live
cameras: [lucid] pixel_format, exposure_us, gain_db, fps, ptp, exposure_active_line, line_time_us;
[genicam] serial, exposure_us, line_time_us, max_frames; [prophesee] erc_rate and a [prophesee.biases]
table (bias_diff_on = 10, ...)."""


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, got {text!r}") from None
    if w <= 0 or h <= 0:
        raise argparse.ArgumentTypeError(f"sizes must be positive, got {text!r}")
    return w, h


def add_sim_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("simulated rig (defaults: the demo rig)")
    g.add_argument("--config", type=Path, help="rig configuration (TOML), see below")
    g.add_argument("--scene", help="scene name (default pan)")
    g.add_argument("--texture", help="background texture (default dead_leaves)")
    g.add_argument("--speed", type=float, help="image speed in px/s (default 400)")
    g.add_argument("--seed", type=int, help="random seed (default 0): same seed, same bytes")
    g.add_argument("--rs-size", type=_size, help="RS image WIDTHxHEIGHT (default 640x360)")
    g.add_argument("--fps", type=float, help="RS frame rate (default 20)")
    g.add_argument("--line-time-us", type=float, help="RS line time in us (default 40)")
    g.add_argument("--exposure-us", type=float, help="RS exposure per row in us (default 2000)")
    g.add_argument("--pixel-format", choices=["mono8", "mono16", "rgb8", "bayer_rggb8"], help="default mono8")
    g.add_argument("--ev-size", type=_size, help="event sensor WIDTHxHEIGHT (default 640x360)")
    g.add_argument("--drift-ppm", type=float, help="event clock drift against the RS clock (default 20)")
    g.add_argument("--jitter-us", type=float, help="trigger edge jitter (default 1)")
    g.add_argument("--drop-triggers", type=float, help="probability a frame's trigger pair is lost (default 0)")
    g.add_argument("--drop-frames", type=float, help="probability a frame is lost on its way (default 0)")
    g.add_argument("--no-triggers", action="store_true", help="ExposureActive not wired to Trigger In")


_LIVE_TABLES = ("lucid", "genicam", "prophesee")


def load_rig_config(path: Path) -> dict:
    """A rig.toml: camera tables ([lucid], [genicam], [prophesee]) and the simulated rig's, validated.

    Raises:
        RigError: unreadable, not TOML, or a setting of the wrong name, type or range (one line).
    """
    from drivers.sim import SimConfig

    try:
        data = tomllib.loads(path.read_text())
    except OSError as error:
        raise RigError(f"{path}: cannot read: {error.strerror}") from None
    except UnicodeDecodeError:
        raise RigError(f"{path}: not a text file") from None
    except tomllib.TOMLDecodeError as error:
        raise RigError(f"{path}: not valid TOML: {str(error).splitlines()[0]}") from None
    for table in _LIVE_TABLES:
        if table in data and not isinstance(data[table], dict):
            raise RigError(f"{path}: [{table}] must be a table of settings")
    try:
        SimConfig.from_dict({k: v for k, v in data.items() if k not in _LIVE_TABLES})
    except (TypeError, ValueError) as error:
        raise RigError(f"{path}: {error}") from None
    return data


def _read_config(args: argparse.Namespace) -> dict:
    return {} if args.config is None else load_rig_config(args.config)


def _live_options(args: argparse.Namespace, table: str, allowed: tuple[str, ...]) -> dict:
    options = dict(_read_config(args).get(table, {}))
    unknown = set(options) - set(allowed)
    if unknown:
        raise RigError(f"{args.config}: [{table}] has unknown key(s) {sorted(unknown)}; known: {', '.join(allowed)}")
    return options


def sim_config_from_args(args: argparse.Namespace):
    from drivers.sim import SimConfig

    data = {k: v for k, v in _read_config(args).items() if k not in _LIVE_TABLES}
    try:
        config = SimConfig.from_dict(data)
    except (TypeError, ValueError) as error:
        raise RigError(f"{args.config}: {error}") from None
    scene, rs, ev, clock, sync = config.scene, config.rs, config.events, config.clock, config.sync
    scene = dataclasses.replace(scene, **{k: v for k, v in (("name", args.scene), ("texture", args.texture),
                                                               ("speed", args.speed)) if v is not None})
    rs_changes = {}
    if args.rs_size:
        rs_changes["width"], rs_changes["height"] = args.rs_size
    for key, value in (("fps", args.fps), ("pixel_format", args.pixel_format)):
        if value is not None:
            rs_changes[key] = value
    if args.line_time_us is not None:
        rs_changes["line_time_ns"] = round(args.line_time_us * 1000)
    if args.exposure_us is not None:
        rs_changes["exposure_ns"] = round(args.exposure_us * 1000)
    ev_changes = {}
    if args.ev_size:
        ev_changes["width"], ev_changes["height"] = args.ev_size
    sync_changes = {k: v for k, v in (("jitter_us", args.jitter_us), ("drop_trigger_prob", args.drop_triggers),
                                      ("drop_frame_prob", args.drop_frames)) if v is not None}
    if args.no_triggers:
        sync_changes["enabled"] = False
    try:
        return SimConfig(
            scene=scene, rs=dataclasses.replace(rs, **rs_changes), events=dataclasses.replace(ev, **ev_changes),
            clock=dataclasses.replace(clock, drift_ppm=args.drift_ppm) if args.drift_ppm is not None else clock,
            sync=dataclasses.replace(sync, **sync_changes), seed=args.seed if args.seed is not None else config.seed)
    except ValueError as error:
        raise RigError(str(error)) from None


def add_parsers(sub: argparse._SubParsersAction) -> None:
    fmt = argparse.RawDescriptionHelpFormatter
    sim = sub.add_parser("simulate", help="record a session of the simulated rig (both cameras and ground truth)",
                         epilog=SCENE_HELP, formatter_class=fmt)
    sim.add_argument("--out", required=True, type=Path, help="session file to write (.mcap)")
    sim.add_argument("--duration", type=float, default=2.0, help="simulated seconds (default 2)")
    _add_output_options(sim)
    add_sim_options(sim)
    sim.set_defaults(run=run_simulate)

    rec = sub.add_parser("record", help="record an RS camera and an event camera into one session",
                         epilog="backends: sim | replay:FILE | lucid[:SERIAL] | genicam[:CTI] | prophesee[:SERIAL]\n\n"
                         + SCENE_HELP, formatter_class=fmt)
    rec.add_argument("--rs", required=True, help="RS camera backend")
    rec.add_argument("--ev", required=True, help="event camera backend")
    rec.add_argument("--duration", type=float, required=True, help="seconds to record")
    rec.add_argument("--out", required=True, type=Path, help="session file to write (.mcap)")
    rec.add_argument("--sync-box", action="store_true",
                     help="pulse an MCP2221A sync box's GP0 into both trigger inputs at start and stop")
    _add_output_options(rec)
    add_sim_options(rec)
    rec.set_defaults(run=run_record)


def _add_output_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--compression", choices=["zstd", "lz4", "none"], default="zstd", help="default zstd")
    p.add_argument("--truth-per-frame", type=int, default=1,
                   help="simulated sessions: GS truth images stored per RS frame (default 1)")


def _progress(line: str) -> None:
    if sys.stderr.isatty():
        print(f"\r{line}   ", end="", file=sys.stderr, flush=True)


def _finish(result) -> int:
    if sys.stderr.isatty():
        print(file=sys.stderr)
    print(result.summary())
    return 1 if result.stopped_by == "disk" else 0


def run_simulate(args: argparse.Namespace) -> int:
    from rig.simulate import simulate_session

    config = sim_config_from_args(args)
    result = simulate_session(args.out, config, args.duration, compression=args.compression,
                              truth_per_frame=args.truth_per_frame, progress=_progress)
    return _finish(result)


def _open_backend(spec: str, role: str, args: argparse.Namespace, rig_cache: dict):
    kind, _, arg = spec.partition(":")
    if kind == "sim":
        from drivers.sim import SimEventSource, SimFrameSource, SimRig

        rig = rig_cache.setdefault("rig", SimRig(sim_config_from_args(args)))
        return (SimFrameSource if role == "rs" else SimEventSource)(rig, args.duration)
    if kind == "replay":
        from drivers.replay import ReplayEventSource, ReplayFrameSource

        if not arg:
            raise RigError("replay needs a file: --rs replay:session.mcap")
        return (ReplayFrameSource if role == "rs" else ReplayEventSource)(arg)
    if kind == "lucid" and role == "rs":
        from drivers.lucid import LucidFrameSource

        return LucidFrameSource(arg or None, **_live_options(args, "lucid", (
            "pixel_format", "exposure_us", "gain_db", "fps", "ptp", "exposure_active_line", "line_time_us")))
    if kind == "genicam" and role == "rs":
        from drivers.lucid import GenTLFrameSource

        return GenTLFrameSource(arg or None, **_live_options(args, "genicam", ("serial", "exposure_us",
                                                                              "line_time_us", "max_frames")))
    if kind == "prophesee" and role == "ev":
        from drivers.prophesee import PropheseeEventSource

        return PropheseeEventSource(arg or None, **_live_options(args, "prophesee", ("biases", "erc_rate")))
    if kind in ("lucid", "genicam", "prophesee"):
        raise RigError(f"{kind} is {'an RS' if kind != 'prophesee' else 'an event'} camera backend: use it with "
                       f"--{'rs' if kind != 'prophesee' else 'ev'}")
    raise RigError(f"unknown backend {spec!r}; use sim, replay:FILE, lucid, genicam or prophesee")


def _sync_box(args: argparse.Namespace):
    if not getattr(args, "sync_box", False):
        return None
    from drivers.syncbox import SyncBox

    box = SyncBox()
    box.open()
    return box


def run_record(args: argparse.Namespace) -> int:
    from drivers.session.writer import SessionWriter
    from rig.recorder import record
    from rig.simulate import device_metadata, truth_images

    cache: dict = {}
    frames = _open_backend(args.rs, "rs", args, cache)
    events = _open_backend(args.ev, "ev", args, cache)
    simulated = args.rs == "sim" and args.ev == "sim"
    box = _sync_box(args)  # before any file is created: an absent box is an error, not an empty session
    with frames, events:  # open first: live backends learn their model, serial and size on opening
        writer = SessionWriter(args.out, compression=args.compression)
        rig_record = {"kind": "simulated" if simulated else "recorded", "rs_backend": args.rs,
                      "ev_backend": args.ev}
        if "rig" in cache:
            rig_record["config"] = cache["rig"].config.to_dict()
        writer.add_metadata("rig", rig_record)
        writer.add_metadata("devices", device_metadata(frames, events))
        truth = None
        if simulated:
            rig = cache["rig"]
            writer.add_metadata("truth", {"note": "ground truth of a simulated rig", **rig.truth(),
                                          "sim_config": rig.config.to_dict(),
                                          "truth_per_frame": args.truth_per_frame})
            truth = truth_images(rig, args.duration, args.truth_per_frame) if args.truth_per_frame > 0 else None
        live = any(s.info.backend not in ("sim", "replay") for s in (frames, events))
        marks: list[tuple[str, int]] = []
        try:
            result = record(writer, frames, events, duration_s=args.duration if live else None, truth=truth,
                            progress=_progress, markers=(lambda what: marks.append((what, box.pulse())))
                            if box else None)
        finally:
            if box:
                box.close()
        if marks:
            print("sync box markers (host ns): " + ", ".join(f"{what} {t}" for what, t in marks))
    return _finish(result)
