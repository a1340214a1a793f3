"""Live RS camera backends: LUCID cameras through the Arena SDK, or any GenICam camera through a GenTL producer.

`LucidFrameSource` needs LUCID's `arena_api` (shipped with the Arena SDK, not on the package
registries). `GenTLFrameSource` needs `harvesters` (the `hardware` extra) and a GenTL producer
(`.cti`; LUCID ships one with the SDK) from `--cti` or `GENICAM_GENTL64_PATH`.

Line time: LUCID exposes no line-time node, so it comes from the node map when a camera offers one
(`SensorLineTime`, or `SensorReadoutTime` / rows), else from the rig config or the calibration;
`info.extra["line_time_source"]` says which, and `rig calibrate line-time` measures it.
"""

from __future__ import annotations

import ctypes
import glob
import os
from collections.abc import Iterator

import numpy as np

from drivers.errors import DeviceError
from drivers.interface import Backend, DeviceInfo, ReadoutDirection, RSFrame

__all__ = ["GenTLFrameSource", "LucidFrameSource", "find_gentl_producers"]

_PIXEL_FORMATS = {"Mono8": ("mono8", 8), "Mono12": ("mono16", 12), "Mono16": ("mono16", 16),
                  "BayerRG8": ("bayer_rggb8", 8), "BayerRG12": ("bayer_rggb16", 12), "BayerRG16": ("bayer_rggb16", 16),
                  "RGB8": ("rgb8", 8)}
ARENA_HINT = ("the LUCID Arena SDK Python package (arena_api) is not installed: install the Arena SDK from "
              "thinklucid.com, then `pip install arena_api-*.whl` from it; or use --rs genicam with LUCID's GenTL "
              "producer")


def _line_time_from_nodes(get, rows: int) -> tuple[float | None, str]:
    for name in ("SensorLineTime", "LineTime", "RowTime"):
        value = get(name)
        if value:
            return float(value), f"node {name}"
    readout = get("SensorReadoutTime")
    if readout and rows > 1:
        return float(readout) / rows, "node SensorReadoutTime / rows"
    return None, "none"


def _frame(image: np.ndarray, fmt: str, frame_id: int, timestamp_ns: int, exposure_us: float,
           line_time_us: float | None, host_ns: int) -> RSFrame:
    encoding, bits = _PIXEL_FORMATS.get(fmt, ("mono8", 8))
    return RSFrame(image=image, pixel_format=encoding, bit_depth=bits, frame_id=int(frame_id),
                   exposure_start_ns=int(timestamp_ns), exposure_ns=round(exposure_us * 1000),
                   line_time_ns=round((line_time_us or 0) * 1000), readout=ReadoutDirection.TOP_TO_BOTTOM,
                   host_time_ns=host_ns)


class LucidFrameSource(Backend):
    """A LUCID camera through arena_api.

    Args:
        serial: camera serial or model name (default: the first camera found).
        pixel_format: e.g. "BayerRG8", "Mono8", "Mono12".
        exposure_us, gain_db, fps: acquisition settings.
        ptp: enable IEEE 1588 so camera timestamps follow the network's clock.
        exposure_active_line: the GPIO line that outputs ExposureActive to the event camera's Trigger In.
        line_time_us: from the rig config or calibration, when the camera has no line-time node.
        arena: the arena_api package (tests pass a fake with the same API).
    """

    def __init__(self, serial: str | None = None, *, pixel_format: str = "BayerRG8", exposure_us: float = 5000.0,
                 gain_db: float = 0.0, fps: float = 20.0, ptp: bool = True, exposure_active_line: str = "Line1",
                 line_time_us: float | None = None, arena=None) -> None:
        if arena is None:
            try:
                import arena_api.buffer
                import arena_api.system

                arena = arena_api
            except ImportError:
                raise DeviceError(ARENA_HINT) from None
        self._arena = arena
        self.serial, self.pixel_format, self.exposure_us = serial, pixel_format, exposure_us
        self.gain_db, self.fps, self.ptp, self.line = gain_db, fps, ptp, exposure_active_line
        self.config_line_time_us = line_time_us
        self._device = None
        self.info = DeviceInfo(model="LUCID", serial=serial or "", width=0, height=0, backend="lucid")

    def open(self) -> None:
        system = self._arena.system.system
        infos = list(system.device_infos)
        if self.serial:  # a serial number or a model name
            infos = [i for i in infos if str(self.serial) in (str(i.get("serial")), str(i.get("model")))]
        if not infos:
            raise DeviceError(f"no LUCID camera{' with serial ' + self.serial if self.serial else ''} found: "
                              "check the GigE link, the camera's IP configuration and that ArenaView sees it")
        self._device = system.create_device(infos[0])[0]
        nm = self._device.nodemap

        def set_node(name: str, value) -> None:
            try:
                nm[name].value = value
            except Exception as error:  # noqa: BLE001 - the SDK raises its own types; name the node instead
                raise DeviceError(f"LUCID camera: cannot set {name} = {value!r}: {error}") from None

        set_node("PixelFormat", self.pixel_format)
        set_node("ExposureAuto", "Off")
        set_node("ExposureTime", float(self.exposure_us))
        set_node("GainAuto", "Off")
        set_node("Gain", float(self.gain_db))
        set_node("AcquisitionFrameRateEnable", True)
        set_node("AcquisitionFrameRate", float(self.fps))
        if self.ptp:
            set_node("PtpEnable", True)
        # ExposureActive out on a GPIO line: the event camera's Trigger In sees every exposure.
        set_node("LineSelector", self.line)
        set_node("LineMode", "Output")
        set_node("LineSource", "ExposureActive")
        tl = self._device.tl_stream_nodemap
        tl["StreamBufferHandlingMode"].value = "OldestFirst"  # keep every frame; the recorder counts drops
        tl["StreamAutoNegotiatePacketSize"].value = True
        tl["StreamPacketResendEnable"].value = True

        def get(name: str):
            try:
                return nm[name].value
            except Exception:  # noqa: BLE001 - a missing node is an answer, not an error
                return None

        width, height = int(get("Width") or 0), int(get("Height") or 0)
        node_line, source = _line_time_from_nodes(get, height)
        self.line_time_us = node_line or self.config_line_time_us
        if node_line is None:
            source = "rig config or calibration" if self.config_line_time_us else "unknown: run rig calibrate line-time"
        self.info = DeviceInfo(model=str(infos[0].get("model", "LUCID")), serial=str(infos[0].get("serial", "")),
                               width=width, height=height, backend="lucid", firmware=str(infos[0].get("version", "")),
                               extra={"line_time_source": source, "pixel_format": self.pixel_format})
        super().open()

    def frames(self) -> Iterator[RSFrame]:
        self._start_pass("frames")
        factory = self._arena.buffer.BufferFactory
        device = self._device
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
                yield frame
        finally:
            device.stop_stream()

    def _to_frame(self, item) -> RSFrame:
        encoding, bits = _PIXEL_FORMATS.get(self.pixel_format, ("mono8", 8))
        dtype = np.uint16 if bits > 8 else np.uint8
        channels = 3 if encoding == "rgb8" else 1
        n = item.width * item.height * channels * np.dtype(dtype).itemsize
        raw = (ctypes.c_ubyte * n).from_address(ctypes.addressof(item.pbytes))
        image = np.frombuffer(raw, dtype).reshape((item.height, item.width, channels)[: 3 if channels == 3 else 2])
        return _frame(image.copy(), self.pixel_format, item.frame_id, item.timestamp_ns, self.exposure_us,
                      self.line_time_us, _host_ns())

    def close(self) -> None:
        if self._device is not None:
            self._arena.system.system.destroy_device()
            self._device = None
        super().close()


def _host_ns() -> int:
    import time

    return time.time_ns()


def find_gentl_producers(cti: str | None = None) -> list[str]:
    """GenTL producer files: the given one, else those on GENICAM_GENTL64_PATH."""
    if cti:
        return [cti]
    found = []
    for folder in os.environ.get("GENICAM_GENTL64_PATH", "").split(os.pathsep):
        if folder:
            found += sorted(glob.glob(os.path.join(folder, "*.cti")))
    return found


class GenTLFrameSource(Backend):
    """Any GenICam camera through harvesters and a GenTL producer (LUCID's, or TLSimu in tests)."""

    def __init__(self, cti: str | None = None, *, serial: str | None = None, exposure_us: float | None = None,
                 line_time_us: float | None = None, max_frames: int | None = None) -> None:
        try:
            from harvesters.core import Harvester
        except ImportError:
            raise DeviceError("the GenTL route needs harvesters: pip install 'hybrid-rig[hardware]'") from None
        producers = find_gentl_producers(cti)
        if not producers or not all(os.path.isfile(p) for p in producers):
            raise DeviceError(f"no GenTL producer: pass --rs genicam:/path/to/producer.cti or set "
                              f"GENICAM_GENTL64_PATH (looked at {producers or 'GENICAM_GENTL64_PATH'})")
        self._harvester_type = Harvester
        self.producers, self.serial, self.exposure_us = producers, serial, exposure_us
        self.config_line_time_us, self.max_frames = line_time_us, max_frames
        self.info = DeviceInfo(model="GenTL", serial=serial or "", width=0, height=0, backend="genicam")
        self._h = self._ia = None

    def open(self) -> None:
        h = self._harvester_type()
        for p in self.producers:
            h.add_file(p, check_validity=True)
        h.update()
        infos = list(h.device_info_list)
        index = next((i for i, d in enumerate(infos) if not self.serial or d.serial_number == self.serial), None)
        if index is None:
            h.reset()
            raise DeviceError(f"no GenICam camera{' with serial ' + self.serial if self.serial else ''} "
                              f"through {', '.join(self.producers)}")
        self._h, self._ia = h, h.create(index)
        nm = self._ia.remote_device.node_map

        def get(name: str):
            try:
                return getattr(nm, name).value
            except Exception:  # noqa: BLE001 - a missing node is an answer, not an error
                return None

        if self.exposure_us is not None:
            try:
                nm.ExposureTime.value = float(self.exposure_us)
            except Exception:  # noqa: BLE001 - simulated producers may lack it; the frames say what was used
                pass
        self.exposure_us = float(get("ExposureTime") or self.exposure_us or 0.0)
        width, height = int(get("Width") or 0), int(get("Height") or 0)
        node_line, source = _line_time_from_nodes(get, height)
        self.line_time_us = node_line or self.config_line_time_us
        if node_line is None:
            source = "rig config or calibration" if self.config_line_time_us else "unknown: run rig calibrate line-time"
        self.pixel_format = str(get("PixelFormat") or "Mono8")
        d = infos[index]
        self.info = DeviceInfo(model=str(d.model), serial=str(d.serial_number), width=width, height=height,
                               backend="genicam", firmware=str(getattr(d, "version", "")),
                               extra={"line_time_source": source, "producer": self.producers[0],
                                      "pixel_format": self.pixel_format})
        super().open()

    def frames(self) -> Iterator[RSFrame]:
        self._start_pass("frames")
        ia = self._ia
        ia.start()
        count = 0
        try:
            while self._opened and (self.max_frames is None or count < self.max_frames):
                with ia.fetch(timeout=3) as buf:
                    c = buf.payload.components[0]
                    image = np.array(c.data, copy=True).reshape(c.height, c.width, -1).squeeze(-1) \
                        if c.data.size == c.width * c.height else np.array(c.data, copy=True).reshape(
                            c.height, c.width, -1)
                    frame = _frame(image, self.pixel_format, getattr(buf, "frame_id", count), buf.timestamp_ns,
                                   self.exposure_us, self.line_time_us, _host_ns())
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
