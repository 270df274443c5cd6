"""The RTI family (PTM, HSH, the NeuralRTI-style representation), held-out encoding and
scoring, and ``srbf bench relit``'s held-out comparison."""
import json
import math
import os

import numpy as np
import pytest

import srbf
from srbf.codec.header import basis_from_header, basis_header
from srbf.model.bases import HSHBasis, PTMBasis, SHBasis
from srbf.model.sphere import Frame, hammersley
from srbf.relight import Relighter, relight_reference

from .conftest import run_module


def test_hsh_is_orthonormal_over_the_hemisphere():
    """∫ H_i H_j dω over the upper hemisphere = δ_ij (a fine Hammersley quadrature); in a
    tilted frame too.  SH restricted to the hemisphere is not (the point of HSH)."""
    for frame in (Frame(), Frame([0.3, -0.2, 1.0])):
        d, _, _ = hammersley(40000, "upper", frame)
        w = 2 * math.pi / len(d)
        G = HSHBasis(3, frame).evaluate(d).astype(np.float64)
        np.testing.assert_allclose(G.T @ G * w, np.eye(16), atol=0.01)
    S = SHBasis(3).evaluate(hammersley(40000, "upper")[0]).astype(np.float64)
    assert np.abs(S.T @ S * (2 * math.pi / 40000) - 0.5 * np.eye(16)).max() > 0.05


def test_ptm_terms_are_the_biquadratic_of_the_projected_light():
    frame = Frame([0, 0.2, 1.0])
    d = hammersley(50, "upper", frame)[0]
    loc = frame.to_local(d)
    u, v = loc[:, 0], loc[:, 1]
    np.testing.assert_allclose(PTMBasis(frame).evaluate(d), np.stack([u * u, v * v, u * v, u, v, np.ones_like(u)], 1), atol=1e-6)


@pytest.mark.parametrize("basis", [PTMBasis(Frame([0.1, 0, 1])), HSHBasis(2, Frame([0, 0.1, 1])), HSHBasis(3),
                                   HSHBasis(2, Frame(), 0.95)])  # min_cos: every light here is below it
def test_kernels_relight_rti_bases_like_numpy(basis):
    """The drjit kernels (point, spot, directional) give the numpy reference's image for PTM and HSH."""
    rng = np.random.default_rng(1)
    H, W = 12, 16
    maps = rng.normal(0, 0.3, (basis.k, H, W, 3)).astype(np.float32)
    ys, xs = np.mgrid[0:H, 0:W]
    P = np.stack([(xs - W / 2) / W, (ys - H / 2) / H, 0.05 * np.sin(xs)], -1).astype(np.float32)
    rl = Relighter(maps, basis, positions=P, backend="llvm")
    S = [0.4, -0.7, 1.6]
    np.testing.assert_allclose(rl.point(S, 3.0), relight_reference(maps, basis, P, position=S, intensity=3.0), rtol=2e-4, atol=2e-5)
    spot = {"position": [0.1, 0.2, 2.0], "target": [0, 0, 0], "cutoff_angle": 30.0, "beam_width": 20.0}
    np.testing.assert_allclose(rl.spot(spot["position"], spot["target"], 30.0, 20.0, 2.0),
                               relight_reference(maps, basis, P, spot=spot, intensity=2.0), rtol=2e-4, atol=2e-5)
    L = np.array([0.3, 0.2, 0.93]) / np.linalg.norm([0.3, 0.2, 0.93])
    np.testing.assert_allclose(rl.directional(L), relight_reference(maps, basis, direction=L), rtol=2e-4, atol=2e-5)


def test_rti_bases_through_encode_decode_and_header(analytic_dataset, tmp_path):
    """PTM and HSH fit (ridge by default), code, decode and come back as the same basis; PTM
    with 6 terms cannot match the sphere's specular lobe as well as HSH order 3."""
    ds = srbf.read_dataset(analytic_dataset)
    scores = {}
    for basis, k in (("ptm", 6), ("hsh", 16)):
        r = srbf.encode(ds, tmp_path / f"{basis}.srbf", basis=basis, k=k, raw=True)
        assert r.fit_method == "ridge" and r.basis == basis
        dec = srbf.decode(tmp_path / f"{basis}.srbf")
        assert dec.basis.kind == basis and dec.k == k
        np.testing.assert_allclose(dec.basis.evaluate(ds.directions[:5]), r.fit_result.basis.evaluate(ds.directions[:5]))
        scores[basis] = srbf.evaluate_file(tmp_path / f"{basis}.srbf", ds)["psnr_db"]
    assert scores["hsh"] > scores["ptm"] > 15, scores
    with pytest.raises(srbf.SrbfError, match=r"ptm. cannot have k = 9 maps \(k = 6\)"):
        srbf.encode(ds, tmp_path / "x.srbf", basis="ptm", k=9, raw=True)
    with pytest.raises(srbf.SrbfError, match="cannot have k = 10 maps .a square"):
        srbf.encode(ds, tmp_path / "x.srbf", basis="hsh", k=10, raw=True)
    h = basis_header(HSHBasis(2))
    assert basis_from_header(h).k == 9


def test_hold_out_encode_and_eval(analytic_dataset, tmp_path):
    """``srbf encode --hold-out 8`` fits without lights 0, 8, 16, ... and records it; ``srbf
    eval`` then scores exactly those lights (its figure equals a direct reconstruction's),
    and the bit rate counts the lights kept."""
    ds = srbf.read_dataset(analytic_dataset)
    out = tmp_path / "h.srbf"
    p = run_module("srbf", "encode", analytic_dataset, "-o", out, "--hold-out", "8", "--bpp", "0.2", "--k", "16", "--json")
    assert p.returncode == 0, p.stderr
    kept, held = ds.held_out_split(8)
    assert held == list(range(0, ds.n_lights, 8)) and len(kept) + len(held) == ds.n_lights
    dec = srbf.decode(out)
    assert len(dec.directions) == len(kept)
    np.testing.assert_allclose(dec.directions, ds.directions[kept], atol=1e-6)
    e = run_module("srbf", "eval", out, analytic_dataset, "--json")
    assert e.returncode == 0, e.stderr
    r = json.loads(e.stdout)
    assert r["held_out"]["every"] == 8 and r["held_out"]["n"] == len(held)
    assert abs(r["bpp"] - r["file_bytes"] * 8 / (len(kept) * 64 * 64)) < 1e-9
    rec = srbf.reconstruct(dec, ds.directions[held])
    assert abs(r["held_out"]["psnr_db"] - srbf.psnr(ds.load_images(held), rec)) < 1e-6
    assert 0 < r["held_out"]["ssim"] <= 1
    # a file fitted on all lights scores no held-out block; a held-out file against another dataset is refused
    sub = ds.subset(kept[:50])
    with pytest.raises(srbf.SrbfError, match="without every 8th of"):
        srbf.evaluate_file(out, sub)
    bad = run_module("srbf", "encode", analytic_dataset, "-o", tmp_path / "b.srbf", "--hold-out", "1")
    assert bad.returncode == 2 and "--hold-out" in bad.stderr


def test_subset_reads_the_original_images(analytic_dataset):
    ds = srbf.read_dataset(analytic_dataset)
    sub = ds.subset([5, 2, 9])
    np.testing.assert_array_equal(sub.load_image(1), ds.load_image(2))
    np.testing.assert_allclose(sub.directions, ds.directions[[5, 2, 9]])
    assert sub.sampling == {}
    with pytest.raises(srbf.SrbfError):
        ds.subset([ds.n_lights])


def test_bench_relit_heldout_matches_encode_and_eval(analytic_dataset, tmp_path):
    """``srbf bench relit --json``: real file sizes for every method asked, and its SRBF
    held-out PSNR is what srbf encode --hold-out + srbf eval give for the same configuration."""
    p = run_module("srbf", "bench", "relit", analytic_dataset, "--methods", "srbf", "ptm", "hsh", "--ks", "16", "--spreads", "1",
                   "--bpps", "0.05", "0.2", "--json", "--picture", tmp_path / "pic.png", "--plot", tmp_path / "rd.png")
    assert p.returncode == 0, p.stderr
    r = json.loads(p.stdout)
    assert set(r["methods"]) == {"srbf", "ptm", "hsh"} and r["held_out"]["every"] == 8
    for m, pts in r["methods"].items():
        assert pts and all(q["file_bytes"] > 0 and 0 < q["ssim"] <= 1 and math.isfinite(q["psnr_db"]) for q in pts), m
        lo, hi = sorted(pts, key=lambda q: q["file_bytes"])[:: len(pts) - 1] if len(pts) > 1 else (pts[0], pts[0])
        assert hi["psnr_db"] >= lo["psnr_db"] - 0.05, (m, pts)  # more bytes never cost quality
    s = r["methods"]["srbf"][0]
    scale = r["extra"]["srbf k=16 spread=1"]["spread_scale"]
    assert scale == 1.0  # the paper's spread, as srbf encode's default
    out = tmp_path / "s.srbf"
    e = run_module("srbf", "encode", analytic_dataset, "-o", out, "--hold-out", "8", "--k", "16", "--bpp", "0.05")
    assert e.returncode == 0, e.stderr
    ev = json.loads(run_module("srbf", "eval", out, analytic_dataset, "--json").stdout)
    assert ev["file_bytes"] == s["file_bytes"]
    assert abs(ev["held_out"]["psnr_db"] - s["psnr_db"]) < 1e-6, (ev["held_out"], s, scale)
    assert (tmp_path / "pic.png").stat().st_size > 1000 and (tmp_path / "rd.png").stat().st_size > 1000
    # docs/results.md's tables come from these JSON files
    import subprocess
    import sys

    (tmp_path / "r.json").write_text(p.stdout)
    t = subprocess.run([sys.executable, "tools/relit_tables.py", tmp_path / "r.json", "--bpp", "0.05"], capture_output=True, text=True,
                       cwd=os.path.dirname(os.path.dirname(__file__)))
    assert t.returncode == 0, t.stderr
    row = next(x for x in r["matched"] if x["bpp"] == 0.05)
    assert f"| SRBF | {row['srbf']:.2f} / {row['srbf_ssim']:.3f} |" in t.stdout


def test_bench_relit_interpolated_codec_keeps_its_references_resident(small_dataset):
    """A per-image codec + interpolation (JPEG here) predicts a held-out light from every
    decoded reference: its memory is all of them; and its quality rises with its rate."""
    p = run_module("srbf", "bench", "relit", small_dataset, "--methods", "jpeg", "--bpps", "1", "3", "--hold-out", "6", "--json")
    assert p.returncode == 0, p.stderr
    r = json.loads(p.stdout)
    pts = r["methods"]["jpeg"]
    ds = srbf.read_dataset(small_dataset)
    assert r["held_out"]["kept"] == len(ds.held_out_split(6)[0])
    assert all(q["resident_bytes"] == r["held_out"]["kept"] * ds.width * ds.height * 3 * 4 for q in pts)
    by_rate = sorted(pts, key=lambda q: q["file_bytes"])
    assert [q["param"] for q in by_rate] == sorted(q["param"] for q in pts)  # a higher quality setting, a larger file
    assert by_rate[-1]["psnr_db"] > by_rate[0]["psnr_db"] + 2 and by_rate[-1]["ssim"] > by_rate[0]["ssim"]


def test_eval_tells_one_story_per_file(small_dataset, tmp_path, monkeypatch):
    """``srbf eval`` of an auto file fitted without every 6th light: the all-light, held-out
    and validation figures each on a labelled line, the validation one the header's record
    of the chosen candidate (and in --json)."""
    from srbf.codec import select
    from srbf.codec.container import read_header

    monkeypatch.setattr(select, "CANDIDATES", (("ptm", 6), ("srbf", 9)))
    f = tmp_path / "a.srbf"
    assert run_module("srbf", "encode", small_dataset, "-o", f, "--basis", "auto", "--hold-out", "6", "--bpp", "2").returncode == 0
    sel = read_header(f).header["selection"]
    chosen = next(s for s in sel["scores"] if (s["basis"], s["k"]) == (sel["chosen"]["basis"], sel["chosen"]["k"]))
    ds = srbf.read_dataset(small_dataset)
    ev = json.loads(run_module("srbf", "eval", f, small_dataset, "--json").stdout)
    assert ev["validation"]["psnr_db"] == chosen["psnr_db"] and ev["validation"]["validation"] == sel["validation"]
    lines = run_module("srbf", "eval", f, small_dataset).stdout.splitlines()
    n_held = len(ds.held_out_split(6)[1])
    assert lines[1].startswith(f"  all {ds.n_lights} reference lights, {ds.n_lights - n_held} of them fitted: PSNR {ev['psnr_db']:.2f} dB")
    assert lines[2].startswith(f"  held out, every 6th light ({n_held}, never seen by the fit): PSNR {ev['held_out']['psnr_db']:.2f} dB")
    assert lines[3].startswith("  validation (--basis auto, ") and f"{chosen['psnr_db']:.2f} dB" in lines[3]
    plain = tmp_path / "p.srbf"  # a file of no auto choice has no validation figure
    assert run_module("srbf", "encode", small_dataset, "-o", plain, "--k", "9", "--raw").returncode == 0
    assert "validation" not in json.loads(run_module("srbf", "eval", plain, small_dataset, "--json").stdout)
