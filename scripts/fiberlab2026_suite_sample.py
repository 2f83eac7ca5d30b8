"""fiberlab2026 alone on the suite's stratified sample of a paper-grid store, read-only: the 20 traces
of ``fiberlab.tools.bench``'s GRID_SAMPLE (all 14 mu_a), scored by the suite's own metrics
(``fiberlab.analysis.metrics.model_metrics``), medians over the cases the suite's report counts (the
simulated lobe holds >= 1e-3). Nothing is written into the store; ``--out`` keeps this run's numbers
and, beside them, the store's own metrics of every model where it has them (npz: checkout, stored,
noise, energy).

    .venv/bin/python scripts/fiberlab2026_suite_sample.py paper.zarr --out fl2026_suite.npz
"""
from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np

from fiberlab.analysis.measures import LOBES_TOTAL, MEASURES
from fiberlab.analysis.metrics import model_metrics
from fiberlab.suite import store as st
from fiberlab.suite.grid import SuiteGrid
from fiberlab.tools.bench import GRID_SAMPLE

LOBES = ("R", "TT", "TRT", "total")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("store")
    ap.add_argument("--out", required=True)
    ap.add_argument("--max-supersample", type=int, default=4)
    args = ap.parse_args()
    ds = st.open_store(args.store)
    grid = SuiteGrid.from_json(json.dumps(st.store_grid(args.store)))
    rel = MEASURES.index("rel_l1")
    models = list(ds.model.values)
    checkout, stored, noise, energy = [], [], [], []
    t0 = time.perf_counter()
    for eta, beta, alpha_deg, theta_i, _ in GRID_SAMPLE:
        index = grid.nearest_task(eta, beta, math.radians(alpha_deg), theta_i).index
        sim = st.task_simulation(args.store, index)
        m = model_metrics(sim, models=["fiberlab2026"], max_supersample=args.max_supersample)
        checkout.append(m.sel(model="fiberlab2026").transpose("measure", "mu_a", "lobe_total").values[rel])
        cell = ds.isel(eta=index[0], beta=index[1], alpha=index[2], theta_i=index[3])
        stored.append(cell["metrics"].transpose("model", "measure", "mu_a", "lobe_total").values[:, rel])
        noise.append(cell["noise"].transpose("measure", "mu_a", "lobe_total").values[rel])
        e = cell["energy"].transpose("mu_a", "lobe").values
        energy.append(np.concatenate([e, e.sum(axis=1, keepdims=True)], axis=1))
        print(f"{sim.attrs.get('eta', eta):.3f} {beta:g} {alpha_deg:+g} {theta_i:g}: done "
              f"({time.perf_counter() - t0:.0f} s)", flush=True)
    checkout, stored, noise, energy = map(np.array, (checkout, stored, noise, energy))
    np.savez(args.out, checkout=checkout, stored=stored, noise=noise, energy=energy, models=np.array(models))
    L = list(LOBES_TOTAL)
    held = energy >= 1e-3
    print(f"{len(GRID_SAMPLE)} traces x 14 mu_a; relative L1 median (mean) where the simulated lobe holds >= 1e-3 "
          f"(the suite report's cases); the store's metrics: {int(np.isfinite(stored[:, -1, :, -1]).any(axis=1).sum())} "
          f"of these traces filled")
    print("| model | " + " | ".join(f"{l} median (mean)" for l in LOBES) + " |")
    print("|---|" + "---|" * len(LOBES))
    cells = []
    for l in LOBES:
        li = L.index(l)
        x = checkout[..., li][held[..., li] & np.isfinite(checkout[..., li])]
        cells.append(f"{np.median(x):.3f} ({np.mean(x):.3f}), {x.size} cases" if x.size else "-")
    print("| fiberlab2026 (this checkout) | " + " | ".join(cells) + " |")
    print(f"seconds: {time.perf_counter() - t0:.0f}")


if __name__ == "__main__":
    main()
