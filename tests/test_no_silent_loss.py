"""No silent loss: every read of a session checks what it read against what the file says it holds.

Properties over mutated copies of a session (bounded here; `benchmarks/fuzz_long.py` runs them long):
a reader returns every message the summary lists, or stops with one line naming the file, the damage and
`rig recover`; a command that exits 0 on a damaged copy reports what the intact file holds.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import pytest
from conftest import fuzz_budget
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.writer import Writer
from test_fuzz_files import CONFIG as FUZZ_CONFIG
from test_fuzz_files import assert_names_the_file, mutated_copy, small_session

from drivers.errors import SessionError
from drivers.session.reader import SessionReader
from rig.cli import main

CONFIG = dataclasses.replace(FUZZ_CONFIG, seed=4)


@pytest.fixture(scope="module")
def session_file(tmp_path_factory) -> Path:
    return small_session(tmp_path_factory.mktemp("loss"), CONFIG, 0.12)


@pytest.fixture(scope="module")
def intact_info(session_file) -> dict:
    return _info(session_file)[1]


def _info(path: Path) -> tuple[int, dict | None, str]:
    import contextlib
    import io

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(["info", "--json", str(path)])
    return code, json.loads(out.getvalue()) if code == 0 else None, err.getvalue()


def _second_chunk(path: Path):
    with open(path, "rb") as f:
        return sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)[1]


def test_a_zeroed_chunk_stops_every_reader_with_its_range(session_file, tmp_path):
    """The issue's case: zeros over a chunk read as an empty chunk by the mcap library, with exit 0."""
    damaged = tmp_path / "zeroed.mcap"
    shutil.copy(session_file, damaged)
    chunk = _second_chunk(session_file)
    with open(damaged, "r+b") as f:
        f.seek(chunk.chunk_start_offset)
        f.write(bytes(min(65536, chunk.chunk_length)))
    code, _, err = _info(damaged)
    assert code == 1 and err.count("\n") == 1
    assert f"damaged at bytes {chunk.chunk_start_offset}.." in err and "rig recover" in err
    assert main(["export", str(damaged), "--rosbag", str(tmp_path / "bag")]) == 1
    assert not (tmp_path / "bag").exists()
    with SessionReader(damaged) as s, pytest.raises(SessionError, match="no chunk where the index puts one"):
        list(s.frames())


def test_a_chunk_holding_other_counts_than_its_index_lists_is_damage(session_file, tmp_path):
    """What a chunk holds is compared with its message index: here the index of its first channel is
    shortened by one entry (the 16 bytes freed become an opaque record), so the two disagree."""
    import struct

    chunk = _second_chunk(session_file)
    channel, offset = next(iter(chunk.message_index_offsets.items()))
    data = bytearray(session_file.read_bytes())
    opcode, length = struct.unpack_from("<BQ", data, offset)
    channel_id, entries = struct.unpack_from("<HI", data, offset + 9)
    assert (opcode, channel_id) == (0x07, channel) and entries >= 16
    struct.pack_into("<BQHI", data, offset, 0x07, length - 16, channel, entries - 16)
    end = offset + 9 + length - 16
    data[end:end + 16] = bytes([0x7F]) + struct.pack("<Q", 7) + bytes(7)
    damaged = tmp_path / "miscounted.mcap"
    damaged.write_bytes(bytes(data))
    with SessionReader(damaged) as s, pytest.raises(SessionError, match=r"its index lists .*rig recover"):
        for _ in s.raw_messages():
            pass


def test_chunks_without_a_crc_are_said_to_be_uncheckable(session_file, tmp_path, capsys):
    """Other writers may leave chunk CRCs out (rosbag2's MCAP storage does): such damage cannot be detected,
    and `rig info` says so instead of implying the file was checked."""
    plain = tmp_path / "no_crc.mcap"
    with open(session_file, "rb") as src, open(plain, "wb") as out:
        reader = make_reader(src)
        summary = reader.get_summary()
        writer = Writer(out, enable_crcs=False, chunk_size=1 << 14)
        writer.start(profile="ros2", library="test")
        ids = {sid: writer.register_schema(s.name, s.encoding, s.data) for sid, s in summary.schemas.items()}
        channels = {cid: writer.register_channel(c.topic, c.message_encoding, ids[c.schema_id])
                    for cid, c in summary.channels.items()}
        for record in reader.iter_metadata():
            writer.add_metadata(record.name, record.metadata)
        for _, channel, message in reader.iter_messages(log_time_order=False):
            writer.add_message(channels[channel.id], message.log_time, message.data, message.publish_time,
                               message.sequence)
        writer.finish()
    assert main(["info", str(plain)]) == 0
    out = capsys.readouterr().out
    assert "carry no CRC (NOT CHECKABLE" in out
    fixed = tmp_path / "fixed.mcap"
    assert main(["recover", str(plain), "--out", str(fixed)]) == 0
    assert "carry no CRC: damage inside them cannot be detected" in capsys.readouterr().out
    assert main(["info", str(fixed)]) == 0  # the copy has CRCs of its own: it still says where it came from
    assert "nothing found lost; " in capsys.readouterr().out
    assert main(["info", str(session_file)]) == 0
    assert "every one matches its CRC and its index" in capsys.readouterr().out


@settings(max_examples=fuzz_budget(40), deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_a_reader_returns_what_the_summary_lists_or_says_why_not(session_file, tmp_path, data):
    path = mutated_copy(session_file, tmp_path, data.draw)
    try:
        with SessionReader(path) as s:
            listed = {topic: n for topic, n in s.topic_counts().items() if n}
            read: dict[str, int] = {}
            for _, channel, _ in s.raw_messages():
                read[channel.topic] = read.get(channel.topic, 0) + 1
            s.verify()
    except SessionError as error:
        assert_names_the_file(error, path, SessionError)
        assert "rig recover" in str(error) or "not an MCAP" in str(error)
    else:
        assert read == listed


@settings(max_examples=fuzz_budget(25), deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_info_exits_0_only_with_what_the_intact_file_holds(session_file, intact_info, tmp_path, data):
    path = mutated_copy(session_file, tmp_path, data.draw)
    code, info, err = _info(path)
    if code == 0:
        assert info["chunks"]["unchecked"] == 0
        for key in ("topics", "frames", "event_packets", "events", "triggers"):
            assert info[key] == intact_info[key], key
    else:
        assert err.startswith(f"rig: error: {path}: ") and err.count("\n") == 1, err


def test_correcting_a_salvaged_session_states_the_loss(session_file, tmp_path, tiny_model_path, capsys):
    from calib.calibration import save
    from drivers.sim import SimRig
    from inference.dataset import true_calibration

    damaged, fixed, calib = tmp_path / "damaged.mcap", tmp_path / "fixed.mcap", tmp_path / "calib.json"
    data = bytearray(session_file.read_bytes())
    chunk = _second_chunk(session_file)
    data[chunk.chunk_start_offset:chunk.chunk_start_offset + 512] = bytes(512)
    damaged.write_bytes(bytes(data))
    save(true_calibration(SimRig(CONFIG)), calib)
    args = ["--calib", str(calib), "--times", "1", "--outputs", "png", "--model", str(tiny_model_path)]
    assert main(["correct", str(damaged), "--out", str(tmp_path / "a"), *args]) == 1
    assert "rig recover" in capsys.readouterr().err
    assert main(["recover", str(damaged), "--out", str(fixed)]) == 0
    assert main(["correct", str(fixed), "--out", str(tmp_path / "b"), *args]) == 0
    assert f"{fixed} is incomplete (recovered from {damaged}" in capsys.readouterr().err
    report = json.loads((tmp_path / "b" / "report.json").read_text())
    assert report["session_losses"].startswith(f"recovered from {damaged}, 1 damaged ranges: lost ")
