"""`rig recover` on sessions damaged in the middle: every chunk the damage did not touch comes back.

The reference for "what a chunk holds" is the original file's own chunk index (offsets, lengths)
read with the mcap library; recovery is checked message by message against the original's.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import fuzz_budget
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk, Message, Schema
from mcap.stream_reader import breakup_chunk

from drivers.errors import SessionError
from drivers.session.reader import SessionReader
from drivers.session.recover import recover_session, survey_session
from drivers.sim import EventCameraConfig, RSCameraConfig, SceneConfig, SimConfig
from rig.session_info import summarize_session
from rig.simulate import simulate_session

CONFIG = SimConfig(rs=RSCameraConfig(width=64, height=48, fps=50, line_time_ns=100_000, exposure_ns=500_000),
                   events=EventCameraConfig(width=60, height=50), scene=SceneConfig(name="pan", speed=300.0), seed=3)
CHUNK_BYTES = 1 << 14


def _messages_by_chunk(path: Path) -> list[tuple[int, int, list[tuple]]]:
    """(start, end, messages) of every chunk in file order; a message is (topic, log time, sequence, data)."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {cid: ch.topic for cid, ch in summary.channels.items()}
        out = []
        for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            f.seek(ci.chunk_start_offset + 9)
            records = breakup_chunk(Chunk.read(ReadDataStream(f)), validate_crc=True)
            out.append((ci.chunk_start_offset, ci.chunk_start_offset + ci.chunk_length,
                        [(topics[m.channel_id], m.log_time, m.sequence, bytes(m.data))
                         for m in records if isinstance(m, Message)]))
    return out


def _all_messages(path: Path) -> list[tuple]:
    with open(path, "rb") as f:
        reader = make_reader(f)
        return [(ch.topic, m.log_time, m.sequence, bytes(m.data))
                for _, ch, m in reader.iter_messages(log_time_order=False)]


@pytest.fixture(scope="module")
def session(tmp_path_factory) -> tuple[Path, list]:
    path = tmp_path_factory.mktemp("recover") / "s.mcap"
    simulate_session(path, CONFIG, 0.2, truth_per_frame=1, chunk_bytes=CHUNK_BYTES)
    chunks = _messages_by_chunk(path)
    assert len(chunks) >= 8
    return path, chunks


def _damage(data: bytes, start: int, length: int, kind: str, seed: int) -> bytes:
    out = bytearray(data)
    end = min(len(out), start + length)
    if kind == "zero":
        out[start:end] = bytes(end - start)
    elif kind == "random":
        out[start:end] = np.random.default_rng(seed).integers(0, 256, end - start, np.uint8).tobytes()
    else:  # a few bit flips inside the range
        rng = np.random.default_rng(seed)
        for i in rng.integers(start, end, max(1, min(8, end - start))):
            out[i] ^= 1 << int(rng.integers(0, 8))
    return bytes(out)


def _is_subsequence(small: list, big: list) -> bool:
    it = iter(big)
    return all(any(x == y for y in it) for x in small)


@settings(max_examples=fuzz_budget(25), deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(where=st.floats(0.0, 1.0), length=st.integers(1, 64 << 10), kind=st.sampled_from(["zero", "random", "flip"]),
       seed=st.integers(0, 2**16))
def test_a_damaged_range_loses_at_most_the_chunks_it_touches(session, tmp_path, where, length, kind, seed):
    path, chunks = session
    data = path.read_bytes()
    start = int(where * (len(data) - 1))
    bad, fixed = tmp_path / "bad.mcap", tmp_path / "fixed.mcap"
    bad.write_bytes(_damage(data, start, length, kind, seed))
    report = recover_session(bad, fixed)
    got = _all_messages(fixed)
    original = [m for _, _, ms in chunks for m in ms]
    untouched = [m for a, b, ms in chunks if b <= start or a >= start + length for m in ms]
    # Nothing invented or reordered; every message of every chunk the damage missed is back.
    assert _is_subsequence(got, original)
    assert _is_subsequence(untouched, got) and len(got) >= len(untouched)
    assert report.messages == {t: n for t, n in _count(got).items()}
    if len(got) < len(original):
        assert report.damage, "messages were lost but no damage was reported"
    with SessionReader(fixed) as s:  # the result is a valid, indexed session
        assert "recovered" in s.metadata()["recording"]


def _count(messages: list[tuple]) -> dict[str, int]:
    counts: dict[str, int] = {}
    for topic, *_ in messages:
        counts[topic] = counts.get(topic, 0) + 1
    return counts


def test_losses_are_reported_and_stored_for_rig_info(session, tmp_path):
    path, chunks = session
    data = path.read_bytes()
    a, b, lost_messages = chunks[len(chunks) // 2]
    bad, fixed = tmp_path / "bad.mcap", tmp_path / "fixed.mcap"
    bad.write_bytes(_damage(data, (a + b) // 2, 1024, "zero", 0))
    report = recover_session(bad, fixed)
    assert report.chunks_skipped == 1 and report.chunks_kept == len(chunks) - 1
    assert report.lost == _count(lost_messages)  # per topic, from the intact summary's statistics
    damage = report.damage[0]
    assert damage.start <= (a + b) // 2 < damage.end and damage.lost == _count(lost_messages)
    assert damage.time_ns == [min(m[1] for m in lost_messages), max(m[1] for m in lost_messages)]
    info = summarize_session(fixed)
    assert info["complete"] is False and info["recovered"]["chunks_skipped"] == 1
    assert info["recovered"]["lost"] == _count(lost_messages)
    assert info["drops"] is not None  # the recorder's own record survived and was kept
    proc = subprocess.run([sys.executable, "-m", "rig.cli", "info", str(fixed)], capture_output=True, text=True)
    assert proc.returncode == 0 and "INCOMPLETE" in proc.stdout and f"bytes {damage.start}.." in proc.stdout
    proc = subprocess.run([sys.executable, "-m", "rig.cli", "recover", str(bad), "--out", str(tmp_path / "r2.mcap")],
                          capture_output=True, text=True)
    assert proc.returncode == 0 and "skipped 1 damaged ranges" in proc.stdout and "lost" in proc.stdout


def test_undamaged_session_recovers_whole_and_complete(session, tmp_path):
    path, chunks = session
    report = recover_session(path, tmp_path / "fixed.mcap")
    assert not report.damage and report.chunks_kept == len(chunks)
    assert _all_messages(tmp_path / "fixed.mcap") == [m for _, _, ms in chunks for m in ms]
    assert summarize_session(tmp_path / "fixed.mcap")["complete"] is True


@pytest.mark.parametrize("where", ["chunk", "summary", "start", "metadata"])
def test_reading_a_damaged_session_names_the_range_and_rig_recover(session, tmp_path, where):
    path, chunks = session
    data = path.read_bytes()
    at = {"chunk": (chunks[3][0] + chunks[3][1]) // 2, "summary": len(data) - 300, "start": 0,
          "metadata": data.index(b"ground truth of a simulated rig")}[where]
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(_damage(data, at, 64, "zero", 0))
    with pytest.raises(SessionError) as info:
        with SessionReader(bad) as s:
            s.metadata()
            for _ in s.packets():
                pass
            for _ in s.frames():
                pass
    message = str(info.value)
    assert "\n" not in message and message.startswith(f"{bad}:") and "rig recover" in message
    if where != "start":
        survey = survey_session(bad)
        assert f"bytes {survey.damage[0].start}..{survey.damage[0].end}" in message
    proc = subprocess.run([sys.executable, "-m", "rig.cli", "info", str(bad)], capture_output=True, text=True)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr and proc.stderr.count("\n") == 1


def test_damaged_length_field_is_skipped_not_a_traceback(session, tmp_path):
    # A record length of 2^63 once raised OverflowError inside the mcap library.
    path, chunks = session
    data = bytearray(path.read_bytes())
    a = chunks[2][0]
    data[a + 1:a + 9] = (2**63 + 5).to_bytes(8, "little")
    bad, fixed = tmp_path / "bad.mcap", tmp_path / "fixed.mcap"
    bad.write_bytes(bytes(data))
    report = recover_session(bad, fixed)
    assert report.chunks_kept == len(chunks) - 1 and report.damage[0].start == a


def test_not_a_session_is_refused_in_one_line(tmp_path):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(np.random.default_rng(0).integers(0, 256, 50_000, np.uint8).tobytes())
    proc = subprocess.run([sys.executable, "-m", "rig.cli", "recover", str(junk), "--out", str(tmp_path / "o.mcap")],
                          capture_output=True, text=True)
    assert proc.returncode == 1 and proc.stderr.count("\n") == 1 and str(junk) in proc.stderr
    assert "Traceback" not in proc.stderr and not (tmp_path / "o.mcap").exists()


@pytest.fixture(scope="module")
def ros2_bag(tmp_path_factory) -> Path:
    """A rosbag2 (MCAP storage, zstd chunks of 1 MiB) written by the rosbags library, as ROS 2 tools write it."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    Image = store.types["sensor_msgs/msg/Image"]
    Header = store.types["std_msgs/msg/Header"]
    Time = store.types["builtin_interfaces/msg/Time"]
    root = tmp_path_factory.mktemp("bag") / "bag"
    rng = np.random.default_rng(1)
    writer = Writer(root, version=8, storage_plugin=StoragePlugin.MCAP)
    writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    with writer:
        conn = writer.add_connection("/camera/image", Image.__msgtype__, typestore=store)
        for i in range(48):
            pixels = rng.integers(0, 256, 200 * 300, np.uint8)  # incompressible: chunks of ~1 MiB on disk
            msg = Image(header=Header(stamp=Time(sec=i, nanosec=0), frame_id="cam"), height=200, width=300,
                        encoding="mono8", is_bigendian=0, step=300, data=pixels)
            writer.write(conn, i * 1_000_000_000, store.serialize_cdr(msg, Image.__msgtype__))
    return root / "bag.mcap"


@settings(max_examples=fuzz_budget(6), deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(where=st.floats(0.05, 0.95), length=st.integers(1, 64 << 10), kind=st.sampled_from(["zero", "random"]))
def test_a_damaged_ros2_bag_recovers_its_intact_chunks(ros2_bag, tmp_path, where, length, kind):
    chunks = _messages_by_chunk(ros2_bag)
    assert len(chunks) >= 3
    data = ros2_bag.read_bytes()
    start = int(where * len(data))
    bad, fixed = tmp_path / "bad.mcap", tmp_path / "fixed.mcap"
    bad.write_bytes(_damage(data, start, length, kind, 0))
    recover_session(bad, fixed)
    got = _all_messages(fixed)
    untouched = [m for a, b, ms in chunks if b <= start or a >= start + length for m in ms]
    touched = {m[:3] for a, b, ms in chunks if not (b <= start or a >= start + length) for m in ms}
    assert _is_subsequence(untouched, got) and len(got) <= sum(len(ms) for _, _, ms in chunks)
    # rosbags writes no chunk CRCs: a hit on stored (incompressible) bytes cannot be detected, so a
    # message of a touched chunk may come back altered; nothing else may.
    original = {m for _, _, ms in chunks for m in ms}
    assert all(m in original or m[:3] in touched for m in got)


def test_a_zeroed_chunk_header_is_damage_not_an_empty_chunk(session, tmp_path):
    # Found by the property above: zeroed size, CRC and compression fields parsed as an empty,
    # uncompressed chunk (the rest taken as padding), so its messages vanished with nothing reported.
    path, chunks = session
    data = bytearray(path.read_bytes())
    a = chunks[1][0]
    data[a + 6:a + 50] = bytes(44)
    bad, fixed = tmp_path / "bad.mcap", tmp_path / "fixed.mcap"
    bad.write_bytes(bytes(data))
    report = recover_session(bad, fixed)
    assert report.chunks_kept == len(chunks) - 1 and report.damage[0].start == a
    assert report.lost == _count(chunks[1][2])


def test_a_grown_record_length_does_not_swallow_the_next_chunk(session, tmp_path):
    # Found by the property above (bit flips): a message index whose length grew by a flip parsed with
    # the rest taken as padding, so reading jumped over the next, intact chunk and lost it unreported.
    path, chunks = session
    data = bytearray(path.read_bytes())
    at = chunks[2][1]  # the first message index after chunk 2
    assert data[at] == 0x07
    data[at + 1:at + 9] = (chunks[3][1] - at - 9).to_bytes(8, "little")  # now ends where chunk 3 ends
    bad, fixed = tmp_path / "bad.mcap", tmp_path / "fixed.mcap"
    bad.write_bytes(bytes(data))
    report = recover_session(bad, fixed)
    assert _all_messages(fixed) == [m for _, _, ms in chunks for m in ms]
    assert report.chunks_kept == len(chunks) and report.damage and report.damage[0].start == at


def test_a_schema_damaged_in_every_copy_is_not_written_undecodable(session, tmp_path):
    # Found with 10x the fuzz budget: flips in the chunk holding a schema and in the summary's copy left
    # only a damaged copy (no CRC outside chunks), and the recovered file could not be decoded.
    path, chunks = session
    data = bytearray(path.read_bytes())
    holders = []  # each lane's first chunk defines the schemas (drivers/session/writer.py)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            f.seek(ci.chunk_start_offset + 9)
            if any(isinstance(r, Schema) and r.name == "sensor_msgs/msg/Image"
                   for r in breakup_chunk(Chunk.read(ReadDataStream(f)))):
                holders.append(ci)
    assert holders
    for holder in holders:
        middle = holder.chunk_start_offset + holder.chunk_length // 2
        data[middle:middle + 64] = bytes(64)
    at = data.index(b"uint32 height", summary.chunk_indexes[-1].chunk_start_offset)  # the summary's copy
    data[at + 12] ^= 0x01  # "height" -> "heighu": still parses, no longer decodes as an Image
    bad, fixed = tmp_path / "bad.mcap", tmp_path / "fixed.mcap"
    bad.write_bytes(bytes(data))
    report = recover_session(bad, fixed)
    assert any("sensor_msgs/msg/Image" in r and "replaced" in r for r in report.lost_records), report.summary()
    with SessionReader(fixed) as s:
        frames = list(s.frames())
    damaged = [h.chunk_start_offset + h.chunk_length // 2 for h in holders]
    untouched_images = [m for a, b, ms in chunks if not any(a <= d < b for d in damaged) for m in ms
                        if m[0] == "/rs/image"]
    assert len(frames) >= len(untouched_images) - 1 and all(f.image.size for f in frames)
