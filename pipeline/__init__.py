"""Dataset generation for srbf: Mitsuba 3 light stacks, ground truth, importers.

``python -m pipeline render|groundtruth|import`` (docs/design.md §4).
"""
from srbf import _env  # noqa: F401  (points drjit at LLVM >= 17 before mitsuba is imported)

from .groundtruth import render_groundtruth
from .importers import import_diligent, import_lp, import_uwpsm
from .render import render_dataset

__all__ = ["render_dataset", "render_groundtruth", "import_diligent", "import_uwpsm", "import_lp"]
