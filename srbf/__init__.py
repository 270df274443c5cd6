"""srbf — spherical-radial-basis compression and relighting of image light stacks.

Implements Leung, Wong, Lam & Choy, *An RBF-based Compression Method for
Image-based Relighting*: per-pixel SRBF fits (first level), wavelet coding of the
relighting maps (second level), and relighting under directional, point and spot lights.

Typical use::

    import srbf
    ds = srbf.read_dataset("data/ding")
    srbf.encode(ds, "ding.srbf", k=25, bpp=0.05)
    dec = srbf.decode("ding.srbf")
    img = srbf.relight_point(dec, positions=ds.positions(), position=[0, -1, 2], intensity=10)
"""
from . import _env  # noqa: F401  (must run before drjit/mitsuba are imported anywhere)
from ._errors import DatasetError, FormatError, SrbfError
from .bases import PCABasis, SHBasis, SRBFBasis
from .codec import Decoded, decode, encode
from .dataset import Dataset, DatasetWriter, read_dataset
from .evaluation import eval_file
from .exr import read_rgb, write_rgb
from .fit import FitResult, evaluate, fit
from .metrics import bits_per_pixel, psnr, psnr_hdr
from .sphere import Frame, geodesic, grid_directions, hammersley, mean_nearest_spread

__version__ = "0.1.0"

__all__ = [
    "SrbfError", "FormatError", "DatasetError",
    "Dataset", "DatasetWriter", "read_dataset", "read_rgb", "write_rgb",
    "Frame", "grid_directions", "hammersley", "geodesic", "mean_nearest_spread",
    "SRBFBasis", "SHBasis", "PCABasis", "FitResult", "fit", "evaluate",
    "encode", "decode", "Decoded", "eval_file", "psnr", "psnr_hdr", "bits_per_pixel",
]
