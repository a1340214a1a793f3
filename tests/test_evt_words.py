"""Hand-built word streams: the rules of each encoding, including OpenEB's own unit-test vectors."""

from __future__ import annotations

import numpy as np
import pytest

from drivers import StreamDecoder


def evt21_word(kind: int, *, ts: int = 0, x: int = 0, y: int = 0, mask: int = 0, high: int | None = None,
               p: int = 0, cid: int = 0) -> int:
    if high is not None:
        return (0x8 << 60) | (high << 32)
    if kind == 0xA:
        return (0xA << 60) | (ts << 54) | (cid << 40) | (p << 32)
    return (kind << 60) | (ts << 54) | (x << 43) | (y << 32) | mask


def evt21_bytes(words: list[int], legacy: bool) -> bytes:
    halves = []
    for w in words:
        lo, hi = w & 0xFFFFFFFF, w >> 32
        halves += [hi, lo] if legacy else [lo, hi]
    return np.array(halves, "<u4").tobytes()


@pytest.mark.parametrize("legacy", [False, True])
def test_evt21_openeb_vector_masks(legacy):
    words = [evt21_word(0, high=0),
             evt21_word(0, x=5, y=4, mask=(1 << 7) | (1 << 3) | 1),
             evt21_word(1, x=10, y=6, mask=(1 << 14) | (1 << 10) | (1 << 4))]
    dec = StreamDecoder("EVT21", 1280, 720, "legacy" if legacy else "little")
    cd, _ = dec.decode(evt21_bytes(words, legacy))
    assert cd["x"].tolist() == [5, 8, 12, 14, 20, 24]
    assert cd["y"].tolist() == [4, 4, 4, 6, 6, 6]
    assert cd["p"].tolist() == [0, 0, 0, 1, 1, 1]
    assert cd["t"].tolist() == [0] * 6


def test_evt21_openeb_vector_loops():
    top = (1 << 28) - 1
    words = [evt21_word(0, high=0), evt21_word(0, ts=5, mask=1), evt21_word(0, high=top), evt21_word(0, high=0),
             evt21_word(0, ts=5, mask=1), evt21_word(0, high=top), evt21_word(0, high=0), evt21_word(0, ts=5, mask=1)]
    cd, _ = StreamDecoder("EVT21", 1280, 720).decode(evt21_bytes(words, False))
    assert cd["t"].tolist() == [5, (1 << 34) + 5, 2 * (1 << 34) + 5]


def test_evt21_time_high_is_unsigned_and_triggers():
    words = [evt21_word(0, high=1 << 25), evt21_word(0, ts=5, mask=1), evt21_word(0xA, ts=7, p=1, cid=17)]
    cd, tr = StreamDecoder("EVT21", 1280, 720).decode(evt21_bytes(words, False))
    assert cd["t"].tolist() == [(1 << 31) + 5]
    assert (tr["p"].tolist(), tr["id"].tolist(), tr["t"].tolist()) == ([1], [17], [(1 << 31) + 7])


def test_evt21_legacy_and_little_differ_on_the_same_bytes():
    words = [evt21_word(0, high=3), evt21_word(1, x=64, y=9, mask=0b101)]
    raw = evt21_bytes(words, legacy=True)
    cd_legacy, _ = StreamDecoder("EVT21", 1280, 720, "legacy").decode(raw)
    cd_little, _ = StreamDecoder("EVT21", 1280, 720, "little").decode(raw)
    assert cd_legacy["x"].tolist() == [64, 66]
    assert cd_little["x"].tolist() != [64, 66]


def evt3(*words: int) -> bytes:
    return np.array(words, "<u2").tobytes()


def TH(v): return 0x8000 | v  # noqa: E704, N802
def TL(v): return 0x6000 | v  # noqa: E704, N802
def Y(v): return 0x0000 | v  # noqa: E704, N802
def X(v, p=0): return 0x2000 | (p << 11) | v  # noqa: E704, N802
def VB(v, p=0): return 0x3000 | (p << 11) | v  # noqa: E704, N802
def V12(m): return 0x4000 | m  # noqa: E704, N802
def V8(m): return 0x5000 | m  # noqa: E704, N802
def TRIG(p, cid): return 0xA000 | (cid << 8) | p  # noqa: E704, N802


def test_evt3_words_before_first_time_high_are_dropped():
    cd, tr = StreamDecoder("EVT3", 1280, 720).decode(evt3(Y(3), X(1), TRIG(1, 0), TH(2), Y(4), X(7, 1)))
    assert cd["x"].tolist() == [7] and cd["y"].tolist() == [4] and cd["p"].tolist() == [1]
    assert cd["t"].tolist() == [2 << 12] and len(tr) == 0


def test_evt3_vectors_and_time_low():
    cd, _ = StreamDecoder("EVT3", 1280, 720).decode(
        evt3(TH(1), TL(5), Y(10), VB(100, 1), V12(0b1000_0000_0001), V12(0b1), V8(0b1000_0000)))
    assert cd["x"].tolist() == [100, 111, 112, 131]
    assert set(cd["p"].tolist()) == {1} and set(cd["t"].tolist()) == {(1 << 12) | 5}


def test_evt3_wraps_and_small_backward_steps():
    words = [TH(4000), Y(0), X(1), TH(100), X(2), TH(90), X(3), TL(7), X(4)]
    cd, _ = StreamDecoder("EVT3", 1280, 720).decode(evt3(*words))
    # 4000 -> 100 goes back by >= 2048: one wrap. 100 -> 90 is a small step back: time goes back.
    assert cd["t"].tolist() == [4000 << 12, (1 << 24) | (100 << 12), (1 << 24) | (90 << 12),
                                (1 << 24) | (90 << 12) | 7]


def test_evt3_changed_time_high_resets_time_low():
    cd, _ = StreamDecoder("EVT3", 1280, 720).decode(evt3(TH(1), TL(9), Y(0), X(0), TH(2), X(1), TH(2), X(2)))
    assert cd["t"].tolist() == [(1 << 12) | 9, 2 << 12, 2 << 12]


def test_evt3_triggers_take_the_current_time():
    _, tr = StreamDecoder("EVT3", 1280, 720).decode(evt3(TH(3), TL(11), TRIG(1, 0), TL(12), TRIG(0, 15)))
    assert tr["p"].tolist() == [1, 0] and tr["id"].tolist() == [0, 15]
    assert tr["t"].tolist() == [(3 << 12) | 11, (3 << 12) | 12]


def test_out_of_geometry_events_are_dropped_and_counted():
    dec = StreamDecoder("EVT3", 640, 480)
    cd, _ = dec.decode(evt3(TH(0), Y(10), X(639), X(640), X(2047), Y(480), X(5), Y(479), VB(630), V12(0xFFF)))
    assert cd["x"].tolist() == [639] + list(range(630, 640))
    assert dec.dropped == 2 + 1 + 2
    enc2 = np.array([0x8 << 28, (1 << 28) | (700 << 11) | 5, (1 << 28) | (5 << 11) | 5], "<u4").tobytes()
    dec2 = StreamDecoder("EVT2", 640, 480)
    cd2, _ = dec2.decode(enc2)
    assert cd2["x"].tolist() == [5] and dec2.dropped == 1


def test_evt2_time_and_wrap():
    top = (1 << 28) - 1
    words = [0x8 << 28 | 5, (1 << 28) | (3 << 22) | (2 << 11) | 1, 0x8 << 28 | top, 0x8 << 28 | 0,
             (0 << 28) | (1 << 22) | (4 << 11) | 2, (0xA << 28) | (9 << 22) | (3 << 8) | 1]
    cd, tr = StreamDecoder("EVT2", 640, 480).decode(np.array(words, "<u4").tobytes())
    assert cd["t"].tolist() == [(5 << 6) + 3, (1 << 34) + 1]
    assert cd["x"].tolist() == [2, 4] and cd["y"].tolist() == [1, 2] and cd["p"].tolist() == [1, 0]
    assert (tr["t"].tolist(), tr["id"].tolist(), tr["p"].tolist()) == ([(1 << 34) + 9], [3], [1])


def test_partial_words_wait_for_the_next_chunk():
    raw = evt3(TH(1), Y(2), X(3), X(4))
    dec = StreamDecoder("EVT3", 1280, 720)
    a, _ = dec.decode(raw[:7])
    assert len(a) == 1 and dec.pending_bytes == 1
    b, _ = dec.decode(raw[7:])
    assert b["x"].tolist() == [4] and dec.pending_bytes == 0


def test_vector_run_split_across_chunks():
    """Regression: a chunk that starts inside a VECT_BASE_X/12/12/8 run must not skip a word."""
    words = evt3(TH(1), Y(5), VB(384, 1), V12(0), V12(0), V8(0x50), V12(0x210))
    whole, _ = StreamDecoder("EVT3", 1280, 720).decode(words)
    assert whole["x"].tolist() == [412, 414, 420, 425]
    for cut in range(0, len(words) + 1, 2):
        dec = StreamDecoder("EVT3", 1280, 720)
        parts = [dec.decode(words[:cut])[0], dec.decode(words[cut:])[0]]
        assert np.concatenate(parts)["x"].tolist() == whole["x"].tolist()
