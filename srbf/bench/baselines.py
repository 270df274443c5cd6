"""Baseline codecs for the rate–distortion comparison (paper §8.3, Figure 21), one class
per codec behind a common interface (:class:`Codec`).

Every codec codes exactly the dataset's reference images and is measured the same way:
the bytes of the real files it wrote, bit rate per docs/design.md §2 (bytes × 8 / (images ×
pixels)), PSNR in the linear domain, both images clamped to [0, 1], over all images.

* :class:`JPEG` — libjpeg through Pillow, one file per reference image, 8-bit sRGB
  (4:2:0, optimized Huffman tables), quality swept.
* :class:`JPEG2000` — OpenJPEG through Pillow, one file per image, irreversible 9/7,
  8-bit sRGB, rate-controlled (``quality_mode='rates'``) at each target.
* :class:`Video` (``mpeg2``, ``h264``, ``hevc``) — ffmpeg's mpeg2video, libx264 and
  libx265 through PyAV, raw elementary streams, 8-bit sRGB in 4:2:0, frames in the
  paper's order (groups of equal θ ordered by φ, groups ordered by θ); quantizer
  (MPEG-2) or CRF (x264/x265, preset medium) swept.
* :class:`Ours` (``srbf``, ``sh``, ``pca``) — our first level (SRBF and SH with the
  constrained fit: unconstrained SH weights on hemisphere-only data are huge and code
  badly) + our second-level coder at each target.

8-bit sRGB is the usual input of these codecs; since the headline PSNR clamps at 1,
nothing the clamp keeps is lost by it (the quantization to 8 bits itself costs about
0.004 in linear value at the top of the range and is part of each codec's error).
"""
from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from typing import ClassVar

import av
import numpy as np
from PIL import Image

from .._errors import SrbfError
from ..codec import encode
from ..evaluation import score_file
from ..io.colour import srgb8_to_linear, to_srgb8
from ..metrics import PSNRAccumulator

__all__ = ["Codec", "JPEG", "JPEG2000", "Video", "Ours", "codec_for", "METHODS", "OURS", "paper_order"]

METHODS = ("srbf", "sh", "pca", "jpeg", "jpeg2000", "mpeg2", "h264", "hevc")
OURS = ("srbf", "sh", "pca")


def paper_order(ds) -> np.ndarray:
    """Frame order for video codecs: by θ group, then φ (paper §8.3)."""
    th, ph = ds.frame.to_angles(ds.directions)
    return np.lexsort((ph, np.round(th, 6)))


class Codec:
    """One baseline: the parameters it is swept over and one coding run.

    ``sweep`` lists the codec's own parameters (quality, quantizer, CRF) from low to
    high rate; codecs with rate control (``rate_controlled``) are run at the target
    bit rates themselves.  When a sweep ends below the highest target rate (very
    compressible data), it goes on with ``extend``.
    """

    name: ClassVar[str] = ""
    rate_controlled: ClassVar[bool] = False
    sweep: ClassVar[tuple] = ()
    extend: ClassVar[tuple] = ()

    def params(self, bpps) -> list:
        return list(bpps) if self.rate_controlled else list(self.sweep)

    def code(self, ds, imgs, param, workdir, keep=None) -> tuple[int, PSNRAccumulator]:
        """Code the images ``(M, H, W, 3)`` at ``param`` in ``workdir``: ``(file bytes, PSNR accumulator)``;
        ``keep``: an ``(M, H, W, 3)`` float32 array that receives the decoded images."""
        raise NotImplementedError


class _PerImage(Codec):
    """An image codec run on each reference image in turn through Pillow."""

    suffix: ClassVar[str] = ""

    def save(self, rgb8, path, param) -> None:
        raise NotImplementedError

    def _one(self, imgs, i, param, workdir):
        p = os.path.join(workdir, f"{i:04d}{self.suffix}")
        self.save(to_srgb8(imgs[i]), p, param)
        return os.path.getsize(p), srgb8_to_linear(np.asarray(Image.open(p).convert("RGB")))

    def code(self, ds, imgs, param, workdir, keep=None):
        """Each image through the codec, one per core (Pillow's encoders and decoders
        release the GIL); sizes and errors summed in image order, so the figures are the
        serial loop's exactly."""
        total = 0
        acc = PSNRAccumulator()
        threads = max(1, min(os.cpu_count() or 1, 8))
        with ThreadPoolExecutor(threads) as ex:
            for i0 in range(0, len(imgs), 4 * threads):  # a bounded window of decoded images in flight
                idx = range(i0, min(len(imgs), i0 + 4 * threads))
                for i, (size, dec) in zip(idx, ex.map(lambda i: self._one(imgs, i, param, workdir), idx)):
                    total += size
                    acc.add(imgs[i], dec)
                    if keep is not None:
                        keep[i] = dec
        return total, acc


class JPEG(_PerImage):
    name = "jpeg"
    suffix = ".jpg"
    sweep = (1, 3, 5, 8, 12, 20, 35, 50, 70, 90)
    extend = (95, 98, 100)

    def save(self, rgb8, path, quality):
        Image.fromarray(rgb8).save(path, format="JPEG", quality=int(quality), optimize=True, subsampling=2)


class JPEG2000(_PerImage):
    name = "jpeg2000"
    suffix = ".j2k"
    rate_controlled = True

    def save(self, rgb8, path, bpp):
        ratio = 24.0 / bpp  # 24-bit RGB input
        Image.fromarray(rgb8).save(path, format="JPEG2000", quality_mode="rates", quality_layers=[ratio], irreversible=True, no_jp2=True)


def _pad_to(a, H2, W2):
    H, W = a.shape[:2]
    return np.pad(a, ((0, H2 - H), (0, W2 - W), (0, 0)), mode="edge")


class Video(Codec):
    """An ffmpeg video encoder through PyAV: ``Video('mpeg2' | 'h264' | 'hevc')``."""

    _ENCODERS = {"mpeg2": ("mpeg2video", "mpeg2video"), "h264": ("libx264", "h264"), "hevc": ("libx265", "hevc")}
    _SWEEPS = {"mpeg2": (31, 24, 18, 12, 8, 5, 3, 2), "h264": (51, 46, 42, 38, 34, 30, 26, 22, 18, 14),
               "hevc": (51, 46, 42, 38, 34, 30, 26, 22, 18, 14)}
    _EXTEND = {"mpeg2": (1,), "h264": (10, 6, 3, 1), "hevc": (10, 6, 3, 1)}

    def __init__(self, method: str):
        self.name = method
        self.sweep = self._SWEEPS[method]
        self.extend = self._EXTEND[method]

    def frame_size(self, H, W):
        """Frame size: even (4:2:0); x265 also needs at least one 64x64 CTU (it corrupts
        memory on smaller frames), so small images are edge-padded (the padding is coded
        too and counted in the file size)."""
        m = 64 if self.name == "hevc" else 2
        return max(m, H + H % 2), max(m, W + W % 2)

    def _options(self, q):
        if self.name == "mpeg2":
            return {"qmin": str(q), "qmax": str(q), "g": "12", "bf": "2"}
        if self.name == "h264":
            return {"crf": str(q), "preset": "medium"}
        return {"crf": str(q), "preset": "medium", "x265-params": "log-level=error"}

    def code(self, ds, imgs, q, workdir, keep=None):
        encoder, fmt = self._ENCODERS[self.name]
        order = paper_order(ds)
        p = os.path.join(workdir, f"stream.{fmt}")
        out = av.open(p, "w", format=fmt)
        st = out.add_stream(encoder, rate=25, options=self._options(q))
        H, W = imgs.shape[1:3]
        H2, W2 = self.frame_size(H, W)
        st.width, st.height = W2, H2
        st.pix_fmt = "yuv420p"
        for i in order:
            for pk in st.encode(av.VideoFrame.from_ndarray(_pad_to(to_srgb8(imgs[i]), H2, W2), format="rgb24")):
                out.mux(pk)
        for pk in st.encode():
            out.mux(pk)
        out.close()
        acc = PSNRAccumulator()
        n = 0
        with av.open(p) as inp:
            for j, fr in enumerate(inp.decode(video=0)):
                dec = srgb8_to_linear(fr.to_ndarray(format="rgb24")[:H, :W])
                acc.add(imgs[order[j]], dec)
                if keep is not None:
                    keep[order[j]] = dec
                n += 1
        if n != len(imgs):
            raise SrbfError(f"{self.name}: decoded {n} frames of {len(imgs)}")
        return os.path.getsize(p), acc


class Ours(Codec):
    """Our first and second level at each target rate, from a fit made once."""

    rate_controlled = True

    def __init__(self, basis: str, fitted, allocation: str = "rd"):
        self.name = basis
        self.fitted = fitted
        self.allocation = allocation

    def code(self, ds, imgs, bpp, workdir, keep=None):
        p = os.path.join(workdir, f"{self.name}.srbf")
        encode(ds, p, bpp=bpp, fitted=self.fitted, allocation=self.allocation)
        _, acc = score_file(p, ds, images=imgs)
        return os.path.getsize(p), acc


def codec_for(method: str, fitted=None, allocation: str = "rd") -> Codec:
    """The :class:`Codec` of a method name (``fitted``: the FitResult for ours, coded with ``allocation``)."""
    if method in OURS:
        return Ours(method, fitted, allocation)
    if method == "jpeg":
        return JPEG()
    if method == "jpeg2000":
        return JPEG2000()
    if method in Video._ENCODERS:
        return Video(method)
    raise SrbfError(f"unknown method {method!r}; choose from {', '.join(METHODS)}")
