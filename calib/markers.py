"""Sync-box markers: one pulse into both cameras' trigger inputs, each camera stamping it on its own clock.

The box (`drivers.syncbox`) pulses at the start and the end of a recording. The event camera
records the edge as a trigger event (event clock, 1 us); a LUCID with `sync_line` records it too
(RS clock, its line-edge event); the host notes when it sent the command (its clock, ~1-2 ms of
USB latency and jitter). The host time is only used to find the marker's trigger edge among the
event stream's triggers (markers are seconds apart, the host clock is good to milliseconds).

With both camera stamps a marker is an exact (event clock, RS clock) pair, like a trigger edge:
two markers seconds apart give offset and drift to the stamps' jitter (`sync_from_markers`), and
in a calibration session they join the light steps' fit. With the event stamp alone, the RS side
of the same moment is known only through the host clock, and the RS camera's frames reach the
host up to a frame's transfer time late (tens of ms over GigE): the marker then bounds where the
edge lies on the RS clock (`rs_bound_us`, about 0.1 s wide), which can only reject an alignment
that falls outside it, never give one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calib.time_sync import SyncMethod, SyncResult

__all__ = ["FRAME_LATENCY_MAX_US", "USB_LATENCY_MAX_US", "Marker", "marker_report", "match_markers", "rs_bound_us",
           "sync_from_markers"]

USB_LATENCY_MAX_US = 4_000.0  # host stamp -> pin edge: HID report on 1 ms full-speed frames, plus scheduling
FRAME_LATENCY_MAX_US = 100_000.0  # readout end -> host receive of an RS frame (a 5 MB GigE frame: ~40 ms + driver)
_MATCH_US = 30_000.0  # a marker's trigger edge lies this close to where the host clock puts it
_NEAR_US = 5e6  # packets and frames this close to a marker give its host-clock mapping (host clocks drift)
_MIN_DRIFT_SPAN_US = 500_000.0  # markers this far apart give the drift


@dataclass
class Marker:
    """One sync-box pulse: host time, its trigger edge on the event clock, the RS camera's stamp (us; NaN: none)."""

    label: str
    host_us: float
    event_us: float = float("nan")
    rs_us: float = float("nan")

    @property
    def stamped(self) -> bool:
        """Both cameras stamped this pulse: an exact clock pair."""
        return bool(np.isfinite(self.event_us) and np.isfinite(self.rs_us))


def match_markers(records: list, triggers: np.ndarray, packet_host_us: np.ndarray,
                  packet_end_us: np.ndarray) -> tuple[list[Marker], np.ndarray]:
    """Each marker's rising trigger edge, found by host time; and the trigger events that are not the box's.

    `records`: the session's (label, host_time_ns, rs_time_ns) markers; `packet_*`: per event packet its
    host receive time and its last event's time (us), which map the event clock onto the host's.
    """
    markers = [Marker(str(r[0]), r[1] / 1e3, rs_us=r[2] / 1e3 if len(r) > 2 and r[2] else float("nan"))
               for r in records]
    if not markers or not len(triggers) or len(packet_host_us) < 3:
        return markers, triggers
    keep = np.ones(len(triggers), bool)
    t = triggers["t"].astype(np.float64)
    rising = np.flatnonzero(triggers["p"] == 1)
    for marker in markers:
        near = np.abs(packet_host_us - marker.host_us) <= _NEAR_US
        near = near if near.sum() >= 3 else np.ones(len(packet_host_us), bool)
        # host = event time + transfer latency (>= 0): the smallest gap is the clocks' difference
        # plus the quickest delivery, a fraction of a ms.
        host_minus_event = float(np.min(np.asarray(packet_host_us)[near] - np.asarray(packet_end_us)[near]))
        predicted = marker.host_us - host_minus_event
        candidates = rising[keep[rising] & (np.abs(t[rising] - predicted) <= _MATCH_US)]
        if not len(candidates):
            continue
        i = int(candidates[np.argmin(np.abs(t[candidates] - predicted))])
        marker.event_us = float(t[i])
        keep[i] = False
        falling = np.flatnonzero((triggers["p"] == 0) & keep & (t > t[i]) & (t < t[i] + _MATCH_US))
        keep[falling[:1]] = False  # the pulse's falling edge
    return markers, triggers[keep]


def sync_from_markers(markers: list[Marker]) -> SyncResult | None:
    """Offset (one marker) or offset and drift (two or more, at least half a second apart) from
    markers both cameras stamped; None without any."""
    pairs = [(m.event_us, m.rs_us) for m in markers if m.stamped]
    if not pairs:
        return None
    ev, rs = np.array(pairs).T
    if len(ev) >= 2 and np.ptp(ev) >= _MIN_DRIFT_SPAN_US:
        scale, offset = np.polyfit(ev - ev[0], rs, 1)
        offset = float(offset - scale * ev[0])
    else:
        scale, offset = 1.0, float(np.mean(rs - ev))
    residual = rs - (scale * ev + offset)
    return SyncResult(scale=float(scale), offset_us=offset, method=SyncMethod.MARKERS, pairs=len(ev),
                      residual_rms_us=float(np.sqrt(np.mean(residual**2))), residuals_us=residual.tolist(),
                      residual_times_us=ev.tolist())


def rs_bound_us(marker: Marker, frames: list) -> tuple[float, float] | None:
    """Where a marker's edge lies on the RS clock, from host times alone (None without host-stamped frames).

    Frame k reached the host at host_k = readout_end_k + C + latency_k (C: host minus RS clock,
    latency >= 0), so C <= m = min(host_k - readout_end_k) and C >= m - FRAME_LATENCY_MAX_US; the
    edge came 0 to USB_LATENCY_MAX_US after the host's stamp h: RS time h + usb - C.
    """
    gaps = np.array([(f.host_time_ns - f.readout_end_ns) / 1e3 for f in frames
                     if f.host_time_ns > 0 and abs(f.host_time_ns / 1e3 - marker.host_us) <= _NEAR_US])
    if not len(gaps):
        return None
    m = float(gaps.min())
    return marker.host_us - m, marker.host_us - m + USB_LATENCY_MAX_US + FRAME_LATENCY_MAX_US


def marker_report(sync: SyncResult, markers: list[Marker], frames: list) -> list[dict]:
    """Per marker: how the clock model meets it (residual in us where both cameras stamped it, else
    whether the edge falls in its host-clock bound), for the calibration file and the summary."""
    out = []
    for m in markers:
        entry: dict = {"label": m.label, "host_us": m.host_us,
                       "event_us": m.event_us if np.isfinite(m.event_us) else None,
                       "rs_us": m.rs_us if np.isfinite(m.rs_us) else None}
        if not np.isfinite(m.event_us):
            entry["status"] = "no trigger edge found at its host time"
        elif m.stamped:
            entry["residual_us"] = float(m.rs_us - sync.clock.rs_us(m.event_us))
        else:
            bound = rs_bound_us(m, frames)
            if bound is not None:
                mapped = float(sync.clock.rs_us(m.event_us))
                entry["rs_bound_us"] = list(bound)
                entry["within_bound"] = bool(bound[0] <= mapped <= bound[1])
        out.append(entry)
    return out
