"""``basis="auto"`` (``srbf encode --basis auto``): choose the representation by hold-out.

The lights the file will be made from are split once more: every ``n``-th of them
(8th; 4th below 64 lights, 3rd below 12) is a validation light, the others are fitted.  Each candidate
— PTM, HSH of orders 1–3, SH at k = 25, SRBF at k = 9, 16, 25, 49 and 81, PCA, neural —
is fitted (or trained) on those, coded at the target rate by the real coder, decoded, and
scored at the validation lights (the clamped PSNR of docs/design.md §2).  An SRBF
candidate's spread is chosen inside each fold by the spread search of
:func:`srbf.model.fitting.fit` (``spread_scale='auto'``, on that fold's fitted lights
only), and the final SRBF fit searches it again on all the lights: "SRBF at k = 16" is
SRBF at k = 16 with the spread that fits it best.  The best is
then fitted to all the lights and written; the header's ``selection`` records every
candidate's score and time.  Candidates run cheapest first; once ``budget_s`` seconds
have passed the rest are skipped (said in the record), and the neural decoder is not
tried below :data:`MIN_NEURAL_LIGHTS` references, where it memorizes them (the UW cat,
9 references: 24.9 dB at held-out lights against SRBF's 33.9).

The fitting, coding and decoding functions are passed in (:func:`srbf.codec.api.encode`
does), so this module depends on nothing above the dataset and the metrics.
"""
from __future__ import annotations

import os
import tempfile
import time

import numpy as np

from .. import registry
from .._errors import SrbfError
from ..metrics import PSNRAccumulator

__all__ = ["choose", "CANDIDATES", "MIN_NEURAL_LIGHTS", "DEFAULT_BUDGET_S"]

#: (basis, k), cheapest first
CANDIDATES = (("ptm", 6), ("hsh", 4), ("hsh", 9), ("hsh", 16), ("sh", 25), ("srbf", 9), ("srbf", 16), ("srbf", 25), ("srbf", 49), ("srbf", 81),
              ("pca", 25), ("neural", 3))
#: below this many fitted references the neural decoder is not a candidate
MIN_NEURAL_LIGHTS = 32
#: below this many lights the candidates are scored by leave-one-out, not one split
LOO_BELOW = 24
#: seconds after which no further candidate starts (``srbf encode --budget``)
DEFAULT_BUDGET_S = 900.0


def _score(acc, dec, directions, images) -> None:
    for j, d in enumerate(directions):
        if getattr(dec.basis, "linear", True):
            g = dec.basis.evaluate(d[None])[0]
            img = np.tensordot(g, dec.maps, axes=(0, 0))
        else:
            img = dec.basis.render(dec.maps, d)
        acc.add(images[j], img)


def choose(data, bpp: float, *, fit, encode, decode, budget_s: float = DEFAULT_BUDGET_S, candidates=None, neural_ok: bool = True,
           progress=None) -> dict:
    """Score every candidate on ``data`` (an srbf.Dataset: the lights the file is made
    from) at ``bpp`` and return the record: ``{"chosen": {"basis", "k"}, "scores": [...],
    "validation": {"every", "of"}, "bpp", "budget_s", "seconds"}``.

    ``fit(dataset, basis, k)`` returns a FitResult (for ``"srbf"`` with its spread
    searched), ``encode(maps, basis, directions,
    path, bpp)`` writes a file, ``decode(path)`` reads it.  ``neural_ok=False``: JAX is
    not installed."""
    n = data.n_lights
    if n < 6:
        raise SrbfError(f"basis='auto' chooses by hold-out and needs at least 6 lights, the dataset has {n}", param="basis")
    if not (budget_s > 0):
        raise SrbfError(f"the time budget must be > 0 seconds, got {budget_s}", param="budget")
    # folds: one split (every 8th light validates; 4th below 64 lights) or, below
    # LOO_BELOW lights, leave-one-out — taking 3 of 9 lights away changes what a fit can do
    if n < LOO_BELOW:
        folds = [([i for i in range(n) if i != j], [j]) for j in range(n)]
        every = 1
    else:
        every = 8 if n >= 64 else 4
        folds = [data.held_out_split(every)]
    n_fit = len(folds[0][0])
    imgs = data.load_images() if n < LOO_BELOW else None
    t0 = time.perf_counter()
    rows = []
    with tempfile.TemporaryDirectory(prefix="srbf-auto-") as td:
        for name, k in candidates or CANDIDATES:
            row = {"basis": name, "k": k}
            rows.append(row)
            why = None
            if name == "neural" and not neural_ok:
                why = "JAX is not installed (the [neural] extra)"
            elif name == "neural" and n_fit < MIN_NEURAL_LIGHTS:
                why = f"{n_fit} references: the decoder would memorize them (fewer than {MIN_NEURAL_LIGHTS})"
            elif any("psnr_db" in r for r in rows) and time.perf_counter() - t0 > budget_s:  # one always runs
                why = f"the time budget ({budget_s:g} s) was spent"
            if why:
                row["skipped"] = why
                if progress:
                    progress(1)
                continue
            t = time.perf_counter()
            try:
                k = row["k"] = min(k, n) if name == "pca" else k  # PCA: at most one function per light (the final fit's)
                acc = PSNRAccumulator()
                for keep, held in folds:
                    train = data.subset(keep)
                    r = fit(train, name, registry.spec(name).check_k(min(k, len(keep)) if name == "pca" else k, len(keep)))
                    if name == "srbf":
                        row.setdefault("spread_scales", []).append((r.basis.recipe or {}).get("spread_scale", 1.0))
                    p = os.path.join(td, f"{name}{k}.srbf")
                    encode(r.maps, r.basis, train.directions, p, bpp)
                    vimgs = imgs[held] if imgs is not None else data.load_images(held)
                    _score(acc, decode(p), data.directions[held], vimgs)
                v = float(acc.psnr())
                row["psnr_db"] = round(v, 3) if np.isfinite(v) else None  # an exact reconstruction: strict JSON has no inf
            except SrbfError as e:  # e.g. a rate too low for this candidate's header
                row["skipped"] = str(e)
            row["seconds"] = round(time.perf_counter() - t, 2)
            if progress:
                progress(1)
    scored = [r for r in rows if r.get("psnr_db") is not None]
    if not scored:
        raise SrbfError(f"basis='auto': no candidate could be coded at {bpp} bpp ({rows[0].get('skipped', '')})", param="bpp")
    best = max(scored, key=lambda r: r["psnr_db"])
    return {"chosen": {"basis": best["basis"], "k": best["k"]}, "scores": rows,
            "validation": {"every": every, "of": n} if every > 1 else {"leave_one_out": n},
            "bpp": bpp, "budget_s": budget_s, "seconds": round(time.perf_counter() - t0, 2)}
