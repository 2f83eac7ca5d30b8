"""The figures and the energy table of docs/elliptical.md §3: how the lobes move with the
cross-section's aspect and the fiber's orientation (the simulator, nothing modelled).

    .venv/bin/python scripts/elliptical_figures.py [--rays 4e6] [--out docs/img]

One material (eta 1.55, beta 0.08, alpha -2 deg, mu_a 0 and 0.5; theta_i 0.5) at aspect
1, 0.85, 0.7, 0.55 x phi_i 0, pi/4, pi/2, uniform: writes elliptical_latlong.png (the sum of the
lobes, one colour scale), elliptical_azimuth.png (TT's and TRT's power per unit phi, integrated over
theta_o) and prints the lobe energies as a Markdown table. ~1 min on 2 cores at the default rays.
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import fiberlab as fl  # noqa: E402
from fiberlab.analysis.figures import colorbar, draw_latlong, label_axes, write_figure  # noqa: E402
from fiberlab.grid import LatLong  # noqa: E402

ASPECTS = (1.0, 0.85, 0.7, 0.55)
ORIENTATIONS = ((0.0, "φi = 0"), (math.pi / 4, "φi = π/4"), (math.pi / 2, "φi = π/2"), ("uniform", "uniform"))
FIBER = fl.Fiber(eta=1.55, beta=0.08, alpha=fl.deg(-2), mu_a=[0.0, 0.5])
THETA_I = 0.5
RES = (360, 90)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rays", type=float, default=4e6)
    ap.add_argument("--out", type=Path, default=Path("docs/img"))
    a = ap.parse_args()
    rays = int(a.rays)
    g = LatLong(*RES)
    sims = {}
    for asp in ASPECTS:
        for ph, _ in ORIENTATIONS:
            sims[asp, ph] = fl.simulate(FIBER.with_(aspect=asp), THETA_I, rays=rays, seed=7, phi_i=ph, resolution=RES)
            print(f"aspect {asp:g} phi_i {ph}: {sims[asp, ph].attrs['seconds']:.1f} s", flush=True)

    # lat-long images of the sum of the lobes at mu_a = 0
    fig, axes = plt.subplots(len(ASPECTS), len(ORIENTATIONS), figsize=(12, 8.4), constrained_layout=True,
                             squeeze=False)
    vmax = max(float(s["S"].isel(mu_a=0).sum("lobe").max()) for s in sims.values())
    for i, asp in enumerate(ASPECTS):
        for j, (ph, name) in enumerate(ORIENTATIONS):
            img = sims[asp, ph]["S"].isel(mu_a=0).sum("lobe").values
            im = draw_latlong(axes[i, j], img, vmax, 0.4, f"aspect {asp:g}, {name}", fontsize=8)
    label_axes(axes, fontsize=8)
    colorbar(fig, im, axes, label="S [1/sr] (all lobes, μa = 0)", fontsize=8)
    fig.suptitle(f"simulated S of an elliptical fiber: η 1.55, β 0.08, α −2°, θi {THETA_I}, {rays:.2g} rays "
                 "(colour S^0.4, one scale); φ = φo − φi", fontsize=10)
    print("wrote", write_figure(fig, a.out / "elliptical_latlong.png"))

    # azimuthal profiles of TT and TRT: power per unit phi (integrated over theta_o)
    d_phi = 2 * math.pi / RES[0]
    fig, axes = plt.subplots(2, len(ORIENTATIONS), figsize=(12, 5.6), constrained_layout=True, sharex=True,
                             squeeze=False)
    for j, (ph, name) in enumerate(ORIENTATIONS):
        for i, lobe in enumerate(("TT", "TRT")):
            ax = axes[i, j]
            for asp in ASPECTS:
                S = sims[asp, ph]["S"].sel(lobe=lobe).isel(mu_a=0).values
                prof = (S * g.solid_angle[:, None]).sum(axis=0) / d_phi
                ax.plot(sims[asp, ph].phi.values, prof,
                        lw=1.0, label=f"aspect {asp:g}")
            ax.set_title(f"{lobe}, {name}", fontsize=9)
            ax.set_yscale("log")
            ax.set_ylim(1e-3, None)
            ax.tick_params(labelsize=7)
            if j == 0:
                ax.set_ylabel("power per unit φ [1/rad]", fontsize=8)
            if i == 1:
                ax.set_xlabel("φ = φo − φi [rad]", fontsize=8)
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("azimuthal profiles of TT and TRT by aspect and orientation (simulated, μa = 0)", fontsize=10)
    print("wrote", write_figure(fig, a.out / "elliptical_azimuth.png"))

    print("\n| aspect | φi | R | TT | TRT | TRRT | rest | loss | TT at μa 0.5 |")
    print("|---|---|---|---|---|---|---|---|---|")
    for asp in ASPECTS:
        for ph, name in ORIENTATIONS:
            s = sims[asp, ph]
            e = s["energy"].isel(mu_a=0).values
            print(f"| {asp:g} | {name.replace('φi = ', '')} | " + " | ".join(f"{v:.4f}" for v in e)
                  + f" | {float(s['loss'].isel(mu_a=0)):.4f} | {float(s['energy'].sel(lobe='TT').isel(mu_a=1)):.4f} |")


if __name__ == "__main__":
    main()
