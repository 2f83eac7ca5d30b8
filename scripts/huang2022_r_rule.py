"""huang2022's R on its nodes about the specular point against the converged midpoint rule: the
measured basis of the default ``r_nodes`` (docs/huang2022.md §4.1).

    .venv/bin/python scripts/huang2022_r_rule.py [--counts 8,16,24,32] [--reference 8192]

Per distribution and beta: 9 settings (theta_i 0.3, 1.0, 1.45 x alpha 0, +2, -4 deg; eta 1.55), 4000
exit directions each (half near R's cone theta_o = -theta_i, half uniform). For each node count K
(``r_nodes``) it prints the largest relative L1 of S_R over the settings against
``Huang2022.reflection_reference`` (the midpoint rule in gamma on ``--reference`` nodes), and the
largest relative error of the sum over the directions.
"""
from __future__ import annotations

import argparse
import math

import numpy as np

import fiberlab as fl

BETAS = (0.3, 0.1, 0.04, 0.02, 0.005)
SETTINGS = [(t, a) for t in (0.3, 1.0, 1.45) for a in (0.0, 2.0, -4.0)]


def directions(theta_i: float, n: int, rng) -> np.ndarray:
    w = rng.normal(size=(3, n))
    w /= np.linalg.norm(w, axis=0)
    half = n // 2
    # (kept off the axis itself, |sin theta_o| = 1, where the exit is tangent to every point)
    w[0, :half] = np.clip(-math.sin(theta_i) + 0.3 * (rng.random(half) - 0.5), -0.999, 0.999)
    w[1:, :half] *= np.sqrt((1 - w[0, :half] ** 2) / np.maximum((w[1:, :half] ** 2).sum(0), 1e-12))
    return w


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--counts", default="8,16,24,32")
    ap.add_argument("--reference", type=int, default=8192)
    a = ap.parse_args()
    counts = [int(c) for c in a.counts.split(",")]
    rng = np.random.default_rng(1)
    print(f"{'microfacets':<11} {'beta':>6}  " + "  ".join(f"K={k}: rel-L1 (sum)" for k in counts))
    for dist in ("beckmann", "ggx"):
        for beta in BETAS:
            worst = {k: [0.0, 0.0] for k in counts}
            for theta_i, alpha in SETTINGS:
                fib = fl.Fiber(eta=1.55, beta=beta, alpha=fl.deg(alpha), microfacets=dist)
                wo = directions(theta_i, 4000, rng)
                ref = fl.models.get("huang2022", fib, max_order=1, n_min=4, n_max=4).reflection_reference(
                    theta_i, wo, nodes=a.reference)
                for k in counts:
                    m = fl.models.get("huang2022", fib, r_nodes=k, max_order=1, n_min=4, n_max=4)
                    F = m.Float
                    r = np.asarray(m.lobes(F(theta_i), F(np.arcsin(wo[0])), F(np.arctan2(wo[2], wo[1])))["R"][0],
                                   dtype=np.float64)
                    worst[k][0] = max(worst[k][0], np.abs(r - ref).sum() / ref.sum())
                    worst[k][1] = max(worst[k][1], abs(r.sum() - ref.sum()) / ref.sum())
            print(f"{dist:<11} {beta:>6}  " + "  ".join(f"{worst[k][0]:.1e} ({worst[k][1]:.0e})".ljust(len(f"K={k}: rel-L1 (sum)"))
                                                   for k in counts), flush=True)


if __name__ == "__main__":
    main()
