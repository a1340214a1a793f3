"""Sessions: written by the recorder, read by other tools, replayed, recovered after a crash."""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from drivers.errors import SessionError
from drivers.interface import decode_packets
from drivers.replay import ReplayEventSource, ReplayFrameSource
from drivers.session.reader import SessionReader
from drivers.session.recover import recover_session
from drivers.sim import EventCameraConfig, RSCameraConfig, SceneConfig, SimConfig, SimRig
from rig.session_info import summarize_session
from rig.simulate import simulate_session

CONFIG = SimConfig(rs=RSCameraConfig(width=160, height=96, fps=50, line_time_ns=50_000, exposure_ns=500_000),
                   events=EventCameraConfig(width=150, height=100), scene=SceneConfig(name="pan", speed=300.0),
                   seed=7)
DURATION = 0.2


@pytest.fixture(scope="module")
def session(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("session") / "sim.mcap"
    result = simulate_session(path, CONFIG, DURATION, truth_per_frame=2, chunk_bytes=1 << 18)
    assert result.frames.dropped == 0 and result.events.dropped == 0 and result.stopped_by == "end"
    return path


def test_session_holds_exactly_what_the_sources_produced(session):
    rig = SimRig(CONFIG)
    with SessionReader(session) as s:
        frames = list(s.frames())
        packets = list(s.packets())
        truth = list(s.truth_images())
        meta = s.metadata()
    expected_frames = list(rig.frames(DURATION))
    assert [f.frame_id for f in frames] == [f.frame_id for f in expected_frames]
    for got, want in zip(frames, expected_frames, strict=True):
        np.testing.assert_array_equal(got.image, want.image)
        assert (got.exposure_start_ns, got.line_time_ns, got.exposure_ns) == (
            want.exposure_start_ns, want.line_time_ns, want.exposure_ns)
    want_packets = list(rig.event_packets(DURATION))
    assert b"".join(p.data for p in packets) == b"".join(p.data for p in want_packets)
    got_cd = np.concatenate([d.cd for d in decode_packets(packets)])
    want_cd = np.concatenate([d.cd for d in decode_packets(want_packets)])
    np.testing.assert_array_equal(got_cd, want_cd)
    assert len(truth) == 2 * len(expected_frames)
    assert {"software", "rig", "devices", "truth", "recording"} <= set(meta)
    assert meta["truth"]["line_time_ns"] == CONFIG.rs.line_time_ns
    assert SimConfig.from_dict(meta["truth"]["sim_config"]) == CONFIG


def test_independent_rosbags_library_reads_the_session(session):
    from rosbags.highlevel import AnyReader

    with SessionReader(session) as s:
        first = next(s.frames())
        expected_counts = s.topic_counts()
    with AnyReader([session]) as reader:
        topics = {c.topic: c.msgcount for c in reader.connections}
        assert topics == expected_counts
        image_conn = [c for c in reader.connections if c.topic == "/rs/image"]
        _, _, raw = next(reader.messages(connections=image_conn))
        msg = reader.deserialize(raw, image_conn[0].msgtype)
        assert (msg.height, msg.width, msg.encoding, msg.step) == (96, 160, "mono8", 160)
        np.testing.assert_array_equal(np.asarray(msg.data).reshape(96, 160), first.image)
        assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == first.exposure_start_ns
        ev_conn = [c for c in reader.connections if c.topic == "/events"]
        _, _, raw = next(reader.messages(connections=ev_conn))
        packet = reader.deserialize(raw, ev_conn[0].msgtype)
        assert (packet.encoding, packet.width, packet.height, packet.seq) == ("evt3", 150, 100, 0)


def test_info_summarises_the_session(session):
    info = summarize_session(session)
    assert info["frames"] == SimRig(CONFIG).frame_count(DURATION)
    assert info["events"] > 1000 and info["triggers"] == 2 * info["frames"]
    assert info["drops"] == {"frames": 0, "event_packets": 0} and info["truth"] and not info["calibration"]
    assert info["devices"]["rs"]["backend"] == "sim" and info["complete"]


def test_replay_backend_gives_the_session_back(session):
    with ReplayFrameSource(session) as frames, ReplayEventSource(session) as events:
        assert frames.info.backend == "replay" and frames.info.width == 160
        n_frames = sum(1 for _ in frames.frames())
        data = b"".join(p.data for p in events.packets())
    with SessionReader(session) as s:
        assert n_frames == s.topic_counts()["/rs/image"]
        assert data == b"".join(p.data for p in s.packets())


def test_paced_replay_takes_real_time(session):
    start = time.monotonic()
    with ReplayFrameSource(session, pace=4.0) as frames:
        stamps = [f.host_time_ns for f in frames.frames()]
    expected = (stamps[-1] - stamps[0]) / 1e9 / 4.0
    assert time.monotonic() - start >= 0.9 * expected


@pytest.mark.parametrize("damage", ["truncate", "garbage", "empty", "flip"])
def test_damaged_sessions_give_one_line_errors(session, tmp_path, damage):
    data = bytearray(session.read_bytes())
    if damage == "truncate":
        data = data[: len(data) // 2]
    elif damage == "garbage":
        data = bytearray(os.urandom(5000))
    elif damage == "empty":
        data = bytearray()
    else:
        data[len(data) - 40] ^= 0xFF  # inside the footer/summary offsets
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    try:
        with SessionReader(bad) as s:
            list(s.frames())
            list(s.packets())
    except SessionError as error:
        assert "\n" not in str(error) and str(bad) in str(error)
    proc = subprocess.run([sys.executable, "-m", "rig.cli", "info", str(bad)], capture_output=True, text=True,
                          check=False)
    assert "Traceback" not in proc.stderr
    assert proc.returncode in (0, 1) and (proc.returncode == 0 or proc.stderr.count("\n") == 1)


def test_recover_truncated_session(session, tmp_path):
    data = session.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.9)])
    report = recover_session(cut, tmp_path / "fixed.mcap")
    with SessionReader(tmp_path / "fixed.mcap") as s:
        counts = s.topic_counts()
        packets = list(s.packets())
        frames = list(s.frames())
    assert counts == report.messages and counts.get("/events", 0) > 0
    with SessionReader(session) as s:
        original_packets = list(s.packets())
        original_frames = list(s.frames())
    # What comes back is every record up to the cut, nothing invented, nothing reordered.
    assert [p.data for p in packets] == [p.data for p in original_packets[: len(packets)]]
    assert [f.frame_id for f in frames] == [f.frame_id for f in original_frames[: len(frames)]]
    assert 0 < report.bytes_lost < len(data) * 0.1 + (1 << 18)


@pytest.mark.slow
def test_sigkill_mid_recording_then_recover(tmp_path):
    out = tmp_path / "killed.mcap"
    cmd = [sys.executable, "-m", "rig.cli", "simulate", "--out", str(out), "--duration", "30",
           "--rs-size", "160x96", "--ev-size", "150x100", "--fps", "50", "--line-time-us", "50",
           "--exposure-us", "500", "--compression", "lz4"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and (not out.exists() or out.stat().st_size < 12_000_000):
        time.sleep(0.2)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    size = out.stat().st_size
    assert size > 5_000_000
    with pytest.raises(SessionError, match="rig recover"):
        SessionReader(out)
    fixed = tmp_path / "fixed.mcap"
    subprocess.run([sys.executable, "-m", "rig.cli", "recover", str(out), "--out", str(fixed)], check=True,
                   capture_output=True)
    with SessionReader(fixed) as s:
        counts = s.topic_counts()
        frames = list(s.frames())
        packets = list(s.packets())
    # A frame's image and readout messages may straddle the cut: such a half frame is not returned.
    assert 0 <= counts["/rs/image"] - len(frames) <= 1 and len(frames) > 0 and len(packets) > 0
    assert [p.seq for p in packets] == list(range(len(packets)))  # nothing missing before the cut
    # Every chunk that reached the disk is salvaged: read the killed file with the mcap library's own
    # stream reader (CRCs checked) up to its first incomplete record, and count the messages.
    on_disk, complete_bytes = _messages_in_complete_chunks(out)
    assert sum(on_disk.values()) > 0
    assert all(counts.get(topic, 0) >= n for topic, n in on_disk.items()), (counts, on_disk)
    # What did not reach the disk whole is at most the chunk being written (4 MiB before compression):
    # the writer writes each chunk in one go, after the ones before it.
    assert size - complete_bytes < 4.5 * (1 << 20)


def _messages_in_complete_chunks(path: Path) -> tuple[dict[str, int], int]:
    """Messages per topic in the complete chunks of a cut file, and where the last complete record ends."""
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    class Counting:
        def __init__(self, f):
            self.f, self.offset = f, 0

        def read(self, n=-1):
            data = self.f.read(n)
            self.offset += len(data)
            return data

    topics, counts, complete = {}, {}, 0
    with open(path, "rb") as f:
        source = Counting(f)
        try:  # the library reads a whole chunk (checking its CRC) before it yields the chunk's records
            for record in StreamReader(source, skip_magic=False, validate_crcs=True).records:
                if isinstance(record, Channel):
                    topics[record.id] = record.topic
                elif isinstance(record, Message):
                    counts[topics[record.channel_id]] = counts.get(topics[record.channel_id], 0) + 1
                complete = source.offset
        except Exception:  # noqa: BLE001 - the first incomplete record ends what reached the disk
            pass
    return counts, complete


def test_sigint_ends_with_a_complete_file(tmp_path):
    out = tmp_path / "interrupted.mcap"
    cmd = [sys.executable, "-m", "rig.cli", "simulate", "--out", str(out), "--duration", "30",
           "--rs-size", "160x96", "--ev-size", "150x100", "--fps", "50", "--line-time-us", "50",
           "--exposure-us", "500"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    started = time.monotonic()
    while time.monotonic() - started < 60 and (not out.exists() or out.stat().st_size < 2_000_000
                                                or time.monotonic() - started < 5):
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert "Traceback" not in stderr
    info = summarize_session(out)
    assert info["complete"] and info["frames"] > 0 and info["events"] > 0


def test_a_failing_camera_ends_only_its_own_stream(tmp_path):
    from drivers.session.writer import SessionWriter
    from drivers.sim import SimEventSource, SimFrameSource
    from rig.recorder import record

    rig = SimRig(CONFIG)

    class BrokenFrames(SimFrameSource):
        def frames(self):
            for i, frame in enumerate(super().frames()):
                if i == 3:
                    raise OSError("USB link lost")
                yield frame

    writer = SessionWriter(tmp_path / "broken.mcap")
    with BrokenFrames(rig, DURATION) as frames, SimEventSource(rig, DURATION) as events:
        result = record(writer, frames, events)
    assert result.frames.items == 3 and "USB link lost" in result.frames.error
    assert result.events.items == len(list(rig.event_packets(DURATION)))
    info = summarize_session(tmp_path / "broken.mcap")
    assert info["frames"] == 3 and info["event_packets"] == result.events.items


def test_live_camera_faster_than_the_disk_drops_are_counted(tmp_path):
    from drivers.interface import Backend, DeviceInfo
    from drivers.session.writer import SessionWriter
    from rig.recorder import record

    rig = SimRig(dataclasses.replace(CONFIG, scene=SceneConfig(name="static")))
    frame = next(rig.frames(0.05))

    class FastLiveCamera(Backend):
        info = DeviceInfo(model="fake", serial="1", width=160, height=96, backend="lucid", live=True)

        def frames(self):
            for k in range(400):
                yield dataclasses.replace(frame, frame_id=k)

    class SlowWriter(SessionWriter):
        def write_frame(self, f, **kw):
            time.sleep(0.002)
            super().write_frame(f, **kw)

    writer = SlowWriter(tmp_path / "slow.mcap")
    with FastLiveCamera() as cam:
        result = record(writer, cam, None, frame_queue=4)
    assert result.frames.dropped > 0 and result.frames.items + result.frames.dropped == 400
    with SessionReader(tmp_path / "slow.mcap") as s:
        assert s.metadata()["recording"]["frames"]["dropped"] == result.frames.dropped


def test_view_writes_a_rerun_recording(session, tmp_path):
    import rerun.chunk as rch

    from rig.viewer import session_to_rerun

    rrd = tmp_path / "session.rrd"
    assert session_to_rerun(session, rrd, window_us=2000) > 0
    rows: dict[str, int] = {}
    timelines: dict[str, set] = {}
    for chunk in rch.RrdReader(str(rrd)).stream().to_chunks():
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
        timelines.setdefault(chunk.entity_path, set()).update(chunk.timeline_names)
    with SessionReader(session) as s:
        counts = s.topic_counts()
    assert rows["/rs/image"] == counts["/rs/image"] and rows["/truth/gs_image"] == counts["/truth/gs_image"]
    assert rows["/events/frame"] > 50 and rows["/triggers/channel_0"] == 2 * counts["/rs/image"]
    assert "rs_time" in timelines["/rs/image"] and "event_time" not in timelines["/rs/image"]
    assert {"event_time", "host_time"} <= timelines["/events/frame"] and "rs_time" not in timelines["/events/frame"]


@pytest.mark.slow
def test_disk_full_mid_recording_stops_cleanly_and_recovers(tmp_path):
    # A file-size limit stands in for a full disk: writes past it fail with EFBIG, as ENOSPC would.
    out = tmp_path / "full.mcap"
    limit = 24_000_000  # several 4 MiB chunks: the events (slower to start than frames) are in some
    script = ("import resource, signal, sys; signal.signal(signal.SIGXFSZ, signal.SIG_IGN); "
              f"resource.setrlimit(resource.RLIMIT_FSIZE, ({limit}, {limit})); "
              "from rig.cli import main; sys.exit(main(sys.argv[1:]))")
    cmd = [sys.executable, "-c", script, "simulate", "--out", str(out), "--duration", "20", "--rs-size", "160x96",
           "--ev-size", "150x100", "--fps", "50", "--line-time-us", "50", "--exposure-us", "500"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    assert "cannot write" in proc.stdout + proc.stderr
    fixed = tmp_path / "fixed.mcap"
    recovered = subprocess.run([sys.executable, "-m", "rig.cli", "recover", str(out), "--out", str(fixed)],
                               capture_output=True, text=True)
    assert recovered.returncode == 0, recovered.stderr
    with SessionReader(fixed) as s:
        assert len(list(s.frames())) > 0 and len(list(s.packets())) > 0


def test_a_stalled_camera_leaves_a_recorded_gap_and_the_other_stream_goes_on(tmp_path, monkeypatch):
    import rig.recorder
    from drivers.session.writer import SessionWriter
    from drivers.sim import SimEventSource, SimFrameSource
    from rig.recorder import record

    monkeypatch.setattr(rig.recorder, "STALL_S", 0.3)
    rig_ = SimRig(CONFIG)

    class StallingFrames(SimFrameSource):
        def frames(self):
            for i, frame in enumerate(super().frames()):
                if i == 3:
                    time.sleep(0.6)  # the camera stops delivering for a while, then comes back
                yield frame

    writer = SessionWriter(tmp_path / "stalled.mcap")
    with StallingFrames(rig_, DURATION) as frames, SimEventSource(rig_, DURATION) as events:
        result = record(writer, frames, events)
    # (A loaded machine may add short gaps of its own; the stall is the one after item 3, >= 0.6 s.)
    stall = [g for g in result.frames.gaps if g["after_item"] == 3]
    assert len(stall) == 1 and stall[0]["seconds"] >= 0.55
    assert result.frames.items == len(list(rig_.frames(DURATION))) and result.events.error is None
    assert "frames stream gap of 0." in result.summary()
    with SessionReader(tmp_path / "stalled.mcap") as s:
        assert 3 in [g["after_item"] for g in s.metadata()["recording"]["frames"]["gaps"]]
