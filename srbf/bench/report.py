"""What every benchmark shares: markdown tables, a peak-memory sampler, progress bars
and matplotlib figures."""
from __future__ import annotations

import contextlib
import os
import sys
import threading
import time

import psutil
from tqdm import tqdm

from ..io.exr import atomic_path

__all__ = ["table", "PeakRSS", "progress", "figure", "save_figure"]


def table(rows, cols, fmt=None) -> str:
    """A markdown table of ``rows`` (dicts) with columns ``cols``; ``fmt`` maps a column to a
    format string; missing values print as ``-``."""
    fmt = fmt or {}
    cells = [[(fmt.get(c, "{}").format(r[c]) if r.get(c) is not None else "-") for c in cols] for r in rows]
    w = [max(len(c), *(len(x[i]) for x in cells)) if cells else len(c) for i, c in enumerate(cols)]
    out = ["| " + " | ".join(c.ljust(w[i]) for i, c in enumerate(cols)) + " |", "|" + "|".join("-" * (x + 2) for x in w) + "|"]
    out += ["| " + " | ".join(x[i].ljust(w[i]) for i in range(len(cols))) + " |" for x in cells]
    return "\n".join(out)


def save_figure(fig, path, dpi: int = 110) -> None:
    """``fig.savefig(path)``, atomically: into a temporary beside ``path``, renamed onto it
    when complete, so a full disk or Ctrl-C never leaves a piece of a PNG over the old one.
    The format follows ``path``'s extension (PNG without one)."""
    ext = os.path.splitext(os.fspath(path))[1].lower()
    with atomic_path(path, ext or ".png") as tmp:
        fig.savefig(tmp, dpi=dpi, format=ext[1:] or "png")


def progress(total, desc, enabled: bool = True, unit: str = "it"):
    """A tqdm bar on stderr (silent when ``enabled`` is False or stderr is not a terminal)."""
    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, dynamic_ncols=True, disable=None if enabled else True)


class PeakRSS:
    """Samples this process's resident set size in a thread; ``peak_mb`` after ``with``."""

    def __init__(self, interval: float = 0.005):
        self.interval = interval
        self.peak = 0
        self._stop = threading.Event()
        self._proc = psutil.Process()

    def _rss(self) -> int:
        return self._proc.memory_info().rss

    def __enter__(self):
        self.base = self._rss()
        self.peak = self.base
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()
        return self

    def _run(self):
        while not self._stop.is_set():
            self.peak = max(self.peak, self._rss())
            time.sleep(self.interval)

    def __exit__(self, *exc):
        self._stop.set()
        self._t.join()
        self.peak = max(self.peak, self._rss())
        return False

    @property
    def peak_mb(self) -> float:
        return self.peak / 2**20

    @property
    def extra_mb(self) -> float:
        return (self.peak - self.base) / 2**20


@contextlib.contextmanager
def figure(path, size=(6, 4), title=None, xlabel=None, ylabel=None, logx=False, legend=None):
    """``with figure("plot.png", ...) as ax:`` — a matplotlib axes (Agg backend), saved to
    ``path`` on exit with a grid and a legend; ``path=None`` yields None and plots nothing."""
    if not path:
        yield None
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=size)
    yield ax
    if logx:
        ax.set_xscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3, which="both" if logx else "major")
    ax.legend(**(legend or {}))
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)
