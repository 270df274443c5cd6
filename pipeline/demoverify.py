"""``python -m pipeline.demo --verify`` (``make demo-verify``): rerun the commands a demo
report lists into ``rerun/`` and compare every figure with the report's."""
from __future__ import annotations

import json
import os
import shlex
import shutil
import subprocess
import sys

import numpy as np

import srbf
from srbf._errors import SrbfError
from srbf.bench.report import progress
from srbf.codec.container import read_header
from srbf.io.exr import atomic_path, read_channels, read_rgb
from srbf.metrics import psnr_hdr

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


# -- --verify ------------------------------------------------------------------------------------
def _close(a, b, tol):
    return a is None and b is None or (a is not None and b is not None and abs(a - b) <= tol)


def _compare_eval(name, a, b, checks, header_delta=0):
    """``header_delta``: how many bytes longer the rerun's header is (its timings, _same_file)."""
    for key, tol in (("psnr_db", 0.005), ("psnr_hdr_db", 0.005), ("bpp", 5e-5)):
        checks.append((f"{name} {key}", a[key], b[key], _close(a[key], b[key], tol)))
    if header_delta is None:  # a neural file trained again: its size within 0.1 %
        checks.append((f"{name} file_bytes (retrained: within 0.1 %)", a["file_bytes"], b["file_bytes"],
                       abs(b["file_bytes"] - a["file_bytes"]) <= 1e-3 * a["file_bytes"]))
    else:
        checks.append((f"{name} file_bytes" + (f" (rerun's header {header_delta:+d} bytes)" if header_delta else ""),
                       a["file_bytes"], b["file_bytes"], b["file_bytes"] - a["file_bytes"] == header_delta))
    ga = {g["image"]: g for g in a.get("groundtruth", [])}
    for g in b.get("groundtruth", []):
        h = ga.get(g["image"])
        for key, tol in (("psnr_db", 0.005), ("control_psnr_db", 0.005), ("mean_ratio", 5e-4)):
            checks.append((f"{name} {g['image']} {key}", None if h is None else h[key], g[key], h is not None and _close(h[key], g[key], tol)))


def _compare_rd(a, b, checks):
    for m, pts in a["methods"].items():
        qts = b["methods"].get(m, [])
        checks.append((f"rd {m}: points", len(pts), len(qts), len(pts) == len(qts)))
        for p, q in zip(pts, qts):
            for key, tol in (("bpp", 5e-5), ("psnr_db", 0.005), ("file_bytes", 0)):
                if key in p or key in q:
                    checks.append((f"rd {m} @{p.get('param', p.get('bpp'))} {key}", p.get(key), q.get(key), _close(p.get(key), q.get(key), tol)))
    for ra, rb in zip(a["matched"], b["matched"]):
        for m in a["methods"]:
            checks.append((f"rd matched {m} @{ra['bpp']:g}", ra[m], rb.get(m), _close(ra[m], rb.get(m), 0.005)))


def _untimed(header) -> dict:
    """A header without ``--basis auto``'s timings (``seconds`` in ``selection``), which no rerun repeats."""
    h = dict(header)
    if isinstance(h.get("selection"), dict):
        sel = {k: v for k, v in h["selection"].items() if k != "seconds"}
        sel["scores"] = [{k: v for k, v in c.items() if k != "seconds"} for c in sel.get("scores", [])]
        h["selection"] = sel
    return h


#: how far a rerun's neural file may stray: its maps (max |diff| / max |map|), the validation
#: scores of --basis auto (dB), the relit images (PSNR of the rerun's against the report's)
NEURAL_MAPS, NEURAL_SCORE_DB, NEURAL_RELIT_DB = 1e-3, 0.005, 80.0


def _same_file(a, b) -> tuple:
    """Whether two .srbf files are the same but for the timings in their headers: the same
    header otherwise and the same chunk bytes (table and payloads); and how many bytes
    longer ``b``'s header is."""
    ha, hb = read_header(a), read_header(b)
    with open(a, "rb") as fa, open(b, "rb") as fb:
        fa.seek(ha.header_bytes)
        fb.seek(hb.header_bytes)
        same = fa.read() == fb.read() and _untimed(ha.header) == _untimed(hb.header) and (ha.major, ha.minor) == (hb.major, hb.minor)
    return same, hb.header_bytes - ha.header_bytes


def _same_neural_file(a, b) -> tuple:
    """Two neural files as close as two trainings get: JAX's CPU backend is not bit-identical
    from run to run with more than one thread (jax-ml/jax#39741), and a training compounds
    the differences.  The same header but for the timings and the decoder's weights (its
    kind, code, layer shapes, scale and frame the same), the same choice, scores within
    NEURAL_SCORE_DB and maps within NEURAL_MAPS; and the largest relative map difference."""
    ha, hb = _untimed(read_header(a).header), _untimed(read_header(b).header)
    sa, sb = ha.pop("selection", None), hb.pop("selection", None)
    for h in (ha, hb):
        h["basis"] = {k: v for k, v in h["basis"].items() if k != "weights_f16"}
    ok = ha == hb and (sa is None) == (sb is None)
    if sa is not None and sb is not None:
        ok = ok and sa["chosen"] == sb["chosen"] and len(sa["scores"]) == len(sb["scores"]) and all(
            ("skipped" in x) == ("skipped" in y) and _close(x.get("psnr_db"), y.get("psnr_db"), NEURAL_SCORE_DB)
            for x, y in zip(sa["scores"], sb["scores"]))
    ma, mb = srbf.decode(a).maps, srbf.decode(b).maps
    rel = float(np.abs(ma - mb).max() / max(float(np.abs(ma).max()), 1e-30)) if ma.shape == mb.shape else float("inf")
    return ok and rel <= NEURAL_MAPS, rel


def _max_diff_images(da, db):
    """Largest |a − b| over every channel of every EXR below ``da`` and its twin below ``db``;
    the number compared; the twins that are missing."""
    worst, n, missing = 0.0, 0, []
    for dirpath, _, files in os.walk(da):
        for fn in sorted(files):
            if not fn.endswith(".exr"):
                continue
            pa = os.path.join(dirpath, fn)
            pb = os.path.join(db, os.path.relpath(pa, da))
            if not os.path.exists(pb):
                missing.append(pb)
                continue
            x, y = read_channels(pa), read_channels(pb)
            if set(x) != set(y):
                missing.append(pb)
                continue
            for c in x:
                worst = max(worst, float(np.abs(np.asarray(x[c], np.float64) - np.asarray(y[c], np.float64)).max()))
            n += 1
    return worst, n, missing


def verify(out) -> int:
    """Rerun the report's commands into ``out/rerun`` and compare every figure with the report's."""
    rep = os.path.join(out, "report.json")
    if not os.path.exists(rep):
        raise SrbfError(f"{rep} not found: run `make demo` (python -m pipeline.demo) first")
    with open(rep) as fh:
        meta = json.load(fh)
    src = meta["output"]
    rerun = os.path.join(out, "rerun")
    shutil.rmtree(rerun, ignore_errors=True)
    os.makedirs(rerun)
    env = dict(os.environ)
    venv_bin = os.path.dirname(sys.executable)
    env["PATH"] = venv_bin + os.pathsep + env.get("PATH", "")
    bar = progress(len(meta["commands"]), "rerun")
    for c in meta["commands"]:
        cmd = c.replace(src, rerun)
        if cmd.startswith("python "):
            cmd = shlex.quote(sys.executable) + cmd[len("python"):]
        p = subprocess.run(["bash", "-c", "set -o pipefail; " + cmd], cwd=ROOT, env=env, capture_output=True, text=True)
        if p.returncode != 0:
            raise SrbfError(f"rerun failed ({p.returncode}): {cmd}: {p.stderr.strip().splitlines()[-1] if p.stderr.strip() else ''}")
        bar.update(1)
    bar.close()
    return compare(out, src, rerun, meta)


def compare(out, src, rerun, meta) -> int:
    """Compare the figures below ``rerun`` with the report's below ``src``; write
    ``out/verify.txt``; 0 when every one matches."""
    checks = []
    load = lambda d, n: json.load(open(os.path.join(d, n)))  # noqa: E731
    fa, fb = os.path.join(src, "ding.srbf"), os.path.join(rerun, "ding.srbf")
    neural = read_header(fa).header["basis"].get("kind") == "neural"
    same, dh = _same_file(fa, fb)
    if neural and not same:  # a second training: as close as JAX's threads allow (_same_neural_file)
        same, map_rel = _same_neural_file(fa, fb)
        dh = None
    _compare_eval("eval", load(src, "eval.json"), load(rerun, "eval.json"), checks, header_delta=dh)
    _compare_eval("eval-raw", load(src, "eval-raw.json"), load(rerun, "eval-raw.json"), checks)
    _compare_rd(load(src, "rd.json"), load(rerun, "rd.json"), checks)
    for sub in ("ding",):
        worst, n, missing = _max_diff_images(os.path.join(src, sub), os.path.join(rerun, sub))
        checks.append((f"{sub}/ EXRs ({n} files, {len(missing)} missing): max |diff|", 0.0, worst, worst <= 1e-6 and not missing))
    relit = [f"relit-{j}.exr" for j in range(meta["lights"])]
    for r in relit:
        a, b = read_rgb(os.path.join(src, r)), read_rgb(os.path.join(rerun, r))
        if dh is None:  # from a retrained neural file: the rerun's image against the report's, PSNR at the report's peak
            db = psnr_hdr(a, b)
            checks.append((f"{r}: PSNR against the report's (retrained, ≥ {NEURAL_RELIT_DB:g} dB)", None, round(db, 2), db >= NEURAL_RELIT_DB))
        else:
            rel = float(np.abs(a - b).max() / max(np.abs(a).max(), 1e-30))
            checks.append((f"{r}: max |diff| / max", 0.0, rel, rel <= 1e-5))
    if dh is None:
        checks.append((f"ding.srbf: neural, retrained (jax-ml/jax#39741): same choice and header, maps within {NEURAL_MAPS:g}", 0.0,
                       map_rel, same))
    else:
        checks.append(("ding.srbf byte-identical but for the header's timings", True, same, same))
    same = open(os.path.join(src, "ding-raw.srbf"), "rb").read() == open(os.path.join(rerun, "ding-raw.srbf"), "rb").read()
    checks.append(("ding-raw.srbf byte-identical", True, same, same))
    bad = [c for c in checks if not c[3]]
    print(f"{len(checks)} figures compared, {len(checks) - len(bad)} match, {len(bad)} differ (report: {out}, rerun: {rerun})")
    for name, a, b, _ in bad:
        print(f"  DIFFERS {name}: report {a}, rerun {b}")
    with atomic_path(os.path.join(out, "verify.txt"), ".txt") as tmp:
        with open(tmp, "w") as fh:
            for name, a, b, ok in checks:
                fh.write(f"{'ok' if ok else 'DIFFERS'}\t{name}\t{a}\t{b}\n")
    return 0 if not bad else 1
