"""A neural representation in the NeuralRTI family (Dulecha, Fanni, Ponchio, Pellacini &
Giachetti 2020; smaller decoders as in DisK-NeuralRTI 2024).

Each pixel gets a code of ``C`` values (default 9) from an *encoder* MLP that sees the
pixel's observations under all M lights; one *decoder* MLP, shared by every pixel, maps
``(code, light)`` to RGB.  The codes are stored as ``C / 3`` RGB "maps" that go through
the same second-level coder as any relighting maps; the decoder's weights go into the
``.srbf`` header as float16 (they are rounded to float16 when training ends, so what is
scored is what the file holds).  The light enters the decoder as its unit vector in the
basis frame (x, y, z: unambiguous below the horizon too).

Training uses JAX and optax (the ``srbf[neural]`` extra, CPU wheels of about 90 MB; the
reference implementation uses PyTorch, whose Linux wheels pull several GB of CUDA
libraries).  Decoding and relighting need numpy only: :meth:`NeuralBasis.render`.
"""
from __future__ import annotations

import base64
import logging
import math
import time
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from .._errors import SrbfError
from .sphere import Frame

log = logging.getLogger("srbf")

__all__ = ["NeuralBasis", "train_neural", "hdr_error", "DECODER_HIDDEN", "ENCODER_HIDDEN"]

#: hidden widths of the decoder (three ELU layers, small enough to evaluate per pixel and light)
DECODER_HIDDEN = (32, 32, 32)
#: hidden widths of the encoder (only used while training)
ENCODER_HIDDEN = (128, 128, 128)


def _elu(x):
    return np.where(x > 0, x, np.expm1(np.minimum(x, 0.0)))


def _pack16(arrs) -> str:
    return base64.b64encode(np.concatenate([np.asarray(a, np.float32).ravel() for a in arrs]).astype("<f2").tobytes()).decode()


@dataclass
class NeuralBasis:
    """A shared decoder MLP: ``f(code, L) = scale · MLP([code, L_local])`` (RGB, the
    units of the reference images).

    Attributes
    ----------
    code : int
        Values per pixel (a multiple of 3: ``code / 3`` maps).
    layers : list of (W (n_in, n_out), b (n_out,)) float32
        Decoder weights; ELU between layers, linear output of 3.
    scale : float
        The images' scale (the network works on images / scale).
    """

    code: int
    layers: list
    scale: float
    frame: Frame = field(default_factory=Frame)
    info: dict = field(default_factory=dict)
    kind: ClassVar[str] = "neural"
    linear: ClassVar[bool] = False

    def __post_init__(self):
        if self.code < 3 or self.code % 3:
            raise SrbfError(f"a neural code needs a multiple of 3 values (3, 6, 9, ...), got {self.code}")
        self.layers = [(np.asarray(W, np.float32), np.asarray(b, np.float32)) for W, b in self.layers]
        n = self.code + 3
        for W, b in self.layers:
            if W.ndim != 2 or W.shape[0] != n or b.shape != (W.shape[1],):
                raise SrbfError("neural decoder weights do not chain")
            n = W.shape[1]
        if n != 3:
            raise SrbfError("the neural decoder must end in 3 outputs (RGB)")
        if not (np.isfinite(self.scale) and self.scale > 0):
            raise SrbfError(f"neural scale must be > 0, got {self.scale}")

    @property
    def k(self) -> int:
        """Number of RGB code maps (``code / 3``)."""
        return self.code // 3

    @property
    def shapes(self) -> list:
        return [list(W.shape) for W, _ in self.layers]

    def evaluate(self, dirs, dtype=None):
        raise SrbfError("a neural representation is not a linear basis: relight it with srbf.Relighter or NeuralBasis.render")

    # -- the decoder in numpy --------------------------------------------------------
    def render(self, maps, dirs) -> np.ndarray:
        """Images at unit directions.

        Parameters
        ----------
        maps : ndarray, shape (k, H, W, 3), float32
            The code maps.
        dirs : ndarray, shape (3,), (M, 3) or (H, W, 3)
            One direction for all pixels, one per image, or one per pixel (point and
            spot lights).

        Returns
        -------
        ndarray, shape (H, W, 3) for one direction or per-pixel directions, (M, H, W, 3)
        for M directions; float32.
        """
        maps = np.asarray(maps, np.float32)
        k, H, W, _ = maps.shape
        if k != self.k:
            raise SrbfError(f"the neural decoder takes {self.k} code maps, got {k}")
        codes = maps.transpose(1, 2, 0, 3).reshape(H * W, self.code)
        d = np.asarray(dirs, np.float64)
        W0, b0 = self.layers[0]
        hc = codes @ W0[: self.code] + b0  # the code's share of the first layer: once per pixel
        WL = W0[self.code :]
        if d.shape == (H, W, 3):
            loc = self.frame.to_local(d.reshape(-1, 3)).astype(np.float32)
            return self._rest(hc + loc @ WL).reshape(H, W, 3)
        single = d.ndim == 1
        loc = self.frame.to_local(d.reshape(-1, 3)).astype(np.float32)
        out = np.empty((len(loc), H * W, 3), np.float32)
        for j in range(len(loc)):
            out[j] = self._rest(hc + loc[j] @ WL)
        out = out.reshape(-1, H, W, 3)
        return out[0] if single else out

    def _rest(self, h) -> np.ndarray:
        for W, b in self.layers[1:]:
            h = _elu(h) @ W + b
        return (h * np.float32(self.scale)).astype(np.float32)

    # -- the header ------------------------------------------------------------------
    def to_dict(self) -> dict:
        flat = [a for W, b in self.layers for a in (W, b)]
        return {"kind": "neural", "k": self.k, "code": self.code, "scale": float(self.scale), "shapes": self.shapes,
                "weights_f16": _pack16(flat), "pole": self.frame.pole.tolist(), "azimuth_axis": self.frame.azimuth_axis.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> NeuralBasis:
        shapes = [tuple(int(x) for x in s) for s in d["shapes"]]
        if not shapes or any(len(s) != 2 or min(s) < 1 or max(s) > 4096 for s in shapes):
            raise SrbfError("bad neural decoder shapes")
        raw = base64.b64decode(d["weights_f16"], validate=True)
        n = sum(a * b + b for a, b in shapes)
        if len(raw) != 2 * n:
            raise SrbfError(f"neural weights hold {len(raw) // 2} values, the shapes need {n}")
        v = np.frombuffer(raw, "<f2").astype(np.float32)
        if not np.all(np.isfinite(v)):
            raise SrbfError("neural weights contain NaN or Inf")
        layers, o = [], 0
        for a, b in shapes:
            W = v[o : o + a * b].reshape(a, b)
            o += a * b
            layers.append((W, v[o : o + b]))
            o += b
        return cls(int(d["code"]), layers, float(d["scale"]), Frame(d["pole"], d.get("azimuth_axis")))


# -- training ----------------------------------------------------------------------------
def _jax():
    # JAX probes for a TPU runtime and logs a warning when there is none: not news on a CPU machine
    logging.getLogger("jax._src.xla_bridge").setLevel(logging.ERROR)
    try:
        import jax
        import optax
    except ImportError:
        raise SrbfError("the neural representation trains with JAX and optax: pip install 'srbf[neural]'") from None
    return jax, optax


def _init(rng, sizes):
    layers = []
    for a, b in zip(sizes[:-1], sizes[1:]):
        layers.append((rng.normal(0.0, math.sqrt(2.0 / (a + b)), (a, b)).astype(np.float32), np.zeros(b, np.float32)))
    return layers


#: training steps when ``epochs`` is not given (60 epochs of a 128×128 image)
DEFAULT_STEPS = 61440
#: below this many references, training adds :data:`VIRTUAL_LIGHTS` blended lights per step
FEW_LIGHTS, VIRTUAL_LIGHTS = 32, 64
#: ``hdr=True``: the weight of the log-domain error of the values above 1
HDR_WEIGHT = 0.1
#: steps per compiled call (``jax.lax.scan``); the last call of an epoch may be shorter (one more compilation)
CHUNK = 256


def hdr_error(pred, tgt, xp=np):
    """The ``hdr=True`` training error per value (``xp``: numpy or jax.numpy): where the
    reference is at most 1 the default's ``(pred - tgt)²`` — an overshoot above 1 counts in
    full —, above 1 the prediction's shortfall below 1 squared; plus :data:`HDR_WEIGHT` ×
    the squared error of ``log(1 + excess above 1)``."""
    e = xp.where(tgt <= 1.0, (pred - tgt) ** 2, (xp.minimum(pred, 1.0) - 1.0) ** 2)
    return e + HDR_WEIGHT * (xp.log1p(xp.maximum(pred - 1.0, 0.0)) - xp.log1p(xp.maximum(tgt - 1.0, 0.0))) ** 2


def train_neural(data, directions=None, frame: Frame | None = None, code: int = 9, epochs: int | None = None, batch: int = 16,
                 lights_per_step: int = 128, lr: float = 3e-3, seed: int = 0, progress=None, max_seconds: float | None = None,
                 virtual: int | None = None, hdr: bool = False):
    """Train encoder and decoder on a light stack; return ``(maps (code/3, H, W, 3), NeuralBasis, info)``.

    Parameters
    ----------
    data : srbf.Dataset or ndarray (M, H, W, 3) float32
    directions : ndarray (M, 3), with an image array
    code : int
        Code values per pixel (a multiple of 3; NeuralRTI uses 9).
    epochs : int, optional
        Passes over the pixels; each step takes ``batch`` pixels, encodes them from all
        M lights and scores the decoder at ``lights_per_step`` random lights of each.
        Default: as many as make :data:`DEFAULT_STEPS` steps (at least 2, at most 60).
    lr : float
        Adam's learning rate (cosine decay to 5 % over the run).
    progress : callable, optional
        Called with 1 per epoch.
    max_seconds : float, optional
        Stop after the epoch that passes this wall time.
    virtual : int, optional
        Virtual lights per step: a direction between a reference light and one of its 3
        nearest, its target the same blend of their two images.  With few references the
        decoder otherwise memorizes them and invents light elsewhere (the UW cat, 9 lights:
        it lit the black background).  Default: 64 below :data:`FEW_LIGHTS` references, else 0.
    hdr : bool
        Train on the linear values as they are: where the reference is at most 1 the
        default's squared error (an overshoot above 1 counts in full), where it is above 1
        the prediction's shortfall below 1, plus :data:`HDR_WEIGHT` × the squared error of
        ``log(1 + excess above 1)``; the encoder sees the observations the same way (as
        they are to 1, the excess in log), so highlights of 15 or 250 neither dominate the
        loss nor saturate the encoder.  The default clamps the images to [0, 1], as
        NeuralRTI learns 8-bit photographs.  Held out at 0.05 bpp (docs/results.md): ding128
        HDR PSNR 42.08 → 45.88 dB, clamped 31.20 → 31.24; glossy_ding 52.40 → 52.71 dB,
        clamped 31.10 → 30.97.

    Returns
    -------
    maps : ndarray (code/3, H, W, 3) float32
    basis : NeuralBasis
    info : dict
        ``method``, ``seconds``, ``epochs``, ``loss`` (last epoch's mean, in (images/scale)²).
    """
    jax, optax = _jax()
    import jax.numpy as jnp

    t0 = time.perf_counter()
    if hasattr(data, "load_images"):
        imgs, directions, frame = data.load_images(), data.directions, frame or data.frame
    else:
        imgs = np.array(data, np.float32)  # our own copy: it is clipped in place below
        if imgs.ndim != 4 or imgs.shape[-1] != 3:
            raise SrbfError(f"images must have shape (M, H, W, 3), got {imgs.shape}")
    frame = frame or Frame()
    code = int(code)
    if code < 3 or code % 3 or code > 96:
        raise SrbfError(f"code must be a multiple of 3 in 3..96 (3 values per code map), got {code}", param="code")
    M, H, W, _ = imgs.shape
    P = H * W
    # every pixel, background included: reconstructions are scored there too, so it must learn to stay dark
    train = np.arange(P)
    batch = min(int(batch), P)
    if epochs is None:
        epochs = int(min(60, max(2, round(DEFAULT_STEPS / max(1, len(train) // max(1, int(batch)))))))
    if not all(int(x) >= 1 for x in (epochs, batch, lights_per_step)):
        raise SrbfError("epochs, batch and lights per step must be >= 1")
    L = frame.to_local(np.asarray(directions, np.float64)).astype(np.float32)  # (M, 3)
    nv = (VIRTUAL_LIGHTS if M < FEW_LIGHTS else 0) if virtual is None else int(virtual)
    if nv < 0 or M < 2 and nv:
        raise SrbfError("virtual lights need at least 2 references and a count >= 0")
    near = np.argsort(-(L @ L.T) + 3 * np.eye(M), axis=1)[:, : min(3, M - 1)] if nv else None  # each light's nearest others
    # the display range [0, 1], as NeuralRTI learns 8-bit photographs: the few highlights
    # above 1 (a third of a percent of ding's values) would otherwise dominate the loss
    scale = 1.0
    if hdr:
        np.maximum(imgs, 0.0, out=imgs)
    else:
        np.clip(imgs, 0.0, 1.0, out=imgs)

    def err(pred, tgt):
        return jnp.mean(hdr_error(pred, tgt, jnp) if hdr else (pred - tgt) ** 2)

    def enc_in(x):  # what the encoder sees: (hdr) the display range as it is, the excess above 1 in log
        return jnp.minimum(x, 1.0) + jnp.log1p(jnp.maximum(x - 1.0, 0.0)) if hdr else x
    obs = np.ascontiguousarray(imgs.reshape(M, P, 3).transpose(1, 0, 2))  # (P, M, 3): a pixel's observations together
    del imgs
    rng = np.random.default_rng(seed)
    params = {"enc": _init(rng, (3 * M, *ENCODER_HIDDEN, code)), "dec": _init(rng, (code + 3, *DECODER_HIDDEN, 3))}
    n_steps = max(1, int(epochs) * max(1, len(train) // int(batch)))
    opt = optax.adam(optax.cosine_decay_schedule(lr, n_steps, alpha=0.05))
    state = opt.init(params)
    Lj = jnp.asarray(L)
    ml = min(int(lights_per_step), M)

    def mlp(layers, x):
        for W_, b_ in layers[:-1]:
            x = jax.nn.elu(x @ W_ + b_)
        W_, b_ = layers[-1]
        return x @ W_ + b_

    def loss_fn(p, x, sel, va, vb, vt):
        c = mlp(p["enc"], enc_in(x).reshape(x.shape[0], -1))  # (B, code)
        tgt = x[:, sel]  # (B, ml, 3)
        inp = jnp.concatenate([jnp.broadcast_to(c[:, None, :], (x.shape[0], ml, code)), jnp.broadcast_to(Lj[sel][None], (x.shape[0], ml, 3))], -1)
        loss = err(mlp(p["dec"], inp), tgt)
        if nv:  # blends of two neighbouring references, at the blended direction
            t = vt[None, :, None]
            vtgt = t * x[:, va] + (1 - t) * x[:, vb]
            d = vt[:, None] * Lj[va] + (1 - vt[:, None]) * Lj[vb]
            d = d / jnp.linalg.norm(d, axis=1, keepdims=True)
            vin = jnp.concatenate([jnp.broadcast_to(c[:, None, :], (x.shape[0], nv, code)), jnp.broadcast_to(d[None], (x.shape[0], nv, 3))], -1)
            loss = loss + err(mlp(p["dec"], vin), vtgt)
        return loss

    obs_dev = jnp.asarray(obs)  # resident: each step gathers its pixels on the device

    def one(carry, xs):
        p, s = carry
        idx, sel, va, vb, vt = xs
        v, g = jax.value_and_grad(loss_fn)(p, obs_dev[idx], sel, va, vb, vt)
        u, s = opt.update(g, s, p)
        return (optax.apply_updates(p, u), s), v

    @jax.jit
    def steps(p, s, idx, sel, va, vb, vt):  # CHUNK steps in one compiled call: no Python dispatch per step
        (p, s), v = jax.lax.scan(one, (p, s), (idx, sel, va, vb, vt))
        return p, s, v[-1]

    nb = len(train) // int(batch)
    losses, done = [], 0
    for ep in range(int(epochs)):
        perm = rng.permutation(train)[: nb * int(batch)].reshape(nb, int(batch))
        sels = np.stack([rng.choice(M, ml, replace=False) if ml < M else np.arange(M) for _ in range(nb)])
        if nv:  # drawn after the real lights: without virtual lights the random stream is as before
            va = rng.integers(0, M, (nb, nv))
            vb = near[va, rng.integers(0, near.shape[1], (nb, nv))]
            vt = rng.uniform(0.0, 1.0, (nb, nv)).astype(np.float32)
        else:
            va = vb = np.zeros((nb, 1), np.int64)
            vt = np.zeros((nb, 1), np.float32)
        for c0 in range(0, nb, CHUNK):
            c1 = min(nb, c0 + CHUNK)
            params, state, v = steps(params, state, *(jnp.asarray(a[c0:c1]) for a in (perm, sels, va, vb, vt)))
        losses.append(float(v))
        done = ep + 1
        if progress:
            progress(1)
        if not np.isfinite(losses[-1]):
            raise SrbfError("neural training diverged (loss is not finite); try a lower learning rate")
        if max_seconds is not None and time.perf_counter() - t0 > max_seconds:
            break
    # the decoder as the file stores it (float16), and the codes of every pixel
    dec = [(np.asarray(W_, np.float32).astype(np.float16).astype(np.float32), np.asarray(b_, np.float32).astype(np.float16).astype(np.float32))
           for W_, b_ in params["dec"]]
    enc = jax.jit(lambda x: mlp(params["enc"], enc_in(x)))
    codes = np.empty((P, code), np.float32)
    for b0 in range(0, P, 4096):
        codes[b0 : b0 + 4096] = np.asarray(enc(jnp.asarray(obs[b0 : b0 + 4096].reshape(-1, 3 * M))))
    maps = codes.reshape(H, W, code // 3, 3).transpose(2, 0, 1, 3).copy()
    seconds = time.perf_counter() - t0
    info = {"method": "neural", "seconds": seconds, "epochs": done, "steps": done * (len(train) // int(batch)),
            "pixels": int(len(train)), "loss": losses[-1], "losses": [round(x, 6) for x in losses], "code": code, "scale": scale,
            "encoder": list(ENCODER_HIDDEN), "decoder": list(DECODER_HIDDEN), "lights_per_step": ml, "batch": int(batch),
            "virtual_lights": nv, "hdr": bool(hdr)}
    log.info("neural: %d epochs in %.1f s, last loss %.3g", done, seconds, losses[-1])
    return maps, NeuralBasis(code, dec, scale, frame, info), info
