"""huang2022's error against its own converged result as a function of the node count: the measured
basis for a node rule that follows the roughness (docs/huang2022.md "Node count").

    .venv/bin/python scripts/huang2022_nodes.py [--counts 16,32,64,128,256] [--reference 2048]

Per setting (beta x theta_i x alpha, mu_a 0.25, Beckmann) and node count N (n_min = n_max = N): the
relative L1 of each lobe's image (R, TT, TRT, 120 x 60 bins, supersample 2) against the image at the
reference count, and the lobe's energy error. Prints one line per (setting, N).
"""
from __future__ import annotations

import argparse
import math

import numpy as np

import fiberlab as fl
from fiberlab.analysis.measures import relative_l1

SETTINGS = [(b, t, a) for b in (0.04, 0.1, 0.3) for t in (0.3, 1.0) for a in (0.0, 2.0)]
LOBES = ("R", "TT", "TRT")


def image(fiber, theta_i, n):
    m = fl.models.get("huang2022", fiber, n_min=n, n_max=max(n, 4))
    return m.image(theta_i, resolution=(120, 60), supersample=2)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--counts", default="16,32,64,128,256")
    ap.add_argument("--reference", type=int, default=2048)
    a = ap.parse_args()
    counts = [int(c) for c in a.counts.split(",")]
    for beta, theta_i, alpha in SETTINGS:
        fib = fl.Fiber(eta=1.55, beta=beta, alpha=fl.deg(alpha), mu_a=0.25)
        ref = image(fib, theta_i, a.reference)
        rule = int(min(max(math.ceil(math.pi / (0.5 * beta)), 256), 2048))
        for n in counts:
            img = image(fib, theta_i, n)
            parts = []
            for lobe in LOBES:
                x, y = img["S"].sel(lobe=lobe).values[0], ref["S"].sel(lobe=lobe).values[0]
                e, er = float(img["energy"].sel(lobe=lobe)[0]), float(ref["energy"].sel(lobe=lobe)[0])
                parts.append(f"{lobe} L1 {relative_l1(x, y, fl.grid.LatLong(120, 60).solid_angle):.4f} "
                             f"dE {(e - er) / max(er, 1e-12):+.4f}")
            print(f"beta {beta:<5} theta_i {theta_i:<4} alpha {alpha:+.0f}  N {n:<5} (today's rule {rule}):  "
                  + "   ".join(parts), flush=True)


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
