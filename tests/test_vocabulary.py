"""The one vocabulary: the codec registry, `Role`, `SessionHeader` and `first_line` (issue 29)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from drivers.codecs import CODECS, NAMES, codec, codec_named
from drivers.errors import first_line
from drivers.interface import DeviceInfo, EventEncoding, EventPacket
from drivers.session.header import RECORDS, SessionHeader
from drivers.session.reader import SessionReader
from drivers.session.writer import SessionWriter
from drivers.vocabulary import Role

EVT2_SAMPLE = "expelliarmus__evt2_sample.raw"
EVT2_SAMPLE_EVENTS = 539481  # SOURCES.md: expelliarmus' own test and two other decoders agree


# --- the codec registry ---------------------------------------------------------------------------
def test_every_encoding_has_one_entry_found_by_each_of_its_names():
    assert set(CODECS) == set(EventEncoding) and NAMES == ("EVT3", "EVT2", "EVT21")
    for entry in CODECS.values():
        for spelling in (entry.encoding, entry.encoding.value, entry.name, entry.label):
            assert codec(spelling) is entry
        assert codec_named(entry.name) is entry and codec_named(entry.encoding.value) is None
    with pytest.raises(ValueError, match="unknown event encoding 'EVT4'"):
        codec("EVT4")


def test_the_registry_word_sizes_are_the_decoders():
    for entry in CODECS.values():
        decoder = entry.decoder(640, 480)
        assert decoder.encoding == entry.name and decoder.word_bytes == entry.word_bytes
        # Less than one word is held back until the rest of it comes.
        cd, triggers = decoder.decode(bytes(entry.word_bytes - 1))
        assert len(cd) == len(triggers) == 0 and decoder.pending_bytes == entry.word_bytes - 1


# One CD event at time low 0 right after TIME_HIGH = 1, in each encoding's own words.
_AFTER_ONE_TIME_HIGH = {
    EventEncoding.EVT3: np.array([0x8 << 12 | 1, 0x6 << 12, 0x0 << 12, 0x2 << 12], "<u2"),  # TH, TL, Y, X
    EventEncoding.EVT2: np.array([0x8 << 28 | 1, 0], "<u4"),  # TIME_HIGH, CD_OFF at (0, 0)
    EventEncoding.EVT21: np.array([0, 0x8 << 28 | 1, 1, 0], "<u4"),  # TIME_HIGH, CD_OFF mask 1 (low half first)
}


def test_a_time_high_step_is_worth_what_the_registry_says():
    for encoding, words in _AFTER_ONE_TIME_HIGH.items():
        entry = CODECS[encoding]
        cd, _ = entry.decoder(640, 480).decode(words.tobytes())
        assert cd["t"].tolist() == [entry.time_high_us] and entry.count(words.tobytes()) == 1


def test_writable_entries_encode_what_their_decoder_reads_and_the_others_refuse():
    from drivers.events import EVENT_DTYPE, TRIGGER_DTYPE

    cd = np.array([(3, 4, 1, 10), (5, 6, 0, 70), (7, 8, 1, 200)], EVENT_DTYPE)
    for entry in CODECS.values():
        if not entry.writable:
            with pytest.raises(ValueError, match="can write EVT3, EVT2"):
                entry.encoder(640, 480)
            continue
        top = np.array([(1, 100, entry.max_trigger_id)], TRIGGER_DTYPE)
        data = entry.encoder(640, 480).encode(cd, top)
        got_cd, got_tr = entry.decoder(640, 480).decode(data)
        assert got_cd.tolist() == cd.tolist() and got_tr.tolist() == top.tolist()
        assert entry.count(data) == len(cd)
        with pytest.raises(ValueError, match=f"within 0..{entry.max_trigger_id}"):
            entry.encoder(640, 480).encode(cd[:0], np.array([(1, 100, entry.max_trigger_id + 1)], TRIGGER_DTYPE))


@pytest.mark.parametrize("name", NAMES)
def test_raw_headers_name_encodings_by_the_registry(name):
    from drivers.raw_header import format_raw_header, parse_raw_header

    entry = codec_named(name)
    legacy = f"% evt {entry.evt}\n% geometry 640x480\n".encode()
    assert parse_raw_header(legacy).encoding == name
    if entry.writable:
        header = format_raw_header(name, 640, 480)
        assert f"% evt {entry.evt}\n".encode() in header and parse_raw_header(header).encoding == name
    else:
        with pytest.raises(ValueError, match="can only write EVT3 or EVT2"):
            format_raw_header(name, 640, 480)


# --- one Role ---------------------------------------------------------------------------------------
def test_one_spelling_per_role_and_the_old_one_still_reads():
    assert [r.value for r in Role] == ["rs", "events"]
    assert Role("ev") is Role.EVENTS and Role(" EV ") is Role.EVENTS and Role("events") is Role.EVENTS
    with pytest.raises(ValueError):
        Role("event")
    from drivers import backends

    assert backends.Role is Role  # what backends are opened as is the session's word


def test_an_old_devices_record_keyed_ev_reads_and_writes_back_as_events():
    header = SessionHeader.from_metadata({"devices": {"ev": {"model": "old"}, "rs": {"model": "cam"}}})
    assert header.device(Role.EVENTS) == {"model": "old"} and header.device("ev") == {"model": "old"}
    assert header.to_records() == {"devices": {"events": {"model": "old"}, "rs": {"model": "cam"}}}


# --- SessionHeader --------------------------------------------------------------------------------
def test_a_header_reads_sessions_that_lack_records_or_keys():
    empty = SessionHeader.from_metadata({})
    assert empty == SessionHeader() and empty.to_records() == {}
    assert empty.kind is None and empty.host_clock and empty.device(Role.RS) == {}
    assert empty.sim_config is None and empty.software_version is None
    assert empty.recovered == {} and not empty.finished and empty.truth is None
    odd = SessionHeader.from_metadata({"rig": "text", "devices": {"rs": "text"}, "truth": {},
                                       "recording": {"recovered": {"complete": True}}})
    assert odd.rig == {} and odd.devices == {} and odd.truth == {} and odd.sim_config is None
    assert odd.recovered == {"complete": True} and not odd.finished
    assert SessionHeader.from_metadata({"rig": {"kind": "imported"}}).host_clock is False


def test_a_header_writes_the_records_and_keys_sessions_always_had(tmp_path):
    info = DeviceInfo(model="Gen3", serial="7", width=640, height=480, backend="replay",
                      encoding=EventEncoding.EVT2, extra={"file": "a.mcap"})
    source = type("Source", (), {"info": info})()
    header = SessionHeader.of_sources({"kind": "recorded", "rs_backend": "sim", "ev_backend": "replay:a.mcap"},
                                      None, source, truth={"note": "n"})
    writer = SessionWriter(tmp_path / "s.mcap")
    header.write(writer)
    SessionHeader(recording={"imported": {"frames": 0}}).write(writer)  # after the last message, as writers do
    writer.finish()
    with SessionReader(tmp_path / "s.mcap") as reader:
        metadata = reader.metadata()
        read = SessionHeader.read(reader)
    # The writer's own records beside these (`software`, the seek index's) are the writer's to write.
    metadata = {name: values for name, values in metadata.items() if name in RECORDS}
    assert sorted(metadata) == ["devices", "recording", "rig", "software", "truth"]
    assert metadata["devices"] == {"events": {"model": "Gen3", "serial": "7", "firmware": "", "width": 640,
                                              "height": 480, "backend": "replay", "live": False,
                                              "encoding": "evt2", "file": "a.mcap"}}
    assert read.to_records() == metadata  # read once, written back: the same records, keys and values
    assert read.kind == "recorded" and read.finished and read.software_version.startswith("hybrid-rig")


def test_a_simulated_session_header_carries_its_truth(tmp_path):
    from drivers.sim import SimConfig
    from rig.simulate import simulate_session

    config = SimConfig.from_dict({"rs": {"width": 64, "height": 48}, "events": {"width": 64, "height": 48}})
    simulate_session(tmp_path / "s.mcap", config, 0.1, truth_per_frame=0)
    with SessionReader(tmp_path / "s.mcap") as reader:
        header = SessionHeader.read(reader)
        metadata = {name: values for name, values in reader.metadata().items() if name in RECORDS}
    assert header.kind == "simulated" and SimConfig.from_dict(header.sim_config) == config
    assert header.device(Role.EVENTS)["encoding"] == "evt3" and header.device(Role.RS)["backend"] == "sim"
    assert header.to_records() == metadata


# --- first_line -----------------------------------------------------------------------------------
@pytest.mark.parametrize("error, limit, typed, line", [
    (ValueError("first\nsecond"), None, False, "first"),
    (ValueError("  padded  \nsecond"), None, False, "padded"),
    (ValueError("abcdef"), 3, False, "abc"),
    (ValueError(""), 3, False, "ValueError"),
    (KeyError("k"), None, True, "KeyError: 'k'"),
    (OSError("x" * 50), 10, True, "OSError: " + "x" * 10),
    (RuntimeError(" \n "), None, True, "RuntimeError"),
])
def test_first_line(error, limit, typed, line):
    assert first_line(error, limit, typed=typed) == line


# --- the recorder counts with the registry --------------------------------------------------------
def _evt2_session(path, raw, packet_bytes: int = 1 << 14) -> None:
    """A session holding a RAW file's EVT 2.0 words as they are, in packets (as an EVT 2.0 camera sends them)."""
    from drivers.raw_header import parse_raw_header

    data = raw.read_bytes()
    header = parse_raw_header(data)
    payload = data[header.data_offset:]
    writer = SessionWriter(path)
    device = {"model": "Gen3", "width": header.width, "height": header.height}
    SessionHeader(devices={Role.EVENTS: device}).write(writer)
    for seq, at in enumerate(range(0, len(payload), packet_bytes)):
        writer.write_packet(EventPacket(data=payload[at:at + packet_bytes], seq=seq, width=header.width,
                                        height=header.height, host_time_ns=1_000_000 * (seq + 1),
                                        encoding=EventEncoding.EVT2))
    writer.finish()


def test_a_replayed_evt2_recording_counts_in_rig_info_as_it_decodes(prophesee_dir, tmp_path, capsys):
    from drivers.interface import decode_packets
    from rig.cli import main

    camera, again = tmp_path / "camera.mcap", tmp_path / "again.mcap"
    _evt2_session(camera, prophesee_dir / EVT2_SAMPLE)
    assert main(["-q", "record", "--rs", f"replay:{camera}", "--ev", f"replay:{camera}", "--duration", "1",
                 "--out", str(again)]) == 0
    capsys.readouterr()
    with SessionReader(again) as session:
        packets = list(session.packets())
        decoded = sum(len(d.cd) for d in decode_packets(packets))
        header = SessionHeader.read(session)
    assert {p.encoding for p in packets} == {EventEncoding.EVT2} and decoded == EVT2_SAMPLE_EVENTS
    # Counted as EVT 3.0 words, as the recorder once did, the same bytes give another total.
    assert sum(codec(EventEncoding.EVT3).count(p.data) for p in packets) != decoded
    assert header.recording["events"]["events"] == decoded
    assert header.device(Role.EVENTS)["model"] == "Gen3" and header.rig["ev_backend"] == f"replay:{camera}"
    assert main(["info", "--json", str(again)]) == 0
    assert json.loads(capsys.readouterr().out)["events"] == decoded
    assert main(["info", str(again)]) == 0
    out = capsys.readouterr().out
    assert f"events      {decoded} in {len(packets)} packets, 640x480" in out and "device      events: Gen3" in out
