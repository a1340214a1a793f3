"""Calibrate a rig from a recorded session: time sync, line time, homography, and the file they go in.

Each step reads what it needs from the session, returns its result with residuals, and can save a
plot a person judges at a glance. `update_calibration` merges results into the calibration file,
keeping what is already there for the other parts.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from calib.calibration import Calibration, load, save
from calib.errors import CalibrationError
from calib.homography import BoardSpec, HomographyResult, blink_views, detect_board, fit_homography
from calib.line_time import LineTimeResult, band_edges_rs_us, led_edges, line_time_from_led
from calib.time_sync import (
    SyncResult,
    refine_sync_per_pixel,
    sync_from_bands,
    sync_from_content,
    sync_from_host_clock,
    sync_from_triggers,
)
from drivers.interface import RSFrame, decode_packets

__all__ = ["SessionData", "calibrate_homography", "calibrate_line_time", "calibrate_sync", "fold_row0_offset",
           "load_session_data", "split_bursts", "update_calibration"]

_FAST_BURSTS_S = 0.05  # bursts closer than this are an LED; a blinking monitor is slower


@dataclass
class SessionData:
    path: Path
    frames: list[RSFrame]
    cd: np.ndarray
    triggers: np.ndarray
    event_size: tuple[int, int]
    # Per event packet with events: host receive time and its last event's time (event clock), in us.
    packet_host_us: np.ndarray = field(default_factory=lambda: np.zeros(0))
    packet_end_us: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def rs_size(self) -> tuple[int, int]:
        return (self.frames[0].width, self.frames[0].height)


def load_session_data(path: str | os.PathLike) -> SessionData:
    """All frames and all decoded events of a (calibration-length) session."""
    from drivers.session.reader import SessionReader

    with SessionReader(path) as session:
        frames = list(session.frames())
        decoded = list(decode_packets(session.packets()))
    if not frames:
        raise CalibrationError(f"{path}: the session has no RS frames")
    if not decoded:
        raise CalibrationError(f"{path}: the session has no events")
    cd = np.concatenate([d.cd for d in decoded])
    triggers = np.concatenate([d.triggers for d in decoded])
    size = (decoded[0].packet.width, decoded[0].packet.height)
    timed = [d for d in decoded if len(d.cd) and d.packet.host_time_ns > 0]
    return SessionData(Path(path), frames, cd[np.argsort(cd["t"], kind="stable")], triggers, size,
                       packet_host_us=np.array([d.packet.host_time_ns / 1e3 for d in timed]),
                       packet_end_us=np.array([float(d.cd["t"].max()) for d in timed]))


def split_bursts(cd: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Event bursts (whole-view blinks) split into fast ones (an LED) and slow ones (the monitor)."""
    times, polarity = led_edges(cd, bin_us=200, min_fraction=0.2)
    gaps = np.full(len(times), np.inf)
    for pol in (0, 1):
        idx = np.flatnonzero(polarity == pol)
        if len(idx) > 1:
            d = np.diff(times[idx])
            gaps[idx] = np.minimum(np.r_[np.inf, d], np.r_[d, np.inf])
    fast = gaps < _FAST_BURSTS_S * 1e6
    return {"led": (times[fast], polarity[fast]), "board": (times[~fast], polarity[~fast])}


def calibrate_sync(data: SessionData, *, channel: int | None = None,
                   homography_event_to_rs: np.ndarray | None = None) -> SyncResult:
    """From trigger edges when there are any, else from content.

    Without triggers: the host clock both streams arrived on (a few ms), frame change against event
    activity per row band around it, then the light steps of a calibration session (LED bands
    against event bursts, about a line time) or, with a homography from this rig's calibration, a
    pixel-by-pixel refinement (`refine_sync_per_pixel`, a few ms at worst).
    """
    starts = np.array([f.exposure_start_ns for f in data.frames])
    ids = np.array([f.frame_id for f in data.frames])
    if len(data.triggers) >= 6:
        return sync_from_triggers(starts, ids, data.triggers, channel=channel)
    host = sync_from_host_clock(data.frames, data.packet_host_us, data.packet_end_us)
    # The host clock both streams were received on gives the offset to a few milliseconds (USB and
    # driver latency): the content searches go around it, not across seconds of periodic blinking.
    coarse = sync_from_content(data.frames, data.cd["t"], data.cd["y"], event_height=data.event_size[1],
                               **({"center_us": host.offset_us, "search_us": 100_000.0} if host else {}))
    # A calibration session's blinking board and LED leave row bands in the frames and bursts in the
    # events: the most precise sync without a trigger wire (about a line time).
    # An LED's bands repeat every LED period, so the search stays within half a period of the host-clock
    # estimate (which needs the two cameras' latencies to differ by less: 2.5 ms at 200 Hz).
    band_times, band_polarity = band_edges_rs_us(data.frames)
    led_times, led_polarity = split_bursts(data.cd)["led"]
    if host is not None and len(band_times) >= 6 and len(led_times) >= 6:
        rising = np.sort(led_times[led_polarity == 1])
        period = float(np.median(np.diff(rising))) if len(rising) > 1 else 0.0
        try:
            # Never wider than the host clock's own error: a scene's chance flashes must not pull it further.
            bands = sync_from_bands(band_times, band_polarity, led_times, led_polarity, host,
                                    search_us=min(0.45 * period, 5000.0))
        except CalibrationError:
            bands = None
        if bands is not None and bands.pairs >= 6:
            return bands
    if homography_event_to_rs is None or len(data.frames) < 8:
        return coarse
    return refine_sync_per_pixel(data.frames, data.cd, homography_event_to_rs, data.event_size, coarse)


def fold_row0_offset(sync: SyncResult, line: LineTimeResult) -> tuple[SyncResult, LineTimeResult]:
    """Without triggers, the LED fit's row-0 offset is the rest of the sync error: move it into the clock.

    With a trigger wire the sync marks true exposure starts and the row-0 offset is the camera's own
    error; without one the two cannot be told apart, and what correction needs is events aligned with
    the frames as reported, so the whole offset goes into the clock model.
    """
    if sync.method == "triggers":
        return sync, line
    # The fit says the events land phi later than the bands they made (tau = start + E/2 + phi + L * row):
    # map them phi earlier, and the fitted points with them.
    phi = line.row0_offset_us
    return (dataclasses.replace(sync, offset_us=sync.offset_us - phi, method=f"{sync.method}+led"),
            dataclasses.replace(line, row0_offset_us=0.0, times_us=[t - phi for t in line.times_us]))


def calibrate_line_time(data: SessionData, sync: SyncResult) -> LineTimeResult:
    times, polarity = split_bursts(data.cd)["led"]
    if len(times) < 4:
        raise CalibrationError(f"{data.path}: no blinking LED found in the events (needs a few hundred Hz)")
    frames = data.frames
    lo, hi = times.min(), times.max()
    mapped = sync.scale * np.array([lo, hi]) + sync.offset_us
    frames = [f for f in frames if mapped[0] <= f.exposure_start_ns / 1e3 <= mapped[1]]
    return line_time_from_led(frames, sync.scale * times + sync.offset_us, polarity)


def calibrate_homography(data: SessionData, sync: SyncResult, *, board: BoardSpec | None = None,
                         method: str = "ransac") -> tuple[HomographyResult, list]:
    """Board corners in RS frames and event blink views at the same time, pooled into one homography."""
    spec = board or BoardSpec()
    w, h = data.event_size
    views = blink_views(data.cd, w, h, edges=split_bursts(data.cd)["board"])
    if not views:
        raise CalibrationError(f"{data.path}: no board blinks found in the events")
    starts = np.array([f.exposure_start_ns / 1e3 for f in data.frames])
    period = float(np.median(np.diff(starts))) if len(starts) > 1 else 0.0
    pairs, used = [], []
    for t_on, image in views:
        ids_e, corners_e, _ = detect_board(image, spec)
        if len(ids_e) < 4:
            continue
        t_rs = sync.scale * t_on + sync.offset_us
        # A frame exposed entirely after the board lit up, within the same blink.
        readout = (data.frames[0].height - 1) * data.frames[0].line_time_ns / 1e3 + data.frames[0].exposure_ns / 1e3
        on_us = _board_on_us(views, t_on)
        candidates = np.flatnonzero((starts > t_rs + 0.1 * period) & (starts + readout < t_rs + on_us))
        # Every frame of this blink sees the same still board: average their corners (less noise).
        found: dict[int, list] = {}
        for k in candidates:
            ids_r, corners_r, _ = detect_board(data.frames[k].image, spec, mirrored=False)
            for i, c in zip(ids_r.tolist(), corners_r, strict=True):
                found.setdefault(i, []).append(c)
        ids_r = np.array(sorted(found), np.int32)
        corners_r = np.array([np.mean(found[i], axis=0) for i in ids_r]).reshape(-1, 2)
        common, ie, ir = np.intersect1d(ids_e, ids_r, return_indices=True)
        if len(common) >= 4:
            pairs.append((corners_e[ie], corners_r[ir]))
            used.append((t_on, [int(data.frames[k].frame_id) for k in candidates], len(common)))
    return fit_homography(pairs, method=method), used


def _board_on_us(views: list, t_on: float) -> float:
    """How long the board stays lit after t_on: half the blink period, from the views' spacing."""
    times = np.array([t for t, _ in views])
    gaps = np.diff(times)
    return float(np.median(gaps)) / 2 if len(gaps) else 100_000.0


def update_calibration(out: str | os.PathLike, data: SessionData, *, sync: SyncResult | None = None,
                       line: LineTimeResult | None = None, homography: HomographyResult | None = None) -> Calibration:
    """Merge results into `out` (created if absent; sizes must match an existing file)."""
    out = Path(out)
    if out.exists():
        calibration = load(out)
        if tuple(calibration.rs_size) != data.rs_size or tuple(calibration.event_size) != data.event_size:
            raise CalibrationError(f"{out}: calibration is for RS {calibration.rs_size} / events "
                                   f"{calibration.event_size}, but {data.path} has RS {data.rs_size} / events "
                                   f"{data.event_size}; write to a new file")
    else:
        calibration = Calibration(rs_size=data.rs_size, event_size=data.event_size)
    residuals = dict(calibration.extra.get("residuals", {}))
    if sync is not None:
        calibration.clock_scale, calibration.clock_offset_us = sync.scale, sync.offset_us
        residuals["sync"] = sync.to_dict()
    if line is not None:
        calibration.line_time_us = line.line_time_us
        calibration.extra["row0_offset_us"] = line.row0_offset_us
        residuals["line_time"] = line.to_dict()
    if homography is not None:
        calibration.homography_event_to_rs = homography.homography_event_to_rs
        residuals["homography"] = homography.to_dict()
    calibration.extra["residuals"] = residuals
    calibration.extra["exposure_us"] = data.frames[0].exposure_ns / 1e3
    calibration.extra["source_session"] = str(data.path)
    save(calibration, out)
    return calibration
