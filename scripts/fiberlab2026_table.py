"""fiberlab2026's energy table: its build time and its accuracy at several paths per node
(docs/fiberlab2026.md §1.1 prints this script's numbers).

    .venv/bin/python scripts/fiberlab2026_table.py [--rays 2e5,1e5,5e4] [--ref-rays 1e6]

For every material (η 1.55; β 0.0025 / 0.02 / 0.3; α 0 / ±4°; Beckmann and GGX; μa 0, 0.12, 0.5):

* **build**: wall and CPU seconds of ``build_table(fiber, rays=N)`` (every node in
  one wavefront), after a warm-up that compiles both distributions' kernels (the compilation is a
  once-per-process cost, printed separately);
* **accuracy**: the table's exact lobe energies E_p(θi) at the paper grid's θi (between the nodes)
  against an independent simulation there (``--ref-rays`` paths, seed 7000 + index): how many lobes
  holding >= 1e-3 are within the issue's 10 % + 2e-3, and the largest |difference| / tolerance;
* **noise**: at the nodes, the tables of N and of the largest N differ by their Monte Carlo noise
  only (independent strata): the largest |difference| in units of the two tables' combined
  standard error (about 4 for ~2,000 Gaussian comparisons); the largest change of TT's and TRT's
  theta_o mean (in units of the lobe's std) and of their std (relative), the fitted geometry's
  inputs; and the largest relative standard error of a lobe holding >= 3 % of the power (§1.1's
  formula: sqrt((1 - f) / (f N)) where the path weights are tame).
"""
from __future__ import annotations

import argparse
import math
import resource
import time

import numpy as np

import fiberlab as fl
from fiberlab.grid import LOBES
from fiberlab.tables.fiberlab2026 import build_table
from fiberlab.simulator import simulate_incidences
from fiberlab.suite.grid import PAPER_VALUES

MU_A = (0.0, 0.12, 0.5)
LOBE_MIN, REL, ABS = 1e-3, 0.10, 2e-3


def materials():
    return [(beta, alpha, mf) for mf in ("beckmann", "ggx") for beta in (0.0025, 0.02, 0.3)
            for alpha in (0.0, -4.0, 4.0)]


def cpu_seconds() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rays", default="2e5,1e5,5e4", help="paths per node, comma-separated (the first is the reference for the noise check)")
    ap.add_argument("--ref-rays", type=float, default=1e6)
    args = ap.parse_args()
    counts = [int(float(x)) for x in args.rays.split(",")]
    thetas = list(PAPER_VALUES["theta_i"])
    t0, c0 = time.perf_counter(), cpu_seconds()
    for mf in ("beckmann", "ggx"):
        build_table(fl.Fiber(eta=1.55, beta=0.1, alpha=0.03, microfacets=mf), rays=1000, nodes=[0, 1])
    print(f"kernel compilation (both distributions, once per process): {time.perf_counter() - t0:.2f} s wall, "
          f"{cpu_seconds() - c0:.2f} s CPU")
    summary = {n: dict(ok=0, cases=0, worst=0.0, z=0.0, wall=[], cpu=[], se=0.0, moments=[], moments_f=[])
               for n in counts}
    for beta, alpha, mf in materials():
        fib = fl.Fiber(eta=1.55, beta=beta, alpha=fl.deg(alpha), microfacets=mf, mu_a=list(MU_A))
        ref = simulate_incidences(fib, thetas, rays=int(args.ref_rays), seeds=[7000 + k for k in range(len(thetas))],
                                  resolution=(4, 2))
        e_ref = ref["energy"].values.transpose(1, 2, 0)                         # (lobe, mu, theta)
        tables = {}
        cells = []
        for n in counts:
            t0, c0 = time.perf_counter(), cpu_seconds()
            tab = build_table(fib, rays=n)
            wall, cpu = time.perf_counter() - t0, cpu_seconds() - c0
            tables[n] = tab
            s = summary[n]
            s["wall"].append(wall)
            s["cpu"].append(cpu)
            e = tab.at(thetas)
            held = e_ref >= LOBE_MIN
            ratio = np.abs(e - e_ref)[held] / (REL * e_ref + ABS)[held]
            s["ok"] += int((ratio <= 1.0).sum())
            s["cases"] += int(held.sum())
            s["worst"] = max(s["worst"], float(ratio.max()))
            big = tab.energy >= 0.03
            s["se"] = max(s["se"], float((tab.stderr[big] / tab.energy[big]).max()))
            if n != counts[0]:
                a, b = tab, tables[counts[0]]
                sel = (b.energy >= LOBE_MIN) & (a.stderr > 0) & (b.stderr > 0)
                z = np.abs(a.energy - b.energy)[sel] / np.hypot(a.stderr, b.stderr)[sel]
                s["z"] = max(s["z"], float(z.max()))
                # the fitted geometry's inputs: TT and TRT theta_o moments, relative to the lobe's std
                for li in (1, 2):
                    both = np.isfinite(a.profile_mean[li]) & np.isfinite(b.profile_mean[li])
                    if both.any():
                        d_mean = np.abs(a.profile_mean[li] - b.profile_mean[li])[both] / b.profile_std[li][both]
                        d_std = np.abs(a.profile_std[li] / b.profile_std[li] - 1.0)[both]
                        f = b.energy[li].mean(axis=0)[both]
                        s["moments"] += list(np.maximum(d_mean, d_std))
                        s["moments_f"] += list(f)
            cells.append(f"N={n:.0e}: {wall:.2f} s ({cpu:.2f} CPU), {int((ratio <= 1).sum())}/{int(held.sum())} ok, "
                         f"worst {ratio.max():.2f}")
        print(f"beta {beta:<6} alpha {alpha:+.0f} {mf:8} ({tables[counts[0]].theta.size} nodes): " + "; ".join(cells), flush=True)
    print()
    print("| paths per node | build, median (max) wall s | CPU s median | lobe energies within 10 % + 2e-3 | "
          "worst |diff| / tol | max |table - first table| / sigma | TT, TRT theta_o moments vs first table: "
          "median, max (max where f >= 0.01) | max rel. stderr (f >= 0.03) |")
    print("|---|---|---|---|---|---|---|---|")
    for n in counts:
        s = summary[n]
        z = "—" if n == counts[0] else f"{s['z']:.2f}"
        m, f = np.asarray(s["moments"]), np.asarray(s["moments_f"])
        mom = "—" if n == counts[0] else f"{np.median(m):.3f}, {m.max():.3f} ({m[f >= 0.01].max():.3f})"
        print(f"| {n:.0e} | {np.median(s['wall']):.2f} ({max(s['wall']):.2f}) | {np.median(s['cpu']):.2f} | "
              f"{s['ok']} / {s['cases']} | {s['worst']:.2f} | {z} | {mom} | {100 * s['se']:.2f} % |")


if __name__ == "__main__":
    main()
