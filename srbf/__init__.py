"""srbf — spherical-radial-basis compression and relighting of image light stacks.

Implements Leung, Wong, Lam & Choy, *An RBF-based Compression Method for
Image-based Relighting*: per-pixel SRBF fits (first level), wavelet coding of the
relighting maps (second level), and relighting under directional, point and spot lights.
"""
from . import _env  # noqa: F401  (must run before drjit/mitsuba are imported anywhere)
from ._errors import DatasetError, FormatError, SrbfError
from .dataset import Dataset, DatasetWriter, read_dataset
from .exr import read_rgb, write_rgb
from .sphere import Frame, geodesic, grid_directions, hammersley, mean_nearest_spread

__version__ = "0.1.0"

__all__ = [
    "SrbfError", "FormatError", "DatasetError",
    "Dataset", "DatasetWriter", "read_dataset", "read_rgb", "write_rgb",
    "Frame", "grid_directions", "hammersley", "geodesic", "mean_nearest_spread",
]
