"""GenICam cameras: node access, the rig's camera set-up, and the GenTL route through harvesters.

The set-up (`configure_camera`) is shared by the LUCID backend (Arena's node map) and the GenTL
backend (harvesters' node map): the frame rate before the exposure (the exposure's range depends
on the rate), every value read back, ExposureActive routed to a line that can output it, PTP
enabled and awaited. With `strict` (LUCID, whose cameras have every node) anything that cannot be
done is an error; otherwise (any GenTL camera) it is done where the nodes allow and the rest is
listed in `missing`.

`GenTLFrameSource` needs `harvesters` (the `hardware` extra) and a GenTL producer (`.cti`; LUCID
ships one with the Arena SDK) from the spec (`genicam:/path/producer.cti`) or GENICAM_GENTL64_PATH.
"""

from __future__ import annotations

import glob
import os
import threading
import time
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from drivers.errors import DeviceError, first_line
from drivers.interface import Backend, DeviceInfo, ReadoutDirection, RSFrame

__all__ = ["CameraSettings", "GenTLFrameSource", "GenTLOptions", "LineEdgeLog", "NodeMap", "SetupReport",
           "check_settings", "configure_camera", "enable_line_edge_events", "find_gentl_producers", "gentl_devices",
           "line_edge_ns", "open_genicam_source"]

PIXEL_FORMATS = {"Mono8": ("mono8", 8), "Mono12": ("mono16", 12), "Mono16": ("mono16", 16),
                 "BayerRG8": ("bayer_rggb8", 8), "BayerRG12": ("bayer_rggb16", 12),
                 "BayerRG16": ("bayer_rggb16", 16), "RGB8": ("rgb8", 8)}
_PTP_LOCKED = {"Master", "Slave"}
_ACCESS_WRITABLE = {2, 4}  # GenApi EAccessMode WO, RW


class NodeMap:
    """Uniform access to a GenICam node map; subclasses adapt one SDK's node objects.

    `who` names the camera in error messages.
    """

    who = "camera"

    def node(self, name: str):  # noqa: ANN201 - the SDK's node, or None when absent
        raise NotImplementedError

    def writable(self, name: str) -> bool:
        raise NotImplementedError

    def entries(self, name: str) -> list[str]:
        raise NotImplementedError

    def has(self, name: str) -> bool:
        return self.node(name) is not None

    def get(self, name: str):  # noqa: ANN201 - the node's value, or None when absent or unreadable
        node = self.node(name)
        try:
            return None if node is None else node.value
        except Exception:  # noqa: BLE001 - an unreadable node is an answer, not an error
            return None

    def limits(self, name: str) -> tuple[float, float] | None:
        node = self.node(name)
        try:
            return float(node.min), float(node.max)
        except Exception:  # noqa: BLE001 - not a numeric node, or no range published
            return None

    def set(self, name: str, value, *, context: str = "") -> None:
        """Write a node, checking writability, range and enumeration entries first.

        Raises:
            DeviceError: one line naming the node, the value and what the camera allows.
        """
        node = self.node(name)
        if node is None:
            raise DeviceError(f"{self.who}: has no {name} node")
        if not self.writable(name):
            raise DeviceError(f"{self.who}: {name} is read-only (currently {self.get(name)!r}){context}")
        if isinstance(value, str):
            allowed = self.entries(name)
            if allowed and value not in allowed:
                raise DeviceError(f"{self.who}: {name} = {value!r} is not offered; allowed: {', '.join(allowed)}")
        elif not isinstance(value, bool):
            span = self.limits(name)
            if span and not span[0] <= value <= span[1]:
                raise DeviceError(f"{self.who}: {name} = {value:g} is outside {span[0]:g}..{span[1]:g}{context}")
        try:
            node.value = value
        except Exception as error:  # noqa: BLE001 - SDKs raise their own types; name the node instead
            raise DeviceError(f"{self.who}: cannot set {name} = {value!r}: {first_line(error)}") from None


class HarvesterNodeMap(NodeMap):
    """harvesters' node map (genicam's GenApi nodes)."""

    def __init__(self, node_map, who: str = "GenICam camera") -> None:
        self._nm, self.who = node_map, who

    def node(self, name: str):  # noqa: ANN201
        try:
            return self._nm.get_node(name) if self._nm.has_node(name) else None
        except Exception:  # noqa: BLE001
            return None

    def writable(self, name: str) -> bool:
        node = self.node(name)
        try:
            return int(node.node.get_access_mode()) in _ACCESS_WRITABLE
        except Exception:  # noqa: BLE001
            return False

    def entries(self, name: str) -> list[str]:
        try:
            return [str(s) for s in self.node(name).symbolics]
        except Exception:  # noqa: BLE001 - not an enumeration
            return []


@dataclass(frozen=True)
class CameraSettings:
    """What the rig sets on an RS camera; None leaves a setting as the camera has it."""

    pixel_format: str | None = None
    exposure_us: float | None = None
    gain_db: float | None = None
    fps: float | None = None
    exposure_active_line: str | None = None  # None: the first line that can output
    ptp: bool = False
    ptp_timeout_s: float = 10.0


def check_settings(options: CameraSettings, *positive: str) -> None:
    """Ranges a rig.toml can get wrong, as ValueErrors naming the key."""
    for name in ("exposure_us", "fps", *positive):
        value = getattr(options, name)
        if value is not None and not value > 0:
            raise ValueError(f"{name} must be positive")
    if options.ptp_timeout_s < 0:
        raise ValueError("ptp_timeout_s must not be negative")


@dataclass
class SetupReport:
    """What `configure_camera` applied (values read back from the camera) and what it could not do."""

    applied: dict[str, object] = field(default_factory=dict)
    missing: list[str] = field(default_factory=list)


def configure_camera(nodes: NodeMap, settings: CameraSettings, *, strict: bool) -> SetupReport:
    """Apply the rig's settings in the order the camera needs; read each value back.

    Raises:
        DeviceError: a value the camera refuses or cannot take (range, read-only, entry), or with
            `strict` any node the set-up needs that the camera lacks.
    """
    report = SetupReport()

    def lacking(what: str) -> None:
        if strict:
            raise DeviceError(f"{nodes.who}: {what}")
        report.missing.append(what)

    def apply(name: str, value, context: str = "") -> None:
        if not nodes.has(name):
            lacking(f"no {name} node ({name} = {value!r} not set)")
            return
        nodes.set(name, value, context=context)
        report.applied[name] = nodes.get(name)

    if settings.pixel_format is not None:
        apply("PixelFormat", settings.pixel_format)
    # The exposure's range depends on the frame rate, and the rate's on the exposure: set the rate
    # first, unless the current exposure keeps the new rate out of reach.
    rate_first = settings.fps is None or _within(nodes, "AcquisitionFrameRate", settings.fps)
    steps = [_set_rate, _set_exposure] if rate_first else [_set_exposure, _set_rate]
    for step in steps:
        step(nodes, settings, report, apply)
    if settings.gain_db is not None:
        if nodes.has("GainAuto"):
            apply("GainAuto", "Off")
        apply("Gain", float(settings.gain_db))
    line = route_exposure_active(nodes, settings.exposure_active_line, lacking)
    if line:
        report.applied["ExposureActive line"] = line
    if settings.ptp:
        status = enable_ptp(nodes, settings.ptp_timeout_s, lacking)
        if status is not None:
            report.applied["PtpStatus"] = status
    return report


def _within(nodes: NodeMap, name: str, value: float) -> bool:
    span = nodes.limits(name)
    return span is None or span[0] <= value <= span[1]


def _set_rate(nodes: NodeMap, settings: CameraSettings, report: SetupReport, apply) -> None:
    if settings.fps is None:
        return
    if nodes.has("AcquisitionFrameRateEnable"):
        apply("AcquisitionFrameRateEnable", True)
    exposure = nodes.get("ExposureTime")
    apply("AcquisitionFrameRate", float(settings.fps), f" with a {exposure:g} us exposure" if exposure else "")


def _set_exposure(nodes: NodeMap, settings: CameraSettings, report: SetupReport, apply) -> None:
    if settings.exposure_us is None:
        return
    if nodes.has("ExposureAuto"):
        apply("ExposureAuto", "Off")
    rate = nodes.get("AcquisitionFrameRate")
    apply("ExposureTime", float(settings.exposure_us), f" at {rate:g} fps" if rate else "")


def route_exposure_active(nodes: NodeMap, line: str | None, lacking) -> str | None:
    """ExposureActive out on `line` (or the first line that can output); the line used, or None."""
    if not (nodes.has("LineSelector") and nodes.has("LineSource")):
        lacking("no LineSelector / LineSource nodes: ExposureActive cannot be routed to the event camera")
        return None
    lines = nodes.entries("LineSelector") or ([line] if line else [])
    outputs = [name for name in lines if _can_output(nodes, name)]
    if line is None:
        if not outputs:
            lacking(f"no line can output ExposureActive (lines: {', '.join(lines) or 'none'})")
            return None
        line = outputs[0]
    elif line not in outputs:
        raise DeviceError(f"{nodes.who}: {line} cannot output ExposureActive (LineMode read-only or absent); "
                          f"lines that can: {', '.join(outputs) or 'none'} (set exposure_active_line)")
    nodes.set("LineSelector", line)
    if nodes.writable("LineMode"):
        nodes.set("LineMode", "Output")
    sources = nodes.entries("LineSource")
    if sources and "ExposureActive" not in sources:
        raise DeviceError(f"{nodes.who}: {line} cannot source ExposureActive; it offers {', '.join(sources)}")
    nodes.set("LineSource", "ExposureActive")
    return line


def _can_output(nodes: NodeMap, line: str) -> bool:
    try:
        nodes.set("LineSelector", line)
    except DeviceError:
        return False
    if not nodes.has("LineMode"):
        return nodes.writable("LineSource")
    return nodes.writable("LineMode") or nodes.get("LineMode") == "Output"


def enable_ptp(nodes: NodeMap, timeout_s: float, lacking) -> str | None:
    """Enable IEEE 1588 and wait for the lock (Master or Slave); the last PtpStatus, or None without PTP.

    A timeout is a warning, not an error: the recording works, but its first timestamps may jump
    when the clock locks later.
    """
    enable = next((n for n in ("PtpEnable", "GevIEEE1588") if nodes.has(n)), None)
    if enable is None:
        lacking("no PtpEnable node: camera timestamps stay on its free-running clock")
        return None
    nodes.set(enable, True)
    status_node = next((n for n in ("PtpStatus", "GevIEEE1588Status") if nodes.has(n)), None)
    if status_node is None:
        lacking("no PtpStatus node: the PTP lock cannot be awaited")
        return None
    deadline = time.monotonic() + timeout_s
    status = str(nodes.get(status_node))
    while status not in _PTP_LOCKED and time.monotonic() < deadline:
        time.sleep(0.05)
        status = str(nodes.get(status_node))
    if status not in _PTP_LOCKED:
        warnings.warn(f"{nodes.who}: PTP not locked after {timeout_s:g} s ({status_node} {status}): early "
                      "timestamps may jump when it locks; check the PTP grandmaster", stacklevel=2)
    return status


# --- sync-box pulses on an input line: SFNC line-edge events --------------------------------------------
# The sync box pulses the RS camera's input line as well as the event camera's Trigger In. SFNC
# cameras (LUCID's among them) can send an event per rising edge on a line, carrying the edge's
# time on the camera's own clock (the clock of the frames' timestamps): with both cameras
# stamping the same edge, each pulse is an (event clock, RS clock) pair, good to microseconds.
def enable_line_edge_events(nodes: NodeMap, line: str) -> str:
    """Have the camera send an event, with its timestamp, for every rising edge on input `line`.

    Returns the name of the node that holds the last edge's timestamp (`Event<line>RisingEdgeTimestamp`).

    Raises:
        DeviceError: the line is not an input, or the camera offers no such event (naming what it offers).
    """
    entry = f"{line}RisingEdge"
    for name in ("EventSelector", "EventNotification"):
        if not nodes.has(name):
            raise DeviceError(f"{nodes.who}: has no {name} node: it cannot time-stamp the sync box's pulses "
                              f"on {line} (leave sync_line unset)")
    offered = nodes.entries("EventSelector")
    if offered and entry not in offered:
        raise DeviceError(f"{nodes.who}: no {entry} event (EventSelector offers {', '.join(offered)}): it cannot "
                          f"time-stamp the sync box's pulses on {line}; wire the box to a line that has one")
    if nodes.has("LineSelector"):
        nodes.set("LineSelector", line)
        if nodes.get("LineMode") not in (None, "Input"):
            if not nodes.writable("LineMode"):
                raise DeviceError(f"{nodes.who}: {line} is an output (LineMode {nodes.get('LineMode')}): the "
                                  "sync box needs an input line")
            nodes.set("LineMode", "Input")
    nodes.set("EventSelector", entry)
    nodes.set("EventNotification", "On")
    stamp = f"Event{entry}Timestamp"
    if not nodes.has(stamp):
        raise DeviceError(f"{nodes.who}: has no {stamp} node: the {entry} event carries no time")
    return stamp


def line_edge_ns(nodes: NodeMap, stamp_node: str) -> int | None:
    """The last line edge's time in ns (timestamp ticks at TimestampTickFrequency; LUCID counts ns)."""
    ticks = nodes.get(stamp_node)
    if ticks is None:
        return None
    frequency = nodes.get("TimestampTickFrequency") or nodes.get("GevTimestampTickFrequency") or 1_000_000_000
    return int(ticks) if int(frequency) == 1_000_000_000 else round(int(ticks) * 1e9 / float(frequency))


class LineEdgeLog:
    """RS-clock times (ns) of the sync-box edges a camera reported, in arrival order; shared across threads
    (the frame loop adds them, the recorder's marker reads them)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._stamps: list[int] = []

    def add(self, ns: int) -> None:
        with self._lock:
            self._stamps.append(int(ns))

    def count(self) -> int:
        with self._lock:
            return len(self._stamps)

    def since(self, n: int) -> list[int]:
        with self._lock:
            return list(self._stamps[n:])


def line_time_from_nodes(nodes: NodeMap, rows: int) -> tuple[float | None, str]:
    """The sensor's line time in us from its node map, and which node gave it."""
    for name in ("SensorLineTime", "LineTime", "RowTime"):
        value = nodes.get(name)
        if value:
            return float(value), f"node {name}"
    readout = nodes.get("SensorReadoutTime")
    if readout and rows > 1:
        return float(readout) / rows, "node SensorReadoutTime / rows"
    return None, "none"


def line_time_and_source(nodes: NodeMap, rows: int, config_us: float | None) -> tuple[float | None, str]:
    node_us, source = line_time_from_nodes(nodes, rows)
    if node_us is not None:
        return node_us, source
    return config_us, "rig config or calibration" if config_us else "unknown: run rig calibrate line-time"


def rs_frame(image: np.ndarray, fmt: str, frame_id: int, timestamp_ns: int, exposure_us: float,
             line_time_us: float | None) -> RSFrame:
    encoding, bits = PIXEL_FORMATS.get(fmt, ("mono8", 8))
    return RSFrame(image=image, pixel_format=encoding, bit_depth=bits, frame_id=int(frame_id),
                   exposure_start_ns=int(timestamp_ns), exposure_ns=round(exposure_us * 1000),
                   line_time_ns=round((line_time_us or 0) * 1000), readout=ReadoutDirection.TOP_TO_BOTTOM,
                   host_time_ns=time.time_ns())


# --- the GenTL route ------------------------------------------------------------------------------------
def find_gentl_producers(cti: str | None = None) -> list[str]:
    """GenTL producer files: the given one, else those on GENICAM_GENTL64_PATH."""
    if cti:
        return [cti]
    found = []
    for folder in os.environ.get("GENICAM_GENTL64_PATH", "").split(os.pathsep):
        if folder:
            found += sorted(glob.glob(os.path.join(folder, "*.cti")))
    return found


def _harvester(producers: list[str]):  # noqa: ANN202 - harvesters.core.Harvester, updated
    try:
        from harvesters.core import Harvester
    except ImportError:
        raise DeviceError("the GenTL route needs harvesters: pip install 'hybrid-rig[hardware]'") from None
    missing = [p for p in producers if not os.path.isfile(p)]
    if not producers or missing:
        raise DeviceError(f"no GenTL producer: pass --rs genicam:/path/to/producer.cti or set "
                          f"GENICAM_GENTL64_PATH (looked at {missing or 'GENICAM_GENTL64_PATH'})")
    h = Harvester()
    try:
        for p in producers:
            h.add_file(p, check_validity=True)
        h.update()
    except Exception as error:  # noqa: BLE001 - a broken producer is the user's file, named here
        h.reset()
        raise DeviceError(f"GenTL producer {', '.join(producers)} could not be loaded: {first_line(error)}") from None
    return h


def gentl_devices(producers: list[str]) -> list[str]:
    """One line per camera the producers see (`rig devices`)."""
    h = _harvester(producers)
    try:
        return [f"{d.model} serial {d.serial_number} (GenTL {os.path.basename(producers[0])})"
                for d in h.device_info_list]
    finally:
        h.reset()


@dataclass(frozen=True)
class GenTLOptions(CameraSettings):
    """rig.toml [genicam]: the camera settings, and which camera, its line time, a frame limit."""

    ptp: bool = True
    serial: str | None = None
    line_time_us: float | None = None
    max_frames: int | None = None

    def __post_init__(self) -> None:
        check_settings(self, "line_time_us", "max_frames")


class GenTLFrameSource(Backend):
    """Any GenICam camera through harvesters and a GenTL producer (LUCID's, or TLSimu in tests).

    The rig's set-up is applied where the camera's nodes allow; `info.extra["not_configured"]`
    (and a warning) lists the rest.
    """

    def __init__(self, cti: str | None = None, options: GenTLOptions | None = None) -> None:
        self.options = options or GenTLOptions()
        self.producers = find_gentl_producers(cti)
        _harvester(self.producers).reset()  # fail early: no harvesters, no producer, a broken producer
        self.info = DeviceInfo(model="GenTL", serial=self.options.serial or "", width=0, height=0,
                               backend="genicam", live=True)
        self._h = self._ia = None

    def open(self) -> None:
        h = _harvester(self.producers)
        infos = list(h.device_info_list)
        serial = self.options.serial
        index = next((i for i, d in enumerate(infos) if not serial or d.serial_number == serial), None)
        if index is None:
            h.reset()
            raise DeviceError(f"no GenICam camera{' with serial ' + serial if serial else ''} "
                              f"through {', '.join(self.producers)}")
        d = infos[index]
        try:
            self._h, self._ia = h, h.create(index)
        except Exception as error:  # noqa: BLE001 - harvesters/GenTL raise their own types (busy, access denied)
            h.reset()
            raise DeviceError(f"GenICam camera {d.model}: cannot open it: {first_line(error)} "
                              "(is another program using it?)") from None
        nodes = HarvesterNodeMap(self._ia.remote_device.node_map, who=f"GenICam camera {d.model}")
        o = self.options
        try:
            report = configure_camera(nodes, o, strict=False)
        except DeviceError:
            self.close()
            raise
        if report.missing:
            warnings.warn(f"{nodes.who}: not configured: {'; '.join(report.missing)}", stacklevel=2)
        self.exposure_us = float(nodes.get("ExposureTime") or o.exposure_us or 0.0)
        width, height = int(nodes.get("Width") or 0), int(nodes.get("Height") or 0)
        self.line_time_us, source = line_time_and_source(nodes, height, o.line_time_us)
        self.pixel_format = str(nodes.get("PixelFormat") or "Mono8")
        self.info = DeviceInfo(model=str(d.model), serial=str(d.serial_number), width=width, height=height,
                               backend="genicam", live=True, firmware=str(getattr(d, "version", "")),
                               extra={"line_time_source": source, "producer": self.producers[0],
                                      "pixel_format": self.pixel_format,
                                      "not_configured": "; ".join(report.missing),
                                      **{k: str(v) for k, v in report.applied.items()}})
        super().open()

    def frames(self) -> Iterator[RSFrame]:
        self._start_pass("frames")
        ia = self._ia
        ia.start()
        count = 0
        try:
            while self._opened and (self.options.max_frames is None or count < self.options.max_frames):
                with ia.fetch(timeout=3) as buf:
                    c = buf.payload.components[0]
                    data = np.array(c.data, copy=True)
                    image = data.reshape(c.height, c.width) if data.size == c.width * c.height else \
                        data.reshape(c.height, c.width, -1)
                    frame = rs_frame(image, self.pixel_format, getattr(buf, "frame_id", count), buf.timestamp_ns,
                                     self.exposure_us, self.line_time_us)
                count += 1
                yield frame
        finally:
            ia.stop()

    def close(self) -> None:
        if self._ia is not None:
            self._ia.destroy()
            self._h.reset()
            self._ia = self._h = None
        super().close()


def open_genicam_source(arg: str | None, role: str, options: GenTLOptions, context) -> GenTLFrameSource:
    """The registry's `genicam[:CTI]` backend (`drivers.backends`)."""
    return GenTLFrameSource(arg, options)

