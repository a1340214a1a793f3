"""EVT 3.0: 16-bit stateful words (IMX636 / Gen4.1 default).

Word type is the top 4 bits. ADDR_Y sets the row, ADDR_X emits one event, VECT_BASE_X plus
VECT_12/VECT_8 emit runs of up to 32 pixels, TIME_HIGH and TIME_LOW carry the upper and lower 12
bits of a 24-bit microsecond counter that wraps every 16.777 s. We follow OpenEB's EVT3Decoder
(hal/cpp/include/metavision/hal/decoders/evt3/evt3_decoder.h): nothing is decoded before the
first TIME_HIGH; a TIME_HIGH that goes back by at least half the range counts one wrap; a
changed TIME_HIGH resets TIME_LOW to 0; a backward TIME_LOW is taken as it is. Vector words are
read one by one (the spec's reading; identical to OpenEB's triplets on real streams).
"""

from __future__ import annotations

import numba as nb
import numpy as np

__all__ = ["EVT3_STATE_SIZE", "count_evt3_events", "decode_evt3_words", "encode_evt3_words"]

ADDR_Y, ADDR_Y_EM, ADDR_X, VECT_BASE_X, VECT_12, VECT_8 = 0x0, 0x1, 0x2, 0x3, 0x4, 0x5
TIME_LOW, TIME_HIGH, EXT_TRIGGER = 0x6, 0x8, 0xA
_HALF_RANGE = 2048
_COMMON_KINDS = (1 << ADDR_X) | (1 << ADDR_Y) | (1 << TIME_LOW)

# Decoder state carried between chunks, one int64 slot each.
_STARTED, _LOOPS, _HIGH, _LOW, _Y, _XBASE, _POL, _BASE_OK = range(8)
EVT3_STATE_SIZE = 8


def new_state() -> np.ndarray:
    state = np.zeros(EVT3_STATE_SIZE, np.int64)
    state[_Y] = -1  # no row seen yet: X words before the first ADDR_Y carry no event
    return state


# ctz by de Bruijn multiplication: numba has no count-trailing-zeros intrinsic.
_DEBRUIJN = np.array([0, 1, 28, 2, 29, 14, 24, 3, 30, 22, 20, 15, 25, 17, 4, 8,
                      31, 27, 13, 23, 21, 19, 16, 7, 26, 12, 18, 6, 11, 5, 10, 9], np.int64)


@nb.njit(cache=True, nogil=True, inline="always")
def _emit_mask(cd_out, n_cd, mask, x_base, packed, t, row_ok, width):
    """Write one event per set bit of `mask` (pixel x_base + bit); returns (n_cd, dropped)."""
    dropped = 0
    while mask != 0:
        low_bit = mask & -mask
        x = x_base + _DEBRUIJN[((low_bit * 0x077CB531) & 0xFFFFFFFF) >> 27]
        mask ^= low_bit
        if row_ok and x < width:
            cd_out[2 * n_cd] = np.uint64(packed | x)
            cd_out[2 * n_cd + 1] = t
            n_cd += 1
        else:
            dropped += 1
    return n_cd, dropped


@nb.njit(cache=True, nogil=True, inline="never")
def _common_run(words, i, limit, cd_out, n_cd, y, low, hi_part, width, height):
    """Decode ADDR_X, ADDR_Y and TIME_LOW words from i until another kind (or `limit`).

    These make up most of a real stream in no predictable order, so this loop has no
    data-dependent branch: every word writes a candidate event that only counts when it is a
    valid ADDR_X, and state updates are selected with bit masks. It is its own small function so
    that its variables stay in registers, and indexes are unsigned to skip wraparound checks.
    Returns (next index, events written, ADDR_X words seen on a known row, row, TIME_LOW).
    """
    # Before a stream's first row address, X words carry no event and count for nothing.
    while i < limit and y < 0:
        w = np.int64(words[np.uintp(i)])
        kind = w >> 12
        if ((1 << kind) & _COMMON_KINDS) == 0:
            return i, n_cd, 0, y, low
        i += 1
        if kind == ADDR_Y:
            y = w & 0x7FF
        elif kind == TIME_LOW:
            low = w & 0xFFF
    # From here on the row is known, so every ADDR_X word is either written or dropped.
    x_seen = 0
    hu = np.uint64(height)
    while i < limit:
        w = np.int64(words[np.uintp(i)])
        kind = w >> 12
        if ((1 << kind) & _COMMON_KINDS) == 0:
            break
        i += 1
        v11 = w & 0x7FF
        slot = np.uintp(2 * n_cd)
        cd_out[slot] = np.uint64(v11 | (y << 16) | ((w & 0x800) << 21))
        cd_out[slot + np.uintp(1)] = np.uint64(hi_part | low)
        is_x = np.int64(kind == ADDR_X)
        n_cd += is_x & np.int64(np.uint64(y) < hu) & np.int64(v11 < width)
        x_seen += is_x
        m_y = -np.int64(kind == ADDR_Y)
        y = (y & ~m_y) | (v11 & m_y)
        m_low = -np.int64(kind == TIME_LOW)
        low = (low & ~m_low) | (w & 0xFFF & m_low)
    return i, n_cd, x_seen, y, low


@nb.njit(cache=True, nogil=True)
def decode_evt3_words(words, start, state, cd_out, tr_out, width, height):
    """Decode `words[start:]` until an output buffer is nearly full.

    `cd_out` is an `EVENT_DTYPE` buffer viewed as uint64 pairs (x | y << 16 | p << 32, t) and
    `tr_out` a `TRIGGER_DTYPE` buffer viewed as uint64 triples (p, t, id): writing whole words
    is much faster than writing struct fields one by one.

    Returns (next word index, CD events written, triggers written, events dropped out of geometry).
    """
    n = words.shape[0]
    cap_cd = cd_out.shape[0] // 2 - 12
    cap_tr = tr_out.shape[0] // 3
    loops = state[_LOOPS]
    high = state[_HIGH]
    low = state[_LOW]
    y = state[_Y]
    x_base = state[_XBASE]
    pol = state[_POL]
    base_ok = state[_BASE_OK]
    i = start
    if state[_STARTED] == 0:
        while i < n and (words[i] >> 12) != TIME_HIGH:
            i += 1
        if i == n:
            return i, 0, 0, 0
        state[_STARTED] = 1
        high = np.int64(words[i]) & 0xFFF
        low = 0
        i += 1
    hi_part = (loops << 24) | (high << 12)
    n_cd = 0
    n_tr = 0
    dropped = 0
    while i < n and n_cd <= cap_cd and n_tr < cap_tr:
        # ADDR_X, ADDR_Y and TIME_LOW make up most of a real stream in no predictable order,
        # so this inner loop decodes them without data-dependent branches: every word writes a
        # candidate event that only counts when it is a valid ADDR_X, and state updates are
        # selected with bit masks. Any other kind leaves for the branches below.
        # Each of these words adds at most one event, so the buffer check folds into the bound.
        limit = min(n, i + cap_cd + 1 - n_cd)
        written = n_cd
        i, n_cd, x_seen, y, low = _common_run(words, i, limit, cd_out, n_cd, y, low, hi_part, width, height)
        dropped += x_seen - (n_cd - written)
        if i >= limit:
            continue  # stopped by the bound, not by a rarer word: check the buffer and go on
        w = np.int64(words[i])
        i += 1
        kind = w >> 12
        if kind == VECT_BASE_X or kind == VECT_12 or kind == VECT_8:
            if kind == VECT_BASE_X:
                x_base = w & 0x7FF
                pol = (w >> 11) & 1
                base_ok = 1
            else:
                i -= 1  # a run continued from the previous chunk: the loop below reads it
            # Sensors send VECT_BASE_X then VECT_12, VECT_12, VECT_8: take the run in one go.
            packed = (y << 16) | (pol << 32)
            vec_row_ok = y >= 0 and y < height
            t = np.uint64(hi_part | low)
            while i < n and n_cd <= cap_cd:
                w = np.int64(words[i])
                kind = w >> 12
                if kind != VECT_12 and kind != VECT_8:
                    break
                i += 1
                nbits = 12 if kind == VECT_12 else 8
                if base_ok != 0:
                    if y >= 0:
                        n_cd, lost = _emit_mask(cd_out, n_cd, w & ((1 << nbits) - 1), x_base, packed, t,
                                                vec_row_ok, width)
                        dropped += lost
                    x_base += nbits
        elif kind == TIME_HIGH:
            new_high = w & 0xFFF
            if high >= _HALF_RANGE + new_high:
                loops += 1
            if new_high != high:
                low = 0
            high = new_high
            hi_part = (loops << 24) | (high << 12)
        elif kind == EXT_TRIGGER:
            tr_out[3 * n_tr] = np.uint64(w & 1)
            tr_out[3 * n_tr + 1] = np.uint64(hi_part | low)
            tr_out[3 * n_tr + 2] = np.uint64((w >> 8) & 0xF)
            n_tr += 1
        elif kind == ADDR_Y_EM:
            y = -1  # exposure-measurement rows (ATIS) are not CD events
        # OTHERS (0xE) and CONTINUED (0x7, 0xF) carry monitoring data we do not use.
    state[_LOOPS] = loops
    state[_HIGH] = high
    state[_LOW] = low
    state[_Y] = y
    state[_XBASE] = x_base
    state[_POL] = pol
    state[_BASE_OK] = base_ok
    return i, n_cd, n_tr, dropped


# Encoder state carried between packets: absolute TIME_HIGH count, TIME_LOW, row (-1 = none yet).
_E_HIGH, _E_LOW, _E_Y = range(3)
_STRIDE = _HALF_RANGE - 1  # largest TIME_HIGH step a decoder reads without ambiguity


def new_encoder_state() -> np.ndarray:
    return np.array([-1, -1, -1], np.int64)


@nb.njit(cache=True, nogil=True)
def _emit_time(out, n, state, t):
    high_abs = t >> 12
    cur = state[_E_HIGH]
    if cur < 0:
        # The decoder starts counting wraps at 0, so a stream that starts later walks up to it.
        cur = high_abs if high_abs < 4096 else 0
        out[n] = (TIME_HIGH << 12) | (cur & 0xFFF)
        n += 1
        state[_E_LOW] = 0
    if high_abs != cur:
        while high_abs - cur > _STRIDE:
            cur += _STRIDE
            out[n] = (TIME_HIGH << 12) | (cur & 0xFFF)
            n += 1
        cur = high_abs
        out[n] = (TIME_HIGH << 12) | (cur & 0xFFF)
        n += 1
        state[_E_LOW] = 0  # the decoder resets TIME_LOW when TIME_HIGH changes
    state[_E_HIGH] = cur
    low = t & 0xFFF
    if low != state[_E_LOW]:
        out[n] = (TIME_LOW << 12) | low
        n += 1
        state[_E_LOW] = low
    return n


@nb.njit(cache=True, nogil=True)
def encode_evt3_words(x, y, p, t, tp, tt, tid, width, state, out):
    """Encode CD columns and trigger columns (both sorted by t) into `out`; returns words written.

    Runs of 3 or more events sharing t, row and polarity with rising x inside a 32-pixel span
    become VECT_BASE_X + VECT_12 + VECT_12 + VECT_8, as sensors send them; the rest are ADDR_X.
    At equal times, triggers go first.
    """
    n_cd = x.shape[0]
    n_tr = tp.shape[0]
    i = 0
    j = 0
    n = 0
    while i < n_cd or j < n_tr:
        if j < n_tr and (i >= n_cd or tt[j] <= t[i]):
            n = _emit_time(out, n, state, tt[j])
            out[n] = (EXT_TRIGGER << 12) | ((tid[j] & 0xF) << 8) | (tp[j] & 1)
            n += 1
            j += 1
            continue
        ti = t[i]
        n = _emit_time(out, n, state, ti)
        yi = np.int64(y[i])
        if yi != state[_E_Y]:
            out[n] = (ADDR_Y << 12) | yi
            n += 1
            state[_E_Y] = yi
        x0 = np.int64(x[i])
        pi = np.int64(p[i])
        k = i + 1
        if x0 + 32 <= width:
            while (k < n_cd and t[k] == ti and y[k] == y[i] and p[k] == p[i] and x[k] > x[k - 1]
                   and x[k] < x0 + 32):
                k += 1
        if k - i >= 3:
            mask = np.int64(0)
            for m in range(i, k):
                mask |= np.int64(1) << (np.int64(x[m]) - x0)
            out[n] = (VECT_BASE_X << 12) | (pi << 11) | x0
            out[n + 1] = (VECT_12 << 12) | (mask & 0xFFF)
            out[n + 2] = (VECT_12 << 12) | ((mask >> 12) & 0xFFF)
            out[n + 3] = (VECT_8 << 12) | ((mask >> 24) & 0xFF)
            n += 4
            i = k
        else:
            out[n] = (ADDR_X << 12) | (pi << 11) | x0
            n += 1
            i += 1
    return n


def encode_capacity(n_events: int, t_span_us: int) -> int:
    """Upper bound on the words `encode_evt3_words` writes for `n_events` spanning `t_span_us`."""
    return 4 * n_events + 2 * (max(t_span_us, 0) >> 12) // _STRIDE + 16


@nb.njit(cache=True, nogil=True)
def count_evt3_events(words):
    """CD events in a run of EVT 3.0 words (ADDR_X words plus vector bits), without decoding.

    For progress displays: it ignores geometry and the start-at-TIME_HIGH rule.
    """
    n = 0
    for i in range(words.shape[0]):
        w = np.int64(words[i])
        kind = w >> 12
        if kind == ADDR_X:
            n += 1
        elif kind == VECT_12 or kind == VECT_8:
            m = w & 0xFFF if kind == VECT_12 else w & 0xFF
            while m:
                m &= m - 1
                n += 1
    return n
