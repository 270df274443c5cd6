"""The basis registry: one table that the API, the command line and the header reader read;
``k`` is the number of maps everywhere; a fit is coded only with the lights it was fitted to."""
import importlib.util

import numpy as np
import pytest

import srbf
from srbf import registry
from srbf.cli import build_parser
from srbf.codec import decode, encode, read_header
from srbf.model.bases import HSHBasis, PTMBasis
from srbf.registry import basis_from_dict

from .conftest import run_module

HAS_JAX = importlib.util.find_spec("jax") is not None and importlib.util.find_spec("optax") is not None


def _params():
    for name in registry.names():
        marks = [pytest.mark.skipif(not HAS_JAX, reason="the neural basis needs the [neural] extra (JAX, optax)")] if name == "neural" else []
        yield pytest.param(name, marks=marks, id=name)


@pytest.mark.parametrize("name", list(_params()))
def test_encode_every_registered_basis_at_its_default_k(small_dataset, tmp_path, name):
    """``srbf.encode(ds, p, basis=b)`` with nothing else works for every row of the
    registry, and the file holds exactly the registry's default k maps (``encode(...).k``,
    the header's k, the decoded maps and the basis all agree)."""
    ds = srbf.read_dataset(small_dataset)
    p = tmp_path / f"{name}.srbf"
    kw = {"epochs": 1} if name == "neural" else {}
    r = encode(ds, p, basis=name, bpp=2.0, **kw)
    want = min(registry.default_k(name), ds.n_lights) if name == "pca" else registry.default_k(name)
    dec = decode(p)
    assert r.k == want == read_header(p).header["k"] == dec.maps.shape[0] == dec.basis.k, (name, r.k, want)
    assert r.basis == dec.basis.kind == name
    assert r.fit_method == registry.spec(name).default_method


def test_fit_defaults_come_from_the_registry(small_dataset):
    ds = srbf.read_dataset(small_dataset)
    for name in ("ptm", "hsh"):
        f = srbf.fit(ds, basis=name)
        assert f.k == registry.default_k(name) and f.info["method"] == "ridge"
    assert srbf.fit(ds, basis="sh").info["method"] == "constrained"
    with pytest.raises(srbf.SrbfError, match="trained"):
        srbf.fit(ds, basis="neural")
    with pytest.raises(srbf.SrbfError, match="cannot have k = 5 maps"):
        srbf.fit(ds, basis="ptm", k=5)
    with pytest.raises(srbf.SrbfError, match="cannot have k = 10 maps"):
        srbf.fit(ds, basis="hsh", k=10)


def test_the_cli_reads_the_registry(small_dataset, tmp_path):
    sub = next(a for a in build_parser()._actions if getattr(a, "choices", None) and "encode" in a.choices)
    enc = sub.choices["encode"]
    basis = next(a for a in enc._actions if a.dest == "basis")
    assert tuple(basis.choices) == (*registry.names(), "auto")  # auto: chosen among them (srbf.codec.select)
    k_help = next(a for a in enc._actions if a.dest == "k").help
    for name, s in registry.BASES.items():
        assert f"{name} {s.default_k}" in k_help
    # a k the basis cannot have: one line, exit 2, before any fitting
    p = run_module("srbf", "encode", small_dataset, "-o", str(tmp_path / "x.srbf"), "--basis", "ptm", "--k", "5")
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and "k = 5" in p.stderr, p.stderr
    p = run_module("srbf", "encode", small_dataset, "-o", str(tmp_path / "x.srbf"), "--basis", "pca", "--fit", "ridge")
    assert p.returncode == 2 and "--fit ridge does not apply" in p.stderr, p.stderr
    assert not (tmp_path / "x.srbf").exists()


def test_header_reader_knows_the_registered_kinds():
    with pytest.raises(srbf.SrbfError, match="known: " + ", ".join(registry.names())):
        basis_from_dict({"kind": "wavelets", "pole": [0, 0, 1]})
    for b in (srbf.SRBFBasis.hammersley(9), srbf.SHBasis(2), HSHBasis(1), PTMBasis()):
        back = basis_from_dict(b.to_dict())
        assert type(back) is registry.spec(b.kind).basis_class() and back.k == b.k
        d = np.random.default_rng(0).normal(size=(7, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        np.testing.assert_array_equal(back.evaluate(d), b.evaluate(d))


def test_a_fit_must_match_the_dataset_and_the_split(small_dataset, analytic_dataset, tmp_path):
    """A fit that saw the held-out lights is refused (srbf eval would score lights it was
    trained on), as are a fit of another dataset and one with another light set; the fit
    of the kept lights is accepted and gives the file encode's own fit gives."""
    ds = srbf.read_dataset(small_dataset)
    every = 4
    f_all = srbf.fit(ds, k=9)
    with pytest.raises(srbf.SrbfError, match="saw the held-out lights"):
        encode(ds, tmp_path / "a.srbf", fitted=f_all, hold_out=every, bpp=1.0)
    assert not (tmp_path / "a.srbf").exists()
    kept = ds.subset(ds.held_out_split(every)[0])
    f_kept = srbf.fit(kept, k=9)
    with pytest.raises(srbf.SrbfError, match="not the dataset's"):
        encode(ds, tmp_path / "b.srbf", fitted=f_kept, bpp=1.0)  # no hold-out: the fit lacks lights
    other = srbf.read_dataset(analytic_dataset)
    with pytest.raises(srbf.SrbfError, match="shape"):
        encode(ds, tmp_path / "c.srbf", fitted=srbf.fit(other, k=9), bpp=1.0)
    # same lights and size, another dataset directory: refused by its recorded path
    imgs = ds.load_images()
    w = srbf.DatasetWriter(tmp_path / "copy", {**{k: v for k, v in ds.manifest.items() if k != "lights"},
                                                 "lights": [{"direction": x.tolist()} for x in ds.directions]})
    for i, im in enumerate(imgs):
        w.write_image(i, im * 0.5)
    copy = srbf.read_dataset(tmp_path / "copy")
    with pytest.raises(srbf.SrbfError, match="fitted to the dataset"):
        encode(ds, tmp_path / "d.srbf", fitted=srbf.fit(copy, k=9), bpp=1.0)
    # an image-array fit has no dataset path: its lights and size decide
    encode(ds, tmp_path / "e.srbf", fitted=srbf.fit(imgs, ds.directions, k=9, frame=ds.frame, weights=srbf.model.fitting.dataset_weights(ds)), bpp=1.0)
    encode(ds, tmp_path / "ok.srbf", fitted=f_kept, hold_out=every, bpp=1.0)
    encode(ds, tmp_path / "own.srbf", k=9, hold_out=every, bpp=1.0)
    assert (tmp_path / "ok.srbf").read_bytes() == (tmp_path / "own.srbf").read_bytes()


def test_basis_auto_scores_every_candidate_by_hold_out_and_keeps_the_best(small_dataset, tmp_path, monkeypatch):
    """``basis='auto'``: every candidate fitted without the validation lights, coded at the
    rate and scored there; the best is what the file holds, and the record is in the header
    (one score recomputed here independently).  The selection logic is what is tested: one
    candidate of each linear kind and two SRBF (the neural trial is
    test_basis_auto_keeps_a_neural_winners_trial_model's)."""
    from srbf.codec import select
    from srbf.metrics import PSNRAccumulator

    CANDIDATES = (("ptm", 6), ("hsh", 9), ("sh", 25), ("srbf", 9), ("srbf", 16), ("pca", 25))
    monkeypatch.setattr(select, "CANDIDATES", CANDIDATES)
    ds = srbf.read_dataset(small_dataset)
    f = tmp_path / "auto.srbf"
    r = encode(ds, f, basis="auto", bpp=2.0, epochs=2)  # 48x32 pixels: a header is ~0.5 bpp
    sel = read_header(f).header["selection"]
    assert [(s["basis"], s["k"]) for s in sel["scores"]] == [(b, min(k, ds.n_lights) if b == "pca" else k) for b, k in CANDIDATES]
    scored = [s for s in sel["scores"] if s.get("psnr_db") is not None]
    assert len(scored) == len(CANDIDATES)
    top = max(scored, key=lambda s: s["psnr_db"])
    # the top score is chosen if it is SRBF's, or if it beats the best SRBF significantly (sel["test"])
    ours = max((s for s in scored if s["basis"] == "srbf"), key=lambda s: s["psnr_db"])
    t = sel.get("test")
    assert (t is None) == (top["basis"] == "srbf")
    if t is not None:
        assert t["best"] == {"basis": top["basis"], "k": top["k"]} and t["against"] == {"basis": "srbf", "k": ours["k"]}
        assert t["lights"] == len(ds.held_out_split(4)[1]) and 0 < t["p"] <= 1 and t["switched"] == (t["p"] < t["alpha"])
    best = top if t is None or t["switched"] else ours
    assert sel["chosen"] == {"basis": best["basis"], "k": best["k"]} and (r.basis, r.k) == (best["basis"], best["k"])
    assert decode(f).basis.kind == best["basis"] and sel["validation"] == {"every": 4, "of": ds.n_lights}
    # SRBF candidates: the spread searched in the fold (one split: one scale each), from the search's grid
    from srbf.model.fitting import SPREAD_SCALES
    for s in sel["scores"]:
        if s["basis"] == "srbf" and "psnr_db" in s:
            assert len(s["spread_scales"]) == 1 and s["spread_scales"][0] in SPREAD_SCALES
    # PTM's score by hand: fit without every 4th light, code at 2 bpp, decode, PSNR at those lights
    keep, held = ds.held_out_split(4)
    sub = ds.subset(keep)
    fit = srbf.fit(sub, basis="ptm")
    srbf.encode_maps(fit.maps, fit.basis, sub.directions, tmp_path / "ptm.srbf", bpp=2.0, frame=ds.frame, irradiance=ds.irradiance)
    dec = decode(tmp_path / "ptm.srbf")
    acc = PSNRAccumulator()
    for j, img in zip(held, ds.load_images(held)):
        acc.add(img, np.tensordot(dec.basis.evaluate(ds.directions[j][None])[0], dec.maps, axes=(0, 0)))
    assert sel["scores"][0]["psnr_db"] == pytest.approx(acc.psnr(), abs=2e-3)
    info = run_module("srbf", "info", f)
    assert "chosen by --basis auto" in info.stdout and f"{best['basis']} k={best['k']}" in info.stdout


def test_basis_auto_switches_from_srbf_only_on_a_significant_gain():
    """A candidate that leads SRBF on average through one light (the winner's curse of few
    validation lights) is not chosen; one that wins at every light is; the record says why."""
    from srbf.codec.select import ALPHA, _significance, describe

    ours, hsh, pca = {"basis": "srbf", "k": 16, "psnr_db": 32.7}, {"basis": "hsh", "k": 4, "psnr_db": 34.5}, {"basis": "pca", "k": 9}
    mse_srbf = np.full(9, 1e-3)
    gain_db = np.array([-0.5] * 5 + [0.3] * 3 + [9.0])  # worse at 5 lights, 9 dB better at one
    lucky = mse_srbf * 10 ** (-gain_db / 10)
    t = _significance([ours, hsh, pca], {id(ours): mse_srbf, id(hsh): lucky})
    assert t["best"] == {"basis": "hsh", "k": 4} and t["against"] == {"basis": "srbf", "k": 16}
    assert t["mean_gain_db"] == pytest.approx(gain_db.mean(), abs=1e-3) and t["mean_gain_db"] > 0.5 and t["p"] >= ALPHA and not t["switched"] and t["lights"] == 9
    (line,) = describe({"test": t})  # what srbf info, the encode's summary and the demo print
    assert line.startswith("hsh k=4 over srbf k=16: +") and "at 9 validation lights" in line and line.endswith("kept srbf k=16)")
    steady = mse_srbf * 10 ** -0.05  # 0.5 dB better at every light
    t = _significance([ours, hsh], {id(ours): mse_srbf, id(hsh): steady})
    assert t["switched"] and t["p"] < ALPHA and t["mean_gain_db"] == pytest.approx(0.5, abs=1e-3)
    lines = describe({"test": t, "file": {"fit": "trial", "trained_on": 7, "of": 9}}, lambda b, k: f"{b.upper()}{k}")
    assert lines[0].startswith("HSH4 over SRBF16: +0.50 dB") and lines[0].endswith("(significant: switched)")
    assert lines[1] == "the file's model is the trial's, trained on 7 of the 9 lights (not trained again)"
    assert describe({"test": "garbled", "file": None}) == []  # a record from any file: what is not a dict says nothing
    assert _significance([dict(ours, psnr_db=35.0), hsh], {}) is None  # SRBF on top: nothing to test
    assert _significance([hsh, pca], {}) is None  # no SRBF candidate scored (the budget): the top score
    from srbf.codec.select import p_text  # the record rounds p to 4 decimals: 0 is below 0.0001, not 0
    assert p_text(0) == "p < 0.0001" and p_text(0.455) == "p = 0.455" and p_text(1e-4) == "p = 0.0001"


def test_basis_auto_keeps_to_its_budget_and_refuses_what_it_chooses_itself(small_dataset, tmp_path):
    ds = srbf.read_dataset(small_dataset)
    r = encode(ds, tmp_path / "a.srbf", basis="auto", bpp=0.5, budget=1e-3)
    sel = read_header(tmp_path / "a.srbf").header["selection"]
    assert "psnr_db" in sel["scores"][0] and all("time budget" in s["skipped"] for s in sel["scores"][1:])
    assert (r.basis, r.k) == ("ptm", 6)
    info = run_module("srbf", "info", tmp_path / "a.srbf").stdout  # says what was skipped, and why
    assert all(f"skipped {b} k={k}: the time budget" in info for b, k in [(s["basis"], s["k"]) for s in sel["scores"][1:]])
    for kw in ({"k": 9}, {"raw": True}, {"method": "ridge"}):
        with pytest.raises(srbf.SrbfError, match="auto"):
            encode(ds, tmp_path / "b.srbf", basis="auto", **kw)
    p = run_module("srbf", "encode", small_dataset, "-o", tmp_path / "c.srbf", "--basis", "auto", "--k", "9")
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and not (tmp_path / "c.srbf").exists()


@pytest.mark.skipif(not HAS_JAX, reason="needs JAX (the [neural] extra)")
def test_basis_auto_keeps_a_neural_winners_trial_model(small_dataset, tmp_path, monkeypatch):
    """A neural winner is not trained again (select.REUSE): the file holds the model trained
    in its trial, on the fitted lights of the split, and the record says so; a linear
    winner is fitted again to all the lights."""
    from srbf.codec import select

    ds = srbf.read_dataset(small_dataset)
    keep, _ = ds.held_out_split(4)
    monkeypatch.setattr(select, "CANDIDATES", (("neural", 3),))  # the only candidate: it wins
    r = encode(ds, tmp_path / "n.srbf", basis="auto", bpp=2.0, epochs=2)
    sel = read_header(tmp_path / "n.srbf").header["selection"]
    assert sel["chosen"] == {"basis": "neural", "k": 3} and sel["file"] == {"fit": "trial", "trained_on": len(keep), "of": ds.n_lights}
    assert r.fit_result.directions.shape == (len(keep), 3)
    np.testing.assert_allclose(r.fit_result.directions, ds.directions[keep])
    dec = decode(tmp_path / "n.srbf")
    assert dec.basis.kind == "neural" and dec.maps.shape[0] == 3
    info = run_module("srbf", "info", tmp_path / "n.srbf")
    assert f"trained on {len(keep)} of the {ds.n_lights} lights" in info.stdout
    monkeypatch.setattr(select, "CANDIDATES", (("ptm", 6),))
    r = encode(ds, tmp_path / "p.srbf", basis="auto", bpp=2.0)
    sel = read_header(tmp_path / "p.srbf").header["selection"]
    assert "file" not in sel and r.fit_result.directions.shape == (ds.n_lights, 3)
