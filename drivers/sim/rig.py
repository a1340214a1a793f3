"""The simulated hybrid rig: one scene seen by an RS camera and, through a beam splitter, an event camera.

`SimRig` holds the configuration and the ground truth; `SimFrameSource` and `SimEventSource` are
backends of the replayable interface (`drivers.interface`), so recording, calibration and
correction run on them exactly as on live cameras. Same seed and configuration, same bytes.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from drivers.events import EVENT_DTYPE, TRIGGER_DTYPE
from drivers.interface import Backend, DeviceInfo, EventEncoding, EventPacket, ReadoutDirection, RSFrame
from drivers.sim.clock import ClockModel, SyncConfig, sync_box_pulses, trigger_edges
from drivers.sim.event_camera import EventCameraConfig, EventSimulator, beam_splitter_homography
from drivers.sim.rs_camera import RSCameraConfig, render_rs_image, to_sensor_counts
from drivers.sim.scene import Scene
from drivers.sim.scenes import make_scene
from drivers.stream_encoder import StreamEncoder

__all__ = ["SceneConfig", "SimConfig", "SimEventSource", "SimFrameSource", "SimRig", "open_sim_source"]

_FIRST_FRAME_S = 0.005  # true time of the first frame's exposure start


@dataclass(frozen=True)
class SceneConfig:
    """Which scene to render (see `drivers.sim.scenes`)."""

    name: str = "pan"
    texture: str = "dead_leaves"
    speed: float = 400.0
    color: bool = False
    blink_hz: float = 4.0
    led_hz: float = 200.0
    # How long the monitor showing the board takes to refresh top to bottom (0: all at once). A 60 Hz
    # LCD takes most of its 16.7 ms frame, so a blink reaches the board's rows at different times.
    monitor_scan_s: float = 0.0
    # A calibration session whose board poses all stay out of this quarter of the RS field ("top-left", ...):
    # what a user who forgot part of the view records (for the calibration quality report). "" covers it all.
    board_avoids: str = ""
    # How long the board is held still in each of its six poses (charuco, calibration: 0.5 to 2 s by hand).
    pose_s: float = 1.0
    # When the moving objects (objects, crossing) are at their drawn places, in s. 0 puts them there at the
    # session's start; a training sample of a late frame sets its frame's time, or fast objects have left the view.
    meet_s: float = 0.0
    # The texture the moving objects (objects, crossing) are cut from; "" cuts them from the background's own.
    # Another photograph gives them edges and colours the background does not have, as real objects do.
    sprite_texture: str = ""

    def __post_init__(self) -> None:
        from drivers.sim.scenes import MONITOR_SCENES, OBJECT_SCENES, SCENES
        from drivers.sim.textures import TEXTURES, is_texture

        if self.name not in SCENES:
            raise ValueError(f"unknown scene {self.name!r}; known: {', '.join(SCENES)}")
        if not is_texture(self.texture):
            raise ValueError(f"unknown texture {self.texture!r}; known: {', '.join(TEXTURES)}")
        if self.sprite_texture and not is_texture(self.sprite_texture):
            raise ValueError(f"unknown sprite_texture {self.sprite_texture!r}; known: {', '.join(TEXTURES)}")
        if self.sprite_texture and self.name not in OBJECT_SCENES:
            raise ValueError(f"sprite_texture is for the scenes with moving objects ({', '.join(OBJECT_SCENES)}), "
                             f"not {self.name!r}")
        from drivers.sim.scenes import QUARTERS

        if self.board_avoids and (self.name != "calibration" or self.board_avoids not in QUARTERS):
            raise ValueError(f"board_avoids is one of {', '.join(QUARTERS)} for the calibration scene, not "
                             f"{self.board_avoids!r} for {self.name!r}")
        if self.pose_s != 1.0 and self.name not in MONITOR_SCENES:
            raise ValueError(f"pose_s is for the scenes with a monitor ({', '.join(MONITOR_SCENES)}), "
                             f"not {self.name!r}")
        if self.monitor_scan_s and self.name not in MONITOR_SCENES:
            raise ValueError(f"monitor_scan_s is for the scenes with a monitor ({', '.join(MONITOR_SCENES)}), "
                             f"not {self.name!r}")


@dataclass(frozen=True)
class SimConfig:
    """Everything that defines a simulated rig; JSON round-trips through `to_dict` / `from_dict`."""

    scene: SceneConfig = field(default_factory=SceneConfig)
    rs: RSCameraConfig = field(default_factory=RSCameraConfig)
    events: EventCameraConfig = field(default_factory=EventCameraConfig)
    clock: ClockModel = field(default_factory=ClockModel)
    sync: SyncConfig = field(default_factory=SyncConfig)
    seed: int = 0

    def to_dict(self) -> dict:
        return json.loads(json.dumps(dataclasses.asdict(self), default=str))

    @classmethod
    def from_dict(cls, data: dict) -> SimConfig:
        parts = {"scene": SceneConfig, "rs": RSCameraConfig, "events": EventCameraConfig, "clock": ClockModel,
                 "sync": SyncConfig}
        kwargs = {}
        for key, value in data.items():
            if key in parts:
                if not isinstance(value, dict):
                    raise ValueError(f"[{key}] must be a table of settings")
                sub = {name: _checked(key, name, v, parts[key]) for name, v in value.items()}
                if key == "rs" and "readout" in sub:
                    sub["readout"] = ReadoutDirection(sub["readout"])
                if key == "events" and "offset_px" in sub:
                    sub["offset_px"] = tuple(sub["offset_px"])
                kwargs[key] = parts[key](**sub)
            elif key == "seed":
                if not isinstance(value, int) or isinstance(value, bool) or not 0 <= value < 2**63:
                    raise ValueError("seed must be a non-negative integer")
                kwargs[key] = value
            else:
                raise ValueError(f"SimConfig: unknown key {key!r}")
        return cls(**kwargs)


_POSITIVE = {"width", "height", "fps", "line_time_ns", "exposure_ns", "scale", "packet_us", "dt_min_us", "dt_max_us",
             "max_step", "speed", "blink_hz", "led_hz", "c_pos", "c_neg", "pose_s"}
_NON_NEGATIVE = {"full_well_e", "read_noise_dn", "blur_samples", "c_sigma", "refractory_us", "background_hz",
                 "jitter_us", "host_latency_ns", "monitor_scan_s", "meet_s"}
_PROBABILITY = {"drop_trigger_prob", "drop_frame_prob"}
_MAX_PIXELS = 16384


def _checked(table: str, name: str, value, cls):
    """A config value of the field's type and range, or a ValueError naming [table] name."""
    fields = {f.name: str(f.type) for f in dataclasses.fields(cls)}
    if name not in fields:
        raise ValueError(f"[{table}] has no setting {name!r}; known: {', '.join(sorted(fields))}")
    kind = fields[name]
    where = f"[{table}] {name}"
    if kind == "bool":
        if not isinstance(value, bool):
            raise ValueError(f"{where} must be true or false")
    elif kind == "int":
        if not isinstance(value, int) or isinstance(value, bool):
            raise ValueError(f"{where} must be an integer")
    elif kind == "float":
        if not isinstance(value, int | float) or isinstance(value, bool) or not math.isfinite(value):
            raise ValueError(f"{where} must be a number")
    elif kind.startswith("tuple"):
        if not isinstance(value, list | tuple) or not all(isinstance(v, int | float) and not isinstance(v, bool)
                                                          and math.isfinite(v) for v in value):
            raise ValueError(f"{where} must be a list of numbers")
    elif not isinstance(value, str):
        raise ValueError(f"{where} must be a string")
    if name in _POSITIVE and not value > 0:
        raise ValueError(f"{where} must be positive")
    if name in _NON_NEGATIVE and not value >= 0:
        raise ValueError(f"{where} must not be negative")
    if name in _PROBABILITY and not 0 <= value <= 1:
        raise ValueError(f"{where} must be a probability in [0, 1]")
    if kind.startswith("tuple") and len(value) != 2:
        raise ValueError(f"{where} must be two numbers")
    if name in ("width", "height") and value > _MAX_PIXELS:
        raise ValueError(f"{where} must be at most {_MAX_PIXELS} pixels")
    if kind == "int" and not abs(value) < 2**63:
        raise ValueError(f"{where} is out of range")
    return value


def frame_start_s(rs: RSCameraConfig, k: np.ndarray | int) -> np.ndarray:
    """True time (s) when frame k of a simulated RS camera with config `rs` starts exposing its first row."""
    return _FIRST_FRAME_S + np.asarray(k, np.float64) * rs.frame_period_ns * 1e-9


class SimRig:
    """The simulated rig and its ground truth."""

    def __init__(self, config: SimConfig | None = None, *, scene: Scene | None = None) -> None:
        self.config = config or SimConfig()
        rs = self.config.rs
        sc = self.config.scene
        self.scene = scene or make_scene(sc.name, (rs.width, rs.height), seed=self.config.seed, speed=sc.speed,
                                         texture=sc.texture, color=sc.color, blink_hz=sc.blink_hz, led_hz=sc.led_hz,
                                         monitor_scan_s=sc.monitor_scan_s, board_avoids=sc.board_avoids,
                                         pose_s=sc.pose_s, meet_s=sc.meet_s,
                                         sprite_texture=sc.sprite_texture)
        self.event_from_rs = beam_splitter_homography(self.config.events, (rs.width, rs.height))
        self.rs_from_event = np.linalg.inv(self.event_from_rs)

    # --- timing -------------------------------------------------------------------------------
    def frame_start_tau(self, k: np.ndarray | int) -> np.ndarray:
        """True time when frame k's first row starts exposing."""
        return frame_start_s(self.config.rs, k)

    def frame_count(self, duration_s: float) -> int:
        return int(np.floor((duration_s - _FIRST_FRAME_S) * self.config.rs.fps)) + 1

    def frame_dropped(self, k: int) -> bool:
        return bool(np.random.default_rng([self.config.seed, 3, k]).random() < self.config.sync.drop_frame_prob)

    def trigger_edges(self, n_frames: int) -> np.ndarray:
        """(n, 2) event-clock us of each frame's (rising, falling) edges; -1 rows were dropped."""
        rs, sync = self.config.rs, self.config.sync
        start = self.frame_start_tau(np.arange(n_frames))
        span_ns = rs.exposure_ns + (rs.height - 1) * rs.line_time_ns * (sync.exposure_active == "all_rows")
        return trigger_edges(start, start + span_ns * 1e-9, self.config.clock, sync,
                             np.random.default_rng([self.config.seed, 2]))

    def sync_box_markers(self, duration_s: float) -> list[dict]:
        """The sync box's pulses (`drivers.sim.clock.sync_box_pulses`; [] without a box)."""
        return sync_box_pulses(duration_s, self.config.clock, self.config.sync,
                               np.random.default_rng([self.config.seed, 6]))

    # --- truth --------------------------------------------------------------------------------
    def gs_image(self, rs_time_ns: int) -> np.ndarray:
        """Sharp global-shutter truth (float32 linear intensity) at a time on the RS clock, in RS pixels."""
        return self.scene.render(float(self.config.clock.tau_from_rs(rs_time_ns)))

    def truth(self) -> dict:
        """Ground truth for calibration checks, JSON-ready."""
        clock, rs = self.config.clock, self.config.rs
        return {
            "event_from_rs": self.event_from_rs.tolist(),
            "clock": {"ev_per_rs_ns": clock.ev_per_rs, "ev_us_at_rs_zero": clock.ev_at_rs_zero,
                      "drift_ppm": clock.drift_ppm},
            "line_time_ns": rs.line_time_ns,
            "exposure_ns": rs.exposure_ns,
            "readout": rs.readout.value,
            "exposure_active": self.config.sync.exposure_active,
            "scene": self.scene.name,
            "scene_params": self.scene.params,
        }

    # --- sensors ------------------------------------------------------------------------------
    def render_frame(self, k: int) -> RSFrame:
        rs, clock = self.config.rs, self.config.clock
        tau0 = float(self.frame_start_tau(k))
        image = to_sensor_counts(render_rs_image(self.scene, rs, tau0), rs,
                                 np.random.default_rng([self.config.seed, 1, k]))
        readout_end = tau0 + ((rs.height - 1) * rs.line_time_ns + rs.exposure_ns) * 1e-9
        return RSFrame(image=image, pixel_format=rs.pixel_format, bit_depth=rs.bit_depth, frame_id=k,
                       exposure_start_ns=clock.rs_ns(tau0), exposure_ns=rs.exposure_ns,
                       line_time_ns=rs.line_time_ns, readout=rs.readout, host_time_ns=clock.host_ns(readout_end))

    def frames(self, duration_s: float) -> Iterator[RSFrame]:
        for k in range(self.frame_count(duration_s)):
            if not self.frame_dropped(k):
                yield self.render_frame(k)

    def event_packets(self, duration_s: float) -> Iterator[EventPacket]:
        """Raw EVT 3.0 packets covering [0, duration_s] of true time, `packet_us` of event clock each."""
        ev, clock = self.config.events, self.config.clock
        sim = EventSimulator(self.scene, ev, self.rs_from_event, seed=[self.config.seed, 4])
        encoder = StreamEncoder("EVT3", width=ev.width, height=ev.height)
        edges = self.trigger_edges(self.frame_count(duration_s) + 1) if self.config.sync.enabled else None
        triggers = _trigger_array(edges, self.config.sync.channel, self.sync_box_markers(duration_s))
        start_us = int(np.floor(clock.ev_us(0.0)))
        end_us = int(np.floor(clock.ev_us(duration_s)))
        rng = np.random.default_rng([self.config.seed, 5])
        for seq, t_lo in enumerate(range(start_us, end_us, ev.packet_us)):
            t_hi = min(t_lo + ev.packet_us, end_us)
            xs, ys, ps, taus = sim.advance(float(clock.tau_from_ev(t_hi)))
            cd = np.empty(len(xs), EVENT_DTYPE)
            cd["x"], cd["y"], cd["p"] = xs, ys, ps
            cd["t"] = np.clip(np.floor(clock.ev_us(taus)).astype(np.int64), t_lo, t_hi - 1)
            # Order by time; equal times keep the simulator's row-by-row scan order, as a sensor
            # reads out. Times relative to the packet fit 16 bits, so this is a radix sort.
            cd = cd[np.argsort((cd["t"] - t_lo).astype(np.uint16), kind="stable")]
            tr = triggers[(triggers["t"] >= t_lo) & (triggers["t"] < t_hi)]
            data = encoder.encode(cd, tr)
            host = clock.host_ns(float(clock.tau_from_ev(t_hi))) + int(rng.integers(0, 500_000))
            yield EventPacket(data=data, seq=seq, width=ev.width, height=ev.height, host_time_ns=host,
                              encoding=EventEncoding.EVT3)


def _trigger_array(edges: np.ndarray | None, channel: int, pulses: list[dict] = ()) -> np.ndarray:
    """Trigger In events: ExposureActive edges (where wired) and the sync box's pulses, in time order."""
    boxed = np.array([[p["rise_us"], p["fall_us"]] for p in pulses], np.int64).reshape(-1, 2)
    edges = boxed if edges is None else np.concatenate([edges, boxed])
    kept = edges[edges[:, 0] >= 0]
    out = np.zeros(2 * len(kept), TRIGGER_DTYPE)
    out["t"] = kept.reshape(-1)
    out["p"] = np.tile([1, 0], len(kept))
    out["id"] = channel
    return out[np.argsort(out["t"], kind="stable")]


class SimFrameSource(Backend):
    """The simulated LUCID RS camera as a `FrameSource`."""

    def __init__(self, rig: SimRig, duration_s: float) -> None:
        self.rig = rig
        self.duration_s = duration_s
        rs = rig.config.rs
        self.info = DeviceInfo(model="SimRS", serial=f"sim-rs-{rig.config.seed}", width=rs.width, height=rs.height,
                               backend="sim", extra={"line_time_ns": str(rs.line_time_ns)})

    def frames(self) -> Iterator[RSFrame]:
        self._start_pass("frames")
        return self.rig.frames(self.duration_s)


class SimEventSource(Backend):
    """The simulated Prophesee event camera as an `EventSource`."""

    def __init__(self, rig: SimRig, duration_s: float) -> None:
        self.rig = rig
        self.duration_s = duration_s
        ev = rig.config.events
        self.info = DeviceInfo(model="SimEVK4", serial=f"sim-ev-{rig.config.seed}", width=ev.width, height=ev.height,
                               backend="sim", encoding=EventEncoding.EVT3)

    def packets(self) -> Iterator[EventPacket]:
        self._start_pass("packets")
        return self.rig.event_packets(self.duration_s)


def open_sim_source(arg: str | None, role: str, options: None, context) -> SimFrameSource | SimEventSource:
    """The registry's `sim` backend (`drivers.backends`): both roles of one run share one `SimRig`."""
    from drivers.backends import BackendError

    if context.duration_s is None:
        raise BackendError("the simulated rig needs a duration (seconds to simulate)")
    rig = context.shared.get("sim_rig")
    if rig is None:
        rig = context.shared["sim_rig"] = SimRig(context.sim_config or SimConfig())
    return (SimFrameSource if role == "rs" else SimEventSource)(rig, context.duration_s)
