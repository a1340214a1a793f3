"""`rig record` and `rig simulate`: capture a session from camera backends into one MCAP file.

Backends are opened by spec through `drivers.backends` (sim, replay:FILE, lucid, genicam,
prophesee), which also validates rig.toml; this module parses the command line and calls it.
"""

from __future__ import annotations

import argparse
import dataclasses
import textwrap
from pathlib import Path

from drivers.backends import (
    BACKENDS,
    OpenContext,
    known_specs,
    load_rig_config,
    open_source,
    option_names,
    sim_tables,
)
from drivers.errors import RigError
from drivers.vocabulary import Role

__all__ = ["add_parsers", "load_rig_config", "run_record", "run_simulate", "sim_config_from_args"]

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
EventCameraConfig, ClockModel and SyncConfig; options given on the command line win."""


def _live_help() -> str:
    """The live cameras' rig.toml tables, read from their option types (drivers.backends)."""
    tables = "; ".join(f"[{name}] {', '.join(option_names(name))}" for name, kind in BACKENDS.items() if kind.options)
    return textwrap.fill(f"For live cameras: {tables} (biases as a [prophesee.biases] table: bias_diff_on = 10, ...).",
                         100)


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, got {text!r}") from None
    if w <= 0 or h <= 0:
        raise argparse.ArgumentTypeError(f"sizes must be positive, got {text!r}")
    return w, h


def add_sim_options(p: argparse.ArgumentParser, *, sync_box: bool = False, listed: bool = True) -> None:
    """The simulated rig's options; `listed=False` accepts them without listing them in --help (rig record,
    where they apply only to the sim backend)."""
    p.add_argument("--config", type=Path, help="rig configuration (TOML), see below")
    g = p.add_argument_group("simulated rig (defaults: the demo rig)")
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
    if sync_box:  # `rig simulate` only: `rig record --sync-box` is the real box
        g.add_argument("--sync-box", dest="sim_sync_box", choices=["off", "both", "events"],
                       help="USB sync box pulsing at start and stop, stamped by both cameras or the events only "
                            "(default off)")
    if not listed:  # a group whose options all hide its help is left out of --help, title and all
        for action in g._group_actions:
            action.help = argparse.SUPPRESS


def _read_config(args: argparse.Namespace) -> dict:
    return {} if args.config is None else load_rig_config(args.config)


def sim_config_from_args(args: argparse.Namespace):
    from drivers.sim import SimConfig

    data = sim_tables(_read_config(args))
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
    options = (("jitter_us", args.jitter_us), ("drop_trigger_prob", args.drop_triggers),
               ("drop_frame_prob", args.drop_frames), ("sync_box", getattr(args, "sim_sync_box", None)))
    sync_changes = {k: v for k, v in options if v is not None}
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
    add_sim_options(sim, sync_box=True)
    sim.set_defaults(run=run_simulate)

    rec = sub.add_parser("record", help="record an RS camera and an event camera into one session",
                         epilog=f"backends: {known_specs()}\n\n{_live_help()}\n\nWith the sim backend, every "
                                "simulated-rig option of `rig simulate` (--scene, --seed, ...) and its\n--config "
                                "tables apply here too: see `rig simulate --help`.", formatter_class=fmt)
    rec.add_argument("--rs", required=True, help="RS camera backend (see below)")
    rec.add_argument("--ev", required=True, help="event camera backend (see below)")
    rec.add_argument("--duration", type=float, required=True, help="seconds to record")
    rec.add_argument("--out", required=True, type=Path, help="session file to write (.mcap)")
    rec.add_argument("--sync-box", action="store_true",
                     help="pulse an MCP2221A sync box's GP0 into both trigger inputs at start and stop")
    _add_output_options(rec)
    add_sim_options(rec, listed=False)
    rec.set_defaults(run=run_record)


def _add_output_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--compression", choices=["zstd", "lz4", "none"], default="zstd",
                   help="chunk compression (default zstd)")
    p.add_argument("--truth-per-frame", type=int, default=1,
                   help="simulated sessions: GS truth images stored per RS frame (default 1)")
    # const: rig.live_view.SPAWN, spelled out so that parsing imports nothing heavy.
    p.add_argument("--view", nargs="?", const="spawn", metavar="TARGET",
                   help="live view in rerun while recording, which never slows the recording: a viewer spawned "
                        "here (no TARGET), one running at HOST:PORT or rerun+http://HOST:PORT/proxy, or a FILE.rrd "
                        "(headless machines)")


class _RecordingBar:
    """The recording's progress bar: frames of a simulated or replayed session (as fast as the host goes),
    seconds of a live one (its duration), with the event rate and the drops beside it."""

    def __init__(self, *, live: bool, duration_s: float, frames: int | None) -> None:
        from rig import progress

        self.live = live
        self.bar = (progress.bar(duration_s, desc="recording", unit="s") if live
                    else progress.bar(frames, desc="recording", unit="frame"))

    def __call__(self, status) -> None:
        done = status.elapsed_s if self.live else (status.frames or 0)
        self.bar.set_postfix_str(status.postfix(), refresh=False)  # before the update, which draws the line
        self.bar.update(min(done, self.bar.total or done) - self.bar.n)

    def close(self, result=None) -> None:
        if result is not None:  # the final figures, also for a recording shorter than one status period
            self.bar.set_postfix_str(_final_status(result).postfix(), refresh=False)
            if not self.live:
                self.bar.update(result.frames.items - self.bar.n)
        self.bar.close()


def _final_status(result):
    from rig.recorder import RecordingStatus

    return RecordingStatus(elapsed_s=result.wall_s, frames=result.frames.items, events=result.events.events,
                           drops=(result.frames.dropped, result.events.dropped))


def _finish(result, view=None) -> int:
    print(result.summary())
    if view is not None:
        print(view.summary())
    return 1 if result.stopped_by == "disk" else 0


def _view_target(args: argparse.Namespace):
    """--view's target, checked before anything is opened or written (None: no live view)."""
    if args.view is None:
        return None
    from rig.live_view import live_view_target

    return live_view_target(args.view)


def _start_view(target, out: Path):
    if target is None:
        return None
    from rig.live_view import LiveView

    return LiveView(target, name=out.stem).start()


def _with_view(bar, view):
    """The progress callback: the bar, and the live view's drop series."""
    if view is None:
        return bar

    def both(status) -> None:
        bar(status)
        view.status(status)
    return both


def _close_view(view, result) -> None:
    if view is not None:
        view.close(_final_status(result) if result is not None else None)


def run_simulate(args: argparse.Namespace) -> int:
    from drivers.sim import SimRig
    from rig.simulate import simulate_session

    target = _view_target(args)  # no display or viewer: one line, before anything is written
    config = sim_config_from_args(args)
    bar = _RecordingBar(live=False, duration_s=args.duration, frames=SimRig(config).frame_count(args.duration))
    view = _start_view(target, args.out)
    result = None
    try:
        result = simulate_session(args.out, config, args.duration, compression=args.compression,
                                  truth_per_frame=args.truth_per_frame, progress=_with_view(bar, view),
                                  view=view.offer if view else None)
    finally:
        bar.close(result)
        _close_view(view, result)
    return _finish(result, view)


def _open_backend(spec: str, role: Role, args: argparse.Namespace, context: OpenContext):
    config = _read_config(args)
    if spec.partition(":")[0] == "sim" and context.sim_config is None:
        context.sim_config = sim_config_from_args(args)
    return open_source(spec, role, config=config, where=str(args.config), context=context)


def _sync_box(args: argparse.Namespace):
    if not getattr(args, "sync_box", False):
        return None
    from drivers.syncbox import SyncBox

    box = SyncBox()
    box.open()
    return box


def run_record(args: argparse.Namespace) -> int:
    from drivers.session.header import SessionHeader
    from drivers.session.writer import SessionWriter
    from rig.recorder import record
    from rig.simulate import simulated_truth, truth_images

    target = _view_target(args)  # no display or viewer: one line, before any camera is opened
    context = OpenContext(duration_s=args.duration)
    frames = _open_backend(args.rs, Role.RS, args, context)
    events = _open_backend(args.ev, Role.EVENTS, args, context)
    rig = context.shared.get("sim_rig")
    simulated = args.rs == "sim" and args.ev == "sim"
    box = _sync_box(args)  # before any file is created: an absent box is an error, not an empty session
    view = None
    with frames, events:  # open first: live backends learn their model, serial and size on opening
        view = _start_view(target, args.out)  # a viewer spawned here that cannot open a window: before any file
        try:
            writer = SessionWriter(args.out, compression=args.compression)
        except OSError:
            _close_view(view, None)
            raise
        rig_record = {"kind": "simulated" if simulated else "recorded", "rs_backend": args.rs,
                      "ev_backend": args.ev}
        if rig is not None:
            rig_record["config"] = rig.config.to_dict()
        SessionHeader.of_sources(rig_record, frames, events,
                                 truth=simulated_truth(rig, args.truth_per_frame) if simulated else None).write(writer)
        truth = None
        if simulated and args.truth_per_frame > 0:
            truth = truth_images(rig, args.duration, args.truth_per_frame)
        live = frames.info.live or events.info.live
        bar = _RecordingBar(live=live, duration_s=args.duration,
                            frames=rig.frame_count(args.duration) if rig is not None and not live else None)
        result = None
        try:  # the recorder stores the box's markers in the session (/sync/markers)
            result = record(writer, frames, events, duration_s=args.duration if live else None, truth=truth,
                            progress=_with_view(bar, view), markers=box.marker(frames) if box else None,
                            view=view.offer if view else None)
        finally:
            bar.close(result)
            _close_view(view, result)
            if box:
                box.close()
        if result.markers:
            print("sync box markers (host ns, RS camera ns): " + ", ".join(
                f"{m['label']} {m['host_time_ns']} {m['rs_time_ns'] or 'not stamped'}" for m in result.markers))
    return _finish(result, view)
