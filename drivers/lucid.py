"""Live RS camera backend: a LUCID camera through the Arena SDK (`arena_api`).

Needs LUCID's `arena_api` (shipped with the Arena SDK, not on the package registries); without it,
`--rs genicam` reaches the same camera through LUCID's GenTL producer (`drivers.genicam`).
Supported: arena_api 2.0.x (buffers expose `pdata`, no `pbytes`) and earlier releases with
`pbytes`. The set-up is `drivers.genicam.configure_camera`, strict: the frame rate before the
exposure, values read back, ExposureActive on a line whose LineMode can output, PTP awaited.

Sync box: with `sync_line` (the input the box's pulse reaches; Line0 is a Triton's opto-isolated
input) the camera sends a `<line>RisingEdge` event per pulse over the GigE Vision message channel
with the edge's time on its own clock (SFNC event control; Arena's events engine:
`initialize_events`, `wait_on_event`, the event's data nodes updated in the node map). The frame
loop drains them after each frame into `sync_edges`, which the recorder stores with the markers.

Line time: LUCID exposes no line-time node, so it comes from the node map when a camera offers one
(`SensorLineTime`, or `SensorReadoutTime` / rows), else from the rig config or the calibration;
`info.extra["line_time_source"]` says which, and `rig calibrate line-time` measures it.
"""

from __future__ import annotations

import ctypes
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from drivers.errors import DeviceError, first_line
from drivers.genicam import (
    PIXEL_FORMATS,
    CameraSettings,
    LineEdgeLog,
    NodeMap,
    check_settings,
    configure_camera,
    enable_line_edge_events,
    line_edge_ns,
    line_time_and_source,
    rs_frame,
)
from drivers.interface import Backend, DeviceInfo, RSFrame

__all__ = ["ArenaNodeMap", "LucidFrameSource", "LucidOptions", "buffer_address", "open_lucid_source"]

ARENA_HINT = ("the LUCID Arena SDK Python package (arena_api) is not installed: install the Arena SDK from "
              "thinklucid.com, then `pip install arena_api-*.whl` from it; or use --rs genicam with LUCID's GenTL "
              "producer")


@dataclass(frozen=True)
class LucidOptions(CameraSettings):
    """rig.toml [lucid]: the camera settings (with LUCID defaults) and the line time."""

    pixel_format: str = "BayerRG8"
    exposure_us: float = 5000.0
    gain_db: float = 0.0
    fps: float = 20.0
    exposure_active_line: str = "Line1"
    ptp: bool = True
    line_time_us: float | None = None
    sync_line: str | None = None  # the input the sync box pulses (e.g. "Line0"); None: no pulse stamps

    def __post_init__(self) -> None:
        check_settings(self, "line_time_us")
        if self.sync_line is not None and self.sync_line == self.exposure_active_line:
            raise ValueError(f"sync_line {self.sync_line} is the exposure_active_line output; use an input line")
        if self.pixel_format not in PIXEL_FORMATS:
            raise ValueError(f"pixel_format {self.pixel_format!r} is not one of {', '.join(PIXEL_FORMATS)}")


class ArenaNodeMap(NodeMap):
    """arena_api's node map: nodes with `value`, `is_writable`, `min` / `max`, `enumentry_names`."""

    def __init__(self, nodemap, who: str = "LUCID camera") -> None:
        self._nm, self.who = nodemap, who

    def node(self, name: str):  # noqa: ANN201
        try:
            return self._nm.get_node(name)
        except Exception:  # noqa: BLE001 - arena raises for an unknown node name
            return None

    def writable(self, name: str) -> bool:
        return bool(getattr(self.node(name), "is_writable", False))

    def entries(self, name: str) -> list[str]:
        return [str(e) for e in (getattr(self.node(name), "enumentry_names", None) or [])]


def buffer_address(item) -> int:
    """Address of a copied Arena buffer's pixels: `pdata` (arena_api 2.0.x) or `pbytes` (earlier)."""
    for attr in ("pdata", "pbytes"):
        ptr = getattr(item, attr, None)
        if ptr is None:
            continue
        if isinstance(ptr, ctypes._Pointer):
            return ctypes.cast(ptr, ctypes.c_void_p).value
        return ctypes.addressof(ptr)
    raise DeviceError("LUCID buffer has neither pdata nor pbytes: this arena_api version is not supported")


class LucidFrameSource(Backend):
    """A LUCID camera through arena_api.

    Args:
        serial: camera serial or model name (default: the first camera found).
        options: the rig.toml [lucid] settings.
        arena: the arena_api package (default: imported; tests pass a fake of the same API).
    """

    def __init__(self, serial: str | None = None, options: LucidOptions | None = None, *, arena=None) -> None:
        if arena is None:
            try:
                import arena_api.buffer
                import arena_api.system

                arena = arena_api
            except ImportError:
                raise DeviceError(ARENA_HINT) from None
        self._arena = arena
        self.serial, self.options = serial, options or LucidOptions()
        self._device = None
        self._edge_node: str | None = None  # the timestamp node of the sync line's edge events
        self.sync_edges = LineEdgeLog()
        self.info = DeviceInfo(model="LUCID", serial=serial or "", width=0, height=0, backend="lucid", live=True)

    def open(self) -> None:
        system = self._arena.system.system
        try:
            infos = list(system.device_infos)
        except Exception as error:  # noqa: BLE001 - arena_api raises its own types
            raise DeviceError(f"LUCID cameras: Arena could not list devices: {first_line(error)}") from None
        if self.serial:  # a serial number or a model name
            infos = [i for i in infos if str(self.serial) in (str(i.get("serial")), str(i.get("model")))]
        if not infos:
            raise DeviceError(f"no LUCID camera{' with serial ' + self.serial if self.serial else ''} found: "
                              "check the GigE link, the camera's IP configuration and that ArenaView sees it")
        try:
            self._device = system.create_device(infos[0])[0]
        except Exception as error:  # noqa: BLE001 - arena_api raises its own types (busy, access denied)
            raise DeviceError(f"LUCID {infos[0].get('model', 'camera')}: cannot open it: {first_line(error)} "
                              "(is ArenaView or another program using it?)") from None
        o = self.options
        nodes = ArenaNodeMap(self._device.nodemap, who=f"LUCID {infos[0].get('model', 'camera')}")
        try:
            report = configure_camera(nodes, o, strict=True)
            stream = ArenaNodeMap(self._device.tl_stream_nodemap, who=nodes.who + " stream")
            stream.set("StreamBufferHandlingMode", "OldestFirst")  # keep every frame; the recorder counts drops
            stream.set("StreamAutoNegotiatePacketSize", True)
            stream.set("StreamPacketResendEnable", True)
            if o.sync_line:
                self._edge_node = enable_line_edge_events(nodes, o.sync_line)
        except DeviceError:
            self.close()
            raise
        self._nodes = nodes
        self.exposure_us = float(report.applied.get("ExposureTime", o.exposure_us))  # what the camera took
        width, height = int(nodes.get("Width") or 0), int(nodes.get("Height") or 0)
        self.line_time_us, source = line_time_and_source(nodes, height, o.line_time_us)
        self.info = DeviceInfo(model=str(infos[0].get("model", "LUCID")), serial=str(infos[0].get("serial", "")),
                               width=width, height=height, backend="lucid", live=True,
                               firmware=str(infos[0].get("version", "")),
                               extra={"line_time_source": source, "pixel_format": o.pixel_format,
                                      **({"sync_line": o.sync_line} if o.sync_line else {}),
                                      **{k: str(v) for k, v in report.applied.items()}})
        super().open()

    def frames(self) -> Iterator[RSFrame]:
        self._start_pass("frames")
        factory = self._arena.buffer.BufferFactory
        device = self._device
        if self._edge_node:
            device.initialize_events()
        device.start_stream(10)
        try:
            while self._opened:
                buf = device.get_buffer(timeout=2000)
                try:
                    if getattr(buf, "is_incomplete", False):
                        continue
                    item = factory.copy(buf)
                finally:
                    device.requeue_buffer(buf)
                try:
                    frame = self._to_frame(item)
                finally:
                    factory.destroy(item)
                if self._edge_node:
                    self._drain_edge_events()
                yield frame
        finally:
            device.stop_stream()
            if self._edge_node:
                self._drain_edge_events()
                device.deinitialize_events()

    def _drain_edge_events(self) -> None:
        """Every sync-line edge event waiting in Arena's events engine, into `sync_edges` (never blocks).

        Only the sync line's event is enabled, so each processed event updated its timestamp node.
        """
        for _ in range(100):  # the engine's queue holds 100 events
            try:
                self._device.wait_on_event(0)  # 0 ms: process a waiting event, or raise TimeoutError
            except TimeoutError:
                return
            except Exception as error:  # noqa: BLE001 - arena_api raises its own types
                raise DeviceError(f"{self._nodes.who}: sync-line events failed: {first_line(error)}") from None
            ns = line_edge_ns(self._nodes, self._edge_node)
            if ns is not None:
                self.sync_edges.add(ns)

    def _to_frame(self, item) -> RSFrame:
        encoding, bits = PIXEL_FORMATS[self.options.pixel_format]
        dtype = np.uint16 if bits > 8 else np.uint8
        channels = 3 if encoding == "rgb8" else 1
        n = item.width * item.height * channels * np.dtype(dtype).itemsize
        raw = (ctypes.c_ubyte * n).from_address(buffer_address(item))
        image = np.frombuffer(raw, dtype).reshape((item.height, item.width, channels)[: 3 if channels == 3 else 2])
        return rs_frame(image.copy(), self.options.pixel_format, item.frame_id, item.timestamp_ns, self.exposure_us,
                        self.line_time_us)

    def close(self) -> None:
        if self._device is not None:
            self._arena.system.system.destroy_device()
            self._device = None
        super().close()


def open_lucid_source(arg: str | None, role: str, options: LucidOptions, context) -> LucidFrameSource:
    """The registry's `lucid[:SERIAL]` backend (`drivers.backends`)."""
    return LucidFrameSource(arg, options)
