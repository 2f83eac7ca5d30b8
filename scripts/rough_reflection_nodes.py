"""The derived R lobe's peak rule (lobes/rough_reflection.py) against dense quadratures: node count
against error (docs/fiberlab2026.md §2.5 prints this script's tables).

    .venv/bin/python scripts/rough_reflection_nodes.py [--nodes 3,4,5,6,8] [--scale 1.5]

Table 1: relative L1 over the sphere (200 x 400 points, cos theta_o weights) of the float32 rule
against the float64 equal-step rule with 2048 steps over the arc. Table 2: the rule's integral over
the sphere (1200 x 800 points, equal in sin theta_o and phi) relative to the R energy integrated
over the tracer's own variables (rough_reflection_energy), and that energy against a simulation of
10^6 paths (its standard error in brackets).
"""
from __future__ import annotations

import argparse
import math

import numpy as np

import fiberlab as fl
from fiberlab import backend
from fiberlab.lobes.rough_reflection import rough_reflection, rough_reflection_energy, rough_reflection_reference

CASES = [(1.55, 0.3, 4.0, 1.0, "beckmann"), (1.55, 0.15, 0.0, 1.0, "beckmann"), (1.55, 0.04, -2.0, 0.5, "beckmann"),
         (1.165, 0.02, -2.0, 0.75, "beckmann"), (1.55, 0.01, -4.0, 1.2, "beckmann"), (1.55, 0.0025, 2.0, 0.3, "beckmann"),
         (1.55, 0.3, 2.0, 1.4, "ggx"), (1.55, 0.04, -2.0, 0.5, "ggx")]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--nodes", default="3,4,5,6,8")
    ap.add_argument("--scale", type=float, default=1.5)
    args = ap.parse_args()
    nodes = [int(x) for x in args.nodes.split(",")]
    mod = backend.arrays("llvm")
    F, F64 = mod.Float, mod.Float64
    th = -0.5 * math.pi + (np.arange(200) + 0.5) * math.pi / 200
    ph = -math.pi + (np.arange(400) + 0.5) * 2 * math.pi / 400
    T, P = np.meshgrid(th, ph, indexing="ij")
    w = np.cos(T).ravel()
    s = (np.arange(1200) + 0.5) / 1200 * 2 - 1
    T2, P2 = np.meshgrid(np.arcsin(s), -math.pi + (np.arange(800) + 0.5) / 800 * 2 * math.pi, indexing="ij")
    dw = (2.0 / 1200) * (2 * math.pi / 800)
    print(f"width scale {args.scale}")
    print("| eta, beta, alpha, theta_i, D | " + " | ".join(f"L1, {n} nodes" for n in nodes) + " | "
          + " | ".join(f"energy, {n}" for n in nodes) + " | R energy (tracer's variables) | simulator (1e6 paths) |")
    print("|---" * (2 * len(nodes) + 3) + "|")
    for eta, beta, ad, ti, dist in CASES:
        a = math.radians(ad)
        ref = np.asarray(rough_reflection_reference(F64(np.full(T.size, ti)), F64(T.ravel()), F64(P.ravel()), eta, beta, a,
                                                    dist, nodes=2048), dtype=np.float64)
        l1 = []
        en = []
        exact = rough_reflection_energy(F64, ti, eta, beta, a, dist)
        for n in nodes:
            v = np.asarray(rough_reflection(F(np.full(T.size, ti)), F(T.ravel()), F(P.ravel()), eta, beta, a, dist, nodes=n,
                                            width_scale=args.scale), dtype=np.float64)
            l1.append((np.abs(v - ref) * w).sum() / (ref * w).sum())
            v2 = np.asarray(rough_reflection(F(np.full(T2.size, ti)), F(T2.ravel()), F(P2.ravel()), eta, beta, a, dist,
                                             nodes=n, width_scale=args.scale), dtype=np.float64)
            en.append(v2.sum() * dw / exact - 1.0)
        sim = fl.simulate(fl.Fiber(eta=eta, beta=beta, alpha=a, mu_a=[0.0], microfacets=dist), ti, rays=1_000_000,
                          seed=2718, resolution=(4, 2))
        e_sim = float(sim["energy"].sel(lobe="R").values[0])
        se = float(sim["energy_stderr"].sel(lobe="R").values[0])
        print(f"| {eta:g}, {beta:g}, {ad:+g}°, {ti:g}, {dist} | " + " | ".join(f"{x:.4f}" for x in l1) + " | "
              + " | ".join(f"{x:+.4f}" for x in en) + f" | {exact:.5f} | {e_sim:.5f} ({se:.5f}) |", flush=True)


if __name__ == "__main__":
    main()
