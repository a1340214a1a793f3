"""Live camera backends at their boundaries: GenTL against the TLSimu producer, the vendor SDKs,
pyusb and the HID sync box against faithful fakes of their APIs."""

from __future__ import annotations

import ctypes
import os
import types
from pathlib import Path

import numpy as np
import pytest

import drivers
from drivers.errors import DeviceError
from drivers.interface import decode_packets
from drivers.lucid import GenTLFrameSource, LucidFrameSource
from drivers.prophesee import PropheseeEventSource
from drivers.prophesee_usb import find_prophesee_boards
from drivers.session.reader import SessionReader
from drivers.session.writer import SessionWriter
from drivers.syncbox import SyncBox
from rig.recorder import record


def _tlsimu() -> str:
    genicam = pytest.importorskip("genicam", reason="genicam (GenTL producer TLSimu) is not installed")
    path = os.path.join(os.path.dirname(genicam.__file__), "TLSimu.cti")
    if not os.path.isfile(path):
        pytest.skip(f"this genicam release ships no TLSimu.cti ({path}); genicam==1.5.0 does")
    return path


def test_gentl_route_records_from_the_tlsimu_producer(tmp_path):
    source = GenTLFrameSource(_tlsimu(), max_frames=12, line_time_us=15.0)
    writer = SessionWriter(tmp_path / "gentl.mcap")
    with source:
        assert source.info.backend == "genicam" and source.info.width == 512 and "TLSimu" in source.info.model
        assert source.info.extra["line_time_source"] == "rig config or calibration"
        result = record(writer, source, None)
    assert result.frames.items == 12 and result.frames.error is None
    with SessionReader(tmp_path / "gentl.mcap") as s:
        frames = list(s.frames())
    assert len(frames) == 12 and frames[0].image.shape == (512, 512) and frames[0].pixel_format == "mono8"
    stamps = [f.exposure_start_ns for f in frames]
    # TLSimu makes up its timestamps (not monotonic); a real camera gives its exposure clock here.
    assert len(set(stamps)) == 12 and all(s > 0 for s in stamps) and frames[0].line_time_ns == 15_000


def test_gentl_without_a_producer_says_what_to_do(monkeypatch):
    monkeypatch.delenv("GENICAM_GENTL64_PATH", raising=False)
    with pytest.raises(DeviceError, match="GENICAM_GENTL64_PATH"):
        GenTLFrameSource()


# --- LUCID Arena SDK, faked with its documented API ------------------------------------------------
class _Node:
    def __init__(self, value=None):
        self.value = value


class _FakeArenaDevice:
    def __init__(self, width=64, height=48, n_frames=5):
        self.nodemap = {name: _Node() for name in (
            "PixelFormat", "ExposureAuto", "ExposureTime", "GainAuto", "Gain", "AcquisitionFrameRateEnable",
            "AcquisitionFrameRate", "PtpEnable", "LineSelector", "LineMode", "LineSource")}
        self.nodemap["Width"], self.nodemap["Height"] = _Node(width), _Node(height)
        self.tl_stream_nodemap = {k: _Node() for k in ("StreamBufferHandlingMode", "StreamAutoNegotiatePacketSize",
                                                        "StreamPacketResendEnable")}
        self.width, self.height, self.n_frames = width, height, n_frames
        self.k, self.requeued, self.streaming = 0, 0, False

    def start_stream(self, n):
        self.streaming = True

    def stop_stream(self):
        self.streaming = False

    def get_buffer(self, timeout=2000):
        if self.k >= self.n_frames:
            raise TimeoutError("no buffer")  # the SDK raises on timeout
        data = (ctypes.c_ubyte * (self.width * self.height))(*((np.arange(self.width * self.height) + self.k) % 256))
        buf = types.SimpleNamespace(width=self.width, height=self.height, pbytes=data, frame_id=self.k,
                                    timestamp_ns=1_000_000_000 + self.k * 50_000_000, is_incomplete=False)
        self.k += 1
        return buf

    def requeue_buffer(self, buf):
        self.requeued += 1


def _fake_arena(device):
    system = types.SimpleNamespace(device_infos=[{"model": "TRI054S-CC", "serial": "223400123", "version": "1.2"}],
                                   create_device=lambda info: [device], destroy_device=lambda: None)
    factory = types.SimpleNamespace(copy=lambda b: b, destroy=lambda b: None)
    return types.SimpleNamespace(system=types.SimpleNamespace(system=system),
                                 buffer=types.SimpleNamespace(BufferFactory=factory))


def test_lucid_backend_configures_the_camera_and_records(tmp_path):
    device = _FakeArenaDevice()
    source = LucidFrameSource("223400123", pixel_format="Mono8", exposure_us=800, fps=30, line_time_us=9.5,
                              arena=_fake_arena(device))
    writer = SessionWriter(tmp_path / "lucid.mcap")
    with source:
        nm = device.nodemap
        assert (nm["LineMode"].value, nm["LineSource"].value, nm["LineSelector"].value) == (
            "Output", "ExposureActive", "Line1")
        assert nm["PtpEnable"].value is True and nm["ExposureTime"].value == 800 and nm["ExposureAuto"].value == "Off"
        assert source.info.model == "TRI054S-CC"
        assert source.info.extra["line_time_source"] == "rig config or calibration"
        result = record(writer, source, None)
    assert result.frames.items == 5 and "TimeoutError" in result.frames.error  # the camera stopped delivering
    assert device.requeued == 5 and not device.streaming
    with SessionReader(tmp_path / "lucid.mcap") as s:
        frames = list(s.frames())
    assert frames[2].image[0, :3].tolist() == [2, 3, 4] and frames[1].exposure_start_ns == 1_050_000_000
    assert frames[0].line_time_ns == 9500 and frames[0].exposure_ns == 800_000


def test_lucid_absent_camera_and_missing_sdk():
    fake = _fake_arena(_FakeArenaDevice())
    with pytest.raises(DeviceError, match="no LUCID camera with serial 999"):
        LucidFrameSource("999", arena=fake).open()
    with pytest.raises(DeviceError, match="arena_api"):
        LucidFrameSource()


# --- Prophesee Metavision HAL, faked ----------------------------------------------------------------
class _FakeHal:
    class I_TriggerIn:  # noqa: N801 - the HAL's own name
        class Channel:
            MAIN, AUX, LOOPBACK = 0, 1, 2

    def __init__(self, payload: bytes, chunk: int = 65536):
        self.payload, self.chunk = payload, chunk
        self.enabled, self.biases, self.erc = [], {}, None
        hal = self

        class Stream:
            def __init__(self):
                self.pos, self.started = 0, False

            def start(self):
                self.started = True

            def stop(self):
                self.started = False

            def wait_next_buffer(self):
                return -1 if self.pos >= len(hal.payload) else 1

            def get_latest_raw_data(self):
                data = np.frombuffer(hal.payload[self.pos:self.pos + hal.chunk], np.uint8)
                self.pos += hal.chunk
                return data

        class Device:
            def get_i_trigger_in(self):
                return types.SimpleNamespace(enable=lambda ch: hal.enabled.append(ch) or True)

            def get_i_ll_biases(self):
                return types.SimpleNamespace(set=lambda k, v: hal.biases.__setitem__(k, v) or True)

            def get_i_erc_module(self):
                return types.SimpleNamespace(enable=lambda on: None, set_cd_event_rate=lambda r: setattr(hal, "erc", r))

            def get_i_geometry(self):
                return types.SimpleNamespace(get_width=lambda: 1280, get_height=lambda: 720)

            def get_i_hw_identification(self):
                return types.SimpleNamespace(get_serial=lambda: "00ca0009",
                                             get_system_info=lambda: {"System Name": "EVK4"})

            def get_i_events_stream(self):
                return Stream()

        self.DeviceDiscovery = types.SimpleNamespace(open=lambda serial: Device() if serial in ("", "00ca0009")
                                                     else None)


def test_prophesee_backend_streams_raw_evt3_untouched(prophesee_dir, tmp_path):
    raw = prophesee_dir / "event_camera_codecs__evt3_trigger_1280x720.raw"
    header = drivers.read_raw_header(raw)
    hal = _FakeHal(raw.read_bytes()[header.data_offset:], chunk=10_001)
    source = PropheseeEventSource(biases={"bias_diff_on": 12}, erc_rate=20e6, hal=hal)
    writer = SessionWriter(tmp_path / "evk4.mcap")
    with source:
        assert hal.enabled == [0] and hal.biases == {"bias_diff_on": 12} and hal.erc == 20_000_000
        assert (source.info.serial, source.info.width, source.info.model) == ("00ca0009", 1280, "EVK4")
        result = record(writer, None, source)
    assert result.events.error is None
    with SessionReader(tmp_path / "evk4.mcap") as s:
        decoded = list(decode_packets(s.packets()))
    want = drivers.read_events(raw)
    np.testing.assert_array_equal(np.concatenate([d.cd for d in decoded]), want.cd)
    np.testing.assert_array_equal(np.concatenate([d.triggers for d in decoded]), want.triggers)


def test_prophesee_absent_camera_and_missing_hal():
    with pytest.raises(DeviceError, match="no Prophesee camera with serial 42"):
        PropheseeEventSource("42", hal=_FakeHal(b"")).open()
    with pytest.raises(DeviceError, match="OpenEB"):
        PropheseeEventSource()


# --- pyusb discovery with a fake libusb backend -------------------------------------------------------
class _FakeUsbBackend:
    """The subset of pyusb's IBackend that device enumeration uses."""

    def __init__(self, devices):
        self.devices = devices

    def enumerate_devices(self):
        return iter(self.devices)

    def get_device_descriptor(self, dev):
        return dev


def _descriptor(vid, pid, speed, bus=2, address=7):
    return types.SimpleNamespace(bLength=18, bDescriptorType=1, bcdUSB=0x0300, bDeviceClass=0xFF, bDeviceSubClass=0,
                                 bDeviceProtocol=0, bMaxPacketSize0=9, idVendor=vid, idProduct=pid, bcdDevice=0x0100,
                                 iManufacturer=1, iProduct=2, iSerialNumber=3, bNumConfigurations=1, address=address,
                                 bus=bus, port_number=1, port_numbers=(1,), speed=speed)


def test_usb_discovery_finds_boards_and_says_what_is_wrong():
    backend = _FakeUsbBackend([_descriptor(0x04B4, 0x00F5, 4), _descriptor(0x03FD, 0x5832, 3, address=9),
                               _descriptor(0x8086, 0x1234, 4)])
    boards = find_prophesee_boards(backend=backend, accessible=lambda bus, address: address == 7)
    assert [b.model for b in boards] == ["EVK4", "EVK2"]
    evk4, evk2 = boards
    assert not any("USB 3 port" in p for p in evk4.problems) and not any("permission" in p for p in evk4.problems)
    assert any("USB 3 port" in p for p in evk2.problems) and any("udev" in p for p in evk2.problems)
    assert "bus 2 address 9" in evk2.describe() and "high speed" in evk2.describe()


# --- HID sync box, against a fake device that records the reports ----------------------------------------
class _FakeMcp2221:
    def __init__(self, fail_status=0, present=True):
        self.written, self.fail_status, self.present = [], fail_status, present
        self.gpio = [0x00, 0x00, 0x00, 0x00]

    def open(self, vid, pid):
        if not self.present or (vid, pid) != (0x04D8, 0x00DD):
            raise OSError("open failed")

    def write(self, data):
        assert len(data) == 65 and data[0] == 0
        self.written.append(bytes(data[1:]))
        return len(data)

    def read(self, n, timeout_ms=0):
        cmd = self.written[-1]
        reply = bytearray(64)
        reply[0], reply[1] = cmd[0], self.fail_status
        if cmd[0] == 0x61:
            reply[22:26] = bytes([0x01, 0x02, 0x03, 0x00])  # GP0 dedicated, GP1/GP2 alternate, GP3 GPIO
        return list(reply)

    def close(self):
        pass


def _hid(device):
    return types.SimpleNamespace(device=lambda: device, enumerate=lambda vid, pid: [{"path": b"/dev/hidraw3"}])


def test_sync_box_sends_the_datasheet_commands():
    dev = _FakeMcp2221()
    with SyncBox(pin=0, hid_module=_hid(dev)) as box:
        box.pulse(width_ms=1)
    get_sram, set_sram, high, low = dev.written
    assert get_sram[0] == 0x61
    assert set_sram[0] == 0x60 and set_sram[7] == 0x80 and list(set_sram[8:12]) == [0x00, 0x02, 0x03, 0x00]
    assert high[0] == 0x50 and (high[2], high[3]) == (1, 1) and (low[2], low[3]) == (1, 0)
    assert not any(high[6:18]) and len(box.host_times_ns) == 2


def test_sync_box_errors_are_actionable():
    with pytest.raises(DeviceError, match="udev rule"):
        SyncBox(hid_module=_hid(_FakeMcp2221(present=False))).open()
    with pytest.raises(DeviceError, match="status 0x01"):
        SyncBox(hid_module=_hid(_FakeMcp2221(fail_status=1))).open()
    with pytest.raises(ValueError, match="pin"):
        SyncBox(pin=4, hid_module=_hid(_FakeMcp2221()))


def test_devices_command_lists_every_kind(capsys):
    from rig.cli import main

    assert main(["devices", "--cti", str(Path(_tlsimu()))]) == 0
    out = capsys.readouterr().out
    assert "TLSimu" in out and "prophesee:" in out and "sync_box:" in out
