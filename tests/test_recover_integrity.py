"""`rig recover` keeps every chunk whose CRC matches, and says when a file's chunks cannot be checked.

A chunk's size field is a hint (zstd and lz4 frames carry their own length): a flip in it must not
cost the chunk when its bytes match its CRC. A chunk with CRC 0 is unchecked, which the report must
say rather than "nothing lost"; and a zeroed chunk, which also reads CRC 0, is damage, not an empty chunk.
"""

from __future__ import annotations

import zlib
from pathlib import Path

import lz4.frame
import pytest
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.reader import make_reader
from mcap.records import Chunk, Message, Schema
from mcap.writer import CompressionType, Writer

from drivers.session import chunks, recover
from drivers.session.reader import SessionReader
from drivers.session.recover import recover_session, survey_session
from drivers.sim import EventCameraConfig, RSCameraConfig, SceneConfig, SimConfig
from rig.simulate import simulate_session

CONFIG = SimConfig(rs=RSCameraConfig(width=160, height=96, fps=50, line_time_ns=50_000, exposure_ns=500_000),
                   events=EventCameraConfig(width=150, height=100), scene=SceneConfig(name="pan", speed=300.0),
                   seed=7)
# A chunk record: opcode (1), record length (8), then message_start_time, message_end_time (8 each),
# uncompressed_size (8), uncompressed_crc (4), compression (length-prefixed string), records.
SIZE_FIELD = 1 + 8 + 8 + 8
CRC_FIELD = SIZE_FIELD + 8


@pytest.fixture(scope="module", params=["zstd", "lz4", "none"])
def session(request, tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp(f"integrity-{request.param}") / "s.mcap"
    simulate_session(path, CONFIG, 0.2, truth_per_frame=0, chunk_bytes=1 << 16, compression=request.param)
    return path


@pytest.fixture(scope="module")
def zstd_session(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("integrity") / "s.mcap"
    simulate_session(path, CONFIG, 0.2, truth_per_frame=0, chunk_bytes=1 << 16)
    return path


def _chunks(path: Path) -> list[tuple[int, int]]:
    """(start offset, length) of every chunk, in file order, from the file's own (intact) summary."""
    with open(path, "rb") as f:
        indexes = make_reader(f).get_summary().chunk_indexes
    return sorted((ci.chunk_start_offset, ci.chunk_length) for ci in indexes)


def _contents(path: Path) -> tuple[dict[str, int], int, int]:
    """Messages per topic (from the summary), and the frames and event packets that read back."""
    with SessionReader(path) as s:
        return s.topic_counts(), sum(1 for _ in s.frames()), sum(1 for _ in s.packets())


def _messages_per_chunk(path: Path) -> list[dict[str, int]]:
    """Messages per topic in each chunk, in file order (read with the mcap library from the intact file)."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        starts = sorted(ci.chunk_start_offset for ci in summary.chunk_indexes)
        per_chunk: list[dict[str, int]] = [{} for _ in starts]
        for ci in summary.chunk_indexes:
            counts = per_chunk[starts.index(ci.chunk_start_offset)]
            for cid, offset in ci.message_index_offsets.items():
                f.seek(offset + 9 + 2)  # opcode, length, channel id: then the records' byte length
                n = int.from_bytes(f.read(4), "little") // 16
                topic = summary.channels[cid].topic
                counts[topic] = counts.get(topic, 0) + n
    return per_chunk


def _with_crcs_zeroed(path: Path, out: Path) -> Path:
    """A copy whose chunks carry CRC 0 (not checked), as rosbag2's MCAP storage writes them."""
    data = bytearray(path.read_bytes())
    for start, _ in _chunks(path):
        data[start + CRC_FIELD:start + CRC_FIELD + 4] = bytes(4)
    out.write_bytes(bytes(data))
    return out


def _rewritten_without_crcs(path: Path, out: Path, *, data_crc: bool = False) -> Path:
    """The session written again by the mcap library's own Writer with CRCs off, chunks uncompressed."""
    with open(path, "rb") as f, open(out, "wb") as g:
        reader = make_reader(f)
        summary = reader.get_summary()
        writer = Writer(g, chunk_size=1 << 16, compression=CompressionType.NONE, enable_crcs=False,
                        enable_data_crcs=data_crc)
        writer.start(profile="ros2", library="test")
        schemas = {sid: writer.register_schema(s.name, s.encoding, s.data) for sid, s in summary.schemas.items()}
        channels = {cid: writer.register_channel(c.topic, c.message_encoding, schemas[c.schema_id], c.metadata)
                    for cid, c in summary.channels.items()}
        for _, channel, message in reader.iter_messages(log_time_order=False):
            writer.add_message(channels[channel.id], message.log_time, message.data, message.publish_time,
                               message.sequence)
        for record in reader.iter_metadata():
            writer.add_metadata(record.name, record.metadata)
        writer.finish()
    return out


@pytest.mark.parametrize("bit", [0, 13, 62])
def test_a_flipped_size_field_keeps_the_chunk_its_crc_vouches_for(session, tmp_path, bit):
    # Measured: a flip of bit 0 ("decompresses to 4369575 bytes, not 4369574") dropped a whole chunk
    # the mcap library reads fully; bit 62 is a size no chunk could have, which must not be allocated.
    start, _ = _chunks(session)[2]
    data = bytearray(session.read_bytes())
    field = start + SIZE_FIELD
    size = int.from_bytes(data[field:field + 8], "little")
    with open(session, "rb") as f:
        index = next(ci for ci in make_reader(f).get_summary().chunk_indexes if ci.chunk_start_offset == start)
    assert data[start] == 0x06 and size == index.uncompressed_size  # the field, not a neighbour
    data[field:field + 8] = (size ^ (1 << bit)).to_bytes(8, "little")
    bad, fixed = tmp_path / "bad.mcap", tmp_path / "fixed.mcap"
    bad.write_bytes(bytes(data))
    report = recover_session(bad, fixed)
    assert not report.damage and report.chunks_kept == len(_chunks(session)), report.summary()
    assert _contents(fixed) == _contents(session)
    assert len(report.repaired) == 1 and f"chunk at byte {start}" in report.repaired[0]
    assert "nothing lost" in report.summary() and "repaired" in report.summary()
    with SessionReader(fixed) as s:
        assert s.metadata()["recording"]["recovered"]["complete"] is True


def test_chunks_without_crc_are_said_to_be_unchecked(zstd_session, tmp_path):
    n = len(_chunks(zstd_session))
    unchecked = _with_crcs_zeroed(zstd_session, tmp_path / "nocrc.mcap")
    survey = survey_session(unchecked)
    text = survey.summary()
    assert not survey.damage and survey.unchecked_chunks == n
    assert f"; {n} of {n} chunks carry no CRC: damage inside them cannot be detected" in text
    assert "nothing lost" not in text
    assert survey.to_dict()["unchecked_chunks"] == n
    fixed = tmp_path / "fixed.mcap"
    recover_session(unchecked, fixed)
    with SessionReader(fixed) as s:  # the copy's chunks get fresh CRCs: the record keeps the truth
        assert s.metadata()["recording"]["recovered"]["unchecked_chunks"] == n
    assert _contents(fixed) == _contents(zstd_session)


def test_a_file_written_without_crcs_is_said_to_be_unchecked(zstd_session, tmp_path):
    bare = _rewritten_without_crcs(zstd_session, tmp_path / "bare.mcap")
    survey = survey_session(bare)
    n = survey.chunks_kept
    assert n > 1 and not survey.damage and survey.to_dict()["unchecked_chunks"] == n
    assert f"{n} of {n} chunks carry no CRC: damage inside them cannot be detected" in survey.summary()


def test_a_matching_data_section_crc_checks_chunks_that_carry_none(zstd_session, tmp_path):
    covered = _rewritten_without_crcs(zstd_session, tmp_path / "datacrc.mcap", data_crc=True)
    survey = survey_session(covered)
    assert survey.unchecked_chunks == 0 and survey.summary().endswith("; nothing lost")
    data = bytearray(covered.read_bytes())
    start, length = _chunks(covered)[1]
    data[start + length // 2] ^= 0x10  # inside a message: still parses, but the data section's CRC fails
    covered.write_bytes(bytes(data))
    assert survey_session(covered).unchecked_chunks == survey.chunks_kept


@pytest.mark.parametrize("crc", ["checked", "zeroed", "never written"])
def test_an_all_zero_chunk_is_damage_with_its_messages_counted(zstd_session, tmp_path, crc):
    source = {"checked": lambda: zstd_session,
              "zeroed": lambda: _with_crcs_zeroed(zstd_session, tmp_path / "nocrc.mcap"),
              "never written": lambda: _rewritten_without_crcs(zstd_session, tmp_path / "bare.mcap")}[crc]()
    chunks = _chunks(source)
    start = chunks[1][0]
    end = start + (64 << 10)
    data = bytearray(source.read_bytes())
    data[start:end] = bytes(end - start)
    bad, fixed = tmp_path / "bad.mcap", tmp_path / "fixed.mcap"
    bad.write_bytes(bytes(data))
    report = recover_session(bad, fixed)
    assert report.damage and report.damage[0].start == start, report.summary()
    counts, _, _ = _contents(source)
    missing = {t: n - report.messages.get(t, 0) for t, n in counts.items() if n > report.messages.get(t, 0)}
    assert report.lost == missing and sum(missing.values()) > 0, report.summary()
    assert "nothing lost" not in report.summary()
    if crc != "never written":  # the intact summary guides the reading: exactly the chunks the zeros touch are lost
        touched = [i for i, (a, length) in enumerate(chunks) if a < end and a + length > start]
        lost: dict[str, int] = {}
        for i in touched:
            for topic, n in _messages_per_chunk(source)[i].items():
                lost[topic] = lost.get(topic, 0) + n
        assert report.lost == lost
        assert report.chunks_kept == len(chunks) - len(touched) and report.chunks_skipped == len(touched)


def test_an_empty_chunk_where_the_summary_indexes_a_full_one_is_damage(zstd_session, tmp_path):
    # An empty, uncompressed chunk with CRC 0 is a valid record, and what a chunk with its size, CRC
    # and compression fields zeroed would read as: where the summary indexes another chunk, it is damage.
    source = _with_crcs_zeroed(zstd_session, tmp_path / "nocrc.mcap")
    chunks = _chunks(source)
    start, length = chunks[3]
    empty = bytes([0x06]) + (8 + 8 + 8 + 4 + 4 + 8).to_bytes(8, "little") + bytes(40)
    data = bytearray(source.read_bytes())
    data[start:start + len(empty)] = empty
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    report = survey_session(bad)
    assert report.chunks_kept == len(chunks) - 1 and report.damage[0].start == start
    assert "not the chunk the summary indexes" in report.damage[0].reason
    assert report.lost == _messages_per_chunk(source)[3]


@pytest.mark.parametrize("compression", ["zstd", "lz4"])
def test_frames_that_do_not_state_their_length_are_read_in_bounded_pieces(compression, monkeypatch):
    # Some writers leave the length out of the frame header: then nothing but the data bounds the output.
    builder = RecordBuilder()
    for i in range(3000):
        Message(channel_id=1, sequence=i, log_time=i, publish_time=i, data=bytes(200)).write(builder)
    Schema(id=1, name="s", encoding="ros2msg", data=b"uint8 x").write(builder)
    records = builder.end()
    if compression == "zstd":
        data = zstandard.ZstdCompressor(write_content_size=False).compress(records)
    else:
        data = lz4.frame.compress(records, store_size=False)
    chunk = Chunk(compression=compression, data=data, message_start_time=0, message_end_time=2999,
                  uncompressed_crc=zlib.crc32(records), uncompressed_size=2**62)  # a size no chunk has
    monkeypatch.setattr(chunks, "DECOMPRESS_PIECE", 4096)  # the one bounded path reader and recover share
    contents = recover._chunk_records(chunk)
    assert len(contents.records) == 3001 and contents.size == len(records) and contents.crc_checked
    monkeypatch.setattr(chunks, "MAX_CHUNK_BYTES", len(records) - 1)
    with pytest.raises(recover._Bad, match="more than"):
        recover._chunk_records(chunk)
