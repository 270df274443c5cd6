"""Probability models of the entropy coder (docs/bitstream.md §6).

Magnitudes are coded as a *category* (0 for 0, else the bit length of |q|) with a
categorical model, then the bits below the leading one and the sign as uniform
symbols.  A category model is either a prior — the categories of a geometric
magnitude of a given mean — or a class histogram learned backwards from what has
been coded, mixed with the prior of the class's mean context activity.
"""
from __future__ import annotations

import math
from functools import cache, lru_cache

import numpy as np

__all__ = ["NCLASS", "NCAT", "PRIOR_MASS", "CLASS_THRESHOLDS", "classes", "classes_by_formula", "categories", "geo_cat_probs", "model_key", "class_priors"]

NCLASS = 14  # context classes
PRIOR_MASS = 8.0  # weight of the prior in a class model, in coded symbols
NCAT = 25  # magnitude categories: 0 -> 0, c >= 1 -> |q| in [2^(c-1), 2^c - 1]
_CLS_LO, _CLS_HI = 0.06, 3000.0


#: The context-class boundaries as float32 (class c >= 2 starts at CLASS_THRESHOLDS[c - 2]).
#: They are the points where ``floor(log(a / 0.06) * 12 / log(3000 / 0.06)) + 2`` steps up,
#: as numpy's float32 log computed them when the format was defined; the table, not the
#: formula, is normative, so encoder and decoder agree whatever the machine's log.
CLASS_THRESHOLDS = np.array([0x3D75C290, 0x3E175E07, 0x3EBA7573, 0x3F65AF7E, 0x400D7780, 0x40AE4354, 0x4156A993, 0x420436BF,
                             0x42A2DD70, 0x43489F3E, 0x43F721D3, 0x44983663], np.uint32).view(np.float32)


def classes(act: np.ndarray) -> np.ndarray:
    """Context class of activities: 0 for zero, 1 below 0.06, then 12 log-spaced bins up
    to 3000 (:data:`CLASS_THRESHOLDS`), the last one open."""
    a = np.asarray(act, np.float32)
    c = (1 + np.searchsorted(CLASS_THRESHOLDS, a, side="right")).astype(np.int16)
    c[~(a > 0)] = 0
    return c


def classes_by_formula(act: np.ndarray) -> np.ndarray:
    """The formula :data:`CLASS_THRESHOLDS` was derived from (for tests)."""
    a = np.asarray(act, np.float32)
    step = (NCLASS - 2) / math.log(_CLS_HI / _CLS_LO)
    c = np.floor(np.log(np.maximum(a, 1e-30) * (1.0 / _CLS_LO)) * step).astype(np.int16) + 2
    c = np.clip(c, 1, NCLASS - 1)
    c[a <= 0] = 0
    return c


@cache
def _class_centres():
    ratio = (_CLS_HI / _CLS_LO) ** (1.0 / (NCLASS - 2))
    c = np.empty(NCLASS)
    c[0], c[1] = 0.0, 0.03
    c[2:] = _CLS_LO * ratio ** (np.arange(NCLASS - 2) + 0.5)
    return c


def categories(m: np.ndarray) -> np.ndarray:
    """Magnitude category: 0 for 0, else the bit length of |q|."""
    m = np.asarray(m, np.int64)
    out = np.zeros(m.shape, np.int16)
    nz = m > 0
    out[nz] = (np.floor(np.log2(m[nz].astype(np.float64))) + 1).astype(np.int16)
    return out


@lru_cache(maxsize=4096)
def geo_cat_probs(key: int) -> np.ndarray:
    """Category probabilities of a geometric magnitude with mean ``key/4096``."""
    mean = min(max(key / 4096.0, 1e-4), 1e7)
    p = mean / (1.0 + mean)
    lo = np.concatenate([[0], 2 ** np.arange(NCAT - 1)]).astype(np.float64)  # first |q| of each category
    hi = np.concatenate([[0], 2 ** np.arange(1, NCAT) - 1]).astype(np.float64)
    with np.errstate(under="ignore"):
        pr = np.exp(lo * np.log(p)) - np.exp((hi + 1) * np.log(p))  # P(lo <= |q| <= hi)
    pr = np.maximum(pr, 1e-9)
    return pr / pr.sum()


def model_key(mean: float) -> int:
    # quantize a mean on a log scale so prior tables can be cached
    m = min(max(float(mean), 1e-4), 1e7)
    return int(round(4096.0 * float(np.exp(np.round(np.log(m) * 8) / 8))))


def _prior_mean(a):
    # a-priori E|q| given the context activity (used until a class has statistics)
    return 0.02 + 0.8 * np.asarray(a)


@cache
def class_priors():
    return np.stack([geo_cat_probs(model_key(_prior_mean(c))) for c in _class_centres()])
