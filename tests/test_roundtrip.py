"""Encoding then decoding gives back exactly the arrays that went in, for any valid input."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import fuzz_budget
from hypothesis import given, settings
from hypothesis import strategies as st
from synthetic_events import random_stream

import drivers
from drivers import EVENT_DTYPE, TRIGGER_DTYPE, StreamDecoder, StreamEncoder


def roundtrip(tmp_path, cd, tr, encoding, width, height):
    path = drivers.write_raw(tmp_path / f"rt_{encoding}.raw", cd, tr, encoding=encoding, width=width, height=height)
    return drivers.read_events(path)


@settings(max_examples=fuzz_budget(40), deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(0, 3000), encoding=st.sampled_from(["EVT3", "EVT2"]),
       width=st.integers(1, 2048), height=st.integers(1, 2048),
       t0=st.sampled_from([0, 1, 4095, 1 << 24, (1 << 24) - 3, 913716224, (1 << 34) - 100]),
       max_gap=st.sampled_from([0, 3, 5000, 1 << 22, 40_000_000]), runs=st.booleans(),
       n_triggers=st.integers(0, 50))
def test_write_then_read_is_exact(tmp_path_factory, seed, n, encoding, width, height, t0, max_gap, runs,
                                  n_triggers):
    cd, tr = random_stream(seed, n, width=width, height=height, t0=t0, max_gap=max_gap, runs=runs,
                           n_triggers=n_triggers, max_id=15 if encoding == "EVT3" else 31)
    got = roundtrip(tmp_path_factory.mktemp("rt"), cd, tr, encoding, width, height)
    assert (got.encoding, got.width, got.height) == (encoding, width, height)
    np.testing.assert_array_equal(got.cd, cd)
    np.testing.assert_array_equal(got.triggers, tr)


def test_encoder_vectorises_runs_like_a_sensor():
    cd = np.zeros(32, EVENT_DTYPE)
    cd["x"] = np.arange(100, 132)
    cd["y"] = 7
    words = np.frombuffer(StreamEncoder("EVT3", width=1280, height=720).encode(cd), "<u2")
    kinds = (words >> 12).tolist()
    assert kinds == [0x8, 0x0, 0x3, 0x4, 0x4, 0x5]  # TIME_HIGH, ADDR_Y, VECT_BASE_X, 12, 12, 8


def test_packets_concatenate_into_one_stream():
    cd, tr = random_stream(7, 20000, width=640, height=480, t0=(1 << 24) - 10_000, max_gap=40, runs=True,
                           n_triggers=30, max_id=15)
    enc = StreamEncoder("EVT3", width=640, height=480)
    cuts = [0, 1, 5000, 5001, 12000, 20000]
    tr_cuts = [0, *np.searchsorted(tr["t"], cd["t"][cuts[1:-1]]).tolist(), len(tr)]
    stream = b"".join(enc.encode(cd[a:b], tr[ta:tb])
                      for a, b, ta, tb in zip(cuts[:-1], cuts[1:], tr_cuts[:-1], tr_cuts[1:], strict=True))
    got_cd, got_tr = StreamDecoder("EVT3", 640, 480).decode(stream)
    np.testing.assert_array_equal(got_cd, cd)
    np.testing.assert_array_equal(got_tr, tr)


@pytest.mark.parametrize("bad, message", [
    (dict(x=[700]), "outside"),
    (dict(p=[2]), "polarity"),
    (dict(t=[5, 3]), "sorted"),
    (dict(t=[-1]), "go back"),
])
def test_encoder_rejects_invalid_events(bad, message):
    n = len(next(iter(bad.values())))
    cd = np.zeros(n, EVENT_DTYPE)
    for k, v in bad.items():
        cd[k] = v
    with pytest.raises(ValueError, match=message):
        StreamEncoder("EVT3", width=640, height=480).encode(cd)


def test_encoder_rejects_trigger_ids_the_format_cannot_carry():
    tr = np.zeros(1, TRIGGER_DTYPE)
    tr["id"] = 16
    with pytest.raises(ValueError, match="0..15"):
        StreamEncoder("EVT3", width=640, height=480).encode(np.zeros(0, EVENT_DTYPE), tr)
    StreamEncoder("EVT2", width=640, height=480).encode(np.zeros(0, EVENT_DTYPE), tr)


def test_written_header_is_metavision_style(tmp_path):
    path = drivers.write_raw(tmp_path / "a.raw", np.zeros(0, EVENT_DTYPE), width=320, height=240,
                             header={"serial_number": "00ca0009"})
    text = path.read_bytes().decode("ascii")
    lines = text.splitlines()
    assert lines[-1] == "% end"
    keys = [line.split()[1] for line in lines[:-1]]
    assert keys == sorted(keys)
    assert "% format EVT3;height=240;width=320" in lines and "% geometry 320x240" in lines
    assert "% evt 3.0" in lines and "% serial_number 00ca0009" in lines
