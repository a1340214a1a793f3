"""Clocks and sync wiring of the simulated rig.

Three clocks run off the true time tau (seconds): the RS camera's (ns, with an offset), the event
camera's (us, with an offset and a drift in ppm), and the host's (ns). The RS camera's
ExposureActive output drives the event camera's Trigger In: a rising edge when the first row
starts exposing and a falling edge when it stops (or when the last row stops, for cameras whose
signal spans the whole readout), time-stamped on the event clock with some jitter.

The truth is given in the project's one clock model, `drivers.clock.EventToRSClock`
(`ClockModel.event_to_rs`), the class a time sync's result and the calibration file use too.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drivers.clock import EventToRSClock

__all__ = ["ClockModel", "SyncBoxTiming", "SyncConfig", "sync_box_pulses", "trigger_edges"]


@dataclass(frozen=True)
class ClockModel:
    """event_us = ev_offset_us + tau * 1e6 * (1 + drift_ppm * 1e-6); rs_ns = rs_offset_ns + tau * 1e9.

    The default event offset puts the EVT 3.0 24-bit time wrap (16.777 s) inside the first second.
    """

    rs_offset_ns: int = 1_000_000_000
    ev_offset_us: int = 16_500_000
    drift_ppm: float = 20.0
    host_offset_ns: int = 1_700_000_000_000_000_000
    host_latency_ns: int = 3_000_000

    @property
    def ev_per_rs(self) -> float:
        """a in event_us = a * rs_ns + b."""
        return (1.0 + self.drift_ppm * 1e-6) * 1e-3

    @property
    def ev_at_rs_zero(self) -> float:
        """b in event_us = a * rs_ns + b."""
        return self.ev_offset_us - self.ev_per_rs * self.rs_offset_ns

    @property
    def event_to_rs(self) -> EventToRSClock:
        """The truth in the shared clock model: t_rs_us = scale * t_event_us + offset_us."""
        scale = 1.0 / (self.ev_per_rs * 1000)
        return EventToRSClock(scale=scale, offset_us=-self.ev_at_rs_zero * scale)

    def rs_ns(self, tau: np.ndarray | float) -> np.ndarray | int:
        value = self.rs_offset_ns + np.rint(np.asarray(tau, np.float64) * 1e9).astype(np.int64)
        return int(value) if np.ndim(value) == 0 else value

    def ev_us(self, tau: np.ndarray | float) -> np.ndarray:
        """Event-clock time in us (float; sensors then round down to whole us)."""
        return self.ev_offset_us + np.asarray(tau, np.float64) * 1e6 * (1.0 + self.drift_ppm * 1e-6)

    def tau_from_ev(self, ev_us: np.ndarray | float) -> np.ndarray:
        return (np.asarray(ev_us, np.float64) - self.ev_offset_us) / (1e6 * (1.0 + self.drift_ppm * 1e-6))

    def tau_from_rs(self, rs_ns: np.ndarray | float) -> np.ndarray:
        return (np.asarray(rs_ns, np.float64) - self.rs_offset_ns) * 1e-9

    def host_ns(self, tau: float) -> int:
        return int(self.host_offset_ns + round(tau * 1e9) + self.host_latency_ns)


@dataclass(frozen=True)
class SyncConfig:
    """Trigger wiring and its faults.

    Attributes:
        enabled: ExposureActive wired to the event camera's Trigger In.
        channel: trigger channel id in the event stream (IMX636/EVK4 main input is 0).
        exposure_active: "first_row" (signal spans the first row's exposure) or "all_rows".
        jitter_us: standard deviation of edge timing noise.
        drop_trigger_prob: chance that a frame's pair of edges is missing.
        drop_frame_prob: chance that a frame is lost on its way to the host (it was still exposed).
        sync_box: a USB sync box pulsing the trigger inputs at the start and the end of the session
            (`SyncBoxTiming`): "both" (the event camera's Trigger In and the RS camera's line input,
            each stamping the edge on its own clock), "events" (only the event camera stamps it; the
            host time of the command is all the RS side has) or "off".
    """

    enabled: bool = True
    channel: int = 0
    exposure_active: str = "first_row"
    jitter_us: float = 1.0
    drop_trigger_prob: float = 0.0
    drop_frame_prob: float = 0.0
    sync_box: str = "off"

    def __post_init__(self) -> None:
        if self.exposure_active not in ("first_row", "all_rows"):
            raise ValueError(f"SyncConfig: exposure_active must be first_row or all_rows, not {self.exposure_active!r}")
        if self.sync_box not in ("off", "both", "events"):
            raise ValueError(f"SyncConfig: sync_box must be off, both or events, not {self.sync_box!r}")


@dataclass(frozen=True)
class SyncBoxTiming:
    """How the simulated sync box (an MCP2221A on USB full speed) pulses, measured from the session's ends.

    The host stamps a pulse just before its HID report goes out; the pin moves when the chip gets
    it, on the next 1 ms USB frame or later: `usb_latency_us` (uniform), which only the markers'
    host times suffer. Each camera stamps the edge itself, to `stamp_jitter_us`.
    """

    start_s: float = 0.2  # after the session's start
    stop_s: float = 0.2  # before its end
    width_s: float = 0.005
    usb_latency_us: tuple[float, float] = (300.0, 2500.0)
    stamp_jitter_us: float = 1.0


def trigger_edges(start_tau: np.ndarray, end_tau: np.ndarray, clock: ClockModel, sync: SyncConfig,
                  rng: np.random.Generator) -> np.ndarray:
    """(N, 2) int64 event-clock us of (rising, falling) edges per frame; -1 where the pair was dropped."""
    n = len(start_tau)
    rise = clock.ev_us(start_tau) + rng.normal(0, sync.jitter_us, n)
    fall = clock.ev_us(end_tau) + rng.normal(0, sync.jitter_us, n)
    edges = np.stack([np.floor(rise), np.floor(fall)], axis=1).astype(np.int64)
    dropped = rng.random(n) < sync.drop_trigger_prob
    edges[dropped] = -1
    return edges


def sync_box_pulses(duration_s: float, clock: ClockModel, sync: SyncConfig, rng: np.random.Generator,
                    timing: SyncBoxTiming = SyncBoxTiming()) -> list[dict]:
    """The sync box's start and stop pulses as the session stores them (label, host_time_ns, rs_time_ns:
    0 unless the RS camera stamps them) and as the event camera sees them (rise_us, fall_us, event clock)."""
    if sync.sync_box == "off":
        return []
    out = []
    pulses = [("start", timing.start_s)] + ([("stop", duration_s - timing.stop_s)]
                                            if duration_s - timing.stop_s > timing.start_s + timing.width_s else [])
    for label, tau_command in pulses:
        tau = tau_command + rng.uniform(*timing.usb_latency_us) * 1e-6  # when the pin moves
        rs_ns = clock.rs_ns(tau) + round(rng.normal(0, timing.stamp_jitter_us) * 1000)
        rise, fall = clock.ev_us(np.array([tau, tau + timing.width_s])) + rng.normal(0, timing.stamp_jitter_us, 2)
        out.append({"label": label, "host_time_ns": clock.host_ns(tau_command) - clock.host_latency_ns,
                    "rs_time_ns": int(rs_ns) if sync.sync_box == "both" else 0,
                    "rise_us": int(np.floor(rise)), "fall_us": int(np.floor(fall))})
    return out
