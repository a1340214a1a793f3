"""`rig record/simulate --view`: a live view in rerun that shows samples and never slows the recording."""

from __future__ import annotations

import socket
import sys
import threading
import time

import numpy as np
import pytest

from drivers.interface import EventEncoding, EventPacket, RSFrame, decode_packets
from drivers.session.reader import SessionReader
from drivers.sim import EventCameraConfig, RSCameraConfig, SimConfig, SimRig
from rig.cli import main
from rig.live_view import LiveView, _decode_window, event_preview, frame_preview
from rig.simulate import simulate_session
from rig.viewer_target import viewer_target

SIM = ["--duration", "0.3", "--rs-size", "160x96", "--ev-size", "150x100"]
CONFIG = SimConfig(rs=RSCameraConfig(width=160, height=96), events=EventCameraConfig(width=150, height=100), seed=3)


def _rrd_rows(path) -> dict[str, int]:
    import rerun.chunk as rch

    rows: dict[str, int] = {}
    for chunk in rch.RrdReader(str(path)).stream().to_chunks():
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    return rows


def _session(path) -> tuple[dict[str, int], bytes]:
    with SessionReader(path) as s:
        return s.topic_counts(), b"".join(p.data for p in s.packets())


def test_simulate_with_a_view_writes_it_and_records_the_same_session(tmp_path):
    rrd = tmp_path / "view.rrd"
    assert main(["--quiet", "simulate", "--out", str(tmp_path / "viewed.mcap"), *SIM, "--view", str(rrd)]) == 0
    assert main(["--quiet", "simulate", "--out", str(tmp_path / "plain.mcap"), *SIM]) == 0
    rows = _rrd_rows(rrd)
    assert rows["/rs/image"] >= 1 and rows["/events/frame"] >= 1 and rows["/events/rate"] >= 1, rows
    assert rows["/drops/frames"] >= 1 and rows["/drops/events"] >= 1 and "/drops/live_view" in rows, rows
    viewed, plain = _session(tmp_path / "viewed.mcap"), _session(tmp_path / "plain.mcap")
    assert viewed[0] == plain[0] and viewed[1] == plain[1]  # the view changed nothing in the recording


def _items(n: int) -> list[object]:
    """Frames and packets alternating, 1 ms of host time apart."""
    image = np.zeros((96, 160), np.uint8)
    packet = next(iter(SimRig(CONFIG).event_packets(0.01)))
    out: list[object] = []
    for k in range(n):
        host = 1_000_000 * (k + 1)
        out.append(RSFrame(image=image, pixel_format="mono8", bit_depth=8, frame_id=k, exposure_start_ns=host,
                           exposure_ns=1000, line_time_ns=10, host_time_ns=host) if k % 2 else
                   EventPacket(data=packet.data, seq=k, width=150, height=100, host_time_ns=host,
                               encoding=EventEncoding.EVT3))
    return out


def test_a_stalled_view_never_blocks_the_offering_thread_or_the_recorder(tmp_path, monkeypatch):
    every_item = 1e6  # samples due per second: every frame, and a window of packets from each packet on
    view = LiveView(viewer_target(rrd=tmp_path / "stalled.rrd"), frame_hz=every_item, event_hz=every_item).start()
    release, stuck = threading.Event(), threading.Event()

    def stalled_log(entity, archetype) -> None:
        stuck.set()
        release.wait()

    monkeypatch.setattr(view, "_log", stalled_log)
    items = _items(10_000)
    start = time.perf_counter()
    for item in items:
        view.offer(item)
    offered_s = time.perf_counter() - start
    try:
        assert stuck.wait(5) and offered_s < 1.0, offered_s
        # 5,000 frames and 500 windows of 10 packets: the queues hold 2 of each, one is in the stalled log call.
        assert view.dropped["frames"] >= 4990 and view.dropped["events"] >= 490, view.dropped
        viewed = simulate_session(tmp_path / "viewed.mcap", CONFIG, 0.3, view=view.offer)  # a hang here fails
    finally:
        release.set()
        view.close()
    plain = simulate_session(tmp_path / "plain.mcap", CONFIG, 0.3)
    for mine, theirs in ((viewed.frames, plain.frames), (viewed.events, plain.events)):
        assert (mine.items, mine.dropped, mine.bytes) == (theirs.items, 0, theirs.bytes)
    assert _session(tmp_path / "viewed.mcap") == _session(tmp_path / "plain.mcap")
    assert view.error is None


@pytest.mark.parametrize("command", [["simulate"], ["record", "--rs", "sim", "--ev", "sim"]])
def test_view_without_a_display_is_one_line_before_any_file(command, tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(sys, "platform", "linux")
    assert main([*command, "--out", str(tmp_path / "s.mcap"), *SIM, "--view"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no display" in err and "--view FILE.rrd" in err, err
    assert not list(tmp_path.iterdir())


def test_view_with_no_viewer_at_the_address_is_one_line_before_any_file(tmp_path, capsys):
    with socket.socket() as free:  # a port nothing listens on
        free.bind(("127.0.0.1", 0))
        port = free.getsockname()[1]
    assert main(["simulate", "--out", str(tmp_path / "s.mcap"), *SIM, "--view", f"127.0.0.1:{port}"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"cannot reach a rerun viewer at 127.0.0.1:{port}" in err and "--view" in err
    assert not list(tmp_path.iterdir())


def test_a_window_cut_from_the_middle_of_the_stream_resyncs_on_its_own():
    """A fresh decoder on packets 10-19 gives the events of one decoder over the whole stream, from the first
    time base and row it sees on: a suffix of them, nothing invented."""
    packets = list(SimRig(CONFIG).event_packets(0.04))
    whole = [d.cd for d in decode_packets(packets)]
    tail = np.concatenate(whole[10:20])
    window, _, last = _decode_window(tuple(packets[10:20]), window_us=10**9, max_events=10**9)
    assert last is packets[19] and len(tail) > 1000 and 0.8 * len(tail) < len(window) <= len(tail)
    assert np.array_equal(window, tail[len(tail) - len(window):])


@pytest.mark.parametrize(("pixel_format", "dtype", "channels"), [("bayer_rggb8", np.uint8, ()),
                                                                   ("mono16", np.uint16, ()),
                                                                   ("rgb8", np.uint8, (3,))])
def test_frame_previews_are_uint8_and_at_most_640_wide(pixel_format, dtype, channels):
    image = np.full((1860, 2880, *channels), 4095 if dtype is np.uint16 else 200, dtype)
    frame = RSFrame(image=image, pixel_format=pixel_format, bit_depth=12 if dtype is np.uint16 else 8, frame_id=0,
                    exposure_start_ns=0, exposure_ns=1, line_time_ns=1)
    small = frame_preview(frame)
    assert small.dtype == np.uint8 and small.shape[1] <= 640 and small.shape[2:] == channels
    assert int(small.max()) == (255 if dtype is np.uint16 else 200)


def test_event_previews_are_event_images_binned_to_at_most_640_wide():
    from drivers.events import EVENT_DTYPE, event_image

    rng = np.random.default_rng(0)
    cd = np.zeros(5000, EVENT_DTYPE)
    cd["x"], cd["y"], cd["p"] = rng.integers(0, 1280, 5000), rng.integers(0, 720, 5000), rng.integers(0, 2, 5000)
    binned = cd.copy()
    binned["x"] //= 2
    binned["y"] //= 2
    assert np.array_equal(event_preview(cd, 1280, 720), event_image(binned, 640, 360))
    assert np.array_equal(event_preview(cd[cd["x"] < 600], 600, 720), event_image(cd[cd["x"] < 600], 600, 720))
