"""The range coder of the map codec, compiled with numba (docs/bitstream.md §7).

This is constriction's ``queue.RangeEncoder`` / ``RangeDecoder`` (32-bit words, 64-bit
state, 24-bit probabilities) and its ``Categorical(perfect=False)`` and ``Uniform``
models, written out so that the coding walk can call them per symbol from compiled
code.  The words are those constriction writes — ``tests/test_native.py`` checks them
against constriction on random symbol streams — so files written before and after
this module read the same.

The coder states are tuples of scalars that the (inlined) functions take and return,
so they live in registers: passing state arrays instead made every symbol several
times slower (reference counting and aliasing of the arrays).

* encoder ``E = (lower, range, n_inverted, first_inverted_word, n_words)`` writing into
  a uint32 buffer, made large enough for the next symbols by :func:`reserve` (once per
  group of symbols);
* decoder ``D = (lower, range, point, next_word, error)`` reading a uint32 array.
"""
from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["PRECISION", "new_encoder", "reserve", "enc_symbol", "enc_uniform", "seal", "categorical_cdf", "new_decoder",
           "dec_categorical", "dec_uniform", "dec_exhausted"]

PRECISION = 24
_P = np.uint64(PRECISION)
_ONE = np.uint64(1)
_ZERO = np.uint64(0)
_MAX = np.uint64(0xFFFFFFFFFFFFFFFF)
_W = np.uint64(32)
_TWO32 = np.uint64(1 << 32)
_MASK32 = np.uint64(0xFFFFFFFF)
_FULL = np.uint64(1 << PRECISION)
_EXHAUST = np.uint64((1 << 33) - 1)


@njit(cache=True)
def new_encoder(capacity):
    """``(E, buf)``: an empty encoder and a buffer of ``capacity`` words."""
    return (_ZERO, _MAX, 0, _ZERO, 0), np.empty(max(int(capacity), 16), np.uint32)


@njit(cache=True)
def reserve(E, buf, nsym):
    """``buf``, grown if need be so that ``nsym`` more symbols and the seal fit: a symbol
    writes at most one word of its own, besides the pending inverted ones."""
    need = E[4] + E[2] + nsym + 4
    if need <= buf.size:
        return buf
    nb = np.empty(max(need, 2 * buf.size), np.uint32)
    nb[: buf.size] = buf
    return nb


@njit(cache=True, inline="always")
def enc_symbol(E, buf, left, prob):
    """Encode the interval ``[left, left + prob)`` of ``2^24`` (constriction's
    ``encode_symbol``); returns the new state.  ``buf`` must have room (:func:`reserve`)."""
    lower, rng, ninv, first, nw = E
    scale = rng >> _P
    rng = scale * prob
    new_lower = lower + scale * left
    if ninv > 0:
        if new_lower + rng > new_lower:  # the pending words are settled: flush them
            if new_lower < lower:
                buf[nw] = np.uint32((first + _ONE) & _MASK32)
                cons = np.uint32(0)
            else:
                buf[nw] = np.uint32(first & _MASK32)
                cons = np.uint32(0xFFFFFFFF)
            nw += 1
            for _ in range(1, ninv):
                buf[nw] = cons
                nw += 1
            ninv = 0
    lower = new_lower
    if rng < _TWO32:
        rng = rng << _W
        word = lower >> _W
        lower = lower << _W
        if ninv > 0:
            ninv += 1
        elif lower + rng > lower:
            buf[nw] = np.uint32(word)
            nw += 1
        else:
            ninv = 1
            first = word
    return (lower, rng, ninv, first, nw)


@njit(cache=True, inline="always")
def enc_uniform(E, buf, sym, nbits):
    """A symbol of a uniform model over ``2^nbits`` values (1 <= nbits <= 24)."""
    ppb = _ONE << np.uint64(PRECISION - nbits)
    return enc_symbol(E, buf, np.uint64(sym) * ppb, ppb)


@njit(cache=True)
def seal(E, buf):
    """Flush the encoder: ``(buf, n)``, the words constriction's ``get_compressed()``
    returns being ``buf[:n]``."""
    buf = reserve(E, buf, 0)
    lower, rng, ninv, first, nw = E
    if rng == _MAX:
        return buf, nw
    point = lower + (_TWO32 - _ONE)
    if ninv > 0:
        if point >= lower:
            buf[nw] = np.uint32(first & _MASK32)
            cons = np.uint32(0xFFFFFFFF)
        else:
            buf[nw] = np.uint32((first + _ONE) & _MASK32)
            cons = np.uint32(0)
        nw += 1
        for _ in range(1, ninv):
            buf[nw] = cons
            nw += 1
    point_word = point >> _W
    upper_word = (lower + rng) >> _W
    buf[nw] = np.uint32(point_word)
    nw += 1
    if upper_word == point_word:
        buf[nw] = np.uint32(0)
        nw += 1
    return buf, nw


@njit(cache=True)
def categorical_cdf(p, cdf):
    """constriction's ``Categorical(p, perfect=False)``: ``cdf[i] = ⌊P_<i · s⌋ + i`` with
    ``s = (2^24 − n) / Σp`` (sums in order), ``cdf[n] = 2^24``."""
    n = p.size
    norm = 0.0
    for i in range(n):
        norm += p[i]
    scale = float((1 << PRECISION) - n) / norm
    cum = 0.0
    for i in range(n):
        cdf[i] = np.uint64(np.int64(cum * scale)) + np.uint64(i)
        cum += p[i]
    cdf[n] = _FULL


@njit(cache=True)
def new_decoder(words):
    point = _ZERO
    n = 0
    while n < 2 and n < words.size:
        point = (point << _W) | np.uint64(words[n])
        n += 1
    if n == 1:
        point = point << _W
    return (_ZERO, _MAX, point, n, 0)


@njit(cache=True, inline="always")
def _quantile(lower, rng, point):
    scale = rng >> _P
    diff = point - lower
    # diff // scale through a float64 division (far cheaper than a 64-bit integer one),
    # corrected by one either way; a quotient beyond 2^24 (data no encoder wrote) may be
    # off by more, but stays beyond 2^24 and is reported
    quant = np.uint64(np.float64(diff) / np.float64(scale))
    if quant * scale > diff:
        quant -= _ONE
    elif diff - quant * scale >= scale:
        quant += _ONE
    return scale, quant


@njit(cache=True, inline="always")
def _advance(D, words, scale, left, prob, bad):
    lower, rng, point, pos, err = D
    lower = lower + scale * left
    rng = scale * prob
    if rng < _TWO32:
        lower = lower << _W
        rng = rng << _W
        point = point << _W
        if pos < words.size:
            point = point | np.uint64(words[pos])
            pos += 1
    return (lower, rng, point, pos, err | bad)


@njit(cache=True, inline="always")
def dec_categorical(D, words, cdf, n):
    """One symbol of the categorical model ``cdf (n + 1,)``: ``(symbol, D)``."""
    scale, quant = _quantile(D[0], D[1], D[2])
    bad = 0
    if quant >= _FULL:  # invalid data: decode on (bounded), the caller reports it
        bad = 1
        quant = _ZERO
    s = 0
    while s < n - 1 and cdf[s + 1] <= quant:
        s += 1
    return s, _advance(D, words, scale, cdf[s], cdf[s + 1] - cdf[s], bad)


@njit(cache=True, inline="always")
def dec_uniform(D, words, nbits):
    """One symbol of a uniform model over ``2^nbits`` values: ``(symbol, D)``."""
    scale, quant = _quantile(D[0], D[1], D[2])
    bad = 0
    if quant >= _FULL:
        bad = 1
        quant = _ZERO
    sh = np.uint64(PRECISION - nbits)
    sym = quant >> sh
    ppb = _ONE << sh
    return np.int64(sym), _advance(D, words, scale, sym * ppb, ppb, bad)


@njit(cache=True)
def dec_exhausted(D, words):
    """constriction's ``maybe_exhausted()``: every word read and the state at its end."""
    lower, rng, point, pos, _ = D
    return pos >= words.size and (rng == _MAX or (point - lower) < _EXHAUST)
