"""Compile srbf's numba kernels once, at `make setup` (their cache lives beside the
sources): a tiny dataset written and read, fitted, coded as bitstreams 1, 2 and 3 and
decoded whole, by region and out of core.  A fresh clone otherwise pays ~1 minute of
compilation inside the first tests that touch each kernel."""
import os
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import srbf  # noqa: E402
from srbf.codec.large import decode_out_of_core  # noqa: E402
from srbf.model.sphere import grid_directions  # noqa: E402


def main() -> int:
    t = time.perf_counter()
    rng = np.random.default_rng(0)
    H, W = 24, 32
    dirs = grid_directions(6, 8)[0]
    with tempfile.TemporaryDirectory() as td:
        w = srbf.DatasetWriter(os.path.join(td, "ds"), {"width": W, "height": H, "pole": [0, 0, 1], "sampling": "list",
                                                         "lights": [{"direction": d.tolist()} for d in dirs]})
        for i, d in enumerate(dirs):
            w.write_image(i, (0.2 + 0.6 * max(d[2], 0) * rng.random((H, W, 3))).astype(np.float32))
        ds = srbf.read_dataset(os.path.join(td, "ds"))
        for basis, k in (("srbf", 9), ("sh", 9)):
            fit = srbf.fit(ds, basis=basis, k=k)
            for name, kw in (("v1", {"allocation": "equal"}), ("v2", {}), ("v3", {"tile": 16})):
                p = os.path.join(td, f"{basis}-{name}.srbf")
                srbf.encode(ds, p, fitted=fit, bpp=2.0, **kw)
                srbf.decode(p)
                if name != "v1":
                    srbf.decode(p, region=(3, 2, 10, 9), level=1)
                    dec = decode_out_of_core(p, scratch=td)
                    dec.maps.close()
    print(f"srbf: compiled kernels ready ({time.perf_counter() - t:.0f} s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
