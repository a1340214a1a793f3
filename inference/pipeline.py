"""Offline RS correction of a recorded session: each RS frame plus its events -> GS frames at target times.

    report = correct_session("scene.mcap", "calib.json", "out/", times=TargetTimes.parse("8"))

For each RS frame: the events of its readout window (exposure start of row 0 to exposure end of the
last row, plus a margin) are mapped into RS pixels and onto the RS clock with the calibration, and
the model (`Unroller`) makes one GS frame per target time. Everything is checked before any output
is written: calibration sizes against the session, the clock and homography present, the model
loadable, and events and frames overlapping in time. A frame without events in its window is
skipped with a warning, never passed on uncorrected. Simulated sessions carry GS truth; then the
report has PSNR and SSIM of the RS input and of the output against it.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import os
import time
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from calib.calibration import Calibration
from calib.calibration import load as load_calibration
from calib.errors import CalibrationError
from drivers.errors import SessionError
from drivers.events import EVENT_DTYPE
from drivers.interface import ReadoutDirection, RSFrame, decode_packets
from drivers.session import messages
from drivers.session.reader import SessionReader
from inference.evaluate import psnr
from inference.outputs import CorrectionOutputs
from inference.unroller import DEFAULT_TILE, Unroller

__all__ = ["TargetTimes", "correct_session", "frame_events", "rs_image_u8"]

WINDOW_MARGIN_US = 1000.0  # events kept either side of a frame's window (decoding and clock slack)


@dataclass(frozen=True)
class TargetTimes:
    """Where in each frame's readout window GS frames are made.

    `count` evenly spaced (window start to end), or `fractions` of the window, or `absolute_us`
    times on the RS clock (each goes to the frame whose window holds it).
    """

    count: int | None = None
    fractions: tuple[float, ...] | None = None
    absolute_us: tuple[float, ...] | None = None

    @classmethod
    def parse(cls, text: str, *, absolute: bool = False) -> TargetTimes:
        """'8' (eight evenly spaced), '0,0.5,1' (fractions), or with `absolute`, RS-clock microseconds."""
        parts = [p.strip() for p in str(text).split(",") if p.strip()]
        try:
            values = [float(p) for p in parts]
        except ValueError:
            raise ValueError(f"--times: {text!r} is not a number or a comma-separated list of numbers") from None
        if not values:
            raise ValueError("--times: give a count (8) or fractions (0,0.5,1)")
        if absolute:
            return cls(absolute_us=tuple(values))
        if len(values) == 1 and "." not in parts[0]:
            if values[0] < 1:
                raise ValueError(f"--times: a count must be at least 1, not {parts[0]}")
            return cls(count=int(values[0]))
        if not all(0.0 <= v <= 1.0 for v in values):
            raise ValueError(f"--times: fractions of the readout window must lie in [0, 1], not {text!r}")
        return cls(fractions=tuple(values))

    def in_window(self, start_us: float, end_us: float) -> list[float]:
        span = end_us - start_us
        if self.absolute_us is not None:
            return [t for t in self.absolute_us if start_us <= t <= end_us]
        fractions = self.fractions if self.fractions is not None else (
            [0.5] if self.count == 1 else np.linspace(0.0, 1.0, self.count).tolist())
        return [start_us + f * span for f in fractions]


def rs_image_u8(frame: RSFrame) -> np.ndarray:
    """The frame as HxW mono or HxWx3 RGB uint8 (high bits of 12/16-bit data, Bayer demosaiced)."""
    image = frame.image
    if image.dtype != np.uint8:
        image = (image >> max(frame.bit_depth - 8, 0)).clip(0, 255).astype(np.uint8)
    if frame.pixel_format.startswith("bayer_"):
        codes = {"rggb": cv2.COLOR_BayerRG2RGB, "bggr": cv2.COLOR_BayerBG2RGB, "gbrg": cv2.COLOR_BayerGB2RGB,
                 "grbg": cv2.COLOR_BayerGR2RGB}
        pattern = frame.pixel_format.split("_")[1][:4]
        # OpenCV names Bayer patterns by the second row; its "BayerBG" is our RGGB.
        opencv_name = {"rggb": "bggr", "bggr": "rggb", "gbrg": "grbg", "grbg": "gbrg"}[pattern]
        image = cv2.cvtColor(image, codes[opencv_name])
    return image


def check_calibration(calibration: Calibration, frame: RSFrame, event_size: tuple[int, int], source: str) -> None:
    """Refuse a calibration that cannot belong to this session, before anything is written."""
    if calibration.homography_event_to_rs is None or calibration.clock_scale is None:
        missing = "homography" if calibration.homography_event_to_rs is None else "clock (sync)"
        raise CalibrationError(f"{source}: the calibration has no {missing}; run `rig calibrate all` on a "
                               "calibration session first")
    if tuple(calibration.rs_size) != (frame.width, frame.height):
        raise CalibrationError(f"{source}: calibration is for a {calibration.rs_size[0]}x{calibration.rs_size[1]} "
                               f"RS camera but the session's frames are {frame.width}x{frame.height}: "
                               "calibrate this rig (or pick its calibration file)")
    if tuple(calibration.event_size) != tuple(event_size):
        raise CalibrationError(f"{source}: calibration is for a {calibration.event_size[0]}x"
                               f"{calibration.event_size[1]} event sensor but the session's is "
                               f"{event_size[0]}x{event_size[1]}")


def frame_events(frames: Iterator[RSFrame], packets, calibration: Calibration, *, line_time_us: float,
                 margin_us: float = WINDOW_MARGIN_US) -> Iterator[tuple[RSFrame, np.ndarray, float]]:
    """(frame, its window's events in RS pixels on the RS clock, row-0 exposure start in us), in order.

    Events are decoded and mapped as the frames need them, so memory holds about one window.
    """
    decoded = decode_packets(packets)
    buffer: list[np.ndarray] = []
    latest = -np.inf
    exhausted = False
    for frame in frames:
        t0 = frame.exposure_start_ns / 1000.0
        end = t0 + (frame.height - 1) * line_time_us + frame.exposure_ns / 1000.0
        while not exhausted and latest < end + margin_us:
            try:
                d = next(decoded)
            except StopIteration:
                exhausted = True
                break
            if len(d.cd):
                mapped = calibration.map_events(d.cd)
                if len(mapped):
                    buffer.append(mapped)
                    latest = max(latest, float(mapped["t"][-1]))
        events = np.concatenate(buffer) if buffer else np.zeros(0, EVENT_DTYPE)
        # Keep what a later window (which starts later) may still need; drop the rest.
        buffer = [events[events["t"] >= t0 - margin_us]] if len(events) else []
        in_window = events[(events["t"] >= t0 - margin_us) & (events["t"] <= end + margin_us)]
        yield frame, in_window, t0


def session_clock(session: SessionReader, event_session: SessionReader, calibration: Calibration, *,
                  head_frames: int = 40, max_packets: int = 4000) -> tuple[Calibration, dict]:
    """The clock model for this session: its own trigger edges, else its content, else the calibration's.

    Event cameras restart their clock when they start streaming, so a calibration session's offset
    rarely holds for a later recording. The session's first `head_frames` frames and the events of
    the same seconds go through the calibration's own sync (`calib.calibrate.calibrate_sync`, with
    the calibration's homography): trigger edges when it has them; without, only if the host clock
    both streams arrived on disagrees with the calibration's clock by more than 20 ms (a restarted
    clock), the content estimate (host clock, then frame changes against events pixel by pixel,
    good to a few ms). An imported capture has no common host clock and keeps the calibration's.
    """
    from calib.calibrate import SessionData, calibrate_sync
    from calib.time_sync import sync_from_host_clock
    from drivers.events import TRIGGER_DTYPE

    head = list(itertools.islice(session.frames(), head_frames))
    # An imported capture's "host" times are sensor times (rig import says so in its metadata): no common clock.
    host_clock = session.metadata().get("rig", {}).get("kind") != "imported"
    host_end = max((f.host_time_ns for f in head), default=0) + 200_000_000
    triggers, kept, packet_host, packet_end = [], [], [], []
    for k, d in enumerate(decode_packets(event_session.packets())):
        if len(d.triggers):
            triggers.append(d.triggers)
        if host_clock and 0 < d.packet.host_time_ns <= host_end and len(d.cd):
            kept.append(d.cd)
            packet_host.append(d.packet.host_time_ns / 1e3)
            packet_end.append(float(d.cd["t"].max()))
        past_head = host_clock and d.packet.host_time_ns > host_end
        if k >= max_packets or past_head or sum(int((t["p"] == 1).sum()) for t in triggers) >= 60:
            break
    cd = np.concatenate(kept) if kept else np.zeros(0, EVENT_DTYPE)
    data = SessionData(session.path, head, cd[np.argsort(cd["t"], kind="stable")],
                       np.concatenate(triggers) if triggers else np.zeros(0, TRIGGER_DTYPE),
                       tuple(calibration.event_size), np.array(packet_host), np.array(packet_end))
    calibrated = {"source": "calibration", "scale": calibration.clock_scale, "offset_us": calibration.clock_offset_us}

    def off_by(scale: float, offset: float, t_event: float) -> float:
        return round(float(calibration.event_time_to_rs_us(t_event) - (scale * t_event + offset)), 3)

    triggered = int((data.triggers["p"] == 1).sum()) >= 3
    if not triggered:
        host = sync_from_host_clock(head, data.packet_host_us, data.packet_end_us)
        if host is None:
            return calibration, calibrated
        if abs(off_by(1.0, host.offset_us, packet_end[0])) < 20_000:
            return calibration, {**calibrated, "host_clock_agrees_within_us": abs(off_by(1.0, host.offset_us,
                                                                                         packet_end[0]))}
    try:
        sync = calibrate_sync(data, homography_event_to_rs=calibration.homography_event_to_rs)
    except CalibrationError as error:
        return calibration, {**calibrated, "note": f"this session's own sync failed: {error}"}
    first = float(data.triggers["t"].min()) if triggered else packet_end[0]
    own = {"source": "session triggers" if sync.method == "triggers" else f"session content ({sync.method})",
           "scale": sync.scale, "offset_us": sync.offset_us, "pairs": sync.pairs,
           "residual_rms_us": sync.residual_rms_us, "calibration_off_by_us": off_by(sync.scale, sync.offset_us, first)}
    return dataclasses.replace(calibration, clock_scale=sync.scale, clock_offset_us=sync.offset_us), own


def _truth_by_time(session: SessionReader) -> list[tuple[int, np.ndarray]]:
    return sorted(session.truth_images(), key=lambda item: item[0]) if \
        session.topic_counts().get(messages.TRUTH_IMAGE_TOPIC, 0) else []


def _nearest_truth(truth: list[tuple[int, np.ndarray]], t_ns: float, tolerance_ns: float) -> np.ndarray | None:
    if not truth:
        return None
    stamps = np.array([s for s, _ in truth], np.float64)
    k = int(np.argmin(np.abs(stamps - t_ns)))
    return truth[k][1] if abs(stamps[k] - t_ns) <= tolerance_ns else None


def _luma(image_u8: np.ndarray) -> np.ndarray:
    unit = image_u8.astype(np.float64) / 255.0
    return unit if unit.ndim == 2 else unit @ np.array([0.2126, 0.7152, 0.0722])


def correct_session(session_path: str | os.PathLike, calibration: Calibration | str | os.PathLike,
                    out_dir: str | os.PathLike, *, times: TargetTimes, frames: slice = slice(None),
                    model: str | os.PathLike | None = None, device: str = "cpu", tile: int | None = DEFAULT_TILE,
                    outputs: tuple[str, ...] = ("png", "mp4", "mcap", "rerun"), video_fps: float = 30.0,
                    progress: Callable[[int, int], None] | None = None) -> dict:
    """Correct the session's frames into `out_dir`; returns the report (also written as report.json)."""
    from skimage.metrics import structural_similarity

    session_path, out_dir = Path(session_path), Path(out_dir)
    calibration_source = str(calibration) if not isinstance(calibration, Calibration) else "calibration"
    if not isinstance(calibration, Calibration):
        calibration = load_calibration(calibration)
    unroller = Unroller.load(model, device=device)
    started = time.perf_counter()
    with SessionReader(session_path) as session, SessionReader(session_path) as event_session:
        counts = session.topic_counts()
        if not counts.get(messages.IMAGE_TOPIC):
            raise SessionError(f"{session_path}: the session has no RS frames to correct")
        if not counts.get(messages.EVENTS_TOPIC):
            raise SessionError(f"{session_path}: the session has no events; correction needs both cameras")
        first_frame = next(session.frames())
        first_packet = next(event_session.packets())
        check_calibration(calibration, first_frame, (first_packet.width, first_packet.height), calibration_source)
        with SessionReader(session_path) as trigger_session:
            calibration, clock = session_clock(session, trigger_session, calibration)
        if abs(clock.get("calibration_off_by_us", 0.0)) > 1000:
            own = "trigger edges" if clock["source"] == "session triggers" else "content"
            warnings.warn(f"{session_path}: synced from its own {own}; the calibration's clock is "
                          f"{clock['calibration_off_by_us'] / 1000:+.1f} ms off for this recording (clocks restart "
                          "between recordings)", stacklevel=2)
        line_time_us = calibration.line_time_us or first_frame.line_time_ns / 1000.0
        if calibration.line_time_us is None:
            warnings.warn(f"{calibration_source}: no measured line time; using the camera's "
                          f"{line_time_us:.3f} us (run `rig calibrate line-time`)", stacklevel=2)
        truth = _truth_by_time(session)
        total = counts[messages.IMAGE_TOPIC]
        wanted = range(total)[frames]
        selected = itertools.islice(session.frames(), wanted.start, wanted.stop, wanted.step)
        results, skipped = [], []
        span = (np.inf, -np.inf)
        writer = CorrectionOutputs(out_dir, outputs, fps=video_fps, provenance={
            "session": str(session_path), "calibration": calibration_source, "model": unroller.source,
            "clock": clock, "times": dataclasses.asdict(times)})
        try:
            for done, (frame, events, t0) in enumerate(frame_events(selected, event_session.packets(), calibration,
                                                                    line_time_us=line_time_us)):
                index = wanted[done]
                end = t0 + (frame.height - 1) * line_time_us + frame.exposure_ns / 1000.0
                targets = times.in_window(t0, end)
                if progress:
                    progress(done + 1, len(wanted))
                span = (min(span[0], t0), max(span[1], end))
                if not targets:
                    continue
                if not len(events[(events["t"] >= t0) & (events["t"] <= end)]):
                    skipped.append(index)
                    warnings.warn(f"{session_path}: frame {index} has no events in its readout window; skipped "
                                  "(event stream ended, or the clock calibration is wrong)", stacklevel=2)
                    continue
                rs = rs_image_u8(frame)
                flipped = frame.readout is ReadoutDirection.BOTTOM_TO_TOP
                if flipped:  # the model reads top to bottom: turn the frame and its events over
                    rs = rs[::-1].copy()
                    events = events.copy()
                    events["y"] = frame.height - 1 - events["y"]
                gs = unroller.correct(rs, events, t0_us=t0, line_time_us=line_time_us,
                                      exposure_us=frame.exposure_ns / 1000.0, target_times_us=targets, tile=tile)
                if flipped:
                    rs, gs = rs[::-1], [g[::-1] for g in gs]
                record = {"frame": index, "targets_us": [round(t, 3) for t in targets]}
                scores = []
                for t, g in zip(targets, gs, strict=True):
                    reference = _nearest_truth(truth, t * 1000.0, 0.01 * (end - t0) * 1000.0)
                    if reference is not None:
                        ref = np.clip(reference, 0, 1).astype(np.float64)
                        rs_l, gs_l = _luma(rs), _luma(g)
                        scores.append((psnr(rs_l, ref), psnr(gs_l, ref),
                                       structural_similarity(rs_l, ref, data_range=1.0),
                                       structural_similarity(gs_l, ref, data_range=1.0)))
                if scores:
                    m = np.mean(scores, axis=0)
                    record.update(psnr_rs=round(m[0], 3), psnr_corrected=round(m[1], 3), ssim_rs=round(m[2], 4),
                                  ssim_corrected=round(m[3], 4))
                results.append(record)
                writer.add(index, frame, rs, events, t0, targets, gs)
        finally:
            written = writer.close()
    if not results and not skipped:
        raise SessionError(f"{session_path}: no target time lies inside a selected frame's readout window (the "
                           f"frames span {span[0]:.0f} to {span[1]:.0f} us on the RS clock)")
    if not results:
        raise SessionError(f"{session_path}: no frame could be corrected (no events in any selected frame's "
                           "window: is this the calibration for this session?)")
    seconds = time.perf_counter() - started
    gs_frames = sum(len(r["targets_us"]) for r in results)
    report = {"session": str(session_path), "calibration": calibration_source, "model": unroller.source,
              "device": device, "frames": len(results), "skipped_frames": skipped, "gs_frames": gs_frames,
              "seconds": round(seconds, 2), "gs_frames_per_s": round(gs_frames / seconds, 3),
              "line_time_us": line_time_us, "clock": clock, "outputs": {k: str(v) for k, v in written.items()},
              "per_frame": results}
    scored = [r for r in results if "psnr_rs" in r]
    if scored:
        for key in ("psnr_rs", "psnr_corrected", "ssim_rs", "ssim_corrected"):
            report[key] = round(float(np.mean([r[key] for r in scored])), 4)
    out_dir.mkdir(parents=True, exist_ok=True)
    report["report"] = str(out_dir / "report.json")
    (out_dir / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    return report
