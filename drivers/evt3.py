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

__all__ = ["EVT3_STATE_SIZE", "decode_evt3_words", "encode_evt3_words"]

ADDR_Y, ADDR_Y_EM, ADDR_X, VECT_BASE_X, VECT_12, VECT_8 = 0x0, 0x1, 0x2, 0x3, 0x4, 0x5
TIME_LOW, TIME_HIGH, EXT_TRIGGER = 0x6, 0x8, 0xA
_HALF_RANGE = 2048

# Decoder state carried between chunks, one int64 slot each.
_STARTED, _LOOPS, _HIGH, _LOW, _Y, _XBASE, _POL, _BASE_OK = range(8)
EVT3_STATE_SIZE = 8


def new_state() -> np.ndarray:
    state = np.zeros(EVT3_STATE_SIZE, np.int64)
    state[_Y] = -1  # no row seen yet: X words before the first ADDR_Y carry no event
    return state


@nb.njit(cache=True, nogil=True)
def decode_evt3_words(words, start, state, x_out, y_out, p_out, t_out, tp_out, tt_out, tid_out,
                      width, height):
    """Decode `words[start:]` into the output columns until a buffer is nearly full.

    Returns (next word index, CD events written, triggers written, events dropped out of geometry).
    """
    n = words.shape[0]
    cap_cd = x_out.shape[0] - 12
    cap_tr = tp_out.shape[0]
    started = state[_STARTED]
    loops = state[_LOOPS]
    high = state[_HIGH]
    low = state[_LOW]
    y = state[_Y]
    x_base = state[_XBASE]
    pol = state[_POL]
    base_ok = state[_BASE_OK]
    n_cd = 0
    n_tr = 0
    dropped = 0
    i = start
    while i < n:
        if n_cd > cap_cd or n_tr >= cap_tr:
            break
        w = np.int64(words[i])
        i += 1
        kind = w >> 12
        if started == 0:
            if kind == TIME_HIGH:
                started = 1
                high = w & 0xFFF
                low = 0
            continue
        if kind == ADDR_X:
            if y >= 0:
                x = w & 0x7FF
                if x < width and y < height:
                    x_out[n_cd] = x
                    y_out[n_cd] = y
                    p_out[n_cd] = (w >> 11) & 1
                    t_out[n_cd] = (loops << 24) | (high << 12) | low
                    n_cd += 1
                else:
                    dropped += 1
        elif kind == VECT_12 or kind == VECT_8:
            nbits = 12 if kind == VECT_12 else 8
            if base_ok != 0:
                if y >= 0:
                    t = (loops << 24) | (high << 12) | low
                    mask = w & ((1 << nbits) - 1)
                    k = 0
                    while mask != 0:
                        if mask & 1:
                            x = x_base + k
                            if x < width and y < height:
                                x_out[n_cd] = x
                                y_out[n_cd] = y
                                p_out[n_cd] = pol
                                t_out[n_cd] = t
                                n_cd += 1
                            else:
                                dropped += 1
                        mask >>= 1
                        k += 1
                x_base += nbits
        elif kind == ADDR_Y:
            y = w & 0x7FF
        elif kind == ADDR_Y_EM:
            y = -1  # exposure-measurement rows (ATIS) are not CD events
        elif kind == VECT_BASE_X:
            x_base = w & 0x7FF
            pol = (w >> 11) & 1
            base_ok = 1
        elif kind == TIME_LOW:
            low = w & 0xFFF
        elif kind == TIME_HIGH:
            new_high = w & 0xFFF
            if high >= _HALF_RANGE + new_high:
                loops += 1
            if new_high != high:
                low = 0
            high = new_high
        elif kind == EXT_TRIGGER:
            tp_out[n_tr] = w & 1
            tid_out[n_tr] = (w >> 8) & 0xF
            tt_out[n_tr] = (loops << 24) | (high << 12) | low
            n_tr += 1
        # OTHERS (0xE) and CONTINUED (0x7, 0xF) carry monitoring data we do not use.
    state[_STARTED] = started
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
