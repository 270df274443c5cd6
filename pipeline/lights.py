"""Parsing light-set and size options into directions (docs/design.md §2 frame)."""
from __future__ import annotations

import json
import os
import re

import numpy as np

from srbf._checks import check_unit, parse_vec3, parse_wh
from srbf._errors import SrbfError
from srbf.model.sphere import Frame, grid_directions, hammersley

__all__ = ["parse_grid", "parse_size", "parse_vec3", "light_set", "read_light_file"]


def parse_grid(s: str) -> tuple[int, int]:
    """``'30x40'`` → ``(n_theta, n_phi) = (30, 40)``."""
    return parse_wh(s, "--grid", "N_THETAxN_PHI", limit=1000)


def parse_size(s: str) -> tuple[int, int]:
    """``'1024x256'`` → ``(width, height)``."""
    return parse_wh(s, "--size")


def read_light_file(path: str) -> np.ndarray:
    """Directions from a text file (``x y z`` or ``x,y,z`` per line, ``#`` comments)
    or a JSON list of 3-vectors / ``{"direction": …}`` objects.  Each must be a unit vector.
    """
    if not os.path.isfile(path):
        raise SrbfError(f"--lights {path}: no such file (expected a light list file, 'hammersley:N' or use --grid)")
    with open(path) as f:
        text = f.read()
    rows = []
    if text.lstrip().startswith("[") or text.lstrip().startswith("{"):
        try:
            data = json.loads(text)
        except ValueError as e:
            raise SrbfError(f"{path}: invalid JSON light list ({e})") from None
        if isinstance(data, dict):
            data = data.get("lights", [])
        for item in data:
            rows.append(item["direction"] if isinstance(item, dict) else item)
    else:
        for ln, line in enumerate(text.splitlines(), 1):
            line = line.split("#", 1)[0].strip()
            if not line:
                continue
            parts = re.split(r"[,\s]+", line)
            try:
                vals = [float(p) for p in parts if p]
            except ValueError:
                raise SrbfError(f"{path}:{ln}: not three numbers: {line!r}") from None
            if len(vals) != 3:
                raise SrbfError(f"{path}:{ln}: expected 3 numbers, got {len(vals)}")
            rows.append(vals)
    if not rows:
        raise SrbfError(f"{path}: no light directions in the file")
    a = np.array(rows, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise SrbfError(f"{path}: each light must be a 3-vector")
    return check_unit(a, f"{path}: light")


def light_set(grid: str | None, lights: str | None, hemisphere: str, frame: Frame):
    """Directions ``(M, 3)`` and the manifest's sampling description.

    Exactly one of ``grid`` (``'TxP'``) and ``lights`` (``'hammersley:N'`` or a file).
    """
    if hemisphere not in ("upper", "full"):
        raise SrbfError(f"--hemisphere must be 'upper' or 'full', got {hemisphere!r}")
    if grid and lights:
        raise SrbfError("give either --grid or --lights, not both")
    if lights:
        m = re.fullmatch(r"hammersley:(\S+)", lights.strip())
        if m:
            try:
                n = int(m.group(1))
            except ValueError:
                n = 0
            if n < 1 or n > 100000:
                raise SrbfError(f"--lights hammersley:N needs N in 1..100000, got {m.group(1)!r}")
            dirs, th, ph = hammersley(n, hemisphere, frame)
            return dirs, {"sampling": "hammersley", "hammersley": {"n": n, "hemisphere": hemisphere}}
        dirs = read_light_file(lights)
        return dirs, {"sampling": "list", "list": {"file": os.path.abspath(lights)}}
    nt, npf = parse_grid(grid)
    dirs, th, ph = grid_directions(nt, npf, hemisphere, frame)
    return dirs, {"sampling": "grid", "grid": {"n_theta": nt, "n_phi": npf, "hemisphere": hemisphere}}
