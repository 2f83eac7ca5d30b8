"""huang2022 against the simulator on a spread of the paper's grid, both microfacet distributions.

    .venv/bin/python scripts/huang2022_accuracy.py [--rays 4e6] [--quick] [--aspect A --phi-i 0,0.785,uniform]

For every setting (beta, alpha, theta_i, distribution; eta 1.55; mu_a 0, 0.25, 1) it traces two
independent half simulations (seeds 0 and 1) with the same distribution, and prints

* R rel-L1: the relative L1 of huang2022's R lobe against the combined simulation, and the noise
  floor (the relative L1 of one half against the other); the acceptance is
  rel-L1 <= 0.05 + 2 noise;
* per lobe and mu_a the energy of the model and of the simulation, and whether the model is within
  10 % + 2e-3 of it where the simulation holds >= 1e-3 of the power;
* the white furnace of the model (sum of its lobe energies at mu_a = 0; the simulation's loss is
  physical, the goal is <= 1 + 1e-3);
* the same energy errors and R rel-L1 of nonsep, deon2011 and chiang2016 (Beckmann settings), for
  comparison.

``--aspect`` (< 1) runs every setting on that elliptical fiber at each orientation of ``--phi-i``
(radians from the major axis, or "uniform"), the simulation's and the model's (docs/elliptical.md).

docs/huang2022.md records its output.
"""
from __future__ import annotations

import argparse
import math
import time

import fiberlab as fl
from fiberlab.analysis.measures import relative_l1
from fiberlab.grid import LatLong

SETTINGS = [  # (beta, alpha_deg, theta_i)
    (0.3, 2.0, 0.5), (0.3, 0.0, 1.0), (0.3, -4.0, 1.45), (0.1, 2.0, 0.0), (0.1, -2.0, 1.0),
    (0.04, 2.0, 1.25), (0.04, -4.0, 0.5), (0.02, 4.0, 0.3), (0.02, -2.0, 1.0),
]
MU = (0.0, 0.25, 1.0)
RES = (120, 60)
OTHERS = ("nonsep", "deon2011", "chiang2016")


def _supersample(beta):
    """Points per bin and axis that resolve a lobe of width ~beta (2 at beta >= 0.1, 6 at 0.02):
    with 2 x 2 points the bin averages of beta = 0.02's R lobe are 7 % off in energy."""
    return max(2, math.ceil(2.5 * (math.pi / RES[1]) / beta))


def _energy_ok(model_e, sim_e):
    if sim_e < 1e-3:
        return None
    return abs(model_e - sim_e) <= 0.1 * sim_e + 2e-3


def run(rays: float, settings, distributions, others: bool, aspect: float = 1.0, orientations=(0.0,)):
    g = LatLong(*RES)
    fails = {"R": 0, "energy": 0, "furnace": 0}
    checked = {"R": 0, "energy": 0, "furnace": 0}
    cases = [(d, s, p) for d in distributions for s in settings for p in orientations]
    for dist, (beta, alpha_deg, theta_i), phi_i in cases:
        fib = fl.Fiber(eta=1.55, beta=beta, alpha=fl.deg(alpha_deg), mu_a=list(MU), microfacets=dist,
                       aspect=aspect)
        half = int(rays // 2)
        a = fl.simulate(fib, theta_i, rays=half, seed=0, resolution=RES, phi_i=phi_i)
        b = fl.simulate(fib, theta_i, rays=half, seed=1, resolution=RES, phi_i=phi_i)
        S = 0.5 * (a["S"] + b["S"])
        E = 0.5 * (a["energy"] + b["energy"])
        t = time.time()
        model = fl.models.get("huang2022", fib)
        img = model.image(theta_i, resolution=RES, supersample=_supersample(beta), phi_i=phi_i)
        secs = time.time() - t
        sim_R = S.sel(lobe="R", mu_a=0.0).values
        rl1 = relative_l1(img["S"].sel(lobe="R", mu_a=0.0).values, sim_R, g.solid_angle)
        noise = relative_l1(a["S"].sel(lobe="R", mu_a=0.0).values, b["S"].sel(lobe="R", mu_a=0.0).values,
                            g.solid_angle)
        ok_R = rl1 <= 0.05 + 2 * noise
        checked["R"] += 1
        fails["R"] += not ok_R
        furnace = float(img["energy"].sel(mu_a=0.0).sum())
        checked["furnace"] += 1
        fails["furnace"] += furnace > 1 + 1e-3
        shape = "" if fib.is_round else f" aspect={aspect:g} phi_i={phi_i if isinstance(phi_i, str) else round(phi_i, 4)}"
        print(f"\n{dist} beta={beta} alpha={alpha_deg:+g}deg theta_i={theta_i}{shape}  (N={model.n_nodes} nodes, "
              f"image {secs:.1f} s)")
        print(f"  R rel-L1 {rl1:.4f}  noise {noise:.4f}  goal {0.05 + 2 * noise:.4f}  {'ok' if ok_R else 'FAIL'}"
              f"   furnace {furnace:.4f} (sim energy {float(E.sel(mu_a=0.0).sum()):.4f}, "
              f"loss {float(0.5 * (a['loss'] + b['loss']).sel(mu_a=0.0)):.4f})")
        for mu in MU:
            cells = []
            for lobe in fl.LOBES:
                me, se = float(img["energy"].sel(lobe=lobe, mu_a=mu)), float(E.sel(lobe=lobe, mu_a=mu))
                ok = _energy_ok(me, se)
                if ok is not None:
                    checked["energy"] += 1
                    fails["energy"] += not ok
                flag = "" if ok is None else ("" if ok else "!")
                cells.append(f"{lobe} {me:.4f}/{se:.4f}{flag}")
            print(f"  mu_a={mu:<4}  model/sim: " + "  ".join(cells))
        if others and dist == "beckmann":
            for name in OTHERS:
                m = fl.models.get(name, fib.with_(mu_a=[0.0]))
                im = m.image(theta_i, resolution=RES, supersample=_supersample(beta))
                r = relative_l1(im["S"].sel(lobe="R", mu_a=0.0).values, sim_R, g.solid_angle)
                errs = []
                for lobe in ("R", "TT", "TRT"):
                    me, se = float(im["energy"].sel(lobe=lobe, mu_a=0.0)), float(E.sel(lobe=lobe, mu_a=0.0))
                    errs.append(f"{lobe} {me:.4f}/{se:.4f}")
                print(f"  {name:<10} R rel-L1 {r:.4f}   energies mu_a=0 model/sim: " + "  ".join(errs))
    print(f"\nsummary: R rel-L1 goal met {checked['R'] - fails['R']}/{checked['R']}; lobe energies within "
          f"10 % + 2e-3 {checked['energy'] - fails['energy']}/{checked['energy']}; white furnace <= 1 + 1e-3 "
          f"{checked['furnace'] - fails['furnace']}/{checked['furnace']}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rays", type=float, default=4e6, help="rays of the simulation (two halves)")
    ap.add_argument("--quick", action="store_true", help="three settings, Beckmann only")
    ap.add_argument("--no-others", action="store_true", help="skip nonsep, deon2011, chiang2016")
    ap.add_argument("--aspect", type=float, default=1.0, help="minor / major axis of the fiber (default 1)")
    ap.add_argument("--phi-i", default="0", help="orientations of an elliptical fiber, comma-separated "
                    "(radians from the major axis, or uniform)")
    args = ap.parse_args()
    settings = SETTINGS[::4] if args.quick else SETTINGS
    dists = ("beckmann",) if args.quick else ("beckmann", "ggx")
    phis = [p if p.strip() == "uniform" else float(p) for p in args.phi_i.split(",")]
    run(args.rays, settings, dists, not args.no_others, args.aspect, phis)


if __name__ == "__main__":
    main()
