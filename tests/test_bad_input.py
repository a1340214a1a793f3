"""Truncated, corrupt and foreign inputs: every complete event or a one-line typed error, never a crash."""

from __future__ import annotations

import re
import warnings

import numpy as np
import pytest
from conftest import fuzz_budget
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import drivers
from drivers.errors import DecodeError, TruncatedDataWarning
from drivers.raw_header import parse_raw_header

HEADER = b"% evt 3.0\n% format EVT3;height=720;width=1280\n% end\n"


def test_truncated_raw_keeps_every_complete_event(prophesee_dir, tmp_path):
    src = prophesee_dir / "faery__evt2.raw"
    whole = drivers.read_events(src)
    data = src.read_bytes()
    offset = drivers.read_raw_header(src).data_offset
    keep = offset + (len(data) - offset) // 4 * 4 - 4 * 1000 - 1  # ends 3 bytes into a word
    cut = tmp_path / "cut.raw"
    cut.write_bytes(data[:keep])
    with pytest.warns(TruncatedDataWarning, match="3 trailing bytes"):
        part = drivers.read_events(cut)
    assert part.trailing_bytes == 3
    np.testing.assert_array_equal(part.cd, whole.cd[:len(part.cd)])
    assert len(whole.cd) - len(part.cd) <= 1001
    with pytest.warns(TruncatedDataWarning):
        chunks = list(drivers.iter_events(cut, chunk_bytes=4096))
    assert chunks[-1].trailing_bytes == 3


def test_truncated_dat_keeps_every_complete_event(prophesee_dir, tmp_path):
    src = prophesee_dir / "tonic__sample_ncars.dat"
    cut = tmp_path / "cut.dat"
    cut.write_bytes(src.read_bytes()[:-5])  # 8-byte records: 3 bytes of the last one remain
    with pytest.warns(TruncatedDataWarning, match="3 trailing bytes"):
        part = drivers.read_events(cut)
    assert len(part.cd) == 2009 - 1


@pytest.mark.parametrize("content, problem", [
    (b"", "no RAW header"),
    (b"\x00\x01garbage" * 50, "no RAW header"),
    (b"% evt 9.9\n% geometry 10x10\n", "cannot tell the event encoding"),
    (b"% format HISTO3D;width=10;height=10\n% end\n", "unsupported event encoding"),
    (b"% evt 3.0\n% end\n", "no geometry"),
    (b"% format EVT3;width=10;height=20\n% geometry 10x30\n% end\n", "disagrees"),
    (b"% format EVT3;width=4000;height=20\n% end\n", "outside what EVT formats can address"),
    (b"% format EVT21;width=40;height=20;endianness=big\n% end\n", "unknown endianness"),
    (b"% geometry wide\n% evt 3.0\n", "geometry"),
])
def test_bad_headers_name_the_file_and_the_problem(tmp_path, content, problem):
    path = tmp_path / "bad.raw"
    path.write_bytes(content)
    with pytest.raises(DecodeError, match=problem) as info:
        drivers.read_events(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_unknown_suffix_without_header_is_refused(tmp_path):
    path = tmp_path / "events.bin"
    path.write_bytes(b"\x00" * 64)
    with pytest.raises(DecodeError, match="not a Prophesee RAW or DAT"):
        drivers.read_events(path)


def test_raw_file_by_another_name_is_read_from_its_header(prophesee_dir, tmp_path):
    path = tmp_path / "recording.evt"
    path.write_bytes((prophesee_dir / "expelliarmus__evt3_pedestrians_5000ev.raw").read_bytes())
    assert len(drivers.read_events(path).cd) == 5000


def test_dat_with_unsupported_type_is_refused(tmp_path):
    path = tmp_path / "flow.dat"
    path.write_bytes(b"% Version 2\n" + bytes([40, 16]) + b"\x00" * 32)
    with pytest.raises(DecodeError, match="type 40"):
        drivers.read_events(path)


@pytest.mark.parametrize("content, problem", [
    (np.random.default_rng(0).integers(0, 256, 100_000, np.uint8).tobytes(), "header-less file"),
    (b"\x00" * 64, "header-less file"),
    (b"% Version 2\n" + bytes([40, 16]) + b"\x00" * 32, "DAT event type 40 is not supported"),
    (b"% Version 2\n" + bytes([12, 16]) + b"\x00" * 32, "should have 8-byte records, header says 16"),
    (b"% Version 2\n" + bytes([14, 8]) + b"\x00" * 32, "should have 24-byte records, header says 8"),
    (b"% Width 0\n% Height 480\n" + bytes([12, 8]) + b"\x00" * 32, "Width 0 is impossible"),
    (b"% Width 640\n% Height 99999\n" + bytes([12, 8]) + b"\x00" * 32, "Height 99999 is impossible"),
    (b"% Width wide\n% Height 480\n" + bytes([12, 8]) + b"\x00" * 32, "Width 'wide' is not a whole number"),
    (b"% Version 2\n", "ends before its event type and size"),
])
def test_bad_dat_files_are_refused_in_one_line(tmp_path, content, problem):
    # Issue 19: 100 kB of random bytes named .dat "decoded" as 12,500 events on a 16384x16384 sensor.
    path = tmp_path / "random.dat"
    path.write_bytes(content)
    with pytest.raises(DecodeError, match=re.escape(problem)) as info:
        drivers.read_events(path)
    assert str(info.value).startswith(f"{path}: ") and "\n" not in str(info.value)
    with pytest.raises(DecodeError, match=re.escape(problem)):
        list(drivers.iter_events(path))


def test_header_without_end_stops_at_binary_data_that_looks_like_a_line():
    head = HEADER[:-6]  # no "% end": the payload starts at the first non-header line
    payload = b"% \x8a\x01\n" + b"\x00" * 8  # EVT words that happen to begin with "% "
    header = parse_raw_header(head + payload)
    assert header.data_offset == len(head) and set(header.fields) == {"evt", "format"}


def _decode_quietly(data: bytes, tmp_path, name: str = "fuzz.raw"):
    path = tmp_path / name
    path.write_bytes(data)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", TruncatedDataWarning)
        try:
            result = drivers.read_events(path)
        except DecodeError as error:  # the type is caught above; the one line names the file
            assert str(error).startswith(f"{path}: ") and "\n" not in str(error), str(error)
            return None
    assert result.cd.dtype == drivers.EVENT_DTYPE
    if len(result.cd):
        assert int(result.cd["x"].max()) < result.width and int(result.cd["y"].max()) < result.height
    return result


@settings(max_examples=fuzz_budget(150), deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(body=st.binary(max_size=4096), encoding=st.sampled_from([b"EVT3", b"EVT2", b"EVT21"]),
       width=st.integers(1, 2048), height=st.integers(1, 2048))
def test_random_payload_never_crashes(tmp_path, body, encoding, width, height):
    header = b"% format " + encoding + b";height=%d;width=%d\n%% end\n" % (height, width)
    _decode_quietly(header + body, tmp_path)


@settings(max_examples=fuzz_budget(150), deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_mutated_real_files_never_crash(prophesee_dir, tmp_path, data):
    name = data.draw(st.sampled_from(["expelliarmus__evt3_pedestrians_5000ev.raw", "tonic__sample_ncars.dat",
                                      "event_camera_codecs__evt3_trigger_1280x720.raw"]))
    raw = bytearray((prophesee_dir / name).read_bytes()[:40000])
    for _ in range(data.draw(st.integers(0, 30))):
        pos = data.draw(st.integers(0, len(raw) - 1))
        raw[pos] ^= 1 << data.draw(st.integers(0, 7))
    cut = data.draw(st.integers(0, len(raw)))
    if data.draw(st.booleans()):
        a, b = sorted(data.draw(st.integers(0, len(raw))) for _ in range(2))
        raw = raw[:b] + raw[a:b] + raw[b:]  # a duplicated block of records
    _decode_quietly(bytes(raw[:cut]), tmp_path, name)


def test_random_bytes_never_crash_any_decoder():
    rng = np.random.default_rng(0)
    for encoding in ("EVT3", "EVT2", "EVT21"):
        for endianness in ("little", "legacy"):
            dec = drivers.StreamDecoder(encoding, 17, 9, endianness)
            for _ in range(20):
                cd, tr = dec.decode(rng.integers(0, 256, int(rng.integers(0, 20000)), np.uint8).tobytes())
                if len(cd):
                    assert int(cd["x"].max()) < 17 and int(cd["y"].max()) < 9


def test_rig_info_on_random_bytes_named_dat_exits_1_in_one_line(tmp_path):
    import subprocess
    import sys

    path = tmp_path / "random.dat"
    path.write_bytes(np.random.default_rng(1).integers(0, 256, 100_000, np.uint8).tobytes())
    proc = subprocess.run([sys.executable, "-m", "rig.cli", "info", str(path)], capture_output=True, text=True)
    assert proc.returncode == 1 and proc.stdout == "" and proc.stderr.count("\n") == 1
    assert str(path) in proc.stderr and "header-less file" in proc.stderr and "Traceback" not in proc.stderr
