"""EVT 2.0: 32-bit words (Gen3 default), and EVT 2.1: 64-bit vectorised words.

EVT 2.0 words: CD_OFF/CD_ON carry x, y and the 6 low time bits; TIME_HIGH carries time bits
33..6; EXT_TRIGGER carries polarity and a 5-bit channel id. EVT 2.1 words carry a 32-pixel
mask per row segment instead of one x. IMX636 sends each 64-bit EVT 2.1 word as two 32-bit
little-endian halves, most significant first ("legacy" endianness). Loop (wrap) rules follow
OpenEB's evt2_decoder.h and evt21_decoder.h; nothing is decoded before the first TIME_HIGH.
"""

from __future__ import annotations

import numba as nb
import numpy as np

__all__ = ["EVT2_STATE_SIZE", "count_evt2_events", "count_evt21_events", "decode_evt2_words", "decode_evt21_words",
           "encode_evt2_words"]

CD_OFF, CD_ON, TIME_HIGH, EXT_TRIGGER = 0x0, 0x1, 0x8, 0xA
_HIGH_MASK = (1 << 28) - 1
_MAX_TIMESTAMP = _HIGH_MASK << 6
_EVT2_LOOP_MARGIN_US = 10000

_STARTED, _LOOPS, _HIGH = range(3)
EVT2_STATE_SIZE = 3


def new_state() -> np.ndarray:
    return np.zeros(EVT2_STATE_SIZE, np.int64)


@nb.njit(cache=True, nogil=True)
def count_evt2_events(words):
    """CD events in a run of EVT 2.0 words (CD_OFF and CD_ON words), without decoding.

    For progress displays and recording statistics: it ignores geometry and the start-at-TIME_HIGH rule.
    """
    n = 0
    for i in range(words.shape[0]):
        kind = np.int64(words[i]) >> 28
        if kind == CD_OFF or kind == CD_ON:
            n += 1
    return n


@nb.njit(cache=True, nogil=True)
def count_evt21_events(halves, legacy):
    """CD events in a run of EVT 2.1 words given as 32-bit halves: the set bits of each CD word's mask."""
    n = 0
    for i in range(halves.shape[0] // 2):
        hi = np.int64(halves[2 * i]) if legacy else np.int64(halves[2 * i + 1])
        lo = np.int64(halves[2 * i + 1]) if legacy else np.int64(halves[2 * i])
        kind = hi >> 28
        if kind == CD_OFF or kind == CD_ON:
            while lo != 0:
                lo &= lo - 1
                n += 1
    return n


@nb.njit(cache=True, nogil=True)
def decode_evt2_words(words, start, state, cd_out, tr_out, width, height):
    """Decode EVT 2.0 `words[start:]`; same contract as `evt3.decode_evt3_words`."""
    n = words.shape[0]
    cap_cd = cd_out.shape[0] // 2
    cap_tr = tr_out.shape[0] // 3
    started = state[_STARTED]
    loops = state[_LOOPS]
    high = state[_HIGH]
    n_cd = 0
    n_tr = 0
    dropped = 0
    i = start
    while i < n:
        if n_cd >= cap_cd or n_tr >= cap_tr:
            break
        w = np.int64(words[i])
        i += 1
        kind = w >> 28
        if started == 0:
            if kind == TIME_HIGH:
                started = 1
                high = w & _HIGH_MASK
            continue
        if kind == CD_OFF or kind == CD_ON:
            x = (w >> 11) & 0x7FF
            y = w & 0x7FF
            if x < width and y < height:
                cd_out[2 * n_cd] = np.uint64(x | (y << 16) | (kind << 32))
                cd_out[2 * n_cd + 1] = np.uint64((loops << 34) + (high << 6) + ((w >> 22) & 0x3F))
                n_cd += 1
            else:
                dropped += 1
        elif kind == TIME_HIGH:
            new_high = w & _HIGH_MASK
            if new_high < high and ((high - new_high) << 6) >= _MAX_TIMESTAMP - _EVT2_LOOP_MARGIN_US:
                loops += 1
            high = new_high
        elif kind == EXT_TRIGGER:
            tr_out[3 * n_tr] = np.uint64(w & 1)
            tr_out[3 * n_tr + 1] = np.uint64((loops << 34) + (high << 6) + ((w >> 22) & 0x3F))
            tr_out[3 * n_tr + 2] = np.uint64((w >> 8) & 0x1F)
            n_tr += 1
        # OTHERS (0xE), IMU (0xD) and CONTINUED (0xF) words are skipped.
    state[_STARTED] = started
    state[_LOOPS] = loops
    state[_HIGH] = high
    return i, n_cd, n_tr, dropped


@nb.njit(cache=True, nogil=True)
def decode_evt21_words(halves, start, state, cd_out, tr_out, width, height, legacy):
    """Decode EVT 2.1 words given as 32-bit halves (`halves[2k], halves[2k+1]` form word k).

    `start` counts 64-bit words. With `legacy` the first half is the high one (IMX636 order).
    """
    n = halves.shape[0] // 2
    cap_cd = cd_out.shape[0] // 2 - 32
    cap_tr = tr_out.shape[0] // 3
    started = state[_STARTED]
    loops = state[_LOOPS]
    high = state[_HIGH]
    n_cd = 0
    n_tr = 0
    dropped = 0
    i = start
    while i < n:
        if n_cd > cap_cd or n_tr >= cap_tr:
            break
        if legacy:
            hi = np.int64(halves[2 * i])
            lo = np.int64(halves[2 * i + 1])
        else:
            lo = np.int64(halves[2 * i])
            hi = np.int64(halves[2 * i + 1])
        i += 1
        kind = hi >> 28
        if started == 0:
            if kind == TIME_HIGH:
                started = 1
                high = hi & _HIGH_MASK
            continue
        if kind == CD_OFF or kind == CD_ON:
            y = hi & 0x7FF
            x_base = (hi >> 11) & 0x7FF
            t = (loops << 34) + (high << 6) + ((hi >> 22) & 0x3F)
            mask = lo
            k = 0
            while mask != 0:
                if mask & 1:
                    x = x_base + k
                    if x < width and y < height:
                        cd_out[2 * n_cd] = np.uint64(x | (y << 16) | (kind << 32))
                        cd_out[2 * n_cd + 1] = np.uint64(t)
                        n_cd += 1
                    else:
                        dropped += 1
                mask >>= 1
                k += 1
        elif kind == TIME_HIGH:
            new_high = hi & _HIGH_MASK
            # OpenEB only counts a wrap from the very top of the range back to the bottom.
            if high - new_high >= _HIGH_MASK:
                loops += 1
            high = new_high
        elif kind == EXT_TRIGGER:
            tr_out[3 * n_tr] = np.uint64(hi & 1)
            tr_out[3 * n_tr + 1] = np.uint64((loops << 34) + (high << 6) + ((hi >> 22) & 0x3F))
            tr_out[3 * n_tr + 2] = np.uint64((hi >> 8) & 0x1F)
            n_tr += 1
    state[_STARTED] = started
    state[_LOOPS] = loops
    state[_HIGH] = high
    return i, n_cd, n_tr, dropped


# Encoder state: absolute TIME_HIGH count (t >> 6) last written, -1 before the first.
def new_encoder_state() -> np.ndarray:
    return np.array([-1], np.int64)


@nb.njit(cache=True, nogil=True)
def _emit_time(out, n, state, t):
    high_abs = t >> 6
    cur = state[0]
    if cur < 0:
        cur = high_abs if high_abs <= _HIGH_MASK else 0
        out[n] = (TIME_HIGH << 28) | (cur & _HIGH_MASK)
        n += 1
    if high_abs != cur:
        # A wrap is only read when TIME_HIGH goes from the top of its range back to the bottom.
        while (high_abs >> 28) > (cur >> 28):
            out[n] = (TIME_HIGH << 28) | _HIGH_MASK
            out[n + 1] = TIME_HIGH << 28
            n += 2
            cur = ((cur >> 28) + 1) << 28
        if high_abs != cur:
            out[n] = (TIME_HIGH << 28) | (high_abs & _HIGH_MASK)
            n += 1
    state[0] = high_abs
    return n


@nb.njit(cache=True, nogil=True)
def encode_evt2_words(x, y, p, t, tp, tt, tid, state, out):
    """Encode CD and trigger columns (both sorted by t) as EVT 2.0 words; returns words written."""
    n_cd = x.shape[0]
    n_tr = tp.shape[0]
    i = 0
    j = 0
    n = 0
    while i < n_cd or j < n_tr:
        if j < n_tr and (i >= n_cd or tt[j] <= t[i]):
            n = _emit_time(out, n, state, tt[j])
            out[n] = ((EXT_TRIGGER << 28) | ((tt[j] & 0x3F) << 22) | ((np.int64(tid[j]) & 0x1F) << 8)
                      | (np.int64(tp[j]) & 1))
            j += 1
        else:
            n = _emit_time(out, n, state, t[i])
            out[n] = ((np.int64(p[i]) << 28) | ((t[i] & 0x3F) << 22) | (np.int64(x[i]) << 11)
                      | np.int64(y[i]))
            i += 1
        n += 1
    return n


def encode_capacity(n_events: int, t_max_us: int) -> int:
    """Upper bound on the words `encode_evt2_words` writes."""
    return 2 * n_events + 2 * (max(t_max_us, 0) >> 34) + 8
