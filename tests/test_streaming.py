"""Chunked decoding equals whole-file decoding, for every way of cutting the bytes."""

from __future__ import annotations

import numpy as np
from conftest import fuzz_budget
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from synthetic_events import random_stream

import drivers
from drivers import StreamDecoder

SAMPLES = ["expelliarmus__evt3_sample.raw", "event_camera_py__test_events_1_evt3_640x480.raw",
           "faery__evt2.raw", "event_camera_codecs__evt3_trigger_1280x720.raw"]


def decode_in_pieces(payload: bytes, cuts: list[int], header) -> tuple[np.ndarray, np.ndarray]:
    dec = StreamDecoder(header.encoding, header.width, header.height, header.endianness)
    bounds = [0, *sorted(c % (len(payload) + 1) for c in cuts), len(payload)]
    parts = [dec.decode(payload[a:b]) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])


@settings(max_examples=fuzz_budget(25), deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(name=st.sampled_from(SAMPLES), cuts=st.lists(st.integers(0, 1 << 24), max_size=12))
def test_any_chunking_matches_whole_decode(prophesee_dir, name, cuts):
    path = prophesee_dir / name
    whole = drivers.read_events(path)
    header = drivers.read_raw_header(path)
    payload = path.read_bytes()[header.data_offset:]
    cd, tr = decode_in_pieces(payload, cuts, header)
    np.testing.assert_array_equal(cd, whole.cd)
    np.testing.assert_array_equal(tr, whole.triggers)


@settings(max_examples=fuzz_budget(25), deadline=None)
@given(seed=st.integers(0, 2**32 - 1), cuts=st.lists(st.integers(0, 1 << 20), max_size=20),
       encoding=st.sampled_from(["EVT3", "EVT2"]))
def test_any_chunking_of_synthetic_streams(tmp_path_factory, seed, cuts, encoding):
    cd, tr = random_stream(seed, 4000, width=1280, height=720, t0=(1 << 24) - 50_000, max_gap=60, runs=True,
                           n_triggers=40, max_id=15)
    path = drivers.write_raw(tmp_path_factory.mktemp("s") / "s.raw", cd, tr, encoding=encoding,
                             width=1280, height=720)
    header = drivers.read_raw_header(path)
    got_cd, got_tr = decode_in_pieces(path.read_bytes()[header.data_offset:], cuts, header)
    np.testing.assert_array_equal(got_cd, cd)
    np.testing.assert_array_equal(got_tr, tr)


def test_iter_events_matches_read_events_and_stays_chunked(prophesee_dir):
    path = prophesee_dir / "expelliarmus__evt2_sample.raw"
    whole = drivers.read_events(path)
    chunks = list(drivers.iter_events(path, chunk_bytes=65537))
    assert len(chunks) > 30
    assert max(len(c.cd) for c in chunks) <= 65537 // 4 + 1
    np.testing.assert_array_equal(np.concatenate([c.cd for c in chunks]), whole.cd)


def test_iter_events_over_a_dat_file(prophesee_dir):
    path = prophesee_dir / "tonic__sample_ncars.dat"
    chunks = list(drivers.iter_events(path, chunk_bytes=800))
    np.testing.assert_array_equal(np.concatenate([c.cd for c in chunks]), drivers.read_events(path).cd)


def test_streaming_memory_stays_bounded(prophesee_dir, tmp_path):
    """A file 10x the sample streams in memory set by the chunk size, not by the file size."""
    import tracemalloc

    src = prophesee_dir / "expelliarmus__evt2_sample.raw"
    offset = drivers.read_raw_header(src).data_offset
    data = src.read_bytes()
    big = tmp_path / "big.raw"
    big.write_bytes(data[:offset] + data[offset:] * 10)  # ~21 MB, 5.4 M events (86 MB decoded)
    tracemalloc.start()
    try:
        count = sum(len(chunk.cd) for chunk in drivers.iter_events(big, chunk_bytes=1 << 18))
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert count == 539481 * 10
    assert peak < 8 << 20
