"""``basis="auto"`` (``srbf encode --basis auto``): choose the representation by hold-out.

The lights the file will be made from are split once more: every ``n``-th of them
(8th; 4th below 64 lights) is a validation light, the others are fitted; below
:data:`LOO_BELOW` lights each light in turn (leave-one-out).  Each candidate
— PTM, HSH of orders 1–3, SH at k = 25, SRBF at k = 9, 16, 25, 49 and 81, PCA, neural —
is fitted (or trained) on those, coded at the target rate by the real coder, decoded, and
scored at the validation lights (the clamped PSNR of docs/design.md §2).  An SRBF
candidate's spread is chosen inside each fold by the spread search of
:func:`srbf.model.fitting.fit` (``spread_scale='auto'``, on that fold's fitted lights
only), and the final SRBF fit searches it again on all the lights: "SRBF at k = 16" is
SRBF at k = 16 with the spread that fits it best.

The best-scoring candidate is not taken blindly: the top of a dozen noisy scores is
biased upwards (with 9 lights, leave-one-out's per-light PSNRs differ by ±3 dB between
neighbouring candidates), so a winner other than SRBF — the encoder's default, the
paper's representation — must beat the best SRBF candidate significantly: a one-sided
Wilcoxon signed-rank test on the per-light PSNR differences at the validation lights,
p < :data:`ALPHA`.  Otherwise the best SRBF candidate is chosen.  (The UW cat, 9
references: HSH k = 4 leads leave-one-out by 1.44 dB a light on average, but by 3.7–5.8
dB at three lights and at most 1.2 dB or behind at the other six, p = 0.15; it scores 3.0 dB
under SRBF k = 16 at the held-out lights;
ding128's neural winner passes with 150 validation lights.)  The chosen one is then
fitted to all the lights (a neural one excepted, below) and written; the header's ``selection`` records every
candidate's score and time and the test (``test``: the best, the SRBF candidate it was
tested against, the mean gain, p, whether it switched).  A neural winner is not trained
again: with one split its trial model, trained on 7/8 of the lights, is the file's
(``reuse``; the record's ``file`` says so) — training it on all of them would double the
time of ``auto`` for nothing measurable: ding128's 1,050 kept lights at 0.05 bpp, 150
held out, gave 31.13 dB trained on all 1,050 and 31.49 dB from the trial's 918 (one run
each: the difference is training's noise, not the lights).  Candidates run cheapest
first; once ``budget_s`` seconds have passed the rest are skipped (said in the record), and the neural decoder is not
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

from .. import metrics, registry
from .._errors import SrbfError

try:
    from scipy.stats import wilcoxon
except ImportError as _e:  # scipy is a required dependency; say so if it is broken
    raise ImportError(f"srbf.codec.select needs scipy.stats ({_e})") from _e

__all__ = ["choose", "describe", "CANDIDATES", "MIN_NEURAL_LIGHTS", "DEFAULT_BUDGET_S", "ALPHA", "REUSE", "p_text"]

#: (basis, k), cheapest first
CANDIDATES = (("ptm", 6), ("hsh", 4), ("hsh", 9), ("hsh", 16), ("sh", 25), ("srbf", 9), ("srbf", 16), ("srbf", 25), ("srbf", 49), ("srbf", 81),
              ("pca", 25), ("neural", 3))
#: below this many fitted references the neural decoder is not a candidate
MIN_NEURAL_LIGHTS = 32
#: below this many lights the candidates are scored by leave-one-out, not one split
LOO_BELOW = 24
#: seconds after which no further candidate starts (``srbf encode --budget``)
DEFAULT_BUDGET_S = 900.0
#: the representation kept unless another beats it significantly (the encoder's default)
DEFAULT_BASIS = "srbf"
#: the significance level of that test (one-sided)
ALPHA = 0.05
#: representations whose trial model (one split) becomes the file's instead of a final fit
REUSE = frozenset({"neural"})


def _score(dec, directions, images) -> list:
    """The clamped MSE of the decoded file at each validation light (all the same size, so
    their mean is the MSE of the clamped PSNR over them)."""
    out = []
    for j, d in enumerate(directions):
        if getattr(dec.basis, "linear", True):
            g = dec.basis.evaluate(d[None])[0]
            img = np.tensordot(g, dec.maps, axes=(0, 0))
        else:
            img = dec.basis.render(dec.maps, d)
        out.append(metrics.mse(np.clip(images[j], 0, 1), np.clip(img, 0, 1)))
    return out


def p_text(p) -> str:
    """The test's p as the record keeps it (rounded to 4 decimals: 0 means below 0.0001)."""
    return "p < 0.0001" if p == 0 else f"p = {p:.3g}"


def _label(basis, k) -> str:
    return f"{basis} k={k}"


def describe(sel, label=_label) -> list:
    """What decided a ``selection`` record's choice, a line each: the significance test
    (where the best candidate was not SRBF) and the reuse of the trial model (where the
    file's model is the trial's).  ``label(basis, k)`` names a candidate.  Tolerant of a
    record from any file (``srbf info``): missing fields print as None."""
    lines = []
    t, f = sel.get("test"), sel.get("file")
    if isinstance(t, dict):
        b, a = t.get("best") or {}, t.get("against") or {}
        kept = label(a.get("basis"), a.get("k"))
        lines.append(f"{label(b.get('basis'), b.get('k'))} over {kept}: {t.get('mean_gain_db', float('nan')):+.2f} dB a light "
                     f"at {t.get('lights')} validation lights, one-sided Wilcoxon signed-rank {p_text(t.get('p', float('nan')))} "
                     + ("(significant: switched)" if t.get("switched") else f"(not significant at {t.get('alpha')}: kept {kept})"))
    if isinstance(f, dict):
        lines.append(f"the file's model is the trial's, trained on {f.get('trained_on')} of the {f.get('of')} lights "
                     "(not trained again)")
    return lines


def _significance(rows, per_light) -> dict | None:
    """The paired test that a winner other than SRBF must pass (module docstring): the
    best scored candidate against the best SRBF one, by the one-sided Wilcoxon
    signed-rank test on their per-light PSNR differences at the validation lights."""
    scored = [r for r in rows if _db(r) is not None]
    best = max(scored, key=_db)
    ours = [r for r in scored if r["basis"] == DEFAULT_BASIS]
    if best["basis"] == DEFAULT_BASIS or not ours:
        return None
    ref = max(ours, key=_db)
    tiny = 1e-20  # an exact light: a finite difference all the same
    diff = 10 * np.log10(np.maximum(per_light[id(ref)], tiny) / np.maximum(per_light[id(best)], tiny))
    p = 1.0 if not np.any(diff) else float(wilcoxon(diff, alternative="greater").pvalue)
    return {"best": {"basis": best["basis"], "k": best["k"]}, "against": {"basis": ref["basis"], "k": ref["k"]},
            "mean_gain_db": round(float(np.mean(diff)), 3), "lights": int(diff.size), "p": round(p, 4), "alpha": ALPHA,
            "switched": p < ALPHA}


def score_text(row) -> str | None:
    """A candidate's validation score as srbf encode, srbf info and srbf eval print it:
    ``"exact"``, ``"31.13 dB"``, or None where it was not scored."""
    if row.get("exact") is True:
        return "exact"
    v = row.get("psnr_db")
    return f"{v:.2f} dB" if isinstance(v, (int, float)) and not isinstance(v, bool) else None


def _db(row):
    """A candidate's validation PSNR for ranking: +inf where its reconstruction was exact
    (recorded as ``"exact": true``, since strict JSON has no inf), None where not scored."""
    return float("inf") if row.get("exact") else row.get("psnr_db")


def _degenerate(data, imgs) -> bool:
    """Whether every reference image is the same (all black, a constant): the light changes
    nothing, so every candidate is as good as the simplest.  Stops at the first image that
    differs (two reads for ordinary data)."""
    first = imgs[0] if imgs is not None else data.load_image(0)
    for i in range(1, data.n_lights):
        if not np.array_equal(imgs[i] if imgs is not None else data.load_image(i), first):
            return False
    return True


def choose(data, bpp: float, *, fit, encode, decode, budget_s: float = DEFAULT_BUDGET_S, candidates=None, neural_ok: bool = True,
           progress=None, reuse=REUSE) -> tuple:
    """Score every candidate on ``data`` (an srbf.Dataset: the lights the file is made
    from) at ``bpp``; return ``(record, fit)``: the record ``{"chosen": {"basis", "k"},
    "scores": [...], "validation": {"every", "of"}, "bpp", "budget_s", "seconds"}`` (with
    ``"test"`` and ``"file"`` where they apply) and, when the chosen representation is in
    ``reuse`` and was scored on one split, its trial FitResult (the file's model: the
    record's ``"file"`` says ``{"fit": "trial", "trained_on": lights, "of": n}``), else None.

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
    if _degenerate(data, imgs):  # nothing to choose between: the fewest maps (a linear basis), fitted to all the lights
        cands = [(b, k) for b, k in (candidates or CANDIDATES) if registry.spec(b).linear]
        name, k = min(cands, key=lambda c: c[1])
        why = "every reference image is the same (the light changes nothing): the simplest candidate is taken"
        return {"chosen": {"basis": name, "k": k}, "scores": [], "degenerate": why, "validation": {"every": 1, "of": n}, "bpp": bpp, "budget_s": budget_s,
                "seconds": round(time.perf_counter() - t0, 2)}, None
    rows = []
    per_light = {}  # id(row) -> clamped MSE at each validation light, fold by fold
    trials = {}  # (basis, k) -> the trial FitResult of a candidate in `reuse` (one split)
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
                mse = []
                for keep, held in folds:
                    train = data.subset(keep)
                    r = fit(train, name, registry.spec(name).check_k(min(k, len(keep)) if name == "pca" else k, len(keep)))
                    if name in reuse and len(folds) == 1:
                        trials[(name, k)] = r
                    if name == "srbf":
                        row.setdefault("spread_scales", []).append((r.basis.recipe or {}).get("spread_scale", 1.0))
                    p = os.path.join(td, f"{name}{k}.srbf")
                    encode(r.maps, r.basis, train.directions, p, bpp)
                    vimgs = imgs[held] if imgs is not None else data.load_images(held)
                    mse += _score(decode(p), data.directions[held], vimgs)
                per_light[id(row)] = np.array(mse)
                m = float(np.mean(mse))
                v = float("inf") if m == 0 else -10 * np.log10(m)
                row["psnr_db"] = round(v, 3) if np.isfinite(v) else None  # an exact reconstruction: strict JSON has no inf
                if m == 0:
                    row["exact"] = True  # ranked above every finite score (_db)
            except SrbfError as e:  # e.g. a rate too low for this candidate's header
                row["skipped"] = str(e)
            row["seconds"] = round(time.perf_counter() - t, 2)
            if progress:
                progress(1)
    scored = [r for r in rows if _db(r) is not None]
    if not scored:
        raise SrbfError(f"basis='auto': no candidate could be coded at {bpp} bpp ({rows[0].get('skipped', '')})", param="bpp")
    test = _significance(rows, per_light)
    exact = [r for r in scored if r.get("exact")]
    if exact:  # several reconstruct the validation lights exactly: the one with the fewest maps
        test, b = None, min(exact, key=lambda r: r["k"])
        chosen = {"basis": b["basis"], "k": b["k"]}
    else:
        chosen = (test["best"] if test["switched"] else test["against"]) if test else \
            {"basis": (b := max(scored, key=_db))["basis"], "k": b["k"]}
    out = {"chosen": chosen, "scores": rows,
           "validation": {"every": every, "of": n} if every > 1 else {"leave_one_out": n},
           "bpp": bpp, "budget_s": budget_s, "seconds": round(time.perf_counter() - t0, 2)}
    if test:
        out["test"] = test
    trial = trials.get((chosen["basis"], chosen["k"]))
    if trial is not None:
        out["file"] = {"fit": "trial", "trained_on": n_fit, "of": n}
    return out, trial
