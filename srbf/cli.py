"""``srbf`` command line (docs/design.md §4): a thin layer over the library."""
from __future__ import annotations

import os
import signal
import sys
import time
import webbrowser

import numpy as np

from . import bench, registry
from ._checks import check_not_inside, check_output, ordinal, parse_area, parse_intensity, parse_spot, parse_vec3, unit_vector
from ._cliparser import build_parser
from ._cliutil import print_json, progress_bar, run_cli
from ._errors import SrbfError
from ._staging import check_replaceable, holds_dataset, staged_dir
from ._version import __version__
from .codec import decode, encode, read_header
from .codec.container import CODEC_NAMES
from .codec.header import check_header
from .codec.large import decode_out_of_core, half_the_machine
from .codec.outofcore import decode_bytes
from .codec.scratch import remove_stale_scratch
from .codec.select import CANDIDATES, describe, score_text
from .evaluation import evaluate_file, write_dataset_images, write_reconstructions
from .io.colour import srgb_to_linear, write_png_srgb
from .io.dataset import DatasetWriter, read_dataset
from .io.exr import write_rgb
from .io.openlime import export_relight, import_relight
from .relight import Relighter
from .relight.envmaps import load_envmap
from .web import TiledFiles, TileSource, build_bundle, export_web_files, export_web_tiles, serve


def _spread_arg(v: str) -> float:
    try:
        return float(v)
    except ValueError:
        raise SrbfError(f"--spread-scale must be a number in [0.1, 4] or 'auto', got {v!r}") from None


def _scratch_dir(a, inputs) -> str:
    """Where out-of-core scratch goes (``--scratch``, default beside ``-o``): refused inside an
    input (a kill would leave gigabytes in a dataset), swept of what dead runs left there."""
    d = a.scratch or os.path.dirname(os.path.abspath(a.output))
    if a.scratch:
        check_not_inside(a.scratch, inputs, "--scratch")
    remove_stale_scratch(d)
    return d


def _cmd_encode(a):
    ds = read_dataset(a.dataset)
    check_output(a.output, [a.dataset])
    _scratch_dir(a, [a.dataset])
    if a.half and not a.raw:
        raise SrbfError("--half only applies with --raw")
    if a.basis != "srbf" and a.spread_scale != "1":
        raise SrbfError(f"--spread-scale applies to --basis srbf only, not {a.basis}")
    if a.basis == "auto":
        return _encode_auto(a, ds)
    spec = registry.spec(a.basis)
    if a.fit is not None and a.fit not in spec.methods:
        raise SrbfError(f"--fit {a.fit} does not apply to --basis {a.basis}" + (" (it is trained)" if a.basis == "neural" else ""))
    if a.strict_split and a.allocation == "rd":
        raise SrbfError("--strict-split applies to --allocation equal or variance (bitstream v1), not rd")
    if a.chroma != "luma-direction" and a.allocation != "rd":
        raise SrbfError("--chroma applies to --allocation rd (bitstream v2)")
    if a.tiled is not None and (a.allocation != "rd" or a.raw):
        raise SrbfError("--tiled applies to --allocation rd (bitstream v3 tiles bitstream v2's planes), not to --raw or v1")
    n_fit = ds.held_out_split(a.hold_out)[0] if a.hold_out is not None else range(ds.n_lights)
    k = a.k if a.k is not None else min(spec.default_k, len(n_fit)) if a.basis == "pca" else spec.default_k
    try:
        k = spec.check_k(k, len(n_fit))
    except SrbfError as e:
        raise SrbfError(f"--k: {e}") from None
    bar = progress_bar(None if a.basis == "neural" else len(n_fit), "train (epochs)" if a.basis == "neural" else "fit")
    try:
        r = encode(ds, a.output, basis=a.basis, k=k, method=a.fit, hold_out=a.hold_out, epochs=a.epochs, bpp=a.bpp if a.bpp is not None else 0.05,
                   raw=a.raw, raw_dtype="float16" if a.half else "float32", allocation=a.allocation, progress=bar.update,
                   chroma_floor=not a.strict_split, chroma=a.chroma, hdr=a.hdr, memory=a.memory, scratch=a.scratch, scheduler=a.scheduler, tile=a.tiled,
                   spread_scale=a.spread_scale if a.spread_scale == "auto" else _spread_arg(a.spread_scale))
    finally:
        bar.close()
    sp = f", spread {r.spread:.4f} rad ({r.spread_scale:g}x the paper's)" if r.spread else ""
    oc = (f"; out of core: {o['in_memory_bytes'] / 2**30:.1f} GiB in memory > {o['memory'] / 2**30:.1f} GiB"
          if (o := (r.rate_control or {}).get("out_of_core")) else "")
    print(f"{a.output}: {r.file_bytes} bytes, {r.bpp:.4f} bpp, {r.basis} k={r.k} ({r.fit_method}){sp}{oc}", file=sys.stderr)
    if a.json:
        print_json(r.to_dict())
    return 0


def _encode_auto(a, ds):
    if a.k is not None or a.fit is not None or a.raw or a.spread_scale != "1":
        raise SrbfError("--basis auto chooses the representation, --k and --fit itself, at --bpp (not with --raw or --spread-scale)")
    bar = progress_bar(len(CANDIDATES), "auto (candidates)")
    try:
        r = encode(ds, a.output, basis="auto", hold_out=a.hold_out, epochs=a.epochs, bpp=a.bpp if a.bpp is not None else 0.05,
                   allocation=a.allocation, chroma=a.chroma, budget=a.budget, progress=bar.update)
    finally:
        bar.close()
    sel = read_header(a.output).header["selection"]
    tried = ", ".join(f"{s['basis']} k={s['k']} {t}" for s in sel["scores"] if (t := score_text(s)))
    how = f"({sel['degenerate']})" if sel.get("degenerate") else f"chosen by hold-out in {sel['seconds']:.0f} s ({tried})"
    print(f"{a.output}: {r.file_bytes} bytes, {r.bpp:.4f} bpp, {r.basis} k={r.k} {how}" + "".join(f"; {s}" for s in describe(sel)), file=sys.stderr)
    if a.json:
        print_json(r.to_dict() | {"selection": sel})
    return 0


def _cmd_decode(a):
    check_output(a.output, [a.file])
    h = read_header(a.file).header  # out of core beyond --memory (bitstream 2), or when asked
    size = [h.get(x) if isinstance(h.get(x), int) else 0 for x in ("k", "height", "width")]
    ooc = a.out_of_core or ((h.get("codec") or {}).get("version") in (2, 3) and decode_bytes(*size) > (a.memory or half_the_machine()))
    scratch = _scratch_dir(a, [a.file])
    dec = decode_out_of_core(a.file, scratch=scratch) if ooc else decode(a.file)
    try:
        return _write_decoded(a, dec, ooc)
    finally:
        if ooc:
            dec.maps.close()


def _write_decoded(a, dec, ooc: bool) -> int:
    dirs = dec.directions
    H, W = dec.maps.shape[1:3]
    fr = dec.header["lights"]
    man = {
        "width": W, "height": H, "pole": fr["pole"], "azimuth_axis": fr.get("azimuth_axis"),
        "irradiance": dec.header.get("irradiance"), "sampling": "list",
        "lights": [{"direction": [float(x) for x in d]} for d in dirs],
        "identity": {"decoded_from": os.path.abspath(a.file), "file_bytes": dec.file_bytes},
        "provenance": {"tool": "srbf decode", "file": os.path.abspath(a.file)},
    }
    out = os.path.abspath(a.output)
    check_replaceable(out, lambda d: holds_dataset(d, man), "decoded dataset of this file", "srbf decode")
    bar = progress_bar(len(dirs), "decode")
    try:
        with staged_dir(out, "srbf decode") as tmp:  # all or nothing: a failure leaves -o as it was
            w = DatasetWriter(tmp, man)
            if ooc:  # every image a strip at a time
                write_reconstructions(dec, dirs, [w.image_path(i) for i in range(len(dirs))], progress=bar.update)
            else:
                write_dataset_images(w, dec, dirs, bar.update)
    finally:
        bar.close()
    print(f"{a.output}: {len(dirs)} reconstructed images" + (" (decoded out of core)" if ooc else ""), file=sys.stderr)
    return 0


def _cmd_eval(a):
    ds = read_dataset(a.dataset)
    bar = progress_bar(ds.n_lights, "eval")
    try:
        r = evaluate_file(a.file, ds, progress=bar.update)
    finally:
        bar.close()
    val = _validation_figure(read_header(a.file).header.get("selection"))
    if val is not None:
        r["validation"] = val
    if a.json:
        print_json(r)
    else:
        # one story per file: each figure says which lights it is measured at, and what it is for
        print(f"{a.file}: {r['bpp']:.4f} bpp ({r['file_bytes']} bytes); {r['basis']} k={r['k']} {r['codec']}")
        fitted = f", {ds.n_lights - r['held_out']['n']} of them fitted" if "held_out" in r else ", all of them fitted"
        print(f"  all {ds.n_lights} reference lights{fitted}: PSNR {r['psnr_db']:.2f} dB (clamped), {r['psnr_hdr_db']:.2f} dB "
              f"(HDR, peak {r['hdr_peak']:.3g}) — how well the file keeps its own images")
        if "held_out" in r:
            h = r["held_out"]
            print(f"  held out, every {ordinal(h['every'])} light ({h['n']}, never seen by the fit): PSNR {h['psnr_db']:.2f} dB, "
                  f"SSIM {h['ssim']:.4f} — how it relights lights it was not given: the figure to compare representations by")
        if val is not None and "degenerate" in val:
            print(f"  validation (--basis auto): none — {val['degenerate']}")
        elif val is not None:
            print(f"  validation (--basis auto, {_validation(val)} before the final fit): {val['basis']} k={val['k']} {val['score']} "
                  "— what auto chose by, on fewer references than the file's")
        for g in r.get("groundtruth", []):
            if g.get("skipped"):
                print(f"  groundtruth {g['light']} ({g['type']}): skipped, {g['skipped']}")
                continue
            print(f"  groundtruth {g['light']}: PSNR {g['psnr_db']:.2f} dB, control {g.get('control_psnr_db', float('nan')):.2f} dB")
    return 0


def _positions(dataset, W, H, rows=None):
    """``(positions or None, coverage or None)`` of ``--positions DATASET`` for maps of W×H
    (with ``rows = (y0, y1)`` only those lines, read alone: a region of a 50 Mpx capture
    does not read its 1.4 GB of geometry); ``plane`` (unless a dataset of that name
    exists): a flat object in z = 0, one unit across its longer side, centred at the
    origin, x to the right and y up the image — the frame of ``.lp`` and relight lights,
    for captures without geometry."""
    if not dataset:
        return None, None
    y0, y1 = rows or (0, H)
    if dataset == "plane" and not os.path.exists(dataset):
        s = 1.0 / max(W, H)
        ys, xs = np.mgrid[y0:y1, 0:W].astype(np.float32)
        P = np.stack([(xs + 0.5 - W / 2) * s, (H / 2 - ys - 0.5) * s, np.zeros_like(xs)], axis=-1)
        return P.astype(np.float32), None
    ds = read_dataset(dataset)
    if (ds.width, ds.height) != (W, H):
        raise SrbfError(f"--positions {dataset} is {ds.width}x{ds.height}, the file is {W}x{H}")
    return (ds.positions(rows) if ds.has_geometry else None), ds.coverage(rows)


def _bundle(a):
    if a.tiles is not None:  # tiles made as the page asks (view) or all written (export-web)
        h = read_header(a.file).header
        pos, cov = _positions(a.positions, int(h["width"]), int(h["height"]))
        return TiledFiles(TileSource(a.file, pos, cov, maps=a.maps, size=a.tiles, title=os.path.basename(a.file)))
    dec = decode(a.file)
    pos, cov = _positions(a.positions, dec.maps.shape[2], dec.maps.shape[1])
    return build_bundle(dec, pos, cov, maps=a.maps, title=os.path.basename(a.file))


def _cmd_export_web(a):
    check_output(a.output, [a.file, a.positions])
    files = _bundle(a)
    if isinstance(files, TiledFiles):
        src = files.source
        bar = progress_bar(sum(c * r for _, _, c, r in src.levels), "tiles", unit="tile")
        try:
            r = export_web_tiles(src, a.output, progress=bar)
        finally:
            bar.close()
        print(f"{a.output}: tiled viewer bundle, {len(src.levels)} levels of {src.size}-pixel tiles, {r['files']} files, "
              f"{r['bytes']} bytes ({r['tile_bytes']} of tiles); serve it with 'python -m http.server -d {a.output}' "
              f"and open index.html", file=sys.stderr)
        return 0
    sizes = export_web_files(files, a.output)
    data = sum(n for f, n in sizes.items() if f not in ("index.html", "viewer.js"))
    print(f"{a.output}: viewer bundle, {sum(sizes.values())} bytes ({data} of data); serve it with "
          f"'python -m http.server -d {a.output}' and open index.html", file=sys.stderr)
    return 0


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


def _cmd_view(a):
    files = _bundle(a)
    # Ctrl-C and SIGTERM stop the server, even when the parent left SIGINT ignored (a
    # background job of a shell, a test runner): Python keeps an inherited SIG_IGN otherwise
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, _raise_interrupt)
    srv, url = serve(files, a.port)
    try:  # from here on a signal stops the server cleanly (a client may act on the URL at once)
        print(url, flush=True)
        print(f"serving {a.file} on 127.0.0.1 only; Ctrl-C stops", file=sys.stderr)
        if not a.no_browser:
            webbrowser.open(url)
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        print("stopped", file=sys.stderr)
    finally:
        srv.shutdown()
        srv.server_close()
    return 0


def _cmd_relight(a):
    out = a.output
    ext = os.path.splitext(out)[1].lower()
    if ext not in (".exr", ".png"):
        raise SrbfError(f"-o must end in .exr or .png, got {out!r}")
    check_output(out, [a.file, a.positions])
    inten = parse_intensity(a.intensity)
    # the light first: a mistake there should not wait for the decode
    note = ""
    if a.direction:
        v = parse_vec3(a.direction, "--direction")
        L = unit_vector(v, "--direction", normalize=True)
        if abs(np.linalg.norm(v) - 1.0) > 1e-3:
            note = f"; note: --direction had length {np.linalg.norm(v):.6g} and was normalized to ({L[0]:.4f}, {L[1]:.4f}, {L[2]:.4f})"
    elif a.point:
        S = parse_vec3(a.point, "--point")
    elif a.spot:
        sp = parse_spot(a.spot)
    elif a.envmap:
        env = load_envmap(a.envmap)
    else:
        ar = parse_area(a.area)
        rad = parse_intensity(a.radiance, "--radiance")
    region = _region_arg(a.region)
    dec = decode(a.file, region=region, level=a.level)
    H, W = dec.header["height"], dec.header["width"]
    if region is not None or a.level:  # the positions of the region's pixels at the level (pixel i sits on i·2^level)
        f, (x0, y0, w, h) = 1 << a.level, region or (0, 0, W, H)
        ys, xs = np.arange(y0 // f, -(-(y0 + h) // f)) * f, np.arange(x0 // f, -(-(x0 + w) // f)) * f
        pos, cov = _positions(a.positions, W, H, rows=(int(ys[0]), int(ys[-1]) + 1))  # only the region's lines
        ys = ys - ys[0]
        pos, cov = (None if pos is None else pos[np.ix_(ys, xs)]), (None if cov is None else cov[np.ix_(ys, xs)])
    else:
        pos, cov = _positions(a.positions, W, H)
    H, W = dec.maps.shape[1:3]
    if (a.point or a.spot or a.area) and pos is None:
        raise SrbfError("point, spot and area lights need --positions DATASET (a dataset with aov.exr)")
    rl = Relighter.from_decoded(dec, positions=pos, coverage=cov, backend=a.backend)
    if a.direction:
        img = rl.directional(L)
    elif a.point:
        img = rl.point(S, inten, a.falloff)
    elif a.spot:
        img = rl.spot(sp["position"], sp["target"], sp["cutoff_angle"], sp["beam_width"], inten, a.falloff)
    elif a.envmap:
        integ = rl.environment_integrals(env)
        img = rl.environment(integ, a.rotate, a.scale)
        if integ.dropped > 0:
            note += f"; {100 * integ.dropped:.1f} % of the map's energy comes from outside the sampled cone and was dropped"
    else:
        img = rl.area(ar["centre"], ar["edge_u"], ar["edge_v"], rad, a.samples)
    if not np.all(np.isfinite(img)):
        raise SrbfError(_not_finite_cause(a, dec, pos))
    if ext == ".exr":
        write_rgb(out, srgb_to_linear(img) if dec.values == "display" else img)
    else:
        write_png_srgb(out, img, exposure=a.exposure, values=dec.values)
    print(f"{out}: {W}x{H} relit in {rl.last_seconds * 1000:.1f} ms ({rl.backend}){note}", file=sys.stderr)
    return 0


def _region_arg(v):
    if v is None:
        return None
    try:
        r = [int(t) for t in v.split(",")]
    except ValueError:
        r = []
    if len(r) != 4:
        raise SrbfError(f"--region must be X,Y,W,H (four integers), got {v!r}")
    return tuple(r)


def _not_finite_cause(a, dec, pos) -> str:
    """Why a relit image is not finite, blaming what is actually out of range."""
    if not np.all(np.isfinite(dec.maps)):
        return f"{a.file}: the file's maps hold values out of range"
    if pos is not None and not np.all(np.isfinite(pos)):
        return f"--positions {a.positions}: positions hold values out of range"
    flag = "--radiance" if a.area else "--scale" if a.envmap else "--intensity" if (a.point or a.spot) else None
    if flag:
        return f"{flag}: the relit image overflows float32 ({flag} {getattr(a, flag[2:])} is too strong for this file)"
    return f"{a.file}: the relit image is not finite (the file's maps or irradiance hold values out of range)"


def _cmd_info(a):
    info = read_header(a.file)
    check_header(info, out_of_core=True)  # info decodes nothing: a 50 Mpx file is read as its header
    h = dict(info.header)
    if a.json:
        out = {"file": info.path, "version": f"{info.major}.{info.minor}", "file_bytes": info.file_bytes, "header_bytes": info.header_bytes,
               "header": h, "chunks": [{"map": c.map, "channel": c.channel, "codec": CODEC_NAMES[c.codec], "offset": c.offset, "length": c.length,
                                        "crc32": f"{c.crc32:08x}"} for c in info.chunks]}
        print_json(out)
        return 0
    b = h.get("basis", {})
    print(f"{info.path}: .srbf {info.major}.{info.minor}, {info.file_bytes} bytes (header {info.header_bytes})")
    if b.get("kind") == "neural":
        layers = "-".join(str(x[0]) for x in b.get("shapes", [])) + "-3"
        what = f"code={b.get('code')} ({h.get('k')} RGB maps), decoder MLP {layers}"
    elif b.get("kind") in ("sh", "hsh"):
        what = f"k={h.get('k')} order {b.get('lmax')}" + (f" min_cos {b['min_cos']:.6g}" if b.get("min_cos") else "")
    else:
        what = f"k={h.get('k')} spread={b.get('spread', '-')}" if b.get("kind") == "srbf" else f"k={h.get('k')}"
    print(f"  basis {b.get('kind')} {what}  size {h.get('width')}x{h.get('height')}")
    if isinstance(h.get("selection"), dict):
        sel = h["selection"]
        ch = sel.get("chosen", {})
        def _spreads(s):  # the spread scales the SRBF candidate's folds searched
            sc = [v for v in s.get("spread_scales") or [] if isinstance(v, (int, float))]
            return "" if not sc else f" spread x{min(sc):g}" if min(sc) == max(sc) else f" spread x{min(sc):g}-{max(sc):g}"
        rows = [f"{s.get('basis')} k={s.get('k')}{_spreads(s)} {t}" for s in sel.get("scores", []) if isinstance(s, dict) and (t := score_text(s))]
        if isinstance(sel.get("degenerate"), str):
            print(f"  chosen by --basis auto: {ch.get('basis')} k={ch.get('k')} ({sel['degenerate']})")
        else:
            print(f"  chosen by --basis auto: {ch.get('basis')} k={ch.get('k')} ({_validation(sel)} "
                  f"at {sel.get('bpp')} bpp: {'; '.join(rows)})")
        for s in describe(sel):
            print(f"    {s}")
        for s in sel.get("scores", []):
            if isinstance(s, dict) and s.get("skipped"):
                print(f"    skipped {s.get('basis')} k={s.get('k')}: {s['skipped']}")
    if h.get("values") == "display":
        print("  values: display (sRGB-encoded, as relight/OpenLIME fits): PNG and viewer show them as they are")
    src = h.get("source", {})
    if src.get("held_out"):
        print(f"  fitted without every {ordinal(src['held_out'].get('every'))} of {src['held_out'].get('of')} lights (srbf eval scores those)")
    codec = dict(h.get("codec", {}))
    if codec.get("name") == "wavelet-v1":
        v = codec.get("version", 1)
        fr = codec.get("frame") or {}
        how = (f"allocation {codec.get('allocation')}, frame {fr.get('kind')}" + (f" (ridge {fr.get('ridge'):g})" if "ridge" in fr else "")
               + f", chroma {codec.get('chroma')}" + (f", tiles of {codec.get('tile')} coefficients per band side at every level "
                                                      f"({len(info.chunks)} chunks)" if v == 3 else "") if v in (2, 3) else
               f"allocation {codec.get('allocation')}, Y:U:V split {codec.get('split')}, chroma floor {codec.get('chroma_floor')}")
        print(f"  codec {codec['name']} bitstream version {v}: {how}; {codec.get('levels')} levels, target {codec.get('target_bpp')} bpp")
        print(f"  colour {h.get('colour', {}).get('space')} {np.round(np.asarray(h.get('colour', {}).get('matrix', [])), 4).tolist()}")
    else:
        print(f"  colour {h.get('colour', {}).get('space')}  codec {codec}")
    print(f"  lights {h.get('lights', {}).get('n')} (pole {h.get('frame', {}).get('pole')})  irradiance {h.get('irradiance')}")
    print(f"  fit {h.get('fit')}")
    print("  tile lvl codec       offset     length  crc32" if codec.get("version") == 3 else "  map ch codec        offset     length  crc32")
    for c in info.chunks:
        print(f"  {c.map:3d} {c.channel:2d} {CODEC_NAMES[c.codec]:<10s} {c.offset:9d} {c.length:9d}  {c.crc32:08x}")
    return 0


def _cmd_import_relight(a):
    check_output(a.output, [a.folder])
    if a.float32 and a.bpp is not None:
        raise SrbfError("--float32 applies without --bpp only")
    r = import_relight(a.folder, a.output, bpp=a.bpp, raw_dtype="float32" if a.float32 else "float16")
    print(f"{a.output}: {r.k} {r.basis} maps, {r.file_bytes:,} bytes ({r.bpp:.3f} bpp)", file=sys.stderr)
    return 0


def _cmd_export_relight(a):
    check_output(a.output, [a.file])
    dec = decode(a.file)
    info = export_relight(dec.basis, dec.maps, dec.directions, a.output, tiles=a.tiles, quality=a.quality,
                          generator=f"srbf {__version__}", values=dec.values)
    note = ("; note: the maps are linear radiance and OpenLIME shows them as display values (darker mid-tones)"
            if dec.values == "linear" else "")
    if "srbf_min_cos" in info:
        note += "; OpenLIME evaluates HSH lights below 8.6 degrees of elevation as at 8.6, this file goes to the horizon"
    print(f"{a.output}: {info['type']} {info['nplanes'] // 3} planes of {info['width']}x{info['height']}{note}", file=sys.stderr)
    return 0


def _validation_figure(sel):
    """The chosen candidate's validation score from a ``--basis auto`` file's record, or None."""
    if not isinstance(sel, dict) or not isinstance(sel.get("chosen"), dict):
        return None
    ch = sel["chosen"]
    out = {"basis": ch.get("basis"), "k": ch.get("k"), "validation": sel.get("validation")}
    if isinstance(sel.get("degenerate"), str):
        return out | {"degenerate": sel["degenerate"]}
    row = next((s for s in sel.get("scores", []) if isinstance(s, dict) and s.get("basis") == ch.get("basis") and s.get("k") == ch.get("k")), {})
    if score_text(row) is None:
        return None
    return out | {"psnr_db": row.get("psnr_db"), "exact": row.get("exact") is True, "score": score_text(row)}


def _validation(sel) -> str:
    v = sel.get("validation") or {}
    if "leave_one_out" in v:
        return f"leave-one-out over {v['leave_one_out']} lights"
    return f"every {ordinal(v.get('every'))} of {v.get('of')} lights validated"


def _cmd_bench(a):
    return bench.main(a)


def _main(a) -> int:
    return {"encode": _cmd_encode, "decode": _cmd_decode, "eval": _cmd_eval, "info": _cmd_info, "bench": _cmd_bench,
            "relight": _cmd_relight, "export-web": _cmd_export_web, "view": _cmd_view,
            "import-relight": _cmd_import_relight, "export-relight": _cmd_export_relight}[a.cmd](a)


def main(argv=None) -> int:
    return run_cli(build_parser(), _main, argv)


if __name__ == "__main__":
    sys.exit(main())
