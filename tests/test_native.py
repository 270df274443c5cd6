"""The compiled codec (numba) against its references, bit for bit.

* :mod:`srbf.codec.rangecoder` against constriction's range coder, on random streams
  of categorical and uniform symbols (the models the walk uses);
* :mod:`srbf.codec.walk` against :mod:`srbf.codec.entropy` (the vectorized walk through
  constriction): the same payloads, the same decoded coefficients, the same costs;
* :mod:`srbf.codec.lifting` against the numpy lifting, and the YUV→RGB mix against einsum;
* the class table against the formula it was derived from.
"""
import constriction
import numpy as np
import pytest
from numba import njit

from srbf import FormatError
from srbf.codec import coder, entropy
from srbf.codec import rangecoder as rc
from srbf.codec.lifting import planes_to_pixels
from srbf.codec.models import CLASS_THRESHOLDS, classes, classes_by_formula
from srbf.codec.transform import default_levels, fwd97, fwd97_reference, inv97, inv97_reference


@njit(cache=True)
def _enc_stream(kinds, syms, probs, nb):
    E, buf = rc.new_encoder(16)
    buf = rc.reserve(E, buf, kinds.size)
    cdf = np.empty(probs.shape[1] + 1, np.uint64)
    for i in range(kinds.size):
        if kinds[i] == 0:
            rc.categorical_cdf(probs[i], cdf)
            E = rc.enc_symbol(E, buf, cdf[syms[i]], cdf[syms[i] + 1] - cdf[syms[i]])
        else:
            E = rc.enc_uniform(E, buf, syms[i], nb[i])
    buf, n = rc.seal(E, buf)
    return buf[:n].copy()


@njit(cache=True)
def _dec_stream(words, kinds, probs, nb):
    D = rc.new_decoder(words)
    cdf = np.empty(probs.shape[1] + 1, np.uint64)
    out = np.empty(kinds.size, np.int64)
    for i in range(kinds.size):
        if kinds[i] == 0:
            rc.categorical_cdf(probs[i], cdf)
            out[i], D = rc.dec_categorical(D, words, cdf, probs.shape[1])
        else:
            out[i], D = rc.dec_uniform(D, words, nb[i])
    return out, rc.dec_exhausted(D, words), D[4]


def test_range_coder_writes_constrictions_words():
    rng = np.random.default_rng(0)
    m = constriction.stream.model
    for trial in range(150):
        n = int(rng.integers(0, 600))
        K = int(rng.choice([2, 25]))
        kinds = rng.integers(0, 2, n)
        # from flat to very peaked models, so that carries and inverted words occur
        probs = rng.random((n, K)) ** rng.uniform(0.5, 40)
        probs = np.maximum(probs, 1e-7)
        probs /= probs.sum(1, keepdims=True)
        nb = rng.integers(1, 17, n)
        syms = np.array([rng.choice(K, p=probs[i]) if kinds[i] == 0 else rng.integers(0, 1 << nb[i]) for i in range(n)], np.int64)
        enc = constriction.stream.queue.RangeEncoder()
        for i in range(n):
            model = m.Categorical(probs[i], perfect=False) if kinds[i] == 0 else m.Uniform(int(1 << nb[i]))
            enc.encode(np.array([syms[i]], np.int32), model)
        ref = np.asarray(enc.get_compressed(), np.uint32)
        ours = _enc_stream(kinds, syms, probs, nb)
        assert np.array_equal(ref, ours), trial
        out, exhausted, err = _dec_stream(ours, kinds, probs, nb)
        assert np.array_equal(out, syms) and exhausted and err == 0, trial


def _planes(rng, n, h, w):
    x = np.cumsum(np.cumsum(rng.standard_normal((n, h, w)), 1), 2) * rng.uniform(0.01, 10)
    x += 5 * (rng.random((n, h, w)) < 0.01)  # a few sharp features
    return x.astype(np.float32)


@pytest.mark.parametrize("h,w", [(37, 53), (64, 64), (5, 130), (1, 9), (128, 96), (33, 2)])
def test_compiled_walk_writes_and_reads_what_the_reference_walk_does(h, w):
    rng = np.random.default_rng(h * 1000 + w)
    L = default_levels(h, w)
    c = fwd97(_planes(rng, 5, h, w), L)
    steps = np.abs(c).reshape(5, -1).max(1) * 10 ** rng.uniform(-4.5, -0.5, 5)
    steps[0] = np.abs(c[0]).max() * 20  # an all-zero plane
    ref = entropy.encode_planes(c, steps, L)
    ours = coder.encode_planes(c, steps, L)
    assert ours == ref
    np.testing.assert_array_equal(coder.decode_planes(ref, h, w, L), entropy.decode_planes(ref, h, w, L))
    np.testing.assert_allclose(coder.estimate_bytes(c, steps, L), entropy.estimate_bytes(c, steps, L), rtol=1e-12)
    np.testing.assert_allclose(coder.estimate_bytes(c, steps, L, contexts=False), entropy.estimate_bytes(c, steps, L, contexts=False),
                               rtol=1e-12)


def _decode_or_error(mod, payload):
    try:
        return mod.decode_planes([payload], 64, 64, 4)
    except FormatError:
        return "FormatError"


def test_compiled_walk_meets_damaged_streams_as_the_reference_does():
    """Words appended, removed, zeroed or flipped: the compiled decoder rejects exactly
    what the reference rejects (a stream that does not end where its walk ends, symbols
    no encoder writes) and otherwise decodes the same coefficients; it never crashes."""
    rng = np.random.default_rng(5)
    c = fwd97(_planes(rng, 1, 64, 64), 4)
    p = coder.encode_planes(c, np.abs(c).reshape(1, -1).max(1) * 1e-3, 4)[0]
    bad = [p[:-4], p + bytes(4), p + bytes(range(1, 9)), p[:7] + bytes(4) + p[11:], p[:-40]]
    for _ in range(12):
        b = bytearray(p)
        i = int(rng.integers(7, len(b)))
        b[i] ^= 1 << int(rng.integers(0, 8))
        bad.append(bytes(b))
    rejected = 0
    for b in bad:
        ours, ref = _decode_or_error(coder, b), _decode_or_error(entropy, b)
        if isinstance(ref, str):
            assert ours == ref
            rejected += 1
        else:
            assert not isinstance(ours, str) and np.array_equal(ours, ref)
    assert rejected >= 3


def test_compiled_lifting_is_the_numpy_lifting():
    rng = np.random.default_rng(1)
    for h, w in [(1, 1), (1, 7), (2, 2), (3, 5), (37, 53), (5, 130), (128, 96)]:
        for L in sorted({1, default_levels(h, w), 4}):
            x = (rng.standard_normal((3, h, w)) * 10 ** rng.uniform(-3, 3)).astype(np.float32)
            a = fwd97_reference(x, L)
            assert np.array_equal(fwd97(x, L), a), (h, w, L)
            assert np.array_equal(inv97(a, L), inv97_reference(a, L)), (h, w, L)
            y = x.copy()
            assert fwd97(y, L, inplace=True) is y and np.array_equal(y, a)


def test_compiled_colour_mix_is_einsum():
    rng = np.random.default_rng(2)
    m = np.linalg.inv(np.array([[0.299, 0.587, 0.114], [-0.14713, -0.28886, 0.436], [0.615, -0.51499, -0.10001]])).astype(np.float32)
    c = (rng.standard_normal((3, 3, 37, 53)) * 100).astype(np.float32)
    out = np.empty((3, 37, 53, 3), np.float32)
    for k in range(3):
        planes_to_pixels(c[k], m, out[k])
    assert np.array_equal(out, np.einsum("ij,kjhw->khwi", m, c))


def test_class_table_is_the_formula_it_came_from():
    rng = np.random.default_rng(3)
    a = (rng.random(200_000) * 10 ** rng.uniform(-4, 6, 200_000)).astype(np.float32)
    a = np.concatenate([a, CLASS_THRESHOLDS, np.nextafter(CLASS_THRESHOLDS, np.float32(0)), [0.0, -1.0, 1e8]]).astype(np.float32)
    assert np.array_equal(classes(a), classes_by_formula(a))
