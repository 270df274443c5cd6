"""Folders of relight/OpenLIME in and out (``srbf import-relight``, ``srbf export-relight``),
checked against an evaluation of OpenLIME's shader written here from its source
(src/ShaderRTI.js), on relight's own coin fits in ../shared/data/openlime."""
import json
import os
import shutil

import numpy as np
import pytest
from PIL import Image

import srbf
from srbf.cli import main
from srbf.io.colour import srgb_to_linear, to_srgb8
from srbf.io.exr import read_rgb
from srbf.web import build_bundle

from .conftest import run_module, shared_path
from .test_robustness import tree_digest

COIN = ("data", "openlime", "relight-test-coin")


def openlime_image(folder, L):
    """What OpenLIME's ShaderRTI shows for light ``L``, before 8 bits: each plane channel
    ``(texel/255 − bias)·scale``, PTM terms ``1, lx, ly, lx², lx·ly, ly²``, HSH with π
    as 3.1415 and θ clamped to π/2 − 0.15; lrgb: luminance × base colour."""
    info = json.load(open(os.path.join(folder, "info.json")))
    s, b = (np.array(info["materials"][0][key]) for key in ("scale", "bias"))
    planes = [(np.asarray(Image.open(os.path.join(folder, f"plane_{j}.jpg")).convert("RGB"), np.float64) / 255
               - b[3 * j : 3 * j + 3]) * s[3 * j : 3 * j + 3] for j in range(info["nplanes"] // 3)]
    x, y, z = L
    if info["type"] == "ptm":
        w = [1, x, y, x * x, x * y, y * y]
    else:
        PI = 3.1415
        phi = np.arctan2(y, x)
        phi = phi + 2 * PI if phi < 0 else phi
        th = min(np.arccos(z), PI / 2 - 0.15)
        cp, sp, ct = np.cos(phi), np.sin(phi), np.cos(th)
        c2 = ct * ct
        r = np.sqrt(ct - c2)
        w = [1 / np.sqrt(2 * PI), np.sqrt(6 / PI) * cp * r, np.sqrt(3 / (2 * PI)) * (-1 + 2 * ct), np.sqrt(6 / PI) * r * sp,
             np.sqrt(30 / PI) * np.cos(2 * phi) * (-ct + c2), np.sqrt(30 / PI) * cp * (-1 + 2 * ct) * r,
             np.sqrt(5 / (2 * PI)) * (1 - 6 * ct + 6 * c2), np.sqrt(30 / PI) * (-1 + 2 * ct) * r * sp,
             np.sqrt(30 / PI) * (-ct + c2) * np.sin(2 * phi)]
    if info["colorspace"] == "rgb":
        return sum(wj * p for wj, p in zip(w, planes))
    lum = sum(w[t] * planes[1 + t // 3][..., t % 3] for t in range(len(w)))
    return lum[..., None] * planes[0]


def u8(x):
    return np.round(np.clip(x, 0, 1) * 255).astype(np.uint8)


def psnr8(a, b):
    mse = np.mean((np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2)
    return np.inf if mse == 0 else 10 * np.log10(255.0**2 / mse)


def lights_of(folder):
    L = np.array(json.load(open(os.path.join(folder, "info.json")))["lights"], np.float64).reshape(-1, 3)
    return L / np.linalg.norm(L, axis=1, keepdims=True)


@pytest.mark.parametrize("model", ["ptm", "lptm", "hsh"])
def test_an_imported_folder_relights_as_openlime_shows_it(model, tmp_path):
    src = shared_path(*COIN, model)
    f = tmp_path / "coin.srbf"
    r = run_module("srbf", "import-relight", src, "-o", f)
    assert r.returncode == 0, r.stderr
    assert srbf.decode(f).values == "display"
    L = lights_of(src)
    order = np.argsort(L[:, 2])
    for i in (order[0], order[len(L) // 2], order[-1]):  # the lowest (6° here: below OpenLIME's HSH clamp) to the highest
        d = ",".join(f"{x:.12f}" for x in L[i])
        r = run_module("srbf", "relight", f, "--direction", d, "-o", tmp_path / "x.png")
        assert r.returncode == 0, r.stderr
        got = np.asarray(Image.open(tmp_path / "x.png"))
        want = u8(openlime_image(src, L[i]))
        assert psnr8(want, got) >= 40, (model, i, psnr8(want, got))
    # EXR output is linear: the sRGB decoding of the display values
    r = run_module("srbf", "relight", f, "--direction", d, "-o", tmp_path / "x.exr")
    assert r.returncode == 0, r.stderr
    lin = read_rgb(str(tmp_path / "x.exr"))
    assert psnr8(u8(openlime_image(src, L[i])), to_srgb8(lin)) >= 40


def _relit8(path, L):
    dec = srbf.decode(path)
    rl = srbf.Relighter.from_decoded(dec)
    return np.stack([to_srgb8(rl.directional(l), 0.0, dec.values) for l in L])


def test_export_then_import_gives_the_same_relit_images(tmp_path):
    src = shared_path(*COIN, "hsh")
    a, b, c = tmp_path / "a.srbf", tmp_path / "b.srbf", tmp_path / "c.srbf"
    assert main(["import-relight", src, "-o", str(a)]) == 0
    assert main(["export-relight", str(a), "-o", str(tmp_path / "plain")]) == 0
    assert main(["export-relight", str(a), "-o", str(tmp_path / "dz"), "--tiles", "deepzoom"]) == 0
    info = json.load(open(tmp_path / "plain" / "info.json"))
    assert info["type"] == "hsh" and info["nplanes"] == 27 and len(info["materials"][0]["scale"]) == 27
    assert sorted(os.listdir(tmp_path / "dz" / "plane_0_files")) == ["0", "1"]  # 512 px: one 256-px root tile, then full size
    assert main(["import-relight", str(tmp_path / "plain"), "-o", str(b)]) == 0
    assert main(["import-relight", str(tmp_path / "dz"), "-o", str(c)]) == 0
    L = lights_of(src)[::4]
    ra, rb, rc = _relit8(a, L), _relit8(b, L), _relit8(c, L)
    # the round trip costs the 8-bit planes' quantization and JPEG once more: 46.6 dB measured
    worst = min(psnr8(x, y) for x, y in zip(ra, rb))
    assert worst >= 44, worst
    assert min(psnr8(x, y) for x, y in zip(rb, rc)) >= 50  # Deep Zoom tiles hold the same planes
    # OpenLIME's own evaluation of the exported folder shows what srbf shows
    assert psnr8(u8(openlime_image(str(tmp_path / "plain"), L[3])), rb[3]) >= 40


@pytest.mark.parametrize("basis", ["ptm", "hsh"])
def test_srbf_fits_export_and_come_back_linear(basis, analytic_dataset, tmp_path):
    f, g = tmp_path / "fit.srbf", tmp_path / "back.srbf"
    assert main(["encode", analytic_dataset, "-o", str(f), "--basis", basis, "--raw"] + (["--k", "9"] if basis == "hsh" else [])) == 0
    assert main(["export-relight", str(f), "-o", str(tmp_path / "out")]) == 0
    assert json.load(open(tmp_path / "out" / "info.json"))["srbf_values"] == "linear"
    assert main(["import-relight", str(tmp_path / "out"), "-o", str(g)]) == 0
    df, dg = srbf.decode(f), srbf.decode(g)
    assert dg.values == "linear" and dg.basis.kind == basis
    np.testing.assert_allclose(dg.directions, df.directions, atol=1e-6)
    L = df.directions[::97]
    ia, ib = srbf.reconstruct(df, L), srbf.reconstruct(dg, L)
    peak = float(ia.max())
    assert 10 * np.log10(peak**2 / np.mean((ia - ib) ** 2)) >= 40


def test_display_values_are_linearized_for_decode_and_eval(tmp_path):
    src = shared_path(*COIN, "ptm")
    f = tmp_path / "coin.srbf"
    assert main(["import-relight", src, "-o", str(f)]) == 0
    dec = srbf.decode(f)
    L = lights_of(src)[:2]
    raw = np.einsum("mk,khwc->mhwc", dec.basis.evaluate(L), dec.maps)
    np.testing.assert_allclose(srbf.reconstruct(dec, L), srgb_to_linear(raw), rtol=1e-5, atol=1e-6)
    bundle = json.loads(build_bundle(dec)["bundle.json"])
    assert bundle["values"] == "display"


def _coin_copy(tmp_path):
    src = shared_path(*COIN, "ptm")
    d = tmp_path / "in"
    shutil.copytree(src, d)
    return d


def _info_edit(d, fn):
    p = d / "info.json"
    info = json.load(open(p))
    fn(info)
    p.write_text(json.dumps(info))


BAD = {
    "malformed info.json": (lambda d: (d / "info.json").write_text('{"type": "ptm", "width": 512,'), "not valid JSON"),
    "a missing plane": (lambda d: os.remove(d / "plane_3.jpg"), "plane_3.jpg: does not exist"),
    "a plane of the wrong size": (lambda d: Image.new("RGB", (64, 64)).save(d / "plane_2.jpg"), "expected 512x512"),
    "an unknown type": (lambda d: _info_edit(d, lambda i: i.update(type="wavelet")), "unknown type 'wavelet'"),
    "rbf": (lambda d: _info_edit(d, lambda i: i.update(type="rbf")), "type 'rbf' is not supported"),
    "scale of the wrong length": (lambda d: _info_edit(d, lambda i: i["materials"][0].update(scale=[1.0])), "'scale' must be a list of 18"),
    "a corrupt plane": (lambda d: (d / "plane_1.jpg").write_bytes(b"\xff\xd8 not a jpeg"), "plane_1.jpg: cannot read image"),
    "not a folder": (lambda d: shutil.rmtree(d), "not a directory"),
    "srbf's own keys out of range": (lambda d: _info_edit(d, lambda i: i.update(srbf_values="gamma")), "'srbf_values' must be"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_relight_folders_are_one_line_and_write_nothing(case, tmp_path, capfd):
    d = _coin_copy(tmp_path)
    spoil, message = BAD[case]
    spoil(d)
    before = tree_digest(d) if d.exists() else None
    capfd.readouterr()
    assert main(["import-relight", str(d), "-o", str(tmp_path / "x.srbf")]) == 2
    err = capfd.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err, err
    assert sorted(os.listdir(tmp_path)) == (["in"] if before is not None else [])
    assert (tree_digest(d) if d.exists() else None) == before


def test_export_refuses_what_openlime_cannot_show_and_spares_a_users_folder(small_dataset, tmp_path, capfd):
    f = tmp_path / "sh.srbf"
    assert main(["encode", small_dataset, "-o", str(f), "--basis", "sh", "--k", "9", "--raw"]) == 0
    capfd.readouterr()
    assert main(["export-relight", str(f), "-o", str(tmp_path / "out")]) == 2
    assert "ptm or order-2 hsh" in capfd.readouterr().err and not (tmp_path / "out").exists()
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("mine")
    g = tmp_path / "ptm.srbf"
    assert main(["encode", small_dataset, "-o", str(g), "--basis", "ptm", "--raw"]) == 0
    assert main(["export-relight", str(g), "-o", str(mine)]) == 2
    assert os.listdir(mine) == ["notes.txt"]


def test_header_values_and_min_cos_are_checked(tmp_path):
    from srbf import SrbfError
    from srbf.model.bases import HSHBasis

    with pytest.raises(SrbfError, match="min_cos"):
        HSHBasis(2, min_cos=1.5)
    maps = np.zeros((9, 4, 4, 3), np.float32)
    d = np.array([[0, 0, 1.0], [0.6, 0, 0.8], [0, 0.6, 0.8]])
    with pytest.raises(SrbfError, match="values"):
        srbf.encode_maps(maps, HSHBasis(2), d, tmp_path / "x.srbf", raw=True, values="gamma")
    b = HSHBasis(2, min_cos=0.25)
    srbf.encode_maps(maps, b, d, tmp_path / "y.srbf", raw=True, values="display")
    dec = srbf.decode(tmp_path / "y.srbf")
    assert dec.values == "display" and dec.basis.min_cos == 0.25
    low = np.array([[0.99, 0, np.sqrt(1 - 0.99**2)]])
    np.testing.assert_allclose(dec.basis.evaluate(low), b.evaluate([[np.sqrt(1 - 0.25**2), 0, 0.25]]), atol=1e-7)


def test_point_lights_on_a_capture_without_geometry_use_a_plane(tmp_path):
    """``--positions plane``: the object flat in z = 0, one unit across, x right, y up."""
    from srbf.relight import relight_reference

    src = shared_path(*COIN, "ptm")
    f = tmp_path / "coin.srbf"
    assert main(["import-relight", src, "-o", str(f)]) == 0
    assert main(["relight", str(f), "--point", "0.3,0.4,1", "--intensity", "2", "--positions", "plane", "-o", str(tmp_path / "p.exr")]) == 0
    dec = srbf.decode(f)
    H, W = dec.maps.shape[1:3]
    ys, xs = np.mgrid[0:H, 0:W]
    P = np.stack([(xs + 0.5 - W / 2) / max(W, H), (H / 2 - ys - 0.5) / max(W, H), np.zeros((H, W))], -1).astype(np.float32)
    want = srgb_to_linear(relight_reference(dec.maps, dec.basis, P, position=[0.3, 0.4, 1.0], intensity=2.0))
    got = read_rgb(str(tmp_path / "p.exr"))
    np.testing.assert_allclose(got, want, rtol=1e-3, atol=1e-4)
    # the top-right corner is nearer the light than the bottom-left: brighter
    assert got[: H // 4, -W // 4 :].mean() > got[-H // 4 :, : W // 4].mean()
