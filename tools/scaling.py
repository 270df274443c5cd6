"""The large-capture scaling table (issue #23, README "Large captures"): every step run as
the command a user runs, under GNU time, its wall time and peak RSS recorded.

    python tools/scaling.py --sizes 2048x2048 4096x3072 --grid 6x8 --data data/scaling \
        --json docs/results/scaling.json

For each size: ``pipeline render`` of ``scenes/ding.xml`` (1 spp, kept and resumed if the
dataset is there already: its time is then the first run's, read from the record), ``pipeline
export lp`` + ``pipeline import lp`` (the same capture as 8-bit JPEGs + .lp), ``srbf encode``
at each ``--k`` with ``--memory``, ``srbf decode`` of the k = 25 file with ``--memory``.
``--quality`` also encodes the first size forced out of core (``--memory 1G``) and records
both files' PSNR over all lights (``srbf eval``).  ``--tiled`` encodes bitstream 3 instead
and times ``srbf relight`` of a 1920×1080 viewport (``--region``) and of the whole image
at the level that fits 2048 px (``--level``), with the bytes of the chunks each reads, and
``srbf export-web --tiles`` (u8 and f16) with the viewer's first frame, first view, a 1:1
view and a pan in headless Chromium (:func:`viewer_timings`);
``--only STEP…`` runs some steps and keeps the record's others.  Scratch and outputs go
under ``--data``; nothing is estimated.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def timed(cmd, log=None) -> dict:
    """Run ``cmd`` under ``/usr/bin/time -v``: ``{"seconds", "peak_rss_bytes", "stderr"}``."""
    p = subprocess.run(["/usr/bin/time", "-v", *map(str, cmd)], capture_output=True, text=True, cwd=ROOT)
    if p.returncode != 0:
        sys.exit(f"{' '.join(map(str, cmd))} failed ({p.returncode}):\n{p.stderr[-2000:]}")
    rss = int(re.search(r"Maximum resident set size \(kbytes\): (\d+)", p.stderr).group(1)) * 1024
    m = re.search(r"Elapsed \(wall clock\) time \(h:mm:ss or m:ss\): (?:(\d+):)?(\d+):([\d.]+)", p.stderr)
    secs = int(m.group(1) or 0) * 3600 + int(m.group(2)) * 60 + float(m.group(3))
    if log:
        print(f"  {os.path.basename(str(cmd[2])) if cmd[1] == '-m' else cmd[0]} {' '.join(map(str, cmd[3:5]))}: "
              f"{secs:.1f} s, {rss / 2**30:.2f} GiB", file=sys.stderr, flush=True)
    num = lambda key: float(re.search(key + r": ([\d.]+)", p.stderr).group(1))  # noqa: E731
    return {"seconds": round(secs, 2), "peak_rss_bytes": rss, "stderr_tail": p.stderr.split("\tCommand being timed")[0][-400:],
            "cpu_seconds": round(num("User time \\(seconds\\)") + num("System time \\(seconds\\)"), 2),
            # GNU time's file-system blocks (512 bytes): reads that missed the page cache, bytes written to files
            "disk_read_bytes": int(num("File system inputs")) * 512, "disk_written_bytes": int(num("File system outputs")) * 512}


def _bytes_needed(path, region, level) -> int:
    """Bytes of the chunks that decoding ``region`` (``"x,y,w,h"`` or None) at ``level`` reads."""
    code = ("import sys, srbf.codec.wavelet as w; from srbf.codec.container import read_header; i = read_header(sys.argv[1]); "
            "r = None if sys.argv[2] == '-' else tuple(map(int, sys.argv[2].split(','))); "
            "ids = set(w.chunks_needed(i.header, i.header['k'], range(i.header['k']), r, int(sys.argv[3]))); "
            "print(sum(c.length for c in i.chunks if (c.map, c.channel) in ids))")
    p = subprocess.run([sys.executable, "-c", code, path, region or "-", str(level)], capture_output=True, text=True, cwd=ROOT, check=True)
    return int(p.stdout)


def viewer_timings(folder, width=1280, height=800) -> dict:
    """The tiled bundle in ``folder`` served from loopback (bytes counted by the server) in
    headless Chromium at ``width × height``: the first frame (the coarsest level), the first
    view in full detail, a 1:1 view at the centre, a pan by one window to unseen pixels,
    and relighting frames per second at the 1:1 view."""
    import functools
    import http.server
    import threading
    import time

    sys.path.insert(0, ROOT)
    from playwright.sync_api import sync_playwright

    from tests.test_viewer import ARGS, CHROMIUM

    sent = []

    class Counting(http.server.SimpleHTTPRequestHandler):
        def log_message(self, *args):
            pass

        def copyfile(self, src, dst):
            n = os.fstat(src.fileno()).st_size
            super().copyfile(src, dst)
            sent.append((self.path, n))

    srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(Counting, directory=folder))
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    idle = "(() => { const s = srbfViewer.tileStats(); return s.pending === 0 && s.ready === s.want; })()"
    total = lambda: sum(n for _, n in sent)  # noqa: E731
    out = {"window": f"{width}x{height}"}
    try:
        with sync_playwright() as p:
            b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = b.new_page(viewport={"width": width, "height": height}, device_scale_factor=1)
            t0 = time.perf_counter()
            page.goto(f"http://127.0.0.1:{srv.server_address[1]}/index.html#light=directional:0.3,0.2,0.93")
            page.wait_for_function("document.title === 'ready' || document.title.startsWith('error')", timeout=600000)
            s = page.evaluate("srbfViewer.tileStats()")
            out["first_frame_s"] = round(s["firstFrameMs"] / 1000, 3)  # from the navigation's start (performance.now)
            out["first_frame_bytes"] = sum(n for path, n in sent if not path.endswith(".z")) + s["firstFrameBytes"]
            out["first_frame_level"] = len(json.load(open(os.path.join(folder, "bundle.json")))["tiles"]["levels"]) - 1
            page.wait_for_function(idle, timeout=600000, polling=100)
            out["first_view_s"], out["first_view_bytes"] = round(time.perf_counter() - t0, 2), total()
            out["first_view_level"], out["first_view_tiles"] = page.evaluate("[srbfViewer.tileStats().level, srbfViewer.tileStats().want]")
            m = json.load(open(os.path.join(folder, "bundle.json")))
            W, H = m["width"], m["height"]
            vw, vh = page.evaluate("[document.getElementById('canvas').width, document.getElementById('canvas').height]")
            for name, (x, y) in (("view_1to1", (W // 2 - vw // 2, H // 2 - vh // 2)), ("pan", (W // 2 + vw - vw // 2, H // 2 - vh // 2))):
                n0, t1 = total(), time.perf_counter()
                page.evaluate(f"srbfViewer.setView(1, {-x}, {-y})")
                page.wait_for_function(idle, timeout=600000, polling=100)
                st = page.evaluate("srbfViewer.tileStats()")
                out[name] = {"s": round(time.perf_counter() - t1, 2), "bytes": total() - n0, "tiles": st["want"], "level": st["level"]}
            out["fps_1to1"] = round(page.evaluate("srbfViewer.benchmark(10)"), 2)
            b.close()
    finally:
        srv.shutdown()
    return out


def frame_ms(r) -> str:
    """The relit frame's time that ``srbf relight`` prints ("relit in X ms"), from a step's stderr."""
    m = re.search(r"relit in ([\d.]+) ms", (r or {}).get("stderr_tail", ""))
    return f"{float(m.group(1)):.0f} ms" if m else "–"


def print_tables(rows) -> None:
    """The README's two tables (markdown) from a record's rows, smallest first."""
    rows = sorted(rows, key=lambda r: r["megapixels"])
    g = lambda r: f"{r['seconds']:.0f} s, {r['peak_rss_bytes'] / 2**30:.2f} GiB" if r and "seconds" in r else "–"  # noqa: E731
    mb = lambda n: f"{n / 1e6:.1f} MB" if n is not None else "–"  # noqa: E731
    print("| size | Mpx | render | export lp | import lp | encode k = 25 | encode k = 49 | decode |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        enc = [f"{g(r.get(f'encode_k{k}'))} ({mb(r[f'encode_k{k}']['file_bytes'])})" if f"encode_k{k}" in r else "–" for k in (25, 49)]
        print(f"| {r['size']} | {r['megapixels']} | {g(r.get('render'))} | {g(r.get('export_lp'))} | {g(r.get('import_lp'))} | "
              f"{enc[0]} | {enc[1]} | {g(r.get('decode'))} |")
    print()
    print("| size | encode --tiled, k = 25 | relight 1920×1080 region | relight whole, level | export-web --tiles u8 | "
          "first frame | first view | 1:1 view | pan | fps at 1:1 |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        if "encode_k25_tiled" not in r:
            continue
        v, e = r.get("viewer_u8") or {}, r.get("export_web_tiles_u8")
        vp, ov = r.get("viewport"), r.get("overview")
        cell = lambda x: f"{x['s']:.1f} s, {mb(x['bytes'])} ({x['tiles']} tiles, level {x['level']})" if x else "–"  # noqa: E731
        print(f"| {r['size']} | {g(r['encode_k25_tiled'])} ({mb(r['encode_k25_tiled']['file_bytes'])}) | "
              f"{frame_ms(vp)} a frame; {g(vp)} ({mb(vp['chunk_bytes_read']) if vp else '–'} read) | "
              f"{frame_ms(ov)} a frame; {g(ov)} ({ov['args'][-1] if ov else '–'}; {mb(ov['chunk_bytes_read']) if ov else '–'} read) | "
              f"{g(e)}, {mb(e['bytes']) if e else '–'} | "
              f"{v.get('first_frame_s', '–')} s, {mb(v.get('first_frame_bytes'))} | "
              f"{v.get('first_view_s', '–')} s, {mb(v.get('first_view_bytes'))} (level {v.get('first_view_level', '–')}) | "
              f"{cell(v.get('view_1to1'))} | {cell(v.get('pan'))} | {v.get('fps_1to1', '–')} |")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", nargs="+", default=["2048x2048", "4096x3072", "5792x4344", "8192x6144"])
    ap.add_argument("--grid", default="6x8", help="light grid (default 6x8: 48 lights)")
    ap.add_argument("--ks", nargs="+", type=int, default=[25])
    ap.add_argument("--memory", default="4G")
    ap.add_argument("--bpp", type=float, default=0.05)
    ap.add_argument("--data", default=os.path.join(ROOT, "data", "scaling"))
    ap.add_argument("--scene", default=os.path.join(ROOT, "scenes", "ding.xml"))
    ap.add_argument("--quality", action="store_true", help="also encode the first size in memory and compare PSNR")
    ap.add_argument("--keep", action="store_true", help="keep the imported capture, decoded images and files")
    ap.add_argument("--tiled", action="store_true", help="encode bitstream 3 (--tiled) and time relighting a 1920x1080 viewport "
                                                         "(--region) and the whole image at the level that fits 2048 px (--level)")
    ap.add_argument("--only", nargs="+", default=None, help="steps to run (render export encode decode viewport web); default all")
    ap.add_argument("--web-maps", nargs="+", default=["u8", "f16"], choices=["u8", "f16"], help="the web step's tile encodings")
    ap.add_argument("--json", help="write the record here")
    ap.add_argument("--table", action="store_true", help="print the tables of --json's record and stop")
    a = ap.parse_args(argv)
    if a.table:
        with open(a.json) as f:
            print_tables(json.load(f)["rows"])
        return 0
    py = sys.executable
    rows = []
    old = {}
    if a.json and os.path.isfile(a.json):
        with open(a.json) as f:
            old = {r["size"]: r for r in json.load(f).get("rows", [])}
    for size in a.sizes:
        W, H = map(int, size.split("x"))
        d = os.path.join(a.data, f"ding_{size}")
        print(f"{size} ({W * H / 1e6:.1f} Mpx):", file=sys.stderr, flush=True)
        row = dict(old.get(size) or {}) if a.only else {}
        row.update({"size": size, "megapixels": round(W * H / 1e6, 2), "grid": a.grid})
        run = (lambda step: a.only is None or step in a.only)  # noqa: E731
        if a.only and "render" not in a.only and os.path.isfile(os.path.join(d, "manifest.json")):
            pass  # the dataset as it is, its render time the record's
        elif os.path.isfile(os.path.join(d, "manifest.json")):  # there already: its render time is the record's, if any
            row["render"] = (old.get(size) or {}).get("render") or {"note": "the dataset was there already: its render was not timed"}
            timed([py, "-m", "pipeline", "render", a.scene, "-o", d, "--grid", a.grid, "--size", size, "--spp", "1"])  # finishes it
        else:
            row["render"] = timed([py, "-m", "pipeline", "render", a.scene, "-o", d, "--grid", a.grid, "--size", size, "--spp", "1"], log=True)
        cap, imp = d + "_lp", d + "_imported"
        if run("export"):
            row["export_lp"] = timed([py, "-m", "pipeline", "export", "lp", d, "-o", cap], log=True)
            row["import_lp"] = timed([py, "-m", "pipeline", "import", "lp", os.path.join(cap, "dirs.lp"), "-o", imp], log=True)
        if not a.keep:
            shutil.rmtree(cap, ignore_errors=True)
            shutil.rmtree(imp, ignore_errors=True)
        tag = "_tiled" if a.tiled else ""
        for k in a.ks if run("encode") else []:
            f = os.path.join(a.data, f"ding_{size}_k{k}{tag}.srbf")
            r = timed([py, "-m", "srbf", "encode", d, "-o", f, "--k", k, "--bpp", a.bpp, "--memory", a.memory, *(["--tiled"] if a.tiled else [])],
                      log=True)
            r["file_bytes"] = os.path.getsize(f)
            row[f"encode_k{k}{tag}"] = r
        f = os.path.join(a.data, f"ding_{size}_k{a.ks[0]}{tag}.srbf")
        out = os.path.join(a.data, f"ding_{size}_decoded")
        if run("decode"):
            row[f"decode{tag}"] = timed([py, "-m", "srbf", "decode", f, "-o", out, "--memory", a.memory], log=True)
        shutil.rmtree(out, ignore_errors=True)
        if a.tiled and run("viewport"):  # a 1920x1080 view at the centre, and the whole image at the level that fits 2048 px
            vw, vh = min(1920, W), min(1080, H)
            view = f"{(W - vw) // 2},{(H - vh) // 2},{vw},{vh}"
            lev = next(lv for lv in range(13) if -(-W // (1 << lv)) <= 2048)
            for name, extra in (("viewport", ["--region", view]), ("overview", ["--level", lev])):
                o = os.path.join(a.data, f"{name}.exr")
                r = timed([py, "-m", "srbf", "relight", f, "--direction", "0.3,0.2,0.93", "-o", o, *extra], log=True)
                r["chunk_bytes_read"] = _bytes_needed(f, view if name == "viewport" else None, lev if name == "overview" else 0)
                r["args"] = [str(x) for x in extra]
                row[name] = r
                os.remove(o)
        if a.tiled and run("web"):  # export-web --tiles (u8 and f16) and the page's first frame, first view, pan
            for enc in a.web_maps:
                web = os.path.join(a.data, f"web_{enc}")
                shutil.rmtree(web, ignore_errors=True)
                r = timed([py, "-m", "srbf", "export-web", f, "-o", web, "--tiles", "--maps", enc], log=True)
                r["bytes"] = sum(os.path.getsize(os.path.join(web, n)) for n in os.listdir(web))
                r["files"] = len(os.listdir(web))
                row[f"export_web_tiles_{enc}"] = r
                if enc == "u8":
                    row["viewer_u8"] = viewer_timings(web)
                    print(f"  viewer: {row['viewer_u8']}", file=sys.stderr, flush=True)
                shutil.rmtree(web, ignore_errors=True)
        if a.quality and size == a.sizes[0]:  # the same encode forced out of core (--memory 1G): its time and its PSNR
            fo = os.path.join(a.data, f"ding_{size}_k{a.ks[0]}_outofcore.srbf")
            row["encode_out_of_core"] = timed([py, "-m", "srbf", "encode", d, "-o", fo, "--k", a.ks[0], "--bpp", a.bpp, "--memory", "1G"], log=True)
            row["encode_out_of_core"]["file_bytes"] = os.path.getsize(fo)
            for name, path in (("psnr_db", f), ("psnr_db_out_of_core", fo)):
                p = subprocess.run([py, "-m", "srbf", "eval", path, d, "--json"], capture_output=True, text=True, cwd=ROOT)
                row[name] = round(json.loads(p.stdout)["psnr_db"], 3)
            print(f"  PSNR {row['psnr_db']} dB; forced out of core {row['psnr_db_out_of_core']} dB", file=sys.stderr)
        rows.append(row)
        if a.json:
            os.makedirs(os.path.dirname(os.path.abspath(a.json)), exist_ok=True)
            with open(a.json + ".tmp", "w") as fh:
                json.dump({"memory": a.memory, "bpp": a.bpp, "ks": a.ks, "rows": rows + [r for s, r in old.items() if s not in [x["size"] for x in rows]]}, fh, indent=1)
            os.replace(a.json + ".tmp", a.json)
    print_tables(rows + [r for sz, r in old.items() if sz not in [x["size"] for x in rows]])
    return 0


if __name__ == "__main__":
    sys.exit(main())
