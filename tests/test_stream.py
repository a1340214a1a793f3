"""Seeking in a session: per-packet time bases, frames by index, events by time, old sessions read the same."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.event_files import read_raw_header
from drivers.events import EVENT_DTYPE
from drivers.interface import decode_packets
from drivers.session import messages
from drivers.session.reader import SessionReader
from drivers.session.stream import SessionStream
from drivers.session.writer import SessionWriter
from drivers.sim import EventCameraConfig, RSCameraConfig, SceneConfig, SimConfig
from drivers.stream_decoder import StreamDecoder
from drivers.stream_encoder import StreamEncoder
from drivers.time_base import TIME_BASE_PERIOD_US, UNKNOWN, TimeBaseTracker
from rig.simulate import simulate_session
from tests.synthetic_events import random_stream

RIG = SimConfig(rs=RSCameraConfig(width=96, height=64, fps=40, line_time_ns=100_000, exposure_ns=1_000_000),
                events=EventCameraConfig(width=100, height=70), scene=SceneConfig(name="objects", speed=300), seed=5)


def _resumed_matches(data: bytes, cuts: np.ndarray, encoding: str, width: int, height: int) -> int:
    """Resume a decoder at each packet with its tracked time base; events from one period on must equal a
    whole decode's. Returns how many packets were checked."""
    packets = np.split(np.frombuffer(data, np.uint8), cuts)
    tracker = TimeBaseTracker(encoding)
    bases = [tracker.advance(p.tobytes()) for p in packets]
    whole = StreamDecoder(encoding, width, height).decode(data)[0]
    starts = np.cumsum([0] + [len(p) for p in packets])
    checked = 0
    for k in range(1, len(packets)):
        if bases[k] == UNKNOWN:
            continue
        resumed = StreamDecoder(encoding, width, height).resume_at(bases[k]).decode(data[starts[k]:])[0]
        since = bases[k] + TIME_BASE_PERIOD_US[encoding]
        a, b = resumed[resumed["t"] >= since], whole[whole["t"] >= since]
        assert len(a) == len(b) and np.array_equal(a, b), (encoding, k)
        checked += 1
    return checked


@pytest.mark.parametrize("encoding", ["EVT3", "EVT2"])
def test_a_decoder_resumed_at_a_tracked_time_base_gives_the_whole_decode(encoding):
    # Times cross EVT 3.0's 24-bit counter wrap (16.8 s) twice: the tracker must count wraps as the decoder does.
    cd, _ = random_stream(7, 200_000, width=320, height=240, t0=16_000_000, max_gap=400, runs=True,
                          n_triggers=0, max_id=0)
    data = StreamEncoder(encoding, width=320, height=240).encode(cd)
    word = 2 if encoding == "EVT3" else 4
    cuts = np.sort(np.random.default_rng(1).choice(len(data) // word, 80, replace=False)) * word
    assert cd["t"][-1] > 2 * (1 << 24)
    assert _resumed_matches(data, cuts, encoding, 320, 240) >= 70


def test_resuming_holds_on_real_recordings(prophesee_dir):
    for path in sorted(prophesee_dir.glob("*.raw")):
        header = read_raw_header(path)
        encoding = str(header.encoding).upper()
        data = path.read_bytes()[header.data_offset:]
        cuts = np.sort(np.random.default_rng(2).choice(len(data) // 8, 40, replace=False)) * 8
        assert _resumed_matches(data, cuts, encoding, header.width, header.height) > 0, path.name


def test_a_packet_that_starts_mid_word_has_no_time_base():
    tracker = TimeBaseTracker("EVT3")
    cd, _ = random_stream(3, 5000, width=64, height=64, t0=0, max_gap=50, runs=False, n_triggers=0, max_id=0)
    data = StreamEncoder("EVT3", width=64, height=64).encode(cd)
    tracker.advance(data[:101])  # ends inside a 16-bit word
    assert tracker.advance(data[101:]) == UNKNOWN


@pytest.fixture(scope="module")
def sessions(tmp_path_factory):
    """One simulated session in small chunks (many to seek among), and the same data as an old-format session."""
    root = tmp_path_factory.mktemp("stream")
    simulate_session(root / "new.mcap", RIG, 0.6, truth_per_frame=1, chunk_bytes=16 << 10)
    with SessionReader(root / "new.mcap") as reader:
        frames, packets, metadata = list(reader.frames()), list(reader.packets()), reader.metadata()
    with SessionWriter(root / "old.mcap", chunk_bytes=16 << 10, seekable=False) as writer:
        writer.add_metadata("rig", metadata["rig"])
        for f, p in zip(frames, packets, strict=False):  # interleaved, as a recorder writes them
            writer.write_frame(f)
            writer.write_packet(p)
        for p in packets[len(frames):]:
            writer.write_packet(p)
    return root / "new.mcap", root / "old.mcap"


def test_the_writer_keeps_frames_apart_and_says_so(sessions):
    new, old = sessions
    with SessionReader(new) as reader:
        assert SessionStream(reader).seekable
        events = reader.channel_ids(messages.EVENTS_TOPIC)
        for chunk in reader.chunks.chunks:  # no chunk holds both frames and events
            held = set(chunk.message_index_offsets)
            assert held <= events or not held & events
        time_bases = [tb for _, tb in reader.packets_with_time_base()]
        assert time_bases[0] == UNKNOWN and all(tb > 0 for tb in time_bases[1:])
        assert time_bases == sorted(time_bases)
    with SessionReader(old) as reader:
        assert not SessionStream(reader).seekable


@pytest.mark.parametrize("which", [0, 1])
def test_frames_from_an_index_are_the_frames_of_a_whole_read(sessions, which):
    with SessionReader(sessions[which]) as reader:
        whole = list(reader.frames())
    for k in (0, 1, len(whole) // 2, len(whole) - 1, len(whole)):
        with SessionReader(sessions[which]) as reader:
            stream = SessionStream(reader)
            assert stream.frame_count() == len(whole)
            got = list(stream.frames(k))
            assert [f.frame_id for f in got] == [f.frame_id for f in whole[k:]]
            assert all(np.array_equal(a.image, b.image) for a, b in zip(got, whole[k:], strict=True))


def test_finding_a_late_frame_decompresses_no_event_chunk(sessions):
    with SessionReader(sessions[0]) as reader:
        stream = SessionStream(reader)
        next(stream.frames(stream.frame_count() - 1))
        events = reader.channel_ids(messages.EVENTS_TOPIC)
        read = [c for c in reader.chunks.chunks if c.chunk_start_offset in reader.chunks.verified]
        assert read and not any(events & set(c.message_index_offsets) for c in read)
        assert len(read) <= 2


@pytest.mark.parametrize("which", [0, 1])
def test_events_from_a_time_are_those_of_a_whole_decode(sessions, which):
    with SessionReader(sessions[which]) as reader:
        whole = np.concatenate([d.cd for d in decode_packets(reader.packets())])
    rng = np.random.default_rng(4)
    for t in [float(whole["t"].min()) - 10, *rng.uniform(whole["t"].min(), whole["t"].max(), 12)]:
        with SessionReader(sessions[which]) as reader:
            stream = SessionStream(reader)
            parts = [d.cd for d in stream.packets_from(t)]
            got = np.concatenate(parts) if parts else np.zeros(0, EVENT_DTYPE)
            if which == 0 and t > whole["t"].min() + 50_000:  # a seek reads only the chunks it needs
                n_event_chunks = len(reader.chunks.holding(reader.channel_ids(messages.EVENTS_TOPIC)))
                assert len(reader.chunks.verified) < n_event_chunks
        assert np.array_equal(got[got["t"] >= t], whole[whole["t"] >= t]), t


def test_a_late_shard_sees_the_events_and_truth_a_whole_run_gives(sessions):
    from calib.calibration import save
    from drivers.sim import SimRig
    from inference.dataset import true_calibration
    from inference.plan import TargetTimes, plan_correction
    from inference.windows import windows

    calib = save(true_calibration(SimRig(RIG)), sessions[0].parent / "calib.json")
    whole = list(windows(plan_correction(sessions[0], calib, times=TargetTimes(count=2))))
    late = list(windows(plan_correction(sessions[0], calib, times=TargetTimes(count=2),
                                        frames=slice(len(whole) - 3, None))))
    assert [w.index for w in late] == [w.index for w in whole[-3:]]
    for a, b in zip(late, whole[-3:], strict=True):
        assert np.array_equal(a.events, b.events) and np.array_equal(a.rs, b.rs)
        assert [t for t, _ in a.truth] == [t for t, _ in b.truth] and len(a.truth) > 0


def test_the_fast_packet_parse_reads_what_the_generic_decoder_reads(sessions):
    # The reader's hot path parses /events CDR itself: it must agree with mcap_ros2's decoder field for field.
    with SessionReader(sessions[0]) as reader:
        for (schema, channel, message), k in zip(reader.raw_messages([messages.EVENTS_TOPIC]), range(40),
                                                 strict=False):
            packet, time_base = messages.packet_from_cdr(message.data)
            decoded = reader._decode_one(schema, channel, message)
            assert packet == messages.packet_from_message(decoded) and time_base == decoded.time_base, k
    with pytest.raises(ValueError):
        messages.packet_from_cdr(message.data[:40])  # cut short: refused, not read past its end


@pytest.mark.slow
def test_a_late_shards_comparison_starts_at_its_frames(sessions, tiny_model_path, tmp_path):
    # The report page's comparison reads the session through the stream from the first corrected frame.
    from calib.calibration import save
    from drivers.sim import SimRig
    from inference.dataset import true_calibration
    from inference.pipeline import RunSettings, correct_session
    from inference.plan import TargetTimes, plan_correction
    from inference.unroller import Unroller
    from inference.windows import rs_image_u8
    from rig.comparison import comparison_frames

    calib = save(true_calibration(SimRig(RIG)), tmp_path / "calib.json")
    with SessionReader(sessions[0]) as reader:
        whole = [rs_image_u8(f) for f in reader.frames()]
    late = slice(len(whole) - 3, len(whole) - 1)
    plan = plan_correction(sessions[0], calib, times=TargetTimes(count=2), frames=late)
    report = correct_session(plan, Unroller.load(tiny_model_path), tmp_path / "out", RunSettings(outputs=("png",)))
    shown = list(comparison_frames(sessions[0], report))
    assert [item.frame for item in shown] == [k for k in range(late.start, late.stop) for _ in range(2)]
    assert all(np.array_equal(item.rs, whole[item.frame]) for item in shown)
    assert all(item.truth is not None for item in shown)
