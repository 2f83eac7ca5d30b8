"""Which model tracks the ground truth on elliptical fibers: every model against the simulator on a
thinned elliptical grid (docs/elliptical.md §4).

    .venv/bin/python scripts/elliptical_accuracy.py [--rays 4e6] [--quick]

Settings: aspect 0.85, 0.7, 0.55 x phi_i 0, pi/4, pi/2, uniform x beta 0.3, 0.08 x theta_i 0.25,
0.75, 1.2 (eta 1.55, alpha -2 deg, mu_a 0 and 0.5), and the round fiber at the same beta and theta_i
for reference. Per setting two independent half simulations; per model and lobe the relative L1 of
its image against both halves together at mu_a = 0 (the halves' own relative L1 is the noise
floor), and whether each lobe energy (mu_a 0 and 0.5, where the simulation holds >= 1e-3) is
within 10 % + 2e-3. The models are the round ones as they are (a circular approximation: they read
no aspect), huang2022 on the paper's ellipse at the simulation's orientation (the twisting fiber's
average for "uniform"), and fiberlab2026, whose table on an elliptical fiber is measured on the
orientation-averaged (twisting) ellipse. Prints the medians per model, aspect and orientation
class (a fixed phi_i, or uniform). ~6 min on 2 cores at the default rays.
"""
from __future__ import annotations

import argparse
import math
import time
from collections import defaultdict

import numpy as np

import fiberlab as fl
from fiberlab.analysis.measures import relative_l1
from fiberlab.grid import LatLong

MODELS = ("nonsep", "deon2011", "chiang2016", "huang2022", "fiberlab2026")
ASPECTS = (0.85, 0.7, 0.55)
ORIENTATIONS = (0.0, math.pi / 4, math.pi / 2, "uniform")
BETAS = (0.3, 0.08)
THETAS = (0.25, 0.75, 1.2)
MU = (0.0, 0.5)
RES = (120, 60)
LOBES = ("R", "TT", "TRT")


def _supersample(beta: float) -> int:
    return max(2, math.ceil(2.5 * (math.pi / RES[1]) / beta))


def score(fiber, theta_i, phi_i, rays, models):
    """{model: ({lobe: rel-L1}, [energy ok flags])}, {lobe: noise floor}."""
    g = LatLong(*RES)
    halves = [fl.simulate(fiber, theta_i, rays=rays // 2, seed=s, phi_i=phi_i, resolution=RES) for s in (0, 1)]
    S = 0.5 * (halves[0]["S"].values + halves[1]["S"].values)
    E = 0.5 * (halves[0]["energy"].values + halves[1]["energy"].values)
    lobes = list(halves[0].lobe.values)
    floor = {l: relative_l1(halves[0]["S"].values[lobes.index(l), 0], halves[1]["S"].values[lobes.index(l), 0],
                            g.solid_angle) for l in LOBES}
    out = {}
    for name in models:
        img = fl.models.get(name, fiber).image(theta_i, resolution=RES, supersample=_supersample(fiber.beta),
                                               phi_i=phi_i)
        M, ME = img["S"].values, img["energy"].values
        rel = {l: relative_l1(M[lobes.index(l), 0], S[lobes.index(l), 0], g.solid_angle) for l in LOBES}
        ok = [abs(ME[li, c] - E[li, c]) <= 0.1 * E[li, c] + 2e-3 for li in range(len(lobes)) for c in range(len(MU))
              if E[li, c] >= 1e-3]
        out[name] = (rel, ok)
    return out, floor


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rays", type=float, default=4e6)
    ap.add_argument("--quick", action="store_true", help="beta 0.3 and theta_i 0.75 only")
    a = ap.parse_args()
    rays = int(a.rays)
    betas, thetas = ((0.3,), (0.75,)) if a.quick else (BETAS, THETAS)
    rows = defaultdict(lambda: defaultdict(list))        # (aspect, class) -> model -> [(rel, ok)]
    floors = defaultdict(list)
    t0 = time.perf_counter()
    for beta in betas:
        base = fl.Fiber(eta=1.55, beta=beta, alpha=fl.deg(-2), mu_a=list(MU))
        for theta_i in thetas:
            for aspect, orientations in [(1.0, (0.0,))] + [(asp, ORIENTATIONS) for asp in ASPECTS]:
                for phi_i in orientations:
                    res, floor = score(base.with_(aspect=aspect), theta_i, phi_i, rays, MODELS)
                    cls = "round" if aspect == 1.0 else ("uniform" if phi_i == "uniform" else "fixed")
                    for name, v in res.items():
                        rows[aspect, cls][name].append(v)
                    floors[aspect, cls].append(floor)
            print(f"beta {beta} theta_i {theta_i}: {time.perf_counter() - t0:.0f} s", flush=True)

    print(f"\nmedian rel-L1 at mu_a = 0 (R / TT / TRT), and lobe energies within 10 % + 2e-3; "
          f"{rays:.2g} rays per setting, {len(betas) * len(thetas)} (beta, theta_i) per row")
    print("\n| aspect | φi | model | R | TT | TRT | energies ok |")
    print("|---|---|---|---|---|---|---|")
    for key in sorted(rows, key=lambda k: (-k[0], k[1])):
        aspect, cls = key
        fl_ = floors[key]
        print(f"| {aspect:g} | {cls} | *noise floor* | "
              + " | ".join(f"{np.median([f[l] for f in fl_]):.3f}" for l in LOBES) + " | |")
        for name in MODELS:
            vals = rows[key][name]
            med = [np.median([v[0][l] for v in vals]) for l in LOBES]
            oks = [o for v in vals for o in v[1]]
            print(f"| {aspect:g} | {cls} | {name} | " + " | ".join(f"{m:.3f}" for m in med)
                  + f" | {100 * np.mean(oks):.0f} % of {len(oks)} |")


if __name__ == "__main__":
    main()
