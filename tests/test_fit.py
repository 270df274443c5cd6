"""First level: bases, quadrature, the constrained least-squares fit."""
import numpy as np
import pytest

from srbf import SrbfError, reconstruct
from srbf.model.bases import SHBasis, SRBFBasis, interpolate_directions
from srbf.model.fitting import fit, solve_constrained
from srbf.model.quadrature import grid_weights, voronoi_weights
from srbf.model.sphere import Frame, grid_directions, hammersley


def test_srbf_basis_is_the_papers_gaussian():
    b = SRBFBasis.hammersley(25, Frame([0, 0, 1]))
    assert b.k == 25 and 0.2 < b.spread < 0.6
    L = np.array([[0.0, 0.6, 0.8]])
    ang = np.arccos(np.clip(b.centres @ L[0], -1, 1))
    np.testing.assert_allclose(b.evaluate(L)[0], np.exp(-ang**2 / (2 * b.spread**2)), rtol=1e-6)
    assert b.evaluate(b.centres).diagonal().min() == pytest.approx(1.0)
    assert b.evaluate(L).dtype == np.float32


def test_sh_orthonormal_by_quadrature():
    b = SHBasis(6, Frame([0.3, 0.1, 0.9]))
    # Gauss-Legendre in cos(theta) x uniform phi integrates these polynomials exactly
    x, wx = np.polynomial.legendre.leggauss(16)
    ph = np.arange(32) * 2 * np.pi / 32
    T, Pp = np.meshgrid(np.arccos(x), ph, indexing="ij")
    w = (wx[:, None] * np.full(32, 2 * np.pi / 32)[None, :]).ravel()
    dirs = b.frame.to_world(T.ravel(), Pp.ravel())
    Y = b.evaluate(dirs).astype(np.float64)
    gram = (Y * w[:, None]).T @ Y
    np.testing.assert_allclose(gram, np.eye(49), atol=2e-6)


def test_sh_low_orders_analytic():
    b = SHBasis(1, Frame([0, 0, 1], [1, 0, 0]))
    d = np.array([[0.36, 0.48, 0.8]])
    c0, c1 = 0.5 * np.sqrt(1 / np.pi), np.sqrt(3 / (4 * np.pi))
    # (l, m) order: (0,0), (1,-1)=y, (1,0)=z, (1,1)=x
    np.testing.assert_allclose(b.evaluate(d)[0], [c0, c1 * 0.48, c1 * 0.8, c1 * 0.36], rtol=1e-6)


def test_grid_weights_sum_to_hemisphere_and_voronoi_agrees():
    w = grid_weights(30, 40)
    assert w.sum() == pytest.approx(2 * np.pi)
    d, _, _ = hammersley(400, "upper")
    v = voronoi_weights(d, [0, 0, 1])
    assert v.sum() == pytest.approx(2 * np.pi, rel=0.02)
    assert v.std() / v.mean() < 0.35  # Hammersley cells are nearly equal


@pytest.mark.parametrize("kind", ["srbf", "sh"])
def test_exact_recovery_unconstrained(kind):
    rng = np.random.default_rng(0)
    d, _, _ = grid_directions(12, 16)
    b = SRBFBasis.hammersley(25) if kind == "srbf" else SHBasis.with_k(25)
    w_true = rng.normal(size=(25, 6, 5, 3)).astype(np.float32)
    imgs = reconstruct(w_true, d, b)
    r = fit(imgs, d, basis=b, method="unconstrained", weights=grid_weights(12, 16))
    scale = np.abs(w_true).max()
    np.testing.assert_allclose(r.maps, w_true, atol=2e-3 * scale if kind == "srbf" else 1e-4 * scale)
    np.testing.assert_allclose(reconstruct(r, d), imgs, atol=1e-4 * np.abs(imgs).max())


def _rendered_like(M_t=10, M_p=12, H=6, W=7, seed=1):
    """Smooth, shadowed, glossy per-pixel functions (like a rendered scene)."""
    rng = np.random.default_rng(seed)
    d, _, _ = grid_directions(M_t, M_p)
    n = rng.normal(size=(H * W, 3))
    n[:, 2] = np.abs(n[:, 2]) + 0.5
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    cos = d @ n.T
    h = d[:, None, :] + np.array([0, 0, 1.0])
    h /= np.linalg.norm(h, axis=-1, keepdims=True)
    spec = np.maximum(np.sum(h * n[None], -1), 0) ** 40
    shadow = (d[:, 0:1] > rng.uniform(-0.5, 0.5, H * W)[None]).astype(float)
    f = (0.6 * np.maximum(cos, 0) + 1.5 * spec) * shadow
    imgs = np.stack([f * 0.9, f * 0.7, f * 0.5], -1).reshape(len(d), H, W, 3).astype(np.float32)
    return imgs, d, grid_weights(M_t, M_p)


@pytest.mark.parametrize("solver", ["newton", "bisection"])
def test_constrained_bound_and_minimal_lambda(solver):
    imgs, d, wq = _rendered_like()
    tol = 1e-3
    r = fit(imgs, d, k=25, method="constrained", weights=wq, tol=tol, solver=solver)
    w2 = np.sum(r.maps.astype(np.float64) ** 2, axis=0)
    assert np.all(w2 <= r.n_o * (1 + 1e-3) + 1e-12)
    con = r.lam > 0
    assert con.mean() > 0.3  # the bound matters on this data
    # a lambda 2% smaller breaks the bound, wherever lambda > 0
    from srbf.model.fitting import _Problem

    prob = _Problem(r.basis, d, wq)
    X = imgs.reshape(len(d), -1).astype(np.float64)
    z = prob.A.astype(np.float64).T @ X
    lam = r.lam.reshape(-1).astype(np.float64)
    no = r.n_o.reshape(-1).astype(np.float64)
    sel = lam > 0
    g_small = np.sum(z[:, sel] ** 2 / (prob.s[:, None] + 0.98 * lam[None, sel]) ** 2, axis=0)
    assert np.all(g_small > no[sel])
    # where lambda = 0 the unconstrained solution is kept, and it meets the bound
    u = fit(imgs, d, k=25, method="unconstrained", weights=wq)
    keep = ~con
    np.testing.assert_allclose(r.maps[:, keep], u.maps[:, keep], rtol=1e-4, atol=1e-6)
    assert np.all(np.sum(u.maps[:, keep].astype(np.float64) ** 2, 0) <= r.n_o[keep] * (1 + 1e-6))
    # and the constraint shrinks the weights a lot (paper Fig. 13)
    assert (r.maps**2).mean() < 0.2 * (u.maps**2).mean()


def test_newton_and_bisection_agree():
    rng = np.random.default_rng(3)
    s = np.sort(rng.uniform(1e-4, 50, 25))
    z = rng.normal(size=(25, 2000)) * 3
    n_o = rng.uniform(0.01, 5, 2000)
    a, it_a = solve_constrained(z, s, n_o, tol=1e-6, solver="newton")
    b, it_b = solve_constrained(z, s, n_o, tol=1e-6, solver="bisection")
    np.testing.assert_allclose(a, b, rtol=1e-5)
    assert it_a < it_b  # Newton needs fewer iterations than bisection


def test_n_o_is_energy_over_rho():
    imgs, d, wq = _rendered_like()
    r = fit(imgs, d, k=25, weights=wq)
    G = r.basis.evaluate(d).astype(np.float64)
    rho = np.mean(wq @ G**2)
    energy = np.einsum("m,mhwc->hwc", wq, imgs.astype(np.float64) ** 2)
    np.testing.assert_allclose(r.n_o, energy / rho, rtol=1e-4)
    assert r.info["rho"] == pytest.approx(rho)


def test_tiling_and_streaming_do_not_change_the_result(tmp_path):
    imgs, d, wq = _rendered_like()
    a = fit(imgs, d, k=16, weights=wq, tile=1 << 16, tol=1e-7)
    b = fit(imgs, d, k=16, weights=wq, tile=17, tol=1e-7)
    np.testing.assert_allclose(a.maps, b.maps, rtol=1e-5, atol=1e-7)
    from srbf import DatasetWriter, read_dataset

    man = {"width": imgs.shape[2], "height": imgs.shape[1], "pole": [0, 0, 1], "sampling": "grid",
           "grid": {"n_theta": 10, "n_phi": 12, "hemisphere": "upper"}, "lights": [{"direction": x.tolist()} for x in d]}
    w = DatasetWriter(tmp_path / "d", man)
    for i in range(len(d)):
        w.write_image(i, imgs[i])
    c = fit(read_dataset(tmp_path / "d"), k=16, batch=7, tile=5, tol=1e-7)
    np.testing.assert_allclose(c.maps, a.maps, rtol=1e-4, atol=1e-6)
    # the same batches of lights in memory: the streamed sums exactly, whatever the tiling
    e = fit(imgs, d, k=16, weights=wq, batch=7, tile=5, tol=1e-7)
    assert np.array_equal(e.maps, c.maps) and np.array_equal(e.lam, c.lam) and np.array_equal(e.n_o, c.n_o)


def test_ridge_is_between():
    imgs, d, wq = _rendered_like()
    u = fit(imgs, d, k=25, method="unconstrained", weights=wq)
    r = fit(imgs, d, k=25, method="ridge", weights=wq)
    assert (r.maps**2).mean() < (u.maps**2).mean()
    G = r.basis.evaluate(d).astype(np.float64)
    lam = r.info["ridge"]
    X = imgs.reshape(len(d), -1)
    w = np.linalg.solve(G.T @ G + lam * np.eye(25), G.T @ X)
    np.testing.assert_allclose(r.maps.reshape(25, -1), w, rtol=1e-3, atol=1e-5)


def test_pca_exact_at_full_rank_and_interpolates():
    imgs, d, wq = _rendered_like()
    r = fit(imgs, d, basis="pca", k=len(d))
    np.testing.assert_allclose(reconstruct(r, d), imgs, atol=1e-4)
    idx, w = interpolate_directions(d, d[:5])
    np.testing.assert_array_equal(w.max(axis=1), 1.0)
    # a novel direction gets a convex combination of its neighbours
    q = d[:2].mean(axis=0)
    q /= np.linalg.norm(q)
    img = reconstruct(r, q[None], None)[0]
    lo, hi = imgs.min(axis=0) - 1e-5, imgs.max(axis=0) + 1e-5
    assert np.all((img >= lo) & (img <= hi))


def test_bad_arguments():
    imgs, d, wq = _rendered_like()
    with pytest.raises(SrbfError, match="method"):
        fit(imgs, d, method="magic")
    with pytest.raises(SrbfError, match="square"):
        fit(imgs, d, basis="sh", k=20)
    with pytest.raises(SrbfError, match="shape"):
        fit(imgs[0], d)
    bad = imgs.copy()
    bad[0, 0, 0, 0] = np.inf
    with pytest.raises(SrbfError, match="NaN or Inf"):
        fit(bad, d, weights=wq)
    with pytest.raises(SrbfError, match="unit vector"):
        fit(imgs, d * 2, weights=wq)


def test_srbf_comparable_to_sh_on_unseen_rendered_scene(small_dataset):
    """SRBF k=25 constrained within 1 dB of SH k=25 (the paper: 'comparable')."""
    from srbf import read_dataset
    from srbf.metrics import psnr

    ds = read_dataset(small_dataset)
    imgs = ds.load_images()
    s = fit(ds, basis="srbf", k=25, method="constrained")
    h = fit(ds, basis="sh", k=25, method="unconstrained")
    ps, ph = psnr(imgs, reconstruct(s, ds.directions, None)), psnr(imgs, reconstruct(h, ds.directions, None))
    assert ps > ph - 1.0, (ps, ph)


@pytest.mark.parametrize("true_scale", [0.7, 1.25])
def test_auto_spread_finds_the_spread_of_the_data(true_scale):
    """Images made from SRBFs of a known spread: the hold-out search picks that spread,
    the paper's default does worse, and the choice travels with the basis."""
    from srbf.model.fitting import SPREAD_SCALES, make_basis

    dirs, _, _ = grid_directions(12, 16)
    base = make_basis("srbf", 16, dirs, Frame())
    true = SRBFBasis(base.centres, base.spread * true_scale)
    rng = np.random.default_rng(4)
    w = rng.uniform(0.0, 0.3, size=(16, 5, 6, 3)).astype(np.float32)
    imgs = reconstruct(w, dirs, true)
    r = fit(imgs, dirs, k=16, method="unconstrained", spread_scale="auto")
    assert true_scale in SPREAD_SCALES
    assert r.basis.spread == pytest.approx(base.spread * true_scale, rel=1e-9)
    assert r.basis.recipe["spread_scale"] == true_scale
    ss = r.info["spread_search"]["psnr_db"]
    assert max(ss, key=ss.get) == str(true_scale) and ss[str(true_scale)] > ss["1.0"] + 10
    err_auto = np.abs(reconstruct(r.maps, dirs, r.basis) - imgs).max()
    r1 = fit(imgs, dirs, k=16, method="unconstrained")
    assert err_auto < 1e-3 < np.abs(reconstruct(r1.maps, dirs, r1.basis) - imgs).max()


def test_spread_scale_arguments():
    dirs, _, _ = grid_directions(4, 6)
    imgs = np.ones((24, 2, 2, 3), np.float32)
    for bad in (0.0, 5.0, float("nan"), "wide"):
        with pytest.raises(SrbfError, match="spread scale"):
            fit(imgs, dirs, k=9, spread_scale=bad)
    for basis in ("sh", "pca", SRBFBasis.hammersley(9)):
        for sc in ("auto", 0.8):
            with pytest.raises(SrbfError, match="applies to basis='srbf' only"):
                fit(imgs, dirs, basis=basis, k=9, spread_scale=sc)


def test_compiled_newton_is_the_vectorized_newton():
    """The compiled λ search runs numpy's iteration column by column: the same λ to
    rounding (and the same infinite ones) on columns with zero, binding and tiny bounds."""
    rng = np.random.default_rng(4)
    k, T = 25, 5000
    s = np.sort(rng.random(k) * 10)[::-1]
    s[-3:] = 0  # a singular G^T G
    z = rng.standard_normal((k, T)) * rng.random(T) * 3
    n_o = rng.random(T) * 2
    n_o[:50] = 0
    n_o[50:100] = 1e6  # not binding
    a, ia = solve_constrained(z, s, n_o, tol=1e-4)
    b, ib = solve_constrained(z, s, n_o, tol=1e-4, vectorized=True)
    assert ia == ib
    assert np.array_equal(np.isinf(a), np.isinf(b)) and np.array_equal(a == 0, b == 0)
    fin = np.isfinite(b) & (b > 0)
    np.testing.assert_allclose(a[fin], b[fin], rtol=1e-12)
