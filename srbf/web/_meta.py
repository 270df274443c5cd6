"""What whole and tiled viewer bundles share: the basis as the page reads it, the
geometry summary, the 8-bit planes."""
from __future__ import annotations

import numpy as np

from .._errors import SrbfError
from ..relight.poly import fit_lobe_polynomial

#: the fragment shader's decoder: at most this many layers, units per layer and weights
MLP_MAX_LAYERS, MLP_MAX_WIDTH, MLP_MAX_WEIGHTS = 8, 64, 4096
KINDS = ("srbf", "sh", "hsh", "ptm", "neural")


def viewer_lobe(spread: float):
    """The shader's lobe polynomial: within 4e-6 where a low degree reaches it, else the
    tightest of 1e-4 and 1e-3 (wide lobes reach c = −1, where acos is singular)."""
    for tol in (4e-6, 1e-4, 1e-3):
        try:
            return fit_lobe_polynomial(spread, tol, max_degree=23)  # the shader holds 24 coefficients
        except SrbfError:
            continue
    raise SrbfError(f"the viewer's lobe polynomial cannot follow an SRBF spread of {spread:.3g} rad (within 1e-3); relight this file with srbf relight")


def u8_planes(maps: np.ndarray):
    """8-bit planes: per (map, channel) offset and scale with value = offset + scale · q/255."""
    lo = maps.min(axis=(1, 2))  # (k, 3)
    hi = maps.max(axis=(1, 2))
    scale = np.where(hi > lo, hi - lo, 1.0)
    q = np.round((maps - lo[:, None, None, :]) / scale[:, None, None, :] * 255.0)
    return np.clip(q, 0, 255).astype(np.uint8), lo, scale


def basis_meta(basis, header: dict, W: int, H: int, directions, irradiance, values: str, title: str) -> tuple:
    """``(bundle.json's dict without maps and geometry, {name: bytes} of the decoder's weights})``."""
    kind, k = basis.kind, basis.k
    if kind not in KINDS:
        raise SrbfError(f"the viewer relights SRBF, SH, HSH, PTM and neural files, not {kind!r}")
    if k > 256:
        raise SrbfError(f"the viewer takes at most 256 maps (a WebGL2 texture array), the file has {k}")
    fr = basis.frame
    b = {"kind": kind, "k": k, "frame": {"pole": fr.pole.tolist(), "azimuth_axis": fr.azimuth_axis.tolist(), "b": fr.b.tolist()}}
    files = {}
    if kind == "srbf":
        p = viewer_lobe(basis.spread)
        b.update(centres=basis.centres.tolist(), spread=basis.spread,
                 poly={"coef": p.coef.tolist(), "power": p.power, "c_min": p.c_min, "scale": p.scale})
    elif kind == "neural":
        shapes = basis.shapes
        n = sum(a * c + c for a, c in shapes)
        if len(shapes) > MLP_MAX_LAYERS or max(max(s) for s in shapes) > MLP_MAX_WIDTH or n > MLP_MAX_WEIGHTS:
            raise SrbfError(f"the viewer's decoder takes at most {MLP_MAX_LAYERS} layers of {MLP_MAX_WIDTH} units and "
                            f"{MLP_MAX_WEIGHTS} weights (a 16 KiB uniform block), this file's has {shapes} ({n} weights)")
        b.update(code=basis.code, scale=float(basis.scale), shapes=shapes, mlp="mlp.f32")
        # every layer's W (row-major, n_in × n_out) then b, as in the header, in float32
        files["mlp.f32"] = np.concatenate([np.concatenate([np.asarray(Wl, "<f4").ravel(), np.asarray(bl, "<f4").ravel()])
                                           for Wl, bl in basis.layers]).tobytes()
    elif kind in ("sh", "hsh"):
        b["lmax"] = basis.lmax
        if getattr(basis, "min_cos", 0.0):
            b["min_cos"] = basis.min_cos
    meta = {"format": "srbf-web", "version": 1, "title": title, "width": W, "height": H, "basis": b,
            "irradiance": [float(x) for x in irradiance], "lights": np.round(directions, 5).tolist(),
            "frame": header.get("frame", b["frame"]), "values": values}
    return meta, files


def geometry_meta(P, cov) -> dict:
    """bundle.json's ``geometry`` summary of positions ``P (..., 3)`` with coverage ``cov``: the
    centre and radius of the covered points (the UI's defaults)."""
    ok = cov > 0
    c = P[ok].mean(axis=0) if ok.any() else np.zeros(3)
    r = float(np.linalg.norm(P[ok] - c, axis=1).max()) if ok.any() else 1.0
    return {"centre": [float(x) for x in c], "radius": max(r, 1e-3)}
