"""huang2022 on the paper's ellipse, scored on an elliptical suite store's simulations.

    .venv/bin/python scripts/elliptical_suite_huang2022.py STORE [--part K/N]

For every done task of STORE (``fiberlab suite run --grid elliptical``) it images huang2022 at the
task's aspect and orientation (``image_bins``, the suite's metrics: ``fl.metrics``) and prints per
(aspect, phi_i): the median relative L1 of R, TT and TRT where the simulation puts >= 1e-3 of the
power into the lobe, the fraction of those lobe energies within 10 % + 2e-3, and how many tasks meet
huang2022's R goal of the circle, R rel-L1 <= 0.05 + 2 x the task's noise floor
(docs/huang2022.md §3). ``--part K/N`` scores every N-th task from the K-th (run N processes and
concatenate their ``--json`` outputs with ``--merge``).
"""
from __future__ import annotations

import argparse
import json
import time
from collections import defaultdict

import numpy as np

import fiberlab as fl
from fiberlab.suite import store as st
from fiberlab.suite.grid import describe_coords, phi_i_label, task_axes_of

LOBES = ("R", "TT", "TRT")


def score(path, part=(0, 1)):
    axes = task_axes_of(st.store_grid(path))
    status = st.task_status(path, check=False)
    ds = st.open_store(path)
    done = sorted(k for k, m in status.items() if m.get("status") == "done")[part[0]::part[1]]
    rows = []
    t0 = time.perf_counter()
    for i, key in enumerate(done):
        index = tuple(int(x) for x in key.split("-"))
        coords = status[key]["coords"]
        sim = st.task_simulation(path, index)
        m = fl.metrics(sim, models=["huang2022"]).sel(model="huang2022")
        noise = ds["noise"].isel(dict(zip(axes, index))).sel(measure="rel_l1").load()
        for mu in sim.mu_a.values:
            row = {"aspect": float(coords["aspect"]), "phi_i": phi_i_label(float(coords["phi_i"])), "mu_a": float(mu)}
            for lobe in LOBES:
                e = float(sim["energy"].sel(lobe=lobe, mu_a=mu))
                if e < 1e-3:
                    continue
                row[lobe] = float(m.sel(measure="rel_l1", mu_a=mu, lobe_total=lobe))
                row[lobe + "_energy_ok"] = bool(abs(float(m.sel(measure="energy_error", mu_a=mu, lobe_total=lobe)))
                                                <= 0.1 * e + 2e-3)
                if lobe == "R":
                    row["R_goal"] = bool(row["R"] <= 0.05 + 2 * float(noise.sel(mu_a=mu, lobe_total="R")))
            rows.append(row)
        print(f"{i + 1}/{len(done)} {describe_coords(coords)}  {time.perf_counter() - t0:.0f} s", flush=True)
    return rows


def summary(rows) -> None:
    groups = defaultdict(list)
    for r in rows:
        groups[r["aspect"], r["phi_i"]].append(r)
    print("\n| aspect | φi | R | TT | TRT | energies ok | R goal met |")
    print("|---|---|---|---|---|---|---|")
    for (aspect, phi), rs in sorted(groups.items(), key=lambda kv: (-kv[0][0], kv[0][1])):
        med = [np.median([r[lobe] for r in rs if lobe in r]) for lobe in LOBES]
        oks = [r[k] for r in rs for k in r if k.endswith("_energy_ok")]
        goal = [r["R_goal"] for r in rs if "R_goal" in r]
        print(f"| {aspect:g} | {phi} | " + " | ".join(f"{v:.3f}" for v in med)
              + f" | {100 * np.mean(oks):.0f} % of {len(oks)} | {sum(goal)}/{len(goal)} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("store", nargs="?")
    ap.add_argument("--part", default="0/1", help="K/N: every N-th task from the K-th")
    ap.add_argument("--json", help="write the rows here")
    ap.add_argument("--merge", nargs="+", help="summarise these --json files instead of scoring")
    a = ap.parse_args()
    if a.merge:
        rows = [r for f in a.merge for r in json.load(open(f))]
    else:
        k, n = (int(x) for x in a.part.split("/"))
        rows = score(a.store, (k, n))
        if a.json:
            json.dump(rows, open(a.json, "w"))
    summary(rows)


if __name__ == "__main__":
    main()
