"""Relighting kernels in drjit, on the CPU (LLVM) or GPU (CUDA) (paper §7).

A relit image is computed straight from the relighting maps, per pixel, without
reconstructing any reference image, under the light models of :mod:`.reference`.
The :class:`Relighter` holds the maps resident on the device between frames; light
parameters enter the kernels as opaque values, so moving a light never recompiles.
SRBF kernels evaluate ``exp(−acos(c)²/2Δ²)`` of ``c = L·C_i`` by default as
``p(c)^(2^m)`` (:mod:`.poly`), or with the paper's 1-D table (2048 entries, linear
interpolation), optionally skipping the lobes further than ``cull`` spreads from a
pixel's light vector (masked loads), or exactly.  SH kernels use drjit's ``sh_eval``.
Pixels without geometry (coverage 0) come out black.
"""
from __future__ import annotations

import gc
import logging
import math
import time

import numpy as np

from .._checks import unit_vector, vec3
from .._env import load_drjit
from .._errors import SrbfError
from ..codec import Decoded
from .environment import EnvironmentIntegrals, NeuralEnvironment, area_samples, sampled_cone
from .neural import decoder_kernel, first_layer_codes
from .poly import fit_lobe_polynomial
from .reference import check_falloff, check_intensity, relight_reference, spot_axis

log = logging.getLogger("srbf")

__all__ = ["Relighter", "MODES", "relight_directional", "relight_point", "relight_spot"]

MODES = ("poly", "table", "table+cull", "exact")


class Relighter:
    """Relighting maps resident in drjit memory, with kernels for each light type.

    Parameters
    ----------
    maps : ndarray, shape (k, H, W, 3), float32
    basis : SRBFBasis or SHBasis (or any basis for directional lights)
    positions : ndarray (H, W, 3), optional
        World positions (needed for point and spot lights).
    coverage : ndarray (H, W), optional
        Pixels with coverage 0 come out black.
    backend : {'auto', 'llvm', 'cuda'}
    dtype : {'float32', 'float16'}
        Storage of the maps on the device (arithmetic is float32).
    irradiance : float or (3,)
        E of the reference images (docs/design.md §2; default π).
    mode : {'poly', 'table', 'table+cull', 'exact'}
        SRBF evaluation: polynomial (default, fastest on a CPU), the paper's 1-D table,
        the table with lobe culling, or exact ``exp``/``acos``.
    cull : float
        Lobes further than ``cull`` spreads from L are skipped (G < exp(-cull²/2)).
    freeze : bool
        Record each light type's kernel once with ``drjit.freeze`` and replay it for later
        frames (no Python tracing per frame); False traces every frame.
    group : int
        SRBF lobes whose values are computed before their maps are read (1: interleaved).
    """

    def __init__(self, maps, basis=None, positions=None, coverage=None, backend="auto", dtype="float32", irradiance=None,
                 mode="poly", table_size: int = 2048, cull: float = 3.7, poly_tol: float = 4e-6, freeze: bool = True,
                 group: int = 16):
        if isinstance(maps, Decoded):
            raise TypeError("Relighter takes maps and a basis; for a decoded file use Relighter.from_decoded(dec, ...)")
        maps = np.asarray(maps, np.float32)
        if maps.ndim != 4 or maps.shape[-1] != 3:
            raise SrbfError(f"maps must have shape (k, H, W, 3), got {maps.shape}")
        if basis is None or basis.k != maps.shape[0]:
            raise SrbfError("a basis with k matching the maps is required")
        if dtype not in ("float32", "float16"):
            raise SrbfError(f"dtype must be float32 or float16, not {dtype!r}")
        if mode not in MODES:
            raise SrbfError(f"mode must be one of {', '.join(MODES)}, not {mode!r}")
        if int(group) < 1:
            raise SrbfError(f"group must be at least 1, not {group}")
        self.dr, self.backend = load_drjit(backend)
        dr = self.dr
        mod = dr.cuda if self.backend == "cuda" else dr.llvm
        self.m = mod
        self.k, self.H, self.W, _ = maps.shape
        self.P = self.H * self.W
        self.basis = basis
        self.kind = getattr(basis, "kind", "?")
        self.dtype = dtype
        self.mode = mode
        self.group = int(group)
        self.cull = float(cull)
        E = np.broadcast_to(np.asarray(math.pi if irradiance is None else irradiance, np.float64), (3,))
        self.E = E.astype(np.float64)
        # maps: one device array per (map, channel), so kernels read them with contiguous loads
        T = mod.Float16 if dtype == "float16" else mod.Float
        planes = maps.transpose(0, 3, 1, 2).reshape(self.k, 3, -1)
        neural = self.kind == "neural"  # not a weighted sum: its kernel keeps the first layer's code sums resident instead
        self._maps = [] if neural else [[T(np.ascontiguousarray(planes[i, c], dtype=np.float16 if dtype == "float16" else np.float32))
                                         for c in range(3)] for i in range(self.k)]
        cov = np.ones((self.H, self.W), np.float32) if coverage is None else np.asarray(coverage, np.float32)
        if cov.shape != (self.H, self.W):
            raise SrbfError(f"coverage must have shape {(self.H, self.W)}, got {cov.shape}")
        # everything a kernel reads lives in this dict, the frozen kernels' one array argument
        self._state = {"maps": self._maps, "mask": mod.Bool(cov.reshape(-1) > 0), "idx": dr.arange(mod.UInt32, self.P)}
        self._has_pos = positions is not None
        # PCA's eigen-functions interpolate over the samples per pixel: its point and spot
        # lights are relit by the numpy reference (the drjit kernels evaluate closed forms)
        self._pca = (maps, None if positions is None else np.asarray(positions, np.float32), cov) if self.kind == "pca" else None
        if positions is not None:
            P = np.asarray(positions, np.float32)
            if P.shape != (self.H, self.W, 3):
                raise SrbfError(f"positions must have shape {(self.H, self.W, 3)}, got {P.shape}")
            if not np.all(np.isfinite(P)):
                raise SrbfError("positions contain NaN or Inf")
            self._state["pos"] = mod.Array3f(P[..., 0].reshape(-1), P[..., 1].reshape(-1), P[..., 2].reshape(-1))
        if self.kind == "srbf":
            self._centres = np.asarray(basis.centres, np.float64)
            self._spread = float(basis.spread)
            c = np.linspace(-1.0, 1.0, int(table_size))
            tab = np.exp(-np.arccos(c) ** 2 / (2 * self._spread**2)).astype(np.float32)
            self._state["table"] = mod.Float(tab)
            self._tsize = int(table_size)
            self._cos_cut = float(np.cos(min(np.pi, self.cull * self._spread)))
            try:
                self.poly = fit_lobe_polynomial(self._spread, poly_tol)
            except SrbfError:
                # a lobe wider than ~π/5 reaches c = −1, where acos has a square-root
                # singularity no low-degree polynomial follows: evaluate it exactly
                self.poly = None
                if self.mode == "poly":
                    log.info("SRBF spread %.3g rad: no lobe polynomial within %g, relighting with mode='exact'", self._spread, poly_tol)
                    self.mode = "exact"
            if self.poly is not None:
                self._cheb = self.poly.coef
                # t = L · (scale C) + offset: the change of variable folded into the dot product
                self._cs = self._centres * self.poly.scale
                self._poff = self.poly.offset
        elif neural:
            hc = first_layer_codes(maps, basis)
            self._state["hc"] = [mod.Float(np.ascontiguousarray(hc[:, j])) for j in range(hc.shape[1])]
            fr = basis.frame
            self._frame = np.stack([fr.azimuth_axis, fr.b, fr.pole])
        elif self.kind in ("sh", "hsh", "ptm"):
            self._lmax = int(getattr(basis, "lmax", 0))
            self._min_cos = float(getattr(basis, "min_cos", 0.0))
            fr = basis.frame
            self._frame = np.stack([fr.azimuth_axis, fr.b, fr.pole])  # rows: local x, y, z in world coordinates
        dr.eval(self._state)
        self.frozen = bool(freeze) and hasattr(dr, "freeze")
        wrap = dr.freeze if self.frozen else (lambda f: f)
        # one recording per light type (and falloff); replays skip Python tracing altogether
        self._k_dir = wrap(lambda st, g: self._masked(st, self._accumulate_const(st, g)))
        self._k_dir_neural = wrap(lambda st, L: self._masked(st, self._accumulate(st, L)))  # the light per frame, opaque
        self._k_env_neural = wrap(lambda st, L, w: self._masked(st, self._accumulate(st, L), w))
        self._k_point = wrap(lambda st, S, I, falloff: self._point_body(st, S, I, falloff, None))
        self._k_spot = wrap(lambda st, S, I, falloff, spot: self._point_body(st, S, I, falloff, spot))
        self._k_env = wrap(lambda st, g: self._masked(st, self._accumulate_rgb(st, g)))
        self._k_area = wrap(lambda st, S, I, n: self._point_body(st, S, I, "inverse_square", None, n))
        self.cone = math.pi / 2  # the sampled cone about the pole (from_decoded sets the file's)
        self.last_seconds = 0.0

    @classmethod
    def from_decoded(cls, dec: Decoded, positions=None, coverage=None, **options) -> Relighter:
        """A Relighter for all maps of a decoded file, with its basis and irradiance.

        ``options`` are the constructor's (backend, dtype, mode, ...); unknown ones raise
        ``TypeError``."""
        if not isinstance(dec, Decoded):
            raise TypeError(f"from_decoded takes an srbf.Decoded, not {type(dec).__name__}")
        if not dec.complete:
            raise SrbfError("relighting needs all k maps: decode the file without indices")
        options.setdefault("irradiance", dec.irradiance)
        rl = cls(dec.maps, dec.basis, positions=positions, coverage=coverage, **options)
        rl.cone = sampled_cone(dec.header["lights"], dec.directions, dec.basis.frame)
        return rl

    # -- helpers ---------------------------------------------------------------------
    def _opaque3(self, v):
        dr, m = self.dr, self.m
        return m.Array3f(*(dr.opaque(m.Float, float(x)) for x in v))

    def _load(self, st, i, c, active=None):
        """Map i, channel c per pixel; with ``active`` a masked gather that skips inactive lanes' memory."""
        dr, m = self.dr, self.m
        arr = st["maps"][i][c]
        if active is not None:
            T = m.Float16 if self.dtype == "float16" else m.Float
            v = dr.gather(T, arr, st["idx"], active)
        else:
            v = arr
        return m.Float(v) if self.dtype == "float16" else v

    def _srbf_value(self, st, Lw, i):
        """G_i(L) = exp(−acos(L·C_i)²/2Δ²): polynomial, the 1-D table (linear interpolation), or exactly."""
        dr, m = self.dr, self.m
        C = self._centres[i]
        if self.mode == "poly":
            cs = self._cs[i]
            t = dr.fma(Lw.x, float(cs[0]), dr.fma(Lw.y, float(cs[1]), dr.fma(Lw.z, float(cs[2]), self._poff)))
            t = dr.maximum(t, -1.0)  # below cos 5Δ: p(−1)^(2^m) ≈ G(cos 5Δ) < 4e-6
            acc = m.Float(float(self._cheb[-1]))
            for a in self._cheb[-2::-1]:
                acc = dr.fma(acc, t, float(a))
            for _ in range(self.poly.power):
                acc = acc * acc
            return acc, None
        cosang = dr.fma(Lw.x, float(C[0]), dr.fma(Lw.y, float(C[1]), Lw.z * float(C[2])))
        if self.mode == "exact":
            a = dr.acos(dr.clip(cosang, -1.0, 1.0))
            return dr.exp(-a * a * (1.0 / (2 * self._spread**2))), None
        t = (dr.clip(cosang, -1.0, 1.0) + 1.0) * (0.5 * (self._tsize - 1))
        i0 = m.UInt32(dr.minimum(t, self._tsize - 2))
        f = t - m.Float(i0)
        g0 = dr.gather(m.Float, st["table"], i0)
        g1 = dr.gather(m.Float, st["table"], i0 + 1)
        g = dr.fma(f, g1 - g0, g0)
        if self.mode == "table+cull":
            act = (cosang > self._cos_cut) & st["mask"]
            return dr.select(act, g, 0.0), act
        return g, None

    def _frame_values(self, Lw):
        """The k basis values (SH, HSH, PTM) at per-pixel unit vectors ``Lw``, in the basis frame."""
        dr, m = self.dr, self.m
        F = self._frame
        x, y, z = (dr.fma(Lw.x, float(F[r, 0]), dr.fma(Lw.y, float(F[r, 1]), Lw.z * float(F[r, 2]))) for r in range(3))
        if self.kind == "ptm":
            return [x * x, y * y, x * y, x, y, m.Float(1.0)]
        scale = 1.0
        if self.kind == "hsh":
            # H_l^m(θ, φ) = √2 Y_l^m(θ', φ), cos θ' = 2 cos θ − 1: the same azimuth, a new polar angle
            zc = dr.clip(z, self._min_cos, 1.0)  # lights below min_cos (0: the horizon) taken at it
            z2 = dr.fma(zc, 2.0, -1.0)
            s_old = dr.sqrt(dr.maximum(dr.fma(x, x, y * y), 1e-30))
            f = dr.sqrt(dr.maximum(1.0 - z2 * z2, 0.0)) / s_old
            x, y, z = x * f, y * f, z2
            scale = math.sqrt(2.0)
        Y = dr.sh_eval(m.Array3f(x, y, z), self._lmax)
        out = []
        for l in range(self._lmax + 1):
            for mm in range(-l, l + 1):
                i = l * l + l + mm
                # drjit includes the Condon-Shortley phase; our bases do not
                out.append(Y[i] * (scale if mm % 2 == 0 else -scale))
        return out

    def _accumulate(self, st, Lw):
        """Σ_i G_i(L) W_i for per-pixel unit vectors ``Lw`` (Array3f); returns (r, g, b).

        SRBF: the lobe values of ``group`` lobes are computed before their maps are read, so
        the loads of a group issue back to back (interleaving each lobe's arithmetic with
        its three loads runs measurably slower on a CPU; ``srbf bench relight --steps``)."""
        dr, m = self.dr, self.m
        acc = [m.Float(0.0), m.Float(0.0), m.Float(0.0)]
        if self.kind == "srbf":
            for g0 in range(0, self.k, self.group):
                vals = [(i, *self._srbf_value(st, Lw, i)) for i in range(g0, min(self.k, g0 + self.group))]
                for i, g, act in vals:
                    for c in range(3):
                        acc[c] = dr.fma(g, self._load(st, i, c, act), acc[c])
        elif self.kind == "neural":
            F = self._frame
            local = [dr.fma(Lw.x, float(F[r, 0]), dr.fma(Lw.y, float(F[r, 1]), Lw.z * float(F[r, 2]))) for r in range(3)]
            return decoder_kernel(dr, st["hc"], local, self.basis.layers, self.basis.scale)
        elif self.kind in ("sh", "hsh", "ptm"):
            for i, y in enumerate(self._frame_values(Lw)):
                for c in range(3):
                    acc[c] = dr.fma(y, self._load(st, i, c), acc[c])
        else:
            raise SrbfError(f"point and spot lights need an SRBF, SH, HSH or PTM basis, not {self.kind!r}")
        return acc

    def _accumulate_const(self, st, g):
        """Σ_i g_i W_i for per-frame basis values ``g`` (opaque scalars): the directional light.
        Contiguous loads of every map: masking the reads of zero weights would need gathers,
        which cost more than the reads they skip on a CPU (``srbf bench relight --steps``)."""
        dr, m = self.dr, self.m
        acc = [m.Float(0.0), m.Float(0.0), m.Float(0.0)]
        for i in range(self.k):
            for c in range(3):
                acc[c] = dr.fma(g[i], self._load(st, i, c), acc[c])
        return acc

    def _accumulate_rgb(self, st, g):
        """Σ_i g_c,i W_i,c with per-channel weights ``g[c][i]`` (opaque scalars): environment light."""
        dr, m = self.dr, self.m
        acc = [m.Float(0.0), m.Float(0.0), m.Float(0.0)]
        for i in range(self.k):
            for c in range(3):
                acc[c] = dr.fma(g[c][i], self._load(st, i, c), acc[c])
        return acc

    def _masked(self, st, rgb, att=None):
        dr = self.dr
        return [dr.select(st["mask"], rgb[c] if att is None else rgb[c] * att[c], 0.0) for c in range(3)]

    def _point_body(self, st, S, I, falloff, spot, normal=None):
        dr = self.dr
        v = S - st["pos"]
        d2 = dr.squared_norm(v)
        inv_d = dr.rsqrt(dr.maximum(d2, 1e-24))
        Lw = v * inv_d
        fall = inv_d * inv_d if falloff == "inverse_square" else inv_d
        if spot is not None:
            ax, cut, beam, inv_width = spot
            cos_t = -dr.dot(Lw, ax)
            ang = dr.acos(dr.clip(cos_t, -1.0, 1.0))
            prof = dr.select(ang <= beam, 1.0, (cut - ang) * inv_width)
            fall = fall * dr.select(ang < cut, prof, 0.0)
        if normal is not None:  # a point of an area light: the cosine at the emitter (one-sided)
            fall = fall * dr.maximum(-dr.dot(Lw, normal), 0.0)
        return self._masked(st, self._accumulate(st, Lw), [fall * I[c] for c in range(3)])

    def _call(self, kernel, *args):
        """Run a (frozen) kernel with Python's cycle collector held off: a collection during
        drjit's recording would free other arrays there, which drjit cannot record (it aborts
        with "enqueue_host_func(): this function cannot be recorded")."""
        was = gc.isenabled()
        gc.disable()
        try:
            out = kernel(self._state, *args)
            self.dr.eval(*out)
        finally:
            if was:
                gc.enable()
        return out

    def _run(self, kernel, *args, to_numpy=True):
        dr = self.dr
        t = time.perf_counter()
        out = self._call(kernel, *args)
        dr.sync_thread()
        self.last_seconds = time.perf_counter() - t
        if not to_numpy:
            return out
        return np.stack([np.asarray(x, np.float32) for x in out], axis=-1).reshape(self.H, self.W, 3)

    # -- lights ------------------------------------------------------------------------
    def directional(self, direction, to_numpy=True):
        """Relit image ``(H, W, 3)`` float32 under a directional light of irradiance E from ``direction``."""
        dr, m = self.dr, self.m
        L = unit_vector(direction, "direction")
        if self.kind == "neural":
            return self._run(self._k_dir_neural, self._opaque3(L), to_numpy=to_numpy)
        B = self.basis.evaluate(L[None])[0]
        return self._run(self._k_dir, [dr.opaque(m.Float, float(b)) for b in B], to_numpy=to_numpy)

    def _point_args(self, position, intensity, falloff):
        if not self._has_pos:
            raise SrbfError("point and spot lights need per-pixel positions (a dataset with aov.exr)", param="positions")
        check_falloff(falloff)
        dr, m = self.dr, self.m
        S = self._opaque3(vec3(position, "light position"))
        I = check_intensity(intensity) / self.E
        return S, [dr.opaque(m.Float, float(I[c])) for c in range(3)]

    def point(self, position, intensity=1.0, falloff="inverse_square", to_numpy=True):
        """Relit image under a point light at ``position`` of radiant intensity ``intensity`` (W/sr)."""
        S, I = self._point_args(position, intensity, falloff)
        if self._pca is not None:
            return self._reference(position=position, intensity=intensity, falloff=falloff)
        return self._run(self._k_point, S, I, falloff, to_numpy=to_numpy)

    def _reference(self, **light):
        t = time.perf_counter()
        maps, P, cov = self._pca
        out = relight_reference(maps, self.basis, P, cov, irradiance=self.E, **light)
        self.last_seconds = time.perf_counter() - t
        return out

    def spot(self, position, target, cutoff_angle=20.0, beam_width=None, intensity=1.0, falloff="inverse_square", to_numpy=True):
        """Relit image under Mitsuba's ``spot`` light (angles in degrees)."""
        beam_width = 0.75 * cutoff_angle if beam_width is None else beam_width
        if not (0 < beam_width <= cutoff_angle <= 90):
            raise SrbfError(f"spot needs 0 < beam_width <= cutoff_angle <= 90 degrees, got {cutoff_angle}, {beam_width}")
        dr, m = self.dr, self.m
        S, I = self._point_args(position, intensity, falloff)
        if self._pca is not None:
            spot = {"position": position, "target": target, "cutoff_angle": cutoff_angle, "beam_width": beam_width}
            return self._reference(spot=spot, intensity=intensity, falloff=falloff)
        cut, beam = math.radians(cutoff_angle), math.radians(beam_width)
        spot = (self._opaque3(spot_axis(position, target)), dr.opaque(m.Float, cut), dr.opaque(m.Float, beam),
                dr.opaque(m.Float, 1.0 / max(cut - beam, 1e-9)))
        return self._run(self._k_spot, S, I, falloff, spot, to_numpy=to_numpy)

    def environment_integrals(self, envmap, oversample: int = 2) -> EnvironmentIntegrals:
        """The k integrals of a lat-long map (:class:`EnvironmentIntegrals`), to relight it at
        any rotation with :meth:`environment` without computing them again."""
        if self.kind == "neural":  # not a weighted sum: the map as directional lights, one per cell
            return NeuralEnvironment(envmap, self.basis.frame, self.E, cone=self.cone, oversample=oversample)
        return EnvironmentIntegrals(envmap, self.basis, self.basis.frame, self.E, cone=self.cone, oversample=oversample)

    def environment(self, envmap, rotation: float = 0.0, scale: float = 1.0, to_numpy=True):
        """Relit image ``(H, W, 3)`` under a lat-long environment map (Mitsuba's convention,
        radiance in docs/design.md §2 units), turned by ``rotation`` degrees about the pole.

        ``envmap`` is a map ``(H', W', 3)`` or the :meth:`environment_integrals` of one
        (turning a map then costs only its k coefficients and the frame).  Light from
        outside the file's sampled cone is not in the model and is dropped."""
        integ = envmap if isinstance(envmap, (EnvironmentIntegrals, NeuralEnvironment)) else self.environment_integrals(envmap)
        if isinstance(integ, NeuralEnvironment) != (self.kind == "neural"):
            raise SrbfError("these environment integrals are for another kind of representation")
        if self.kind == "neural":
            dirs, wts = integ.lights(rotation, scale)
            dr, m = self.dr, self.m
            return self._sum_of(self._k_env_neural, [(self._opaque3(d), [dr.opaque(m.Float, float(x)) for x in w])
                                                     for d, w in zip(dirs, wts)], to_numpy)
        if integ.k != self.k:
            raise SrbfError(f"these environment integrals are for k = {integ.k}, the maps have k = {self.k}")
        e = integ.coefficients(rotation, scale)  # (k, 3)
        dr, m = self.dr, self.m
        g = [[dr.opaque(m.Float, float(e[i, c])) for i in range(self.k)] for c in range(3)]
        return self._run(self._k_env, g, to_numpy=to_numpy)

    def area(self, centre, edge_u, edge_v, radiance=1.0, samples: int = 64, to_numpy=True):
        """Relit image under a rectangular area light (Mitsuba's ``rectangle`` + ``area``):
        corners ``centre ± edge_u/2 ± edge_v/2``, radiance ``radiance`` (W/(m² sr), one
        number or RGB) on the side ``edge_u × edge_v`` points to, as ``samples``
        stratified point lights with the cosine at the emitter and the 1/d² falloff."""
        if not self._has_pos:
            raise SrbfError("area lights need per-pixel positions (a dataset with aov.exr)", param="positions")
        if self._pca is not None:
            raise SrbfError("area lights need a closed-form basis (srbf, sh, ptm, hsh), not PCA")
        pts, n, dA = area_samples(centre, edge_u, edge_v, samples)
        I = check_intensity(radiance) * dA / self.E
        dr, m = self.dr, self.m
        Iop = [dr.opaque(m.Float, float(I[c])) for c in range(3)]
        nop = self._opaque3(n)
        return self._sum_of(self._k_area, [(self._opaque3(p), Iop, nop) for p in pts], to_numpy)

    def _sum_of(self, kernel, calls, to_numpy):
        """The sum of one kernel's images over many argument sets (area samples, environment cells)."""
        dr = self.dr
        t = time.perf_counter()
        acc = None
        for args in calls:
            out = self._call(kernel, *args)
            acc = out if acc is None else [acc[c] + out[c] for c in range(3)]
            dr.eval(*acc)
        if acc is None:  # nothing to sum (an all-black environment map): a black image
            acc = [dr.zeros(self.m.Float, self.H * self.W) for _ in range(3)]
            dr.eval(*acc)
        dr.sync_thread()
        self.last_seconds = time.perf_counter() - t
        if not to_numpy:
            return acc
        return np.stack([np.asarray(x, np.float32) for x in acc], axis=-1).reshape(self.H, self.W, 3)


def _one_shot(source, basis, positions, coverage, options) -> Relighter:
    if isinstance(source, Decoded):
        if basis is not None:
            raise TypeError("a decoded file carries its own basis; do not pass basis")
        return Relighter.from_decoded(source, positions=positions, coverage=coverage, **options)
    return Relighter(source, basis, positions=positions, coverage=coverage, **options)


def relight_directional(source, basis=None, direction=None, *, coverage=None, **options) -> np.ndarray:
    """One-shot directional relighting: ``(H, W, 3)`` float32.

    ``source`` is an :class:`srbf.Decoded` or maps ``(k, H, W, 3)`` with their ``basis``;
    ``direction`` the unit vector towards the light; ``coverage`` an optional ``(H, W)``
    mask (0: background, left black); ``options`` go to :class:`Relighter` (unknown ones
    raise ``TypeError``)."""
    return _one_shot(source, basis, None, coverage, options).directional(direction)


def relight_point(source, basis=None, positions=None, position=None, intensity=1.0, falloff="inverse_square", *, coverage=None,
                  **options) -> np.ndarray:
    """One-shot point-light relighting: ``(H, W, 3)`` float32.

    ``source``, ``basis``, ``coverage`` and ``options`` as in :func:`relight_directional`;
    ``positions`` the per-pixel world positions ``(H, W, 3)`` (a dataset's ``aov.exr``);
    the light at ``position`` with radiant ``intensity`` and ``falloff``
    ('inverse_square' or 'inverse')."""
    return _one_shot(source, basis, positions, coverage, options).point(position, intensity, falloff)


def relight_spot(source, basis=None, positions=None, position=None, target=None, cutoff_angle=20.0, beam_width=None, intensity=1.0,
                 falloff="inverse_square", *, coverage=None, **options) -> np.ndarray:
    """One-shot spot-light relighting: ``(H, W, 3)`` float32.

    ``source``, ``basis``, ``positions``, ``intensity``, ``falloff``, ``coverage`` and
    ``options`` as in :func:`relight_point`, with the spot at ``position`` aimed at ``target``, full
    intensity inside ``beam_width`` degrees of its axis, falling to 0 at
    ``cutoff_angle`` degrees (Mitsuba's spot emitter)."""
    return _one_shot(source, basis, positions, coverage, options).spot(position, target, cutoff_angle, beam_width, intensity, falloff)
