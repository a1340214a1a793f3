"""USB HID sync box: an MCP2221A (04d8:00dd) whose GPIO pin pulses both cameras' trigger inputs.

It marks the start and stop of a recording in both streams (the event camera time-stamps the edge on
its Trigger In, the RS camera on a line input), so calibration can bound the clock offset. Every
command is a 64-byte HID report on 1 ms USB frames: expect about a millisecond of latency and
jitter. That is fine for a marker both sensors time-stamp themselves, and useless as a frame clock.

Commands (MCP2221A datasheet, and Linux drivers/hid/hid-mcp2221.c):
* 0x60 SET SRAM SETTINGS: byte 7 bit 7 = load a new GPIO configuration from bytes 8..11
  (per pin: bits 2..0 function, 0 = GPIO; bit 3 direction, 0 = output; bit 4 output value).
* 0x50 SET GPIO: per pin n, bytes 2+4n..5+4n = alter value, value, alter direction, direction.
Replies echo the command in byte 0 and give the status in byte 1 (0 = success).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

from drivers.errors import DeviceError

__all__ = ["MCP2221_PID", "MCP2221_VID", "SyncBox", "find_sync_boxes"]

MCP2221_VID, MCP2221_PID = 0x04D8, 0x00DD
_SET_GPIO, _SET_SRAM = 0x50, 0x60
_NOT_GPIO = 0xEE
_REPORT = 64


def _hid_module(hid_module):
    if hid_module is not None:
        return hid_module
    try:
        import hid  # the hidapi wheel (libusb backend); `hidraw` keeps the kernel driver bound
    except ImportError as error:
        if "Unable to load" in str(error):  # the PyPI package `hid` (ctypes), looking for a system libhidapi
            raise DeviceError(f"sync box: {HID_SHADOW}") from None
        raise DeviceError("sync box: the hidapi package is not installed (pip install hidapi)") from None
    return _check_hidapi(hid)


# PyPI's `hid` (pyhidapi) installs a module of the same name as hidapi's, with `hid.Device`
# instead of `hid.device`; with both installed, whichever was installed last wins.
HID_SHADOW = ("the `hid` module imported is the PyPI package 'hid' (pyhidapi, hid.Device), not hidapi's "
              "(hid.device): pip uninstall hid, then pip install --force-reinstall hidapi")


def _check_hidapi(module):  # noqa: ANN001, ANN202 - a module
    if not hasattr(module, "device"):
        raise DeviceError(f"sync box: {HID_SHADOW}" if hasattr(module, "Device") else
                          f"sync box: the `hid` module at {getattr(module, '__file__', '?')} is not hidapi's")
    return module


def find_sync_boxes(hid_module=None) -> list[dict]:
    """Connected MCP2221A sync boxes (hidapi's enumerate entries)."""
    return list(_hid_module(hid_module).enumerate(MCP2221_VID, MCP2221_PID))


@dataclass
class SyncBox:
    """One MCP2221A; `pin` (0..3) drives the trigger lines.

    The GP settings are kept here, never read back from the chip and written again: SRAM
    read-back does not reflect what SET GPIO changed since, so a read-modify-write of the SRAM
    settings can revert other pins (the Linux hid-mcp2221 driver caches them the same way).

    Args:
        hid_module: the hidapi module (tests pass a fake that records reports).
        path: a specific device from `find_sync_boxes()`; default the first.
        gp_settings: GP0..GP3 settings written only if `pin` is not a GPIO yet (SET SRAM writes all four):
            per pin bits 2..0 function (0 = GPIO), bit 3 direction (1 = input), bit 4 output value.
    """

    pin: int = 0
    hid_module: object = None
    path: bytes | None = None
    host_times_ns: list[int] = field(default_factory=list)
    gp_settings: tuple[int, int, int, int] = (0x08, 0x08, 0x08, 0x08)
    timeout_ms: int = 1000

    def __post_init__(self) -> None:
        if not 0 <= self.pin <= 3:
            raise ValueError(f"SyncBox: pin must be 0..3 (GP0..GP3), not {self.pin}")
        self._hid = _hid_module(self.hid_module)
        self._dev = None
        self._gp = list(self.gp_settings)
        self._gp[self.pin] = 0x00  # GPIO function, output, low

    def open(self) -> None:
        dev = self._hid.device()
        try:
            if self.path is not None:
                dev.open_path(self.path)
            else:
                dev.open(MCP2221_VID, MCP2221_PID)
        except OSError:
            raise DeviceError("sync box (MCP2221A 04d8:00dd) not found or not accessible: plug it in, and add a "
                              'udev rule ATTRS{idVendor}=="04d8", ATTRS{idProduct}=="00dd", MODE="0666"') from None
        self._dev = dev
        try:
            self._drive(False, direction=True)  # already a GPIO: make it an output, low
        except _NotGpio:
            self._command([_SET_SRAM, 0, 0, 0, 0, 0, 0, 0x80, *self._gp])  # all four pins, from the local copy
            self._drive(False, direction=True)

    def close(self) -> None:
        if self._dev is not None:
            self._dev.close()
            self._dev = None

    def __enter__(self) -> SyncBox:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def set_level(self, high: bool) -> int:
        """Drive the pin; returns the host time (ns) just before the command went out."""
        t = time.time_ns()  # the host clock frames and packets are stamped with
        self._drive(high)
        self.host_times_ns.append(t)
        return t

    def _drive(self, high: bool, *, direction: bool = False) -> None:
        """SET GPIO for our pin only: its value, and with `direction` its direction (output)."""
        report = [0] * 18
        report[0] = _SET_GPIO
        base = 2 + 4 * self.pin
        report[base], report[base + 1] = 1, int(bool(high))
        if direction:
            report[base + 2], report[base + 3] = 1, 0
        reply = self._command(report)
        if reply[base + 1] == _NOT_GPIO:
            if direction:
                raise _NotGpio
            raise DeviceError(f"sync box: GP{self.pin} is not configured as a GPIO")
        self._gp[self.pin] = (self._gp[self.pin] & ~0x10) | (0x10 if high else 0)

    def pulse(self, width_ms: float = 5.0) -> int:
        """A marker pulse (rising then falling edge); returns the host time of the rising command."""
        t = self.set_level(True)
        time.sleep(width_ms / 1000)
        self.set_level(False)
        return t

    def marker(self, rs_source: object = None, *, wait_s: float = 1.0) -> Callable[[str], tuple[int, int]]:
        """The recorder's `markers` callback: pulse, then wait for the RS camera's own stamp of that pulse.

        An RS source that time-stamps its sync line (`sync_edges`, a `drivers.genicam.LineEdgeLog`:
        LUCID with `sync_line`) reports the edge a frame or two later, from its frame loop on the
        recorder's thread; up to `wait_s` is waited for it (the recorder's queues hold seconds).
        Returns (host time ns, RS time ns or 0 where the camera gave none).
        """
        edges = getattr(rs_source, "sync_edges", None)

        def mark(label: str) -> tuple[int, int]:
            seen = edges.count() if edges is not None else 0
            host = self.pulse()
            deadline = time.monotonic() + (wait_s if edges is not None else 0.0)
            while edges is not None and edges.count() == seen and time.monotonic() < deadline:
                time.sleep(0.002)
            new = edges.since(seen) if edges is not None else []
            return host, (new[0] if new else 0)

        return mark

    def _command(self, payload: list[int]) -> bytes:
        if self._dev is None:
            raise DeviceError("sync box: call open() first")
        report = bytes(payload) + bytes(_REPORT - len(payload))
        try:
            self._dev.write(b"\x00" + report)  # report id 0, then the 64-byte report
            reply = bytes(self._dev.read(_REPORT, self.timeout_ms))
        except (OSError, ValueError) as error:  # hidapi: device gone, or not open
            raise DeviceError(f"sync box: command 0x{payload[0]:02x} failed: {error}") from None
        if not reply:
            raise DeviceError(f"sync box: no reply to command 0x{payload[0]:02x} within {self.timeout_ms} ms "
                              "(unplugged, or not an MCP2221A?)")
        if len(reply) < 2 or reply[0] != payload[0]:
            raise DeviceError(f"sync box: bad reply to command 0x{payload[0]:02x} (is it an MCP2221A?)")
        if reply[1] != 0:
            raise DeviceError(f"sync box: command 0x{payload[0]:02x} failed with status 0x{reply[1]:02x}")
        return reply


class _NotGpio(Exception):
    """The pin's function is not GPIO (SET GPIO answered 0xEE)."""
