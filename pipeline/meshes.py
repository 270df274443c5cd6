"""Procedural meshes for the bundled scenes (``python -m pipeline.meshes`` rewrites
``scenes/meshes/*.ply``).  Deterministic: the same code gives the same bytes.

Meshes are binary little-endian PLY with per-vertex normals; units are metres, Z up.
"""
from __future__ import annotations

import os
import sys

import numpy as np

from srbf.io.exr import atomic_path

__all__ = ["write_ply", "lathe", "tube", "hip_roof", "build_all"]


def write_ply(path, verts, faces, normals=None) -> None:
    """Write triangles ``faces (F,3) int`` over ``verts (V,3)`` (optional normals) as binary PLY."""
    v = np.asarray(verts, np.float32)
    f = np.asarray(faces, np.int32)
    hdr = ["ply", "format binary_little_endian 1.0", f"element vertex {len(v)}", "property float x", "property float y", "property float z"]
    if normals is not None:
        n = np.asarray(normals, np.float32)
        hdr += ["property float nx", "property float ny", "property float nz"]
        v = np.concatenate([v, n], axis=1)
    hdr += [f"element face {len(f)}", "property list uchar int vertex_indices", "end_header"]
    body = bytearray(("\n".join(hdr) + "\n").encode())
    body += v.astype("<f4").tobytes()
    fa = np.empty(len(f), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    fa["n"] = 3
    fa["i"] = f
    body += fa.tobytes()
    with atomic_path(path, ".ply") as tmp:
        with open(tmp, "wb") as fh:
            fh.write(body)


def _vertex_normals(v, f):
    n = np.zeros_like(v)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    for k in range(3):
        np.add.at(n, f[:, k], fn)
    ln = np.linalg.norm(n, axis=1, keepdims=True)
    return n / np.maximum(ln, 1e-12)


def lathe(profile, segments: int = 96, closed_top=False):
    """Surface of revolution about +Z of ``profile [(r, z), …]`` (bottom to top)."""
    prof = np.asarray(profile, np.float64)
    a = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    R, A = np.meshgrid(prof[:, 0], a, indexing="ij")
    Z = np.repeat(prof[:, 1][:, None], segments, axis=1)
    v = np.stack([R * np.cos(A), R * np.sin(A), Z], axis=-1).reshape(-1, 3)
    P = len(prof)
    faces = []
    i = np.arange(P - 1)[:, None]
    j = np.arange(segments)[None, :]
    a0 = i * segments + j
    a1 = i * segments + (j + 1) % segments
    b0 = (i + 1) * segments + j
    b1 = (i + 1) * segments + (j + 1) % segments
    faces = np.concatenate([np.stack([a0, a1, b1], -1).reshape(-1, 3), np.stack([a0, b1, b0], -1).reshape(-1, 3)])
    return v, faces, _vertex_normals(v, faces)


def tube(path, radius: float, sides: int = 16):
    """A tube of ``radius`` along the polyline ``path (N, 3)`` (open ends)."""
    p = np.asarray(path, np.float64)
    t = np.gradient(p, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    ref = np.array([0.0, 0.0, 1.0]) if abs(t[0, 2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    rings = []
    u = np.cross(t[0], ref)
    u /= np.linalg.norm(u)
    for k in range(len(p)):  # parallel transport of the frame
        u = u - np.dot(u, t[k]) * t[k]
        u /= np.linalg.norm(u)
        w = np.cross(t[k], u)
        a = np.linspace(0, 2 * np.pi, sides, endpoint=False)
        rings.append(p[k] + radius * (np.cos(a)[:, None] * u + np.sin(a)[:, None] * w))
    v = np.concatenate(rings)
    i = np.arange(len(p) - 1)[:, None]
    j = np.arange(sides)[None, :]
    a0, a1 = i * sides + j, i * sides + (j + 1) % sides
    b0, b1 = a0 + sides, a1 + sides
    f = np.concatenate([np.stack([a0, a1, b1], -1).reshape(-1, 3), np.stack([a0, b1, b0], -1).reshape(-1, 3)])
    return v, f, _vertex_normals(v, f)


def hip_roof(w: float, d: float, h: float, overhang: float, curl: float = 0.15, n: int = 12):
    """A hipped roof with upturned eaves over a ``w × d`` hall, ridge ``h`` above the eaves."""
    hw, hd = w / 2 + overhang, d / 2 + overhang
    ridge = max(hw - hd, 0.05)
    s = np.linspace(0, 1, n)  # from eave (0) to ridge (1)
    lift = curl * (1 - s) ** 2  # upturned eaves
    z = h * s + lift
    rows = []
    for k in range(n):
        f = 1 - s[k]
        hx = ridge + (hw - ridge) * f
        hy = hd * f + 1e-3
        rows.append([(-hx, -hy, z[k]), (hx, -hy, z[k]), (hx, hy, z[k]), (-hx, hy, z[k])])
    v = np.array(rows, np.float64).reshape(-1, 3)
    faces = []
    for k in range(n - 1):
        for c in range(4):
            a0, a1 = 4 * k + c, 4 * k + (c + 1) % 4
            b0, b1 = a0 + 4, a1 + 4
            faces += [(a0, a1, b1), (a0, b1, b0)]
    last = 4 * (n - 1)
    faces += [(last, last + 1, last + 2), (last, last + 2, last + 3)]
    f = np.array(faces)
    return v, f, _vertex_normals(v, f)


def _ding():
    # bronze ding: a round bowl with a lip, on three legs, two upright ear handles
    prof = [(0.0, 0.30), (0.22, 0.30), (0.36, 0.33), (0.45, 0.40), (0.50, 0.50), (0.52, 0.62), (0.52, 0.72),
            (0.55, 0.75), (0.56, 0.78), (0.52, 0.79), (0.48, 0.76), (0.46, 0.60), (0.40, 0.45), (0.0, 0.42)]
    # densify the profile for smooth highlights
    prof = np.asarray(prof)
    t = np.linspace(0, len(prof) - 1, 80)
    dense = np.stack([np.interp(t, np.arange(len(prof)), prof[:, 0]), np.interp(t, np.arange(len(prof)), prof[:, 1])], -1)
    body = lathe(dense, 128)
    parts = [body]
    for k in range(3):
        a = 2 * np.pi * k / 3 + np.pi / 6
        c = np.array([0.30 * np.cos(a), 0.30 * np.sin(a)])
        leg = lathe([(0.0, 0.0), (0.075, 0.0), (0.06, 0.10), (0.05, 0.22), (0.065, 0.34), (0.0, 0.34)], 32)
        v = leg[0].copy()
        v[:, :2] += c
        parts.append((v, leg[1], leg[2]))
    for side in (-1, 1):
        s = np.linspace(0, np.pi, 40)
        path = np.stack([side * (0.50 + 0.0 * s), 0.14 * np.cos(s), 0.78 + 0.22 * np.sin(s)], -1)
        parts.append(tube(path, 0.028, 20))
    return _merge(parts)


def _merge(parts):
    vs, fs, ns, off = [], [], [], 0
    for v, f, n in parts:
        vs.append(v)
        fs.append(f + off)
        ns.append(n)
        off += len(v)
    return np.concatenate(vs), np.concatenate(fs), np.concatenate(ns)


def _chair():
    # a hanging basket chair: a shallow spherical bowl seat, open to the front
    u = np.linspace(0.35, 1.0, 24)
    prof = np.stack([0.45 * np.sin(u * np.pi / 2), -0.45 * np.cos(u * np.pi / 2) * 0.8], -1)
    return lathe(prof, 64)


def build_all(outdir) -> list:
    """Write every mesh the bundled scenes use into ``outdir``; returns the paths."""
    os.makedirs(outdir, exist_ok=True)
    out = []
    meshes = {
        "ding.ply": _ding(),
        "roof.ply": hip_roof(6.0, 2.4, 1.1, 0.6),
        "chair.ply": _chair(),
        "vase.ply": lathe(np.stack([0.12 + 0.08 * np.sin(np.linspace(0, 3.0, 40)), np.linspace(0, 0.6, 40)], -1), 64),
    }
    for name, (v, f, n) in meshes.items():
        p = os.path.join(outdir, name)
        write_ply(p, v, f, n)
        out.append(p)
    return out


if __name__ == "__main__":
    here = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "scenes", "meshes")
    for p in build_all(sys.argv[1] if len(sys.argv) > 1 else here):
        print(p)
