"""Fakes of the vendor SDKs, each modelling the real API of one supported version, errors included.

Read from the SDKs' sources (OpenEB's hal/python/bindings at 4.4.0, 4.6.2, 5.0.0 and 5.1.1;
LUCID's arena_api 2.0.x; cython-hidapi and the MCP2221A datasheet; pyusb's usb.util speeds):

* OpenEB: `get_latest_raw_data()` gives a numpy uint8 array (<= 4.4), a `RawDataBuffer` (4.5-4.6:
  a bound std::vector, `len` and indexing, no buffer protocol), or a `RawBuffer` (5.x: `size()`
  only). `wait_next_buffer()` blocks until data or stop (in C++, holding the GIL); `poll_buffer()`
  returns 1 / 0 / -1. `log_raw_data(path)` writes the RAW header, then each buffer taken, through
  a buffered std::ofstream (flushed in 8 KiB blocks and on `stop_log_raw_data()`). `I_LL_Biases.set`
  raises RuntimeError (HalException) for an unknown bias or a value out of range; the ERC likewise.
  `get_system_info()` has the keys I_HW_Identification::get_system_info fills (no "System Name").
* arena_api: nodes with `value`, `is_writable`, `min` / `max`, `enumentry_names`; writing a read-only
  or out-of-range value raises; ExposureTime's maximum follows AcquisitionFrameRate; buffers carry
  `pdata` (2.0.x; no `pbytes`) or `pbytes` (earlier).
"""

from __future__ import annotations

import ctypes
import gc
import os
import time
import types
import weakref

import numpy as np
import pytest

OPENEB_VERSIONS = ("4.4", "4.6", "5.1")
IMX636_BIASES = {"bias_diff": (0, 0, 0), "bias_diff_off": (0, -35, 190), "bias_diff_on": (0, -85, 140),
                 "bias_fo": (0, -35, 55), "bias_hpf": (0, 0, 120), "bias_refr": (0, -20, 235)}


# --- OpenEB / Metavision HAL -------------------------------------------------------------------------
class RawDataBuffer:
    """OpenEB 4.5-4.6: py::bind_vector<std::vector<uint8_t>>, without py::buffer_protocol()."""

    def __init__(self, data: bytes) -> None:
        self._data = list(data)

    def __len__(self) -> int:
        return len(self._data)

    def __getitem__(self, i):  # noqa: ANN001, ANN204
        return self._data[i]

    def __iter__(self):  # noqa: ANN204
        return iter(self._data)


class RawBuffer:
    """OpenEB 5.x: DataTransfer::BufferPtr bound with `size()` only."""

    def __init__(self, data: bytes) -> None:
        self._n = len(data)

    def size(self) -> int:
        return self._n


class _OfstreamLog:
    """std::ofstream: bytes reach the file in whole 8 KiB blocks, the rest on close."""

    BLOCK = 8192

    def __init__(self, path: str, header: bytes) -> None:
        self.f = open(path, "wb")  # noqa: SIM115
        self.pending = header

    def write(self, data: bytes) -> None:
        self.pending += data
        n = len(self.pending) // self.BLOCK * self.BLOCK
        if n:
            self.f.write(self.pending[:n])
            self.f.flush()
            self.pending = self.pending[n:]

    def close(self) -> None:
        self.f.write(self.pending)
        self.f.close()


class FakeHal(types.ModuleType):
    """`metavision_hal` of one OpenEB version, streaming `payload` in `chunk`-byte buffers.

    `silent`: the camera opens but never delivers a buffer. `trigger_in`: "ok", "refuse" (enable()
    returns False), "raise" (enable() raises the HalException, a RuntimeError) or "absent" (no facility).
    A device is released as the bindings release it (a shared_ptr): when no Python object refers to it
    any more, its facilities included (bound with reference_internal, they keep it alive);
    `open_devices()` counts those not released yet.
    """

    class I_TriggerIn:  # noqa: N801 - the HAL's own name
        class Channel:
            MAIN, AUX, LOOPBACK = 0, 1, 2

    def __init__(self, version: str, payload: bytes = b"", *, chunk: int = 65536, encoding: str = "EVT3",
                 width: int = 1280, height: int = 720, serial: str = "00ca0009", silent: bool = False,
                 erc_range: tuple[int, int] = (0, 1_000_000_000), trigger_in: str = "ok") -> None:
        super().__init__("metavision_hal")
        assert version in OPENEB_VERSIONS, version
        self.version, self.payload, self.chunk, self.encoding = version, payload, chunk, encoding
        self.width, self.height, self.serial, self.silent, self.erc_range = width, height, serial, silent, erc_range
        self.enabled, self.biases = [], {k: v[0] for k, v in IMX636_BIASES.items()}
        self.erc_rate, self.erc_on = None, False
        self.wait_calls = 0
        self.stream = _Stream(self)
        self.DeviceDiscovery = types.SimpleNamespace(open=self._open)
        assert trigger_in in ("ok", "refuse", "raise", "absent"), trigger_in
        self.trigger_in, self._devices = trigger_in, []

    def _open(self, serial: str):  # noqa: ANN202
        if serial not in ("", self.serial):
            return None
        device = _Device(self)
        self._devices.append(weakref.ref(device))
        return device

    def open_devices(self) -> int:
        """Devices opened and not released yet (nothing refers to a released one)."""
        gc.collect()
        return sum(1 for ref in self._devices if ref() is not None)


class _Stream:
    def __init__(self, hal: FakeHal) -> None:
        self.hal, self.pos, self.started, self.stopped, self.log = hal, 0, False, False, None

    def _has_data(self) -> bool:
        return not self.hal.silent and self.pos < len(self.hal.payload)

    def start(self) -> None:
        self.started, self.stopped = True, False

    def stop(self) -> None:
        self.started, self.stopped = False, True

    def poll_buffer(self) -> int:
        if self._has_data():
            return 1
        return -1 if self.stopped else 0

    def wait_next_buffer(self) -> int:
        self.hal.wait_calls += 1
        while not self._has_data() and not self.stopped:
            time.sleep(0.005)  # in C++ this wait holds the GIL; here it at least never returns early
        return 1 if self._has_data() else -1

    def get_latest_raw_data(self):  # noqa: ANN201
        data = b""
        if self._has_data():
            data = self.hal.payload[self.pos:self.pos + self.hal.chunk]
            self.pos += len(data)
        if self.log is not None and data:
            self.log.write(data)
        if self.hal.version == "4.4":
            return np.frombuffer(data, np.uint8).copy()
        return RawDataBuffer(data) if self.hal.version == "4.6" else RawBuffer(data)

    def log_raw_data(self, f: str) -> bool:
        if not os.path.isdir(os.path.dirname(f) or "."):
            return False
        h = self.hal
        header = (f"% camera_integrator_name Prophesee\n% date 2026-12-15 20:00:00\n% format {h.encoding};"
                  f"height={h.height};width={h.width}\n% generation 4.2\n% serial_number {h.serial}\n% end\n")
        self.log = _OfstreamLog(f, header.encode())
        return True

    def stop_log_raw_data(self) -> None:
        if self.log is not None:
            self.log.close()
            self.log = None


class _BiasInfo:
    def __init__(self, lo: int, hi: int) -> None:
        self._range = (lo, hi)

    def get_bias_range(self) -> tuple[int, int]:
        return self._range


class _Biases:
    def __init__(self, hal: FakeHal) -> None:
        self.hal = hal

    def _info(self, name: str) -> tuple[int, int, int]:
        if name not in IMX636_BIASES:
            raise RuntimeError(f'Unavailable bias: "{name}".')
        return IMX636_BIASES[name]

    def get_all_biases(self) -> dict[str, int]:
        return dict(self.hal.biases)

    def get_bias_info(self, name: str) -> _BiasInfo:
        _, lo, hi = self._info(name)
        return _BiasInfo(lo, hi)

    def get(self, name: str) -> int:
        self._info(name)
        return self.hal.biases[name]

    def set(self, name: str, value: int) -> bool:
        _, lo, hi = self._info(name)
        if not lo <= value <= hi:
            raise RuntimeError(f'Invalid value {value} for bias "{name}". Value should be within range [{lo}, {hi}].')
        self.hal.biases[name] = value
        return True


class _Erc:
    def __init__(self, hal: FakeHal) -> None:
        self.hal = hal

    def enable(self, on: bool) -> bool:
        self.hal.erc_on = on
        return True

    def get_min_supported_cd_event_rate(self) -> int:
        return self.hal.erc_range[0]

    def get_max_supported_cd_event_rate(self) -> int:
        return self.hal.erc_range[1]

    def set_cd_event_rate(self, rate: int) -> bool:
        lo, hi = self.hal.erc_range
        if not lo <= rate <= hi:
            raise RuntimeError(f"Input event rate ({rate}) is out of range [{lo}, {hi}]")
        self.hal.erc_rate = rate // 1000 * 1000  # the hardware counts per period: it rounds
        return True

    def get_cd_event_rate(self) -> int:
        return self.hal.erc_rate


class _Device:
    def __init__(self, hal: FakeHal) -> None:
        self.hal = hal

    def get_i_trigger_in(self):  # noqa: ANN201
        if self.hal.trigger_in == "absent":
            return None
        return types.SimpleNamespace(enable=self._enable_trigger)

    def _enable_trigger(self, channel: int) -> bool:
        if self.hal.trigger_in == "raise":
            raise RuntimeError("HalException: Trigger In channel cannot be enabled\n(error code 0x1f)")
        if self.hal.trigger_in == "refuse":
            return False
        self.hal.enabled.append(channel)
        return True

    def get_i_ll_biases(self) -> _Biases:
        return self._facility(_Biases(self.hal))

    def get_i_erc_module(self) -> _Erc:
        return self._facility(_Erc(self.hal))

    def _facility(self, facility):  # noqa: ANN001, ANN202
        facility.device = self  # reference_internal: a facility keeps its device alive
        return facility

    def get_i_geometry(self):  # noqa: ANN201
        return types.SimpleNamespace(get_width=lambda: self.hal.width, get_height=lambda: self.hal.height)

    def get_i_hw_identification(self):  # noqa: ANN201
        h = self.hal
        sensor = types.SimpleNamespace(major_version=4, minor_version=2, name="IMX636")
        info = {"Serial": h.serial, "Integrator": "Prophesee", "Sensor Name": "IMX636",
                "Available Data Encoding Formats": "EVT3,EVT21", "Current Data Encoding Format": h.encoding,
                "Connection": "USB"}
        return types.SimpleNamespace(get_serial=lambda: h.serial, get_sensor_info=lambda: sensor,
                                     get_integrator=lambda: "Prophesee", get_system_info=lambda: info,
                                     get_current_data_encoding_format=lambda: h.encoding)

    def get_i_events_stream(self) -> _Stream:
        return self.hal.stream


# --- LUCID arena_api ---------------------------------------------------------------------------------
class ArenaNodeError(Exception):
    """arena_api raises its own exception types (GenICam's AccessException, OutOfRangeException)."""


class _ArenaNode:
    def __init__(self, value=None, *, writable: bool = True, lo=None, hi=None, entries=None) -> None:
        self._value, self._writable, self._lo, self._hi, self._entries = value, writable, lo, hi, entries

    @property
    def is_writable(self) -> bool:
        return self._writable() if callable(self._writable) else self._writable

    @property
    def min(self):  # noqa: ANN201
        if self._lo is None:
            raise AttributeError("min")
        return self._lo() if callable(self._lo) else self._lo

    @property
    def max(self):  # noqa: ANN201
        if self._hi is None:
            raise AttributeError("max")
        return self._hi() if callable(self._hi) else self._hi

    @property
    def enumentry_names(self):  # noqa: ANN201
        return self._entries

    @property
    def value(self):  # noqa: ANN201
        return self._value() if callable(self._value) else self._value

    @value.setter
    def value(self, v) -> None:
        if not self.is_writable:
            raise ArenaNodeError("AccessException: node is not writable")
        if self._entries is not None and v not in self._entries:
            raise ArenaNodeError(f"InvalidArgumentException: {v!r} is not an entry")
        if self._lo is not None and not self.min <= v <= self.max:
            raise ArenaNodeError(f"OutOfRangeException: {v} not in [{self.min}, {self.max}]")
        self._value = v


EXPOSURE_STEP_US, OVERHEAD_US = 9.53, 150.0


class _Quantized(_ArenaNode):
    """A float node the camera rounds to its own step (read back what it took)."""

    def __init__(self, value: float, *, step: float, **kw) -> None:
        super().__init__(value, **kw)
        self.step = step

    @property
    def value(self):  # noqa: ANN201
        return self._value

    @value.setter
    def value(self, v) -> None:
        _ArenaNode.value.fset(self, v)
        self._value = round(v / self.step) * self.step


class _LineNodes:
    """LineSelector-indexed LineMode / LineSource (Triton: Line0 opto input, Line1 opto output, Line2-3 GPIO)."""

    MODES = {"Line0": ("Input", False), "Line1": ("Output", False), "Line2": ("Input", True),
             "Line3": ("Input", True)}

    def __init__(self) -> None:
        self.mode = {k: v[0] for k, v in self.MODES.items()}
        self.source = dict.fromkeys(self.MODES, "Off")
        self.selector = _ArenaNode("Line0", entries=list(self.MODES))
        self.line_mode = _Selected(self, "mode", lambda: self.MODES[self.selector.value][1], ["Input", "Output"])
        self.line_source = _Selected(self, "source", lambda: self.mode[self.selector.value] == "Output",
                                     ["Off", "ExposureActive", "FrameActive", "UserOutput0"])


class _Selected(_ArenaNode):
    def __init__(self, lines: _LineNodes, table: str, writable, entries) -> None:
        super().__init__(writable=writable, entries=entries)
        self.lines, self.table = lines, table

    @property
    def value(self):  # noqa: ANN201
        return getattr(self.lines, self.table)[self.lines.selector.value]

    @value.setter
    def value(self, v) -> None:
        if not self.is_writable:
            raise ArenaNodeError("AccessException: node is not writable")
        if v not in self._entries:
            raise ArenaNodeError(f"InvalidArgumentException: {v!r} is not an entry")
        getattr(self.lines, self.table)[self.lines.selector.value] = v


class _NodeMap:
    def __init__(self, nodes: dict) -> None:
        self.nodes = nodes

    def get_node(self, name: str):  # noqa: ANN201
        if name not in self.nodes:
            raise ArenaNodeError(f"node {name!r} does not exist")
        return self.nodes[name]

    def __getitem__(self, name: str):  # noqa: ANN204
        return self.get_node(name)


class _Events:
    """SFNC event control as Arena runs it: EventSelector / EventNotification per event, the events
    engine (`initialize_events`, `wait_on_event`, `deinitialize_events`), and the data nodes an event
    updates when it is processed (`Event<Line>RisingEdgeTimestamp`, ns: LUCID's tick is 1 GHz)."""

    ENTRIES = ["ExposureEnd", "Line0RisingEdge", "Line0FallingEdge", "Line2RisingEdge", "Line3RisingEdge", "Test"]

    def __init__(self, lines: _LineNodes) -> None:
        self.lines, self.initialized, self.pending = lines, False, []
        self.notify = dict.fromkeys(self.ENTRIES, "Off")
        self.selector = _ArenaNode("ExposureEnd", entries=self.ENTRIES)
        self.notification = _Selected(self, "notify", True, ["Off", "On"])
        self.stamps = {e: _ArenaNode(0, writable=False) for e in self.ENTRIES if "Line" in e}

    def nodes(self) -> dict:
        return {"EventSelector": self.selector, "EventNotification": self.notification,
                "TimestampTickFrequency": _ArenaNode(1_000_000_000, writable=False),
                **{f"Event{e}Timestamp": node for e, node in self.stamps.items()}}

    def edge(self, line: str, t_ns: int) -> None:
        """A rising edge reaches `line`: an event is queued if the line is an input and its event is on."""
        entry = f"{line}RisingEdge"
        if self.initialized and self.lines.mode.get(line) == "Input" and self.notify.get(entry) == "On":
            self.pending.append((entry, t_ns))

    def wait(self, timeout: int) -> None:
        if not self.initialized:
            raise ArenaNodeError("events engine not initialized: call initialize_events() first")
        if not self.pending:
            raise TimeoutError("no event")  # arena_api: GenICam TimeoutException as TimeoutError
        entry, t_ns = self.pending.pop(0)
        self.stamps[entry]._value = t_ns


class FakeArenaDevice:
    """A LUCID Triton through arena_api `version` ("2.0.1": pdata; "1.0": pbytes).

    `line_pulses`: {frame index: [(line, camera time ns), ...]}: sync-box edges reaching the camera's
    inputs while that frame is taken.
    """

    def __init__(self, version: str = "2.0.1", *, width: int = 64, height: int = 48, n_frames: int = 5,
                 ptp_lock_s: float | None = 0.05, line_pulses: dict | None = None, period_s: float = 0.0) -> None:
        self.version, self.width, self.height, self.n_frames = version, width, height, n_frames
        self.line_pulses, self.period_s, self._t0 = line_pulses or {}, period_s, time.monotonic()
        self.ptp_lock_s, self.ptp_enabled_at = ptp_lock_s, None
        self.k, self.requeued, self.streaming = 0, 0, False
        lines = self.lines = _LineNodes()
        self.events = _Events(lines)
        rate_enable = _ArenaNode(False)
        # Coupled like a real sensor: a frame period holds the exposure plus the readout overhead,
        # so the longest exposure follows the rate and the highest rate follows the exposure.
        exposure = _Quantized(5000.0, step=EXPOSURE_STEP_US, lo=20.0, hi=lambda: 1e6 / rate.value - OVERHEAD_US)
        rate = _ArenaNode(10.0, writable=lambda: rate_enable.value is True, lo=1.0,
                          hi=lambda: min(60.0, 1e6 / (exposure.value + OVERHEAD_US)))
        ptp_enable = _ArenaNode(False)
        self.nodemap = _NodeMap({
            "PixelFormat": _ArenaNode("BayerRG8", entries=["Mono8", "Mono12", "BayerRG8", "BayerRG12", "RGB8"]),
            "ExposureAuto": _ArenaNode("Continuous", entries=["Off", "Continuous"]),
            # the longest exposure a frame period allows (minus the sensor's overhead)
            "ExposureTime": exposure,
            "GainAuto": _ArenaNode("Continuous", entries=["Off", "Continuous"]),
            "Gain": _ArenaNode(0.0, lo=0.0, hi=48.0),
            "AcquisitionFrameRateEnable": rate_enable, "AcquisitionFrameRate": rate,
            "PtpEnable": ptp_enable,
            "PtpStatus": _ArenaNode(self._ptp_status, writable=False),
            "LineSelector": lines.selector, "LineMode": lines.line_mode, "LineSource": lines.line_source,
            "Width": _ArenaNode(width, writable=False), "Height": _ArenaNode(height, writable=False),
            **self.events.nodes()})
        self._ptp_enable = ptp_enable
        self.tl_stream_nodemap = _NodeMap({
            "StreamBufferHandlingMode": _ArenaNode("NewestOnly", entries=["OldestFirst", "NewestOnly"]),
            "StreamAutoNegotiatePacketSize": _ArenaNode(False), "StreamPacketResendEnable": _ArenaNode(False)})

    def _ptp_status(self) -> str:
        if not self._ptp_enable.value:
            return "Disabled"
        if self.ptp_enabled_at is None:
            self.ptp_enabled_at = time.monotonic()
        if self.ptp_lock_s is not None and time.monotonic() - self.ptp_enabled_at >= self.ptp_lock_s:
            return "Slave"
        return "Listening"

    def start_stream(self, n: int) -> None:
        self.streaming, self._t0 = True, time.monotonic()

    def camera_ns(self) -> int:
        """The camera's clock now (its frames' timestamps run on it: 1 s at the stream's start)."""
        return 1_000_000_000 + round((time.monotonic() - self._t0) * 1e9)

    def stop_stream(self) -> None:
        self.streaming = False

    def initialize_events(self) -> None:
        self.events.initialized = True

    def deinitialize_events(self) -> None:
        self.events.initialized, self.events.pending = False, []

    def wait_on_event(self, timeout: int | None = None) -> None:
        self.events.wait(timeout)

    def get_buffer(self, timeout: int = 2000):  # noqa: ANN201
        if self.k >= self.n_frames:
            raise TimeoutError("no buffer")  # the SDK raises on timeout
        if self.period_s:  # a camera delivers at its frame rate
            time.sleep(max(0.0, self._t0 + self.k * self.period_s - time.monotonic()))
        for line, t_ns in self.line_pulses.get(self.k, ()):
            self.events.edge(line, t_ns)
        n = self.width * self.height
        data = (ctypes.c_ubyte * n)(*((np.arange(n) + self.k) % 256))
        fields = dict(width=self.width, height=self.height, frame_id=self.k, is_incomplete=False,
                      timestamp_ns=1_000_000_000 + self.k * 50_000_000, _keep=data)
        if self.version.startswith("2."):
            fields["pdata"] = ctypes.cast(data, ctypes.POINTER(ctypes.c_ubyte))
        else:
            fields["pbytes"] = data
        self.k += 1
        return types.SimpleNamespace(**fields)

    def requeue_buffer(self, buf) -> None:  # noqa: ANN001
        self.requeued += 1


def fake_arena(device: FakeArenaDevice) -> types.ModuleType:
    """The `arena_api` package around one device (also usable as sys.modules entries)."""
    system = types.SimpleNamespace(device_infos=[{"model": "TRI054S-CC", "serial": "223400123", "version": "1.2"}],
                                   create_device=lambda info: [device], destroy_device=lambda *a: None)
    pkg = types.ModuleType("arena_api")
    pkg.system = types.ModuleType("arena_api.system")
    pkg.system.system = system
    pkg.buffer = types.ModuleType("arena_api.buffer")
    pkg.buffer.BufferFactory = types.SimpleNamespace(copy=lambda b: b, destroy=lambda b: None)
    return pkg


# --- MCP2221A over hidapi ----------------------------------------------------------------------------
class FakeMcp2221:
    """hidapi's `hid.device` for an MCP2221A: SET SRAM / SET GPIO with the chip's replies.

    `gp`: GP0..GP3 settings (function bits 2..0; 0 = GPIO); SET GPIO on a non-GPIO pin answers 0xEE.
    `fail_status`: every reply's status byte; `silent`: reads time out (hidapi returns []);
    `wired_to(pin, high)`: called when an output pin changes level (what the pin drives).
    """

    def __init__(self, *, gp=(0x01, 0x02, 0x08, 0x00), fail_status: int = 0, present: bool = True,
                 silent: bool = False, wired_to=None) -> None:
        self.written, self.gp, self.fail_status, self.present, self.silent = [], list(gp), fail_status, present, silent
        self.wired_to = wired_to

    def open(self, vid: int, pid: int) -> None:
        if not self.present or (vid, pid) != (0x04D8, 0x00DD):
            raise OSError("open failed")

    def open_path(self, path: bytes) -> None:
        self.open(0x04D8, 0x00DD)

    def write(self, data: bytes) -> int:
        assert len(data) == 65 and data[0] == 0
        cmd = bytes(data[1:])
        self.written.append(cmd)
        if cmd[0] == 0x60 and cmd[7] & 0x80 and not self.fail_status:
            self.gp = list(cmd[8:12])
        if cmd[0] == 0x50 and not self.fail_status:
            for pin in range(4):
                base = 2 + 4 * pin
                if self.gp[pin] & 0x07 == 0:
                    if cmd[base]:
                        was = self.gp[pin] & 0x10
                        self.gp[pin] = (self.gp[pin] & ~0x10) | (0x10 if cmd[base + 1] else 0)
                        if self.wired_to and was != self.gp[pin] & 0x10 and not self.gp[pin] & 0x08:
                            self.wired_to(pin, bool(cmd[base + 1]))
                    if cmd[base + 2]:
                        self.gp[pin] = (self.gp[pin] & ~0x08) | (0x08 if cmd[base + 3] else 0)
        return len(data)

    def read(self, n: int, timeout_ms: int = 0) -> list[int]:
        if self.silent:
            return []  # hidapi: timed out
        cmd = self.written[-1]
        reply = bytearray(64)
        reply[0], reply[1] = cmd[0], self.fail_status
        if cmd[0] == 0x50:
            for pin in range(4):
                if self.gp[pin] & 0x07 != 0 and (cmd[2 + 4 * pin] or cmd[4 + 4 * pin]):
                    reply[3 + 4 * pin] = 0xEE
        return list(reply)

    def close(self) -> None:
        pass


def fake_hidapi(device: FakeMcp2221) -> types.ModuleType:
    module = types.ModuleType("hid")
    module.device = lambda: device
    module.enumerate = lambda vid=0, pid=0: [{"path": b"/dev/hidraw3", "vendor_id": vid, "product_id": pid}]
    return module


def fake_pyhidapi() -> types.ModuleType:
    """PyPI's `hid` (pyhidapi): `hid.Device` and `hid.enumerate`, no `hid.device`."""
    module = types.ModuleType("hid")
    module.Device = type("Device", (), {})
    module.enumerate = lambda vid=0, pid=0: []
    return module


# --- GenTL: the real TLSimu producer ---------------------------------------------------------------------
def tlsimu_producer() -> str:
    """genicam 1.5.0's simulated GenTL producer (skips where this genicam has none)."""
    genicam = pytest.importorskip("genicam", reason="genicam (GenTL producer TLSimu) is not installed")
    path = os.path.join(os.path.dirname(genicam.__file__), "TLSimu.cti")
    if not os.path.isfile(path):
        pytest.skip(f"this genicam release ships no TLSimu.cti ({path}); genicam==1.5.0 does")
    return path
