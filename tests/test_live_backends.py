"""Live camera backends at their boundaries: GenTL against the TLSimu producer; the vendor SDKs, pyusb
and the HID sync box against fakes of each supported version's real API (tests/sdk_fakes.py).
The contract every backend keeps is tests/test_backend_contract.py; here, each SDK's own pitfalls."""

from __future__ import annotations

import glob
import os
import sys
import tempfile
import threading
import time
import types
from pathlib import Path

import numpy as np
import pytest
from sdk_fakes import (
    EXPOSURE_STEP_US,
    OPENEB_VERSIONS,
    FakeArenaDevice,
    FakeHal,
    FakeMcp2221,
    fake_arena,
    fake_hidapi,
    fake_pyhidapi,
    tlsimu_producer,
)

import drivers
import drivers.prophesee
from drivers.errors import DeviceError
from drivers.genicam import GenTLFrameSource, GenTLOptions
from drivers.interface import EventEncoding, decode_packets
from drivers.lucid import LucidFrameSource, LucidOptions
from drivers.prophesee import PropheseeEventSource, PropheseeOptions
from drivers.prophesee_usb import find_prophesee_boards
from drivers.session.reader import SessionReader
from drivers.session.writer import SessionWriter
from drivers.syncbox import SyncBox
from rig.recorder import record

pytestmark = [pytest.mark.hardware_fake]


# --- GenTL through harvesters ---------------------------------------------------------------------------
def test_gentl_route_records_from_the_tlsimu_producer_and_says_what_it_could_not_set(tmp_path):
    source = GenTLFrameSource(tlsimu_producer(), GenTLOptions(max_frames=12, line_time_us=15.0, exposure_us=900.0,
                                                      ptp_timeout_s=0.1))
    writer = SessionWriter(tmp_path / "gentl.mcap")
    with pytest.warns(UserWarning, match="not configured") as caught:
        source.open()
    try:
        assert source.info.backend == "genicam" and source.info.width == 512 and "TLSimu" in source.info.model
        assert source.info.live and source.info.extra["line_time_source"] == "rig config or calibration"
        missing = source.info.extra["not_configured"]
        assert "ExposureTime" in missing and "ExposureActive" in missing and "PtpEnable" in missing
        result = record(writer, source, None)
    finally:
        source.close()
    assert "ExposureActive" in str(caught[0].message)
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


# --- LUCID arena_api --------------------------------------------------------------------------------------
def _lucid(device: FakeArenaDevice, **options) -> LucidFrameSource:
    return LucidFrameSource("223400123", LucidOptions(**{"pixel_format": "Mono8", "ptp_timeout_s": 1.0, **options}),
                            arena=fake_arena(device))


@pytest.mark.parametrize("version", ["2.0.1", "1.0"])  # buffers with pdata only / with pbytes
def test_lucid_backend_configures_the_camera_and_records(tmp_path, version):
    device = FakeArenaDevice(version)
    source = _lucid(device, exposure_us=800, fps=30, line_time_us=9.5)
    writer = SessionWriter(tmp_path / "lucid.mcap")
    with source:
        nm = device.nodemap
        assert (nm["LineSelector"].value, nm["LineMode"].value, nm["LineSource"].value) == (
            "Line1", "Output", "ExposureActive")
        assert nm["PtpEnable"].value is True and nm["ExposureAuto"].value == "Off"
        assert nm["AcquisitionFrameRate"].value == 30 and source.info.extra["PtpStatus"] == "Slave"
        assert source.info.model == "TRI054S-CC" and source.info.live
        assert source.info.extra["line_time_source"] == "rig config or calibration"
        result = record(writer, source, None)
    assert result.frames.items == 5 and "TimeoutError" in result.frames.error  # the camera stopped delivering
    assert device.requeued == 5 and not device.streaming
    with SessionReader(tmp_path / "lucid.mcap") as s:
        frames = list(s.frames())
    assert frames[2].image[0, :3].tolist() == [2, 3, 4] and frames[1].exposure_start_ns == 1_050_000_000
    # the exposure the camera took (its 9.53 us step), not the one asked for
    taken = round(800 / EXPOSURE_STEP_US) * EXPOSURE_STEP_US
    assert frames[0].line_time_ns == 9500 and frames[0].exposure_ns == round(taken * 1000) != 800_000


def test_lucid_sets_the_frame_rate_before_a_long_exposure_and_names_the_range():
    device = FakeArenaDevice()  # 10 fps, 5 ms now: 45 ms fits only once the rate is 20 fps
    with _lucid(device, exposure_us=45_000, fps=20) as source:
        assert float(source.info.extra["ExposureTime"]) == pytest.approx(45_000, abs=EXPOSURE_STEP_US)
    device = FakeArenaDevice()
    with pytest.raises(DeviceError, match=r"ExposureTime = 40000 is outside 20\.\.33183.* at 30 fps"):
        _lucid(device, exposure_us=40_000, fps=30).open()


def test_lucid_lowers_a_long_exposure_before_raising_the_rate():
    device = FakeArenaDevice()
    device.nodemap["ExposureTime"].value = 90_000.0  # at 10 fps: 60 fps is out of reach until it is shorter
    with _lucid(device, exposure_us=1000, fps=60):
        assert device.nodemap["AcquisitionFrameRate"].value == 60


def test_lucid_exposure_active_needs_a_line_that_can_output():
    with _lucid(device := FakeArenaDevice(), exposure_active_line="Line2"):
        assert device.lines.mode["Line2"] == "Output" and device.lines.source["Line2"] == "ExposureActive"
    with pytest.raises(DeviceError, match="Line0 cannot output ExposureActive.*lines that can: Line1, Line2, Line3"):
        _lucid(FakeArenaDevice(), exposure_active_line="Line0").open()


def test_lucid_waits_for_the_ptp_lock_and_warns_when_it_does_not_come():
    start = time.monotonic()
    with pytest.warns(UserWarning, match="PTP not locked after 0.2 s .PtpStatus Listening"):
        source = _lucid(FakeArenaDevice(ptp_lock_s=None), ptp_timeout_s=0.2)
        source.open()
    assert time.monotonic() - start >= 0.2 and source.info.extra["PtpStatus"] == "Listening"
    source.close()


def test_lucid_absent_camera_and_missing_sdk():
    with pytest.raises(DeviceError, match="no LUCID camera with serial 999"):
        LucidFrameSource("999", arena=fake_arena(FakeArenaDevice())).open()
    with pytest.raises(DeviceError, match="arena_api"):
        LucidFrameSource()


def test_lucid_busy_camera_is_one_line_not_the_sdks_exception():
    arena = fake_arena(FakeArenaDevice())

    def busy(info):  # what Arena raises for a camera another program holds
        raise RuntimeError("GenICam::AccessException: device is opened by another application\n  at line 42")

    arena.system.system.create_device = busy
    with pytest.raises(DeviceError, match=r"^LUCID TRI054S-CC: cannot open it: GenICam::AccessException.*another") as e:
        LucidFrameSource(arena=arena).open()
    assert "\n" not in str(e.value)


def test_lucid_time_stamps_the_sync_box_pulses_on_its_sync_line(tmp_path):
    # The box pulses Line0; the camera sends a Line0RisingEdge event with the edge's time on its own
    # clock, and the recorder stores it beside the host time: a marker both clocks stamped.
    device = FakeArenaDevice(n_frames=40, period_s=0.02)
    edges: list[int] = []

    def wire(pin: int, high: bool) -> None:  # GP0 drives the camera's opto input
        if high:
            edges.append(device.camera_ns())
            device.events.edge("Line0", edges[-1])

    source = _lucid(device, sync_line="Line0")
    with SyncBox(pin=0, hid_module=fake_hidapi(FakeMcp2221(gp=(0x08,) * 4, wired_to=wire))) as box, source:
        nm = device.nodemap
        assert nm["EventSelector"].value == "Line0RisingEdge" and nm["EventNotification"].value == "On"
        assert source.info.extra["sync_line"] == "Line0"
        result = record(SessionWriter(tmp_path / "marked.mcap"), source, None, duration_s=0.3,
                        markers=box.marker(source))
    with SessionReader(tmp_path / "marked.mcap") as s:
        markers = s.sync_marker_records()
        first_frame = next(iter(s.frames())).exposure_start_ns
    assert [m.label for m in markers] == ["start", "stop"] and len(edges) == 2
    assert [m.rs_time_ns for m in markers] == edges == [m["rs_time_ns"] for m in result.markers]
    assert 0 < edges[0] - first_frame < 0.2e9 and not device.events.initialized  # events engine shut down


def test_lucid_sync_line_needs_an_input_with_an_edge_event():
    with pytest.raises(DeviceError, match=r"no Line1RisingEdge event \(EventSelector offers ExposureEnd, Line0"):
        _lucid(FakeArenaDevice(), sync_line="Line1", exposure_active_line="Line2").open()
    with pytest.raises(ValueError, match="sync_line Line1 is the exposure_active_line"):
        LucidOptions(sync_line="Line1")


def test_sync_box_marker_without_an_rs_stamp_is_host_time_only():
    # A camera that does not time-stamp its sync line (or the GenTL route): the event side alone.
    with SyncBox(pin=0, hid_module=fake_hidapi(FakeMcp2221(gp=(0x08,) * 4))) as box:
        host, rs = box.marker(object())("start")
    assert rs == 0 and abs(host - time.time_ns()) < 5e9


# --- Prophesee Metavision HAL ------------------------------------------------------------------------------
def _stream_all(source: PropheseeEventSource, hal: FakeHal) -> list:
    """Read a live stream until the fake has sent its payload, then close (as a recording's end does)."""
    packets: list = []
    reader = threading.Thread(target=lambda: packets.extend(source.packets()), daemon=True)
    reader.start()
    deadline = time.monotonic() + 20
    while hal.stream.pos < len(hal.payload) and time.monotonic() < deadline:
        time.sleep(0.01)
    source.close()
    reader.join(5)
    assert not reader.is_alive()
    return packets


@pytest.mark.parametrize("version", OPENEB_VERSIONS)
def test_prophesee_streams_a_real_recording_untouched_with_every_openeb(prophesee_dir, version, monkeypatch):
    monkeypatch.setattr(drivers.prophesee, "ROTATE_BYTES", 50_000)  # several log files in one stream
    raw = prophesee_dir / "event_camera_codecs__evt3_trigger_1280x720.raw"
    header = drivers.read_raw_header(raw)
    hal = FakeHal(version, raw.read_bytes()[header.data_offset:], chunk=10_001)
    before = set(glob.glob(os.path.join(tempfile.gettempdir(), "rig-prophesee-*")))
    source = PropheseeEventSource(options=PropheseeOptions(biases={"bias_diff_on": 12}, erc_rate=20e6), hal=hal)
    source.open()
    assert hal.enabled == [0] and hal.biases["bias_diff_on"] == 12 and hal.erc_rate == 20_000_000
    assert (source.info.serial, source.info.width, source.info.encoding) == ("00ca0009", 1280, EventEncoding.EVT3)
    packets = _stream_all(source, hal)
    assert b"".join(p.data for p in packets) == hal.payload and hal.wait_calls == 0
    want = drivers.read_events(raw)
    decoded = list(decode_packets(packets))
    np.testing.assert_array_equal(np.concatenate([d.cd for d in decoded]), want.cd)
    np.testing.assert_array_equal(np.concatenate([d.triggers for d in decoded]), want.triggers)
    assert set(glob.glob(os.path.join(tempfile.gettempdir(), "rig-prophesee-*"))) == before  # logs removed


@pytest.mark.parametrize("version", ["4.6", "5.1"])
def test_prophesee_log_header_ends_at_its_end_line_not_at_data_that_looks_like_one(version):
    payload = b"%\n% x\n" + bytes(range(256)) * 40  # the stream's first words happen to read as header lines
    hal = FakeHal(version, payload, chunk=3000)
    source = PropheseeEventSource(hal=hal)
    source.open()
    assert b"".join(p.data for p in _stream_all(source, hal)) == payload


@pytest.mark.parametrize("version", OPENEB_VERSIONS)
def test_prophesee_silent_camera_is_polled_and_close_ends_the_stream(version):
    hal = FakeHal(version, silent=True)
    source = PropheseeEventSource(hal=hal)
    source.open()
    packets: list = []
    reader = threading.Thread(target=lambda: packets.extend(source.packets()), daemon=True)
    reader.start()
    time.sleep(0.2)
    source.close()
    reader.join(2)
    assert not reader.is_alive() and packets == [] and hal.wait_calls == 0 and not hal.stream.started


def test_prophesee_model_name_and_encoding_come_from_the_hal():
    with PropheseeEventSource(hal=FakeHal("5.1", encoding="EVT21")) as source:
        assert source.info.model == "Prophesee IMX636" and source.info.encoding == EventEncoding.EVT21
        assert source.info.extra["hal Sensor Name"] == "IMX636" and "System Name" not in str(source.info.extra)
    with pytest.raises(DeviceError, match="streams 'EVT4'; supported: evt2, evt21, evt3"):
        PropheseeEventSource(hal=FakeHal("5.1", encoding="EVT4")).open()


@pytest.mark.parametrize("options, problem", [
    ({"biases": {"bias_dif_on": 10}}, "no bias 'bias_dif_on'; it has: bias_diff, bias_diff_off, bias_diff_on"),
    ({"biases": {"bias_diff_on": 500}}, "bias_diff_on = 500 is outside its range -85..140"),
    ({"erc_rate": 2e9}, "erc_rate = 2000000000 is outside the camera's range 0..1000000000 events/s"),
])
def test_prophesee_bias_and_erc_errors_name_the_setting_and_its_range(options, problem):
    with pytest.raises(DeviceError, match=problem) as info:
        PropheseeEventSource(options=PropheseeOptions(**options), hal=FakeHal("4.6")).open()
    assert "\n" not in str(info.value)


def test_prophesee_absent_camera_and_missing_hal():
    with pytest.raises(DeviceError, match="no Prophesee camera with serial 42"):
        PropheseeEventSource("42", hal=FakeHal("5.1")).open()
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
                               _descriptor(0x04B4, 0x00F4, 0, address=11), _descriptor(0x8086, 0x1234, 4)])
    boards = find_prophesee_boards(backend=backend, accessible=lambda bus, address: address in (7, 11))
    assert [b.model for b in boards] == ["EVK4", "EVK2", "EVK3"]
    evk4, evk2, evk3 = boards
    assert not any("USB 3 port" in p for p in evk4.problems) and not any("permission" in p for p in evk4.problems)
    assert any("USB 3 port" in p for p in evk2.problems) and any("udev" in p for p in evk2.problems)
    assert "bus 2 address 9" in evk2.describe() and "high speed" in evk2.describe()
    # pyusb's SPEED_UNKNOWN (0): the OS did not say; not a slow link
    assert not any("USB 3 port" in p for p in evk3.problems) and "unknown speed" in evk3.describe()


# --- HID sync box (MCP2221A) -----------------------------------------------------------------------------
def test_sync_box_drives_its_pin_without_touching_the_others():
    dev = FakeMcp2221(gp=(0x08, 0x02, 0x08, 0x10))  # GP0 a GPIO input; GP3 a GPIO output driven high
    with SyncBox(pin=0, hid_module=fake_hidapi(dev)) as box:
        box.pulse(width_ms=1)
    assert [c[0] for c in dev.written] == [0x50, 0x50, 0x50]  # SET GPIO only: no SRAM read, no SRAM write
    setup, high, low = dev.written
    assert (setup[2], setup[3], setup[4], setup[5]) == (1, 0, 1, 0)  # GP0: value low, direction output
    assert (high[2], high[3]) == (1, 1) and (low[2], low[3]) == (1, 0) and not any(high[6:18])
    assert dev.gp == [0x00, 0x02, 0x08, 0x10] and len(box.host_times_ns) == 2


def test_sync_box_makes_its_pin_a_gpio_from_the_settings_it_keeps():
    dev = FakeMcp2221(gp=(0x01, 0x02, 0x08, 0x00))  # GP0 in its dedicated function
    with SyncBox(pin=0, hid_module=fake_hidapi(dev), gp_settings=(0x08, 0x02, 0x08, 0x00)):
        pass
    assert [c[0] for c in dev.written] == [0x50, 0x60, 0x50] and 0x61 not in [c[0] for c in dev.written]
    assert dev.written[1][7] == 0x80 and list(dev.written[1][8:12]) == [0x00, 0x02, 0x08, 0x00]


def test_sync_box_errors_are_actionable(monkeypatch):
    with pytest.raises(DeviceError, match="udev rule"):
        SyncBox(hid_module=fake_hidapi(FakeMcp2221(present=False))).open()
    with pytest.raises(DeviceError, match="status 0x01"):
        SyncBox(hid_module=fake_hidapi(FakeMcp2221(fail_status=1))).open()
    with pytest.raises(DeviceError, match="no reply to command 0x50 within 1000 ms"):
        SyncBox(hid_module=fake_hidapi(FakeMcp2221(silent=True))).open()
    with pytest.raises(ValueError, match="pin"):
        SyncBox(pin=4, hid_module=fake_hidapi(FakeMcp2221()))
    monkeypatch.setitem(sys.modules, "hid", fake_pyhidapi())  # PyPI's `hid` shadowing hidapi's module
    with pytest.raises(DeviceError, match="PyPI package 'hid'.*pip uninstall hid"):
        SyncBox()


# --- rig devices ------------------------------------------------------------------------------------------
def test_devices_command_lists_every_kind(capsys):
    from rig.cli import main

    assert main(["devices", "--cti", str(Path(tlsimu_producer()))]) == 0
    out = capsys.readouterr().out
    assert "TLSimu" in out and "prophesee:" in out and "sync_box:" in out


def test_devices_does_not_hang_on_a_silent_sdk(monkeypatch):
    from rig.devices import list_devices

    class SilentSystem:
        @property
        def device_infos(self):
            time.sleep(30)  # a GigE discovery that never comes back
            return []

    pkg = types.ModuleType("arena_api")
    pkg.system = types.ModuleType("arena_api.system")
    pkg.system.system = SilentSystem()
    monkeypatch.setitem(sys.modules, "arena_api", pkg)
    monkeypatch.setitem(sys.modules, "arena_api.system", pkg.system)
    start = time.monotonic()
    found = list_devices(cti="/nonexistent.cti", timeout_s=0.5)
    assert time.monotonic() - start < 3
    assert found["lucid"]["status"] == "no answer" and "did not answer within 0.5 s" in found["lucid"]["missing"][0]
    assert found["prophesee"]["status"] != "no answer" and found["sync_box"]["status"] != "no answer"


def test_gentl_route_sets_what_the_nodes_offer_and_refuses_the_rest():
    source = GenTLFrameSource(tlsimu_producer(), GenTLOptions(pixel_format="Mono8", exposure_active_line=None,
                                                              ptp=False, max_frames=1))
    with pytest.warns(UserWarning, match="not configured"):
        source.open()
    try:
        assert source.info.extra["PixelFormat"] == "Mono8" and "PtpEnable" not in source.info.extra["not_configured"]
    finally:
        source.close()
    with pytest.raises(DeviceError, match="PixelFormat = 'YUV9' is not offered; allowed: Mono8, Mono8Signed"):
        GenTLFrameSource(tlsimu_producer(), GenTLOptions(pixel_format="YUV9")).open()
