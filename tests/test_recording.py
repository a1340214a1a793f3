"""The session writer's parallel chunk path and the recorder's behaviour when it falls behind.

Compression per writer, chunks of mixed compression read by other libraries, the bound on chunks
in flight (what a SIGKILL can lose), O_DIRECT output, degrading compression before dropping, and
sync-box markers stored on the host clock.
"""

from __future__ import annotations

import dataclasses
import threading
import time

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2._dynamic import serialize_dynamic
from mcap_ros2.decoder import DecoderFactory

import drivers.session.writer as session_writer
import rig.recorder
from drivers.interface import Backend, DeviceInfo, EventPacket, RSFrame
from drivers.session import messages
from drivers.session.reader import SessionReader
from drivers.session.writer import SessionWriter
from drivers.sim import EventCameraConfig, RSCameraConfig, SceneConfig, SimConfig, SimRig
from rig.recorder import record

CONFIG = SimConfig(rs=RSCameraConfig(width=160, height=96, fps=50, line_time_ns=50_000, exposure_ns=500_000),
                   events=EventCameraConfig(width=150, height=100), scene=SceneConfig(name="pan", speed=300.0),
                   seed=3)


@pytest.fixture(scope="module")
def rig_data() -> tuple[list[RSFrame], list[EventPacket]]:
    rig_ = SimRig(CONFIG)
    return list(rig_.frames(0.2)), list(rig_.event_packets(0.2))


def _encoders():
    return {name: serialize_dynamic(name, text)[name] for name, text in messages.MSGDEFS.items()}


def test_hot_messages_serialize_byte_for_byte_as_mcap_ros2_does():
    encode = _encoders()
    rng = np.random.default_rng(0)
    for image, encoding in ((rng.integers(0, 255, (5, 7), dtype=np.uint8), "bayer_rggb8"),
                            (rng.integers(0, 4095, (3, 6), dtype=np.uint16), "mono16"),
                            (rng.integers(0, 4095, (3, 6), dtype=np.uint16).astype(">u2"), "bayer_rggb16"),
                            (rng.integers(0, 255, (4, 5, 3), dtype=np.uint8), "rgb8")):
        for frame_id in ("rs", "truth", "gs"):  # string lengths that leave each alignment case
            want = encode[messages.IMAGE_TYPE](messages.image_message(image, encoding, 1_700_000_123_456_789, frame_id))
            assert messages.image_cdr(image, encoding, 1_700_000_123_456_789, frame_id) == want
    for size in (0, 1, 2, 7, 8, 1001):
        for encoding in ("evt3", "evt21", "evt2"):
            packet = EventPacket(data=rng.bytes(size), seq=2**40 + 3, width=1280, height=720,
                                 host_time_ns=1_700_000_000_987_654_321, encoding=encoding)
            assert messages.packet_cdr(packet) == encode[messages.EVENTS_TYPE](messages.packet_message(packet))


def test_compression_is_set_per_writer_not_for_the_process(tmp_path, rig_data):
    import io

    from mcap.writer import Writer

    frames, _ = rig_data

    def plain_mcap() -> bytes:  # another program's writer in the same process, mcap's own defaults
        out = io.BytesIO()
        w = Writer(out, chunk_size=1 << 16)
        w.start()
        channel = w.register_channel("/raw", "application/octet-stream", 0)
        for k, frame in enumerate(frames):
            w.add_message(channel, k, frame.image.tobytes(), k)
        w.finish()
        return out.getvalue()

    before = plain_mcap()
    sizes = {}
    for level in (1, 19):
        path = tmp_path / f"level{level}.mcap"
        writer = SessionWriter(path, zstd_level=level, chunk_bytes=1 << 16)
        for frame in frames:
            writer.write_frame(frame)
        if level == 19:
            assert plain_mcap() == before  # an open session writer changes nothing for other writers
        writer.finish()
        sizes[level] = path.stat().st_size
    assert sizes[19] < sizes[1]
    assert plain_mcap() == before


@pytest.mark.parametrize("output", ["direct", "buffered"])
def test_chunks_of_mixed_compression_read_back_with_mcap_and_rosbags(tmp_path, rig_data, monkeypatch, output):
    from rosbags.highlevel import AnyReader

    if output == "buffered":  # the page-cache path, used where O_DIRECT is not available
        monkeypatch.setattr(session_writer._DirectOutput, "open", classmethod(lambda cls, path: None))
    frames, packets = rig_data
    path = tmp_path / "mixed.mcap"
    writer = SessionWriter(path, chunk_bytes=1 << 15)
    ladder = ["zstd", "lz4", "none", "zstd", "none", "lz4"]
    for k, packet in enumerate(packets):
        writer.set_compression(ladder[k * len(ladder) // len(packets)])
        writer.write_packet(packet)
        if k % 4 == 0 and k // 4 < len(frames):
            writer.write_frame(frames[k // 4])
    writer.finish()
    written_frames = frames[: (len(packets) + 3) // 4]
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        compressions = {index.compression for index in reader.get_summary().chunk_indexes}
        got = [bytes(m.events) for _, ch, _, m in reader.iter_decoded_messages(topics=[messages.EVENTS_TOPIC],
                                                                              log_time_order=False)]
    assert compressions == {"zstd", "lz4", ""}
    assert got == [p.data for p in packets]
    with AnyReader([path]) as bag:
        conns = [c for c in bag.connections if c.topic == messages.IMAGE_TOPIC]
        images = [bag.deserialize(raw, conns[0].msgtype) for _, _, raw in bag.messages(connections=conns)]
        conns = [c for c in bag.connections if c.topic == messages.EVENTS_TOPIC]
        events = [bytes(bag.deserialize(raw, conns[0].msgtype).events) for _, _, raw in bag.messages(connections=conns)]
    assert len(images) == len(written_frames) and events == got
    for msg, frame in zip(images, written_frames, strict=True):
        np.testing.assert_array_equal(np.asarray(msg.data).reshape(frame.image.shape), frame.image)
    with SessionReader(path) as s:
        assert [f.frame_id for f in s.frames()] == [f.frame_id for f in written_frames]


def test_direct_output_leaves_every_committed_byte_in_the_file(tmp_path):
    path = tmp_path / "direct.bin"
    out = session_writer._DirectOutput.open(path)
    if out is None:
        pytest.skip("no O_DIRECT on this file system")
    rng = np.random.default_rng(1)
    written = b""
    for size in (10, 4096, 5000, 1, 3 << 20, 777, 9 << 20):  # across the 8 MiB staging buffer too
        data = rng.bytes(size)
        out.write(data)
        out.commit()
        written += data
        on_disk = path.read_bytes()  # what a killed process would leave: the bytes, then < 1 block of zeros
        assert on_disk[: len(written)] == written and len(on_disk) - len(written) < 4096
        assert not any(on_disk[len(written):])
    out.close()
    assert path.read_bytes() == written


def test_chunks_in_flight_are_bounded(tmp_path, rig_data, monkeypatch):
    """The writer never holds more than `in_flight` chunks beyond the one it fills: what a SIGKILL loses."""
    gate = threading.Event()
    real_open = session_writer._open_output

    class StuckDisk:
        def __init__(self, path):
            self._out = real_open(path)

        def write(self, data):
            gate.wait()
            self._out.write(data)

        def commit(self):
            self._out.commit()

        def close(self):
            self._out.close()

    monkeypatch.setattr(session_writer, "_open_output", StuckDisk)
    _, packets = rig_data
    gate.set()
    writer = SessionWriter(tmp_path / "stuck.mcap", chunk_bytes=1 << 12, in_flight=3)
    gate.clear()  # from here on the disk does not move
    done = []

    def feed():
        for packet in packets:
            writer.write_packet(packet)
            done.append(packet.seq)

    feeder = threading.Thread(target=feed, daemon=True)
    feeder.start()
    deadline = time.monotonic() + 10
    while writer.in_flight() < 3 and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.2)
    assert writer.in_flight() == 3 and feeder.is_alive() and len(done) < len(packets)
    gate.set()
    feeder.join(timeout=30)
    writer.finish()
    with SessionReader(tmp_path / "stuck.mcap") as s:
        assert [p.data for p in s.packets()] == [p.data for p in packets]


class _LiveFrames(Backend):
    """A live camera (drops when its queue is full) sending `n` frames, one per `period_s`, host-stamped."""

    def __init__(self, frame: RSFrame, n: int, period_s: float) -> None:
        self.info = DeviceInfo(model="fake", serial="1", width=frame.width, height=frame.height, backend="lucid",
                               live=True)
        self.frame, self.n, self.period_s = frame, n, period_s

    def frames(self):
        start = time.monotonic()
        for k in range(self.n):
            delay = start + k * self.period_s - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            yield dataclasses.replace(self.frame, frame_id=k, host_time_ns=time.time_ns())


def test_falling_behind_degrades_compression_before_dropping(tmp_path, rig_data, monkeypatch):
    monkeypatch.setattr(rig.recorder, "DEGRADE_EVERY_S", 0.05)
    monkeypatch.setattr(rig.recorder, "RECOVER_S", 0.3)
    cost_s = {"zstd": 0.008, "lz4": 0.006, "none": 0.0}  # the writer's cost per frame at each compression

    class BusyWriter(SessionWriter):
        def write_frame(self, frame, **kw):
            time.sleep(cost_s[self.current_compression])
            super().write_frame(frame, **kw)

    path = tmp_path / "behind.mcap"
    writer = BusyWriter(path, chunk_bytes=1 << 15)
    camera = _LiveFrames(rig_data[0][0], 300, 0.004)  # 250 fps: zstd and lz4 cannot keep up, none can
    with camera:
        result = record(writer, camera, None, frame_queue=40)
    assert result.frames.dropped == 0 and result.frames.items == 300
    order = [p["compression"] for p in result.compression]
    assert order[:3] == ["zstd", "lz4", "none"]
    assert "falling behind from " in result.summary() and "chunks got lz4 for " in result.summary()
    assert 0 < result.frames.queue_high_water <= 40
    with SessionReader(path) as s:
        meta = s.metadata()["recording"]
        chunks = [index.compression or "none" for index in s.summary.chunk_indexes]
    assert meta["compression"] == result.compression
    by_compression = {}
    for period in result.compression:
        by_compression[period["compression"]] = by_compression.get(period["compression"], 0) + period["chunks"]
    assert {c: chunks.count(c) for c in set(chunks)} == {c: n for c, n in by_compression.items() if n}


@pytest.mark.hardware_fake
def test_sync_box_markers_are_stored_on_the_host_clock_of_frames(tmp_path, rig_data):
    from sdk_fakes import FakeMcp2221, fake_hidapi

    from drivers.syncbox import SyncBox

    device = FakeMcp2221(gp=(0x08, 0x08, 0x08, 0x08))
    path = tmp_path / "markers.mcap"
    camera = _LiveFrames(rig_data[0][0], 1000, 0.005)
    with SyncBox(pin=0, hid_module=fake_hidapi(device)) as box, camera:
        result = record(SessionWriter(path), camera, None, duration_s=0.3, markers=lambda what: box.pulse(1))
    with SessionReader(path) as s:
        markers = s.sync_markers()
        hosts = [f.host_time_ns for f in s.frames()]
        counts = s.topic_counts()
    assert [label for label, _ in markers] == ["start", "stop"] and counts[messages.MARKER_TOPIC] == 2
    assert markers == [(m["label"], m["host_time_ns"]) for m in result.markers]
    (_, start), (_, stop) = markers
    # time.time_ns like the frames: the start pulse is within a frame period or two of the first frame
    # (time.monotonic_ns would be off by the host's uptime against the epoch), the stop one after the last.
    assert abs(hosts[0] - start) < 0.1e9 and hosts[-1] - 0.1e9 < stop < hosts[-1] + 0.5e9
    assert start < stop and abs(start - time.time_ns()) < 60e9


def test_a_session_without_sync_box_has_no_markers(tmp_path, rig_data):
    path = tmp_path / "plain.mcap"
    writer = SessionWriter(path)
    writer.write_frame(rig_data[0][0])
    writer.finish()
    with SessionReader(path) as s:
        assert s.sync_markers() == []


def test_disk_error_is_raised_to_the_writer_in_one_line(tmp_path, rig_data, monkeypatch):
    class FullDisk:
        def __init__(self, path):
            self.written = 0

        def write(self, data):
            self.written += len(data)
            if self.written > 200_000:
                raise OSError(28, "No space left on device")

        def commit(self):
            pass

        def close(self):
            pass

    monkeypatch.setattr(session_writer, "_open_output", FullDisk)
    frames, packets = rig_data
    writer = SessionWriter(tmp_path / "full.mcap", chunk_bytes=1 << 14)
    with pytest.raises(OSError, match="No space left on device") as raised:
        for frame in frames * 20:
            writer.write_frame(frame)
        writer.finish()
    assert "\n" not in str(raised.value)  # the recorder prints it as its one-line `cannot write` error
    with pytest.raises(OSError):
        writer.finish()


def test_unpaced_sources_are_written_in_host_time_order(tmp_path):
    """Simulated and replayed streams reach the file interleaved in time, as live cameras' do: frames and
    events fill chunks of their own lanes, closed together, so one damaged chunk costs a slice of time of
    one stream, not most of it."""
    from rig.simulate import simulate_session

    path = tmp_path / "s.mcap"
    config = SimConfig(rs=RSCameraConfig(width=96, height=64), events=EventCameraConfig(width=96, height=64))
    simulate_session(path, config, 0.5, truth_per_frame=0, chunk_bytes=64 * 1024)
    with SessionReader(path) as reader:
        lanes = {topic: reader.channel_ids(topic) for topic in (messages.IMAGE_TOPIC, messages.EVENTS_TOPIC)}
        held = {topic: [] for topic in lanes}  # (file position of the chunk, messages of the topic in it)
        for k, chunk in enumerate(reader.chunks.chunks):
            counts = reader.chunks.listed_counts(chunk)
            for topic, ids in lanes.items():
                if sum(counts.get(i, 0) for i in ids):
                    held[topic].append((k, sum(counts.get(i, 0) for i in ids)))
        for topic in lanes:
            times = [m.log_time for _, _, m in reader.raw_messages([topic])]
            assert times == sorted(times) and len(times) > 4
            assert max(n for _, n in held[topic]) <= len(times) / 4, topic  # no chunk holds much of a stream
    images, events = ({k for k, _ in held[topic]} for topic in lanes)
    assert not images & events
    # The two lanes' chunks alternate through the file: a time slice's frames sit beside its events.
    assert min(images) < max(events) and min(events) < max(images)


class _RawEventCamera(Backend):
    """An event camera streaming a real RAW recording's words in packets, as a Gen3/Gen4.1 sensor streams EVT 2.x."""

    def __init__(self, path, packet_bytes: int = 4096) -> None:
        from drivers.event_files import read_raw_header

        self.header = read_raw_header(path)
        self.payload = path.read_bytes()[self.header.data_offset:]
        self.info = DeviceInfo(model="fake", serial="2", width=self.header.width, height=self.header.height,
                               backend="prophesee", encoding=self.header.encoding.lower())
        self.packet_bytes = packet_bytes

    def packets(self):
        for seq, at in enumerate(range(0, len(self.payload), self.packet_bytes)):
            yield EventPacket(data=self.payload[at:at + self.packet_bytes], seq=seq, width=self.info.width,
                              height=self.info.height, host_time_ns=1_000_000 * (seq + 1),
                              encoding=self.header.encoding)


@pytest.mark.parametrize("name", ["expelliarmus__evt2_sample.raw", "expelliarmus__evt3_sample.raw"])
def test_the_recorder_counts_events_of_every_encoding(prophesee_dir, tmp_path, rig_data, name):
    """Recording statistics (the progress bar, the session's `recording` record) count what was decoded."""
    from drivers.interface import decode_packets
    from rig.session_info import summarize_session

    camera = _RawEventCamera(prophesee_dir / name)
    frames = _LiveFrames(rig_data[0][0], n=3, period_s=0.0)
    frames.info = dataclasses.replace(frames.info, live=False)
    writer = SessionWriter(tmp_path / "s.mcap")
    result = record(writer, frames, camera)
    with SessionReader(tmp_path / "s.mcap") as s:
        decoded = sum(len(d.cd) for d in decode_packets(s.packets()))
        assert s.metadata()["recording"]["events"]["events"] == decoded
    assert result.events.events == decoded > 100_000
    assert summarize_session(tmp_path / "s.mcap")["events"] == decoded


def test_evt21_counts_match_the_decoder_in_both_word_orders():
    from drivers.stream_decoder import StreamDecoder, count_events

    rng = np.random.default_rng(5)
    words = [(0x8 << 28 | 5, 0)]  # TIME_HIGH first (hi, lo)
    for _ in range(400):
        kind = int(rng.integers(0, 2)) if rng.random() < 0.9 else 0xA
        x, y = int(rng.integers(0, 32)) * 32, int(rng.integers(0, 480))
        words.append((kind << 28 | (int(rng.integers(0, 64)) << 22) | x << 11 | y, int(rng.integers(0, 2**32))))
    for legacy in (False, True):
        halves = np.array([h for hi, lo in words for h in ((hi, lo) if legacy else (lo, hi))], "<u4").tobytes()
        decoder = StreamDecoder("EVT21", 1280, 720, "legacy" if legacy else "little")
        cd, _ = decoder.decode(halves)
        assert count_events(halves, "EVT21", "legacy" if legacy else "little") == len(cd) > 1000
