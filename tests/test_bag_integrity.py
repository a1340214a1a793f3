"""`rig import --bag` never drops a message without a word (issue 32, "No silent loss").

A .db3 passes SQLite's own integrity check first; the messages read per topic are held to what each
storage file lists (a .db3's messages table, an MCAP summary's statistics) and to metadata.yaml. A bag
that disagrees is a one-line error naming the file, and nothing is written. The damaged .db3 copies are
of the real sample bag, one bit flipped, at offsets found by flipping every bit of its pages in a script
and keeping those the old reader (rosbags alone) read without an error.
"""

from __future__ import annotations

import shutil
import sqlite3
import struct

import pytest
from synthetic_events import random_stream
from test_import_bag import EVENTS, packet_msg, write_bag

from drivers.session.reader import SessionReader
from drivers.stream_encoder import StreamEncoder
from rig.cli import main

SAMPLE = "event_camera_codecs__test_data_evt3_trigger_0.db3"
SAMPLE_YAML = "event_camera_codecs__test_data_evt3_trigger_metadata.yaml"
STORAGE = "test_data_evt3_trigger_0.db3"  # the name the sample's metadata.yaml gives its storage file
TOPIC = "/event_camera/events"


@pytest.fixture
def sample_bag(prophesee_dir, tmp_path):
    """The real sample as the rosbag2 directory it was recorded as: its .db3 and its metadata.yaml."""
    bag = tmp_path / "bag"
    bag.mkdir()
    shutil.copyfile(prophesee_dir / SAMPLE, bag / STORAGE)
    shutil.copyfile(prophesee_dir / SAMPLE_YAML, bag / "metadata.yaml")
    return bag


def _flip(path, offset: int, bit: int) -> None:
    data = bytearray(path.read_bytes())
    data[offset] ^= 1 << bit
    path.write_bytes(bytes(data))


def _bag_state(bag):
    return {p.name: p.read_bytes() for p in bag.iterdir()}


def _import_fails(bag, source, out, capsys, *words) -> None:
    """`rig import --bag source` exits 1 with one stderr line naming the file; the bag is left as it was."""
    before = _bag_state(bag)
    assert main(["import", "--bag", str(source), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    for word in words:
        assert word in err, (word, err)
    assert not out.exists() and not list(out.parent.glob("*.partial"))
    assert _bag_state(bag) == before  # nothing written to the bag, nothing (-shm, -journal) created beside it


def test_intact_copy_imports_every_packet_without_a_word(sample_bag, tmp_path, capsys):
    for source in (sample_bag, sample_bag / STORAGE):
        out = tmp_path / f"{source.name}.session.mcap"
        assert main(["-q", "import", "--bag", str(source), "--out", str(out)]) == 0
        captured = capsys.readouterr()
        assert captured.err == "" and "105 event packets (82469 events)" in captured.out
        with SessionReader(out) as s:
            assert s.topic_counts()["/events"] == 105


# Each flip, one bit of the sample's 897024 bytes (pages of 4096: page 6, bytes 20480.., is the timestamp index,
# rosbags' way through the messages; page 8, bytes 28672.., holds message 1), made the old import exit 0.
DAMAGED_DB3 = {
    # The index page's cell count 105 -> 104: 104 of 105 packets (81721 of 82469 events), no error.
    "index-cell-count": (20484, 0, "SQLite's integrity check: Fragmentation of 13 bytes"),
    # Message 1's topic_id column type 9 (the constant 1) -> 0x19 (text): 104 packets (82233 events).
    "record-header": (30640, 4, "SQLite's integrity check: database disk image is malformed"),
    # The same type byte -> 8 (the constant 0): SQLite's checks pass, and rosbags finds message 1 on no topic.
    "topic-id": (30640, 0, "1 messages in its messages table name no topic"),
    # The last index entry's timestamp becomes a float: all 105 read, one at log time 0. quick_check passes it.
    "index-entry": (23214, 0, "row 105 missing from index timestamp_idx"),
}


@pytest.mark.parametrize("case", DAMAGED_DB3)
def test_bit_flipped_db3_is_one_line_and_writes_nothing(sample_bag, tmp_path, capsys, case):
    offset, bit, says = DAMAGED_DB3[case]
    _flip(sample_bag / STORAGE, offset, bit)
    for source in (sample_bag, sample_bag / STORAGE):
        _import_fails(sample_bag, source, tmp_path / "s.mcap", capsys, f"{sample_bag / STORAGE}: truncated or corrupt",
                      says)


def test_metadata_yaml_that_disagrees_with_the_db3(sample_bag, tmp_path, capsys):
    meta = sample_bag / "metadata.yaml"
    meta.write_text(meta.read_text().replace("      message_count: 105", "      message_count: 106"))
    _import_fails(sample_bag, sample_bag, tmp_path / "s.mcap", capsys,
                  f"{meta}: lists 106 messages on {TOPIC}, but 105 are in its files", "alone is read without it")
    # The storage file on its own is read without the yaml.
    assert main(["-q", "import", "--bag", str(sample_bag / STORAGE), "--out", str(tmp_path / "s.mcap")]) == 0


def test_db3_left_with_its_write_ahead_log(sample_bag, tmp_path, capsys):
    # A recorder in WAL mode that did not close the bag: messages in the -wal, which rosbags does not read.
    db3 = sample_bag / STORAGE
    live = sqlite3.connect(db3)
    try:
        live.execute("PRAGMA journal_mode=wal")
        live.execute("PRAGMA wal_autocheckpoint=0")
        live.execute("INSERT INTO messages(topic_id, timestamp, data) SELECT topic_id, timestamp + 1, data "
                     "FROM messages WHERE id = 105")
        live.commit()
        crashed = tmp_path / "crashed"
        crashed.mkdir()
        for name in (STORAGE, STORAGE + "-wal"):
            shutil.copyfile(sample_bag / name, crashed / name)
    finally:
        live.close()
    _import_fails(crashed, crashed / STORAGE, tmp_path / "s.mcap", capsys, f"{crashed / STORAGE}: {STORAGE}-wal")


def _mcap_bag(tmp_path):
    """A rosbag2 MCAP bag (as `rosbags` writes it: chunks without CRCs) of 8 evt3 event packets, logged at 5000 + k."""
    cd, triggers = random_stream(3, 2000, width=640, height=480, t0=1_000_000, max_gap=40, runs=True, n_triggers=0,
                          max_id=0)
    encoder = StreamEncoder("EVT3", width=640, height=480)
    packets = [encoder.encode(cd[a:a + 250], triggers) for a in range(0, len(cd), 250)]
    msgs = [(5_000 + k, packet_msg(data, k, 5_000 + k, width=640, height=480)) for k, data in enumerate(packets)]
    return write_bag(tmp_path / "mcapbag", {TOPIC: (EVENTS, msgs)})


def test_mcap_bag_intact(tmp_path, capsys):
    bag = _mcap_bag(tmp_path)
    assert main(["-q", "import", "--bag", str(bag), "--out", str(tmp_path / "s.mcap")]) == 0
    captured = capsys.readouterr()
    assert captured.err == "" and "8 event packets (2000 events)" in captured.out


def test_mcap_message_on_a_damaged_channel_id(tmp_path, capsys):
    bag = _mcap_bag(tmp_path)
    storage = bag / "mcapbag_0.mcap"
    data = bytearray(storage.read_bytes())
    # Message 3's record: opcode, length, channel id (u16), then sequence 0 and its log and publish times.
    at = data.find(struct.pack("<IQQ", 0, 5_003, 5_003)) - 2
    assert data[at:at + 2] == struct.pack("<H", 1)
    data[at] ^= 0x40  # a channel the file does not have: rosbags skipped the message, the old import wrote 7 of 8
    storage.write_bytes(bytes(data))
    for source in (bag, storage):
        _import_fails(bag, source, tmp_path / "s.mcap", capsys,
                      f"{storage}: read 7 messages on {TOPIC}, but its summary's statistics count 8", "rig recover")


def test_mcap_metadata_yaml_that_disagrees(tmp_path, capsys):
    bag = _mcap_bag(tmp_path)
    meta = bag / "metadata.yaml"
    text = meta.read_text()
    assert text.count("message_count: 8") == 3  # the bag's, its topic's and its file's
    meta.write_text(text.replace("message_count: 8", "message_count: 9"))
    _import_fails(bag, bag, tmp_path / "s.mcap", capsys, f"{meta}: lists 9 messages on {TOPIC}, but 8 are in its files")
