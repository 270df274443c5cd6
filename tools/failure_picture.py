"""Where each representation fails: the first-level fits (raw maps, no coding) of a
dataset without every n-th light, relit at the held-out light of lowest elevation (or
``--light I``), side by side with the reference and |error| x 4 below.

    python tools/failure_picture.py data/icon --light 24 -o docs/figures/failures_icon.png
    python tools/failure_picture.py data/cat --hold-out 4 --bases ptm:6 hsh:9 sh:9 srbf:9 -o docs/figures/failures_cat.png

Prints the PSNR (clamped, docs/design.md §2) of each column.  The linear bases only
(``srbf.fit``); the neural representation's failures are in ``srbf bench relit
--picture``'s pictures.
"""
from __future__ import annotations

import argparse
import math
import sys

import numpy as np

import srbf
from srbf.bench.report import save_figure
from srbf.io.colour import to_srgb8


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("dataset")
    p.add_argument("-o", "--output", required=True, help="PNG")
    p.add_argument("--hold-out", type=int, default=8)
    p.add_argument("--light", type=int, default=None, help="dataset index of the held-out light to show")
    p.add_argument("--bases", nargs="+", default=["ptm:6", "hsh:16", "srbf:49"], help="NAME:K, fitted in this order")
    a = p.parse_args(argv)
    ds = srbf.read_dataset(a.dataset)
    keep, held = ds.held_out_split(a.hold_out)
    held = np.asarray(held)
    D = ds.directions
    i = int(held[np.argmin(D[held] @ ds.frame.pole)]) if a.light is None else a.light
    if i not in held:
        sys.exit(f"{a.output}: light {i} is not held out (every {a.hold_out}th from 0)")
    ref = ds.load_image(i)
    train = ds.subset(keep)
    elev = math.degrees(math.asin(float(np.clip(D[i] @ ds.frame.pole, -1, 1))))
    cols = [(f"reference, light {i}\n{elev:.1f}° elevation (held out)", ref)]
    for spec in a.bases:
        name, k = spec.split(":")
        r = srbf.fit(train, basis=name, k=int(k))
        img = srbf.reconstruct(r, D[i : i + 1])[0]
        mse = float(np.mean((np.clip(img, 0, 1) - np.clip(ref, 0, 1)) ** 2))
        psnr = -10 * math.log10(max(mse, 1e-20))
        print(f"{name} k={k}: {psnr:.2f} dB")
        cols.append((f"{name} k={k} (first level)\n{psnr:.2f} dB", img))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, len(cols), figsize=(2.6 * len(cols) * max(1.0, ds.width / ds.height), 5.6), squeeze=False)
    for j, (title, img) in enumerate(cols):
        ax[0, j].imshow(to_srgb8(img))
        ax[0, j].set_title(title, fontsize=8)
        if j:
            ax[1, j].imshow(np.clip(np.abs(np.clip(img, 0, 1) - np.clip(ref, 0, 1)).mean(-1) * 4, 0, 1), cmap="magma", vmin=0, vmax=1)
            ax[1, j].set_title("|error| x4", fontsize=8)
    for x in ax.ravel():
        x.axis("off")
    fig.tight_layout()
    save_figure(fig, a.output)
    return 0


if __name__ == "__main__":
    sys.exit(main())
