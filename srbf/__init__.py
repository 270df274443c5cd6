"""srbf — spherical-radial-basis compression and relighting of image light stacks.

Implements Leung, Wong, Lam & Choy, *An RBF-based Compression Method for
Image-based Relighting*: per-pixel SRBF fits (first level), wavelet coding of the
relighting maps (second level), and relighting under directional, point and spot lights.

Typical use (numpy in, numpy out; ``ds`` a rendered dataset directory)::

    import srbf
    ds = srbf.read_dataset("data/ding")
    srbf.encode(ds, "ding.srbf", k=25, bpp=0.05)
    dec = srbf.decode("ding.srbf")
    img = srbf.relight_point(dec, positions=ds.positions(), position=[0, -1, 2], intensity=10)
    quality = srbf.evaluate_file("ding.srbf", ds)          # PSNR and bit rate

Layout, in the order data flows: :mod:`srbf.model` (the first level: light sets,
bases, the fits), :mod:`srbf.io` (datasets, EXR, PNG), :mod:`srbf.codec` (the second
level and the file), :mod:`srbf.relight` (kernels, environment maps), :mod:`srbf.web`
(the viewer), :mod:`srbf.evaluation` (reconstruction and scores), :mod:`srbf.bench`
(the benchmarks; the ``srbf[bench]`` extra), :mod:`srbf.cli`.
"""
from . import _env  # noqa: F401  (must run before drjit/mitsuba are imported anywhere)
from ._errors import BackendError, DatasetError, FormatError, SrbfError
from ._version import __version__
from .codec import Decoded, EncodeResult, decode, encode, encode_maps
from .evaluation import evaluate_file, leave_one_out, reconstruct
from .io.dataset import Dataset, DatasetWriter, read_dataset
from .io.exr import read_rgb, write_rgb
from .metrics import bits_per_pixel, psnr, psnr_hdr
from .model.bases import Basis, PCABasis, SHBasis, SRBFBasis
from .model.fitting import FitResult, fit
from .model.sphere import Frame, geodesic, grid_directions, hammersley, mean_nearest_spread
from .relight import Relighter, relight_directional, relight_point, relight_reference, relight_spot

__all__ = [
    "__version__",
    "SrbfError", "FormatError", "DatasetError", "BackendError",
    "Dataset", "DatasetWriter", "read_dataset", "read_rgb", "write_rgb",
    "Frame", "grid_directions", "hammersley", "geodesic", "mean_nearest_spread",
    "Basis", "SRBFBasis", "SHBasis", "PCABasis", "FitResult", "fit", "reconstruct",
    "encode", "encode_maps", "decode", "Decoded", "EncodeResult",
    "evaluate_file", "leave_one_out", "psnr", "psnr_hdr", "bits_per_pixel",
    "Relighter", "relight_directional", "relight_point", "relight_spot", "relight_reference",
]
