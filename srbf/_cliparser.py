"""The ``srbf`` command line's arguments (docs/design.md §4): :func:`build_parser`; the
commands themselves are :mod:`srbf.cli`'s."""
from __future__ import annotations

import argparse

from . import bench, registry
from ._cliutil import bytes_arg, float_in, int_in, positive_float
from ._version import __version__
from .codec.select import DEFAULT_BUDGET_S
from .relight import FALLOFFS
from .web import MAPS, TILE

__all__ = ["build_parser"]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="srbf", description="SRBF compression and relighting of light-stack datasets.")
    p.add_argument("-v", "--verbose", action="store_true")
    p.add_argument("--version", action="version", version=f"srbf {__version__}")
    k = int_in("--k", 1, 1024)
    sub = p.add_subparsers(dest="cmd", required=True)

    e = sub.add_parser("encode", help="fit a dataset and write a .srbf file")
    e.add_argument("dataset")
    e.add_argument("-o", "--output", required=True)
    e.add_argument("--basis", default="srbf", choices=[*registry.names(), "auto"],
                   help="; ".join(f"{b.name}: {b.title}" + (f" (needs the [{b.needs}] extra)" if b.needs else "")
                                  for b in registry.BASES.values())
                        + "; auto: the one that scores best at a further hold-out of the lights at --bpp (see --budget)")
    e.add_argument("--budget", type=float_in("--budget", 1, 1e6), default=DEFAULT_BUDGET_S,
                   help=f"--basis auto: seconds after which no further candidate is tried (default {DEFAULT_BUDGET_S:g})")
    e.add_argument("--k", type=k, default=None,
                   help="number of maps (default " + ", ".join(f"{b.name} {b.default_k}" for b in registry.BASES.values()) + ")")
    fits = ["constrained", "unconstrained", "ridge"]
    e.add_argument("--fit", default=None, choices=fits,
                   help="default: " + "; ".join(f"{m} ({', '.join(b.name for b in registry.BASES.values() if b.default_method == m)})"
                                                 for m in fits if any(b.default_method == m for b in registry.BASES.values()))
                        + "; the ridge's λ is 1e-6 of GᵀG's largest eigenvalue")
    e.add_argument("--hold-out", type=int_in("--hold-out", 2, 1 << 20), default=None, metavar="N",
                   help="fit and code without every N-th light (0, N, 2N, ...); srbf eval then scores those held-out lights")
    e.add_argument("--epochs", type=int_in("--epochs", 1, 100000), default=None,
                   help="neural: training epochs (default: about 61,000 steps of 16 pixels, 60 epochs of 128x128)")
    e.add_argument("--hdr", action="store_true", help="neural: train on the linear values (highlights above 1 kept; loss "
                                                       "linear to 1, logarithmic above) instead of clamped to [0, 1]")
    e.add_argument("--memory", type=bytes_arg, default=None, metavar="BYTES",
                   help="memory the encoder may hold, e.g. 4G or 512M (default: half the machine's); beyond it a linear basis "
                        "is fitted and coded out of core (strips of the images, planes on disk) into the same bitstream")
    e.add_argument("--scratch", metavar="DIR", help="out of core: folder for the maps and planes on disk (default: -o's)")
    e.add_argument("--scheduler", help="tcp://HOST:PORT of a Dask scheduler: its workers fit the strips (out of core; same bytes)")
    e.add_argument("--spread-scale", default="1",
                   help="SRBF spread as a multiple of the paper's (mean nearest-centre distance), 0.1..4, "
                        "or 'auto' (chosen by hold-out on a pixel sample; default 1)")
    g = e.add_mutually_exclusive_group()
    g.add_argument("--bpp", type=positive_float, default=None, help="target overall bit rate (default 0.05)")
    g.add_argument("--raw", action="store_true", help="store float32 maps: the first level only")
    e.add_argument("--half", action="store_true", help="with --raw: float16 maps")
    e.add_argument("--allocation", default="rd", choices=["rd", "equal", "variance"],
                   help="rd (default): bitstream v2, the maps coded in the orthonormal frame of their basis with one quantizer step "
                        "(rate-distortion optimal for the relit images); equal (the paper) or variance: bitstream v1, bytes per "
                        "map and a Y:U:V = 2:1:1 split, each map decodable alone")
    e.add_argument("--chroma", default="luma-direction", choices=["luma-direction", "planes"],
                   help="bitstream v2: predict each pixel's chroma from its luma (one base plane per chroma channel plus "
                        "residuals; default) or code every chroma plane")
    e.add_argument("--tiled", nargs="?", type=int_in("--tiled", 8, 4096), const=256, default=None, metavar="N",
                   help="bitstream v3: v2's planes in tiles of N coefficients per band side (default 256) at every resolution "
                        "level, so that a region at a level reads only its tiles (relight --region/--level, the streaming viewer)")
    e.add_argument("--strict-split", action="store_true", help="bitstream v1: keep the Y:U:V = 2:1:1 byte split even where chroma ends up finer than luma")
    e.add_argument("--json", action="store_true")

    d = sub.add_parser("decode", help="reconstruct the reference images as EXR (a dataset directory)")
    d.add_argument("file")
    d.add_argument("-o", "--output", required=True)
    d.add_argument("--memory", type=bytes_arg, metavar="BYTES", help="memory the decoder may hold (default: half the machine's); "
                   "beyond it a bitstream-2 file is decoded out of core (planes and maps on disk, images written strip by strip)")
    d.add_argument("--out-of-core", action="store_true", help="decode out of core whatever the size (bitstream 2)")
    d.add_argument("--scratch", metavar="DIR", help="out of core: folder for the planes and maps on disk (default: -o's)")

    v = sub.add_parser("eval", help="quality and size of a .srbf file against a dataset")
    v.add_argument("file")
    v.add_argument("dataset")
    v.add_argument("--json", action="store_true")

    r = sub.add_parser("relight", help="relight from a .srbf file under a directional, point or spot light")
    r.add_argument("file")
    lg = r.add_mutually_exclusive_group(required=True)
    lg.add_argument("--direction", help="X,Y,Z vector towards the light (normalized to unit length)")
    lg.add_argument("--point", help="X,Y,Z position of a point light")
    lg.add_argument("--spot", help="PX,PY,PZ:TX,TY,TZ:CUTOFF_DEG[:BEAM_DEG] (Mitsuba spot)")
    lg.add_argument("--envmap", help="lat-long HDR map (EXR, Mitsuba's envmap orientation, radiance) or a built-in: sky, studio")
    lg.add_argument("--area", help="CENTRE:EDGE_U:EDGE_V (X,Y,Z each): a rectangle emitting on the side EDGE_U x EDGE_V points to")
    r.add_argument("--rotate", type=float_in("--rotate", -1e6, 1e6), default=0.0, help="envmap: degrees about the pole")
    r.add_argument("--scale", type=float_in("--scale", 0.0, 1e30), default=1.0, help="envmap: radiance scale")
    r.add_argument("--radiance", default="1", help="area: radiance R (W/(m^2 sr)) or R,G,B")
    r.add_argument("--samples", type=int_in("--samples", 1, 4096), default=64, help="area: stratified points on the rectangle (a square)")
    r.add_argument("--intensity", default="1", help="radiant intensity I (W/sr), or R,G,B (point and spot)")
    r.add_argument("--falloff", default="inverse_square", choices=list(FALLOFFS))
    r.add_argument("--positions", help="dataset whose aov.exr gives per-pixel positions and coverage, or 'plane' (a flat "
                                       "object in z = 0, one unit wide: captures without geometry)")
    r.add_argument("--backend", default="auto", choices=["auto", "llvm", "cuda"])
    r.add_argument("--exposure", type=float_in("--exposure", -64, 64), default=0.0, help="PNG only: exposure in stops before the sRGB curve")
    r.add_argument("--region", help="X,Y,W,H: relight only these pixels (full-resolution coordinates)")
    r.add_argument("--level", type=int_in("--level", 0, 12), default=0,
                   help="resolution level: the image at 1/2^L of its size (0..the file's wavelet levels; a --tiled file reads "
                        "only the tiles it needs)")
    r.add_argument("-o", "--output", required=True, help="OUT.exr (linear float) or OUT.png (tone-mapped sRGB)")

    x = sub.add_parser("export-web", help="write the browser viewer for a .srbf file: a static folder (index.html + data)")
    x.add_argument("file")
    x.add_argument("-o", "--output", required=True, help="the folder to write (any static file server can serve it)")
    x.add_argument("--positions", help="dataset whose aov.exr gives per-pixel positions and coverage (point and spot lights), or plane")
    x.add_argument("--maps", default="f16", choices=list(MAPS), help="f16: the decoded maps exactly as float16 (default); u8: 8-bit PNG planes")
    x.add_argument("--tiles", nargs="?", const=TILE, default=None, type=int_in("--tiles", 16, 2048), metavar="N",
                   help=f"a tile pyramid (default {TILE} pixels a side) that the page fetches as its view needs: for large "
                        "captures (bitstream 3 files, srbf encode --tiled, make each tile from its own chunks)")

    w = sub.add_parser("view", help="serve the browser viewer on 127.0.0.1 and open it")
    w.add_argument("file")
    w.add_argument("--positions", help="dataset whose aov.exr gives per-pixel positions and coverage (point and spot lights), or plane")
    w.add_argument("--maps", default="f16", choices=list(MAPS))
    w.add_argument("--tiles", nargs="?", const=TILE, default=None, type=int_in("--tiles", 16, 2048), metavar="N",
                   help=f"serve a tile pyramid (default {TILE} pixels a side), each tile decoded when the page first asks for it")
    w.add_argument("--port", type=int_in("--port", 0, 65535), default=0, help="port on 127.0.0.1 (default: a free one)")
    w.add_argument("--no-browser", action="store_true", help="print the URL only")

    ir = sub.add_parser("import-relight", help="read a relight/OpenLIME folder (info.json + planes: ptm, hsh) into a .srbf file")
    ir.add_argument("folder")
    ir.add_argument("-o", "--output", required=True, help="FILE.srbf")
    ir.add_argument("--bpp", type=positive_float, default=None, help="code the maps (bitstream v2) at this rate; default: float16 maps")
    ir.add_argument("--float32", action="store_true", help="without --bpp: float32 maps")
    er = sub.add_parser("export-relight", help="write a PTM or HSH .srbf file as a relight/OpenLIME folder")
    er.add_argument("file")
    er.add_argument("-o", "--output", required=True, help="the folder to write (info.json + plane_N.jpg)")
    er.add_argument("--tiles", choices=["deepzoom"], default=None, help="Deep Zoom pyramids (OpenLIME's layout 'deepzoom')")
    er.add_argument("--quality", type=int_in("--quality", 1, 100), default=95, help="JPEG quality of the planes (4:4:4)")

    i = sub.add_parser("info", help="print the header and chunk table")
    i.add_argument("file")
    i.add_argument("--json", action="store_true")

    bench.add_parser(sub)
    return p
