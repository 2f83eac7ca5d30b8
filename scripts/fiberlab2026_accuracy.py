"""fiberlab2026 against the simulator on a stratified subsample of the paper's grid, next to nonsep
and the best-fit separable reference (docs/fiberlab2026.md prints this script's table).

    .venv/bin/python scripts/fiberlab2026_accuracy.py --cache fl2026_cache [--traces 36] [--rays 4e6]

Traces: ``--traces`` tasks of the suite's paper grid, drawn by a fixed permutation per axis so that
every beta, alpha and theta_i value and both eta appear about equally often (the suite's own seeds:
two independent halves per task, which give the Monte Carlo noise floor). Every trace tallies the
14 paper mu_a; fiberlab2026 is imaged at all 14 (energies, furnace), nonsep and the best fit at the
suite's headline mu_a (0.12, 0.25, 0.5), where the relative L1 is compared, as in
docs/suite_results.md. Per-trace results go to ``--cache``: the simulation and the reference models
(ref_*.npz, ~3 MB each) once, fiberlab2026's numbers per ``--tag``; a rerun continues where an
interrupted one stopped, and ``--limit-seconds`` stops cleanly between traces.
"""
from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np
import xarray as xr

import fiberlab as fl
from fiberlab.analysis.measures import LOBES_TOTAL, measure_images, noise_floor
from fiberlab.analysis.metrics import model_images, sim_images, supersample_for
from fiberlab.grid import LOBES, LatLong
from fiberlab.suite.grid import PAPER_VALUES, load_grid

HEADLINE_MU = (0.12, 0.25, 0.5)
LOBE_MIN = 1e-3                     # a lobe counts where the simulation puts >= this power into it
ENERGY_REL, ENERGY_ABS = 0.10, 2e-3
MAX_SUPERSAMPLE = 4


def pick_tasks(n: int, seed: int = 14):
    grid = load_grid("paper")
    tasks = {t.index: t for t in grid.tasks()}
    sizes = [len(grid.eta), len(grid.beta), len(grid.alpha), len(grid.theta_i)]
    rng = np.random.default_rng(seed)
    cols = [np.concatenate([rng.permutation(s) for _ in range(math.ceil(n / s))])[:n] for s in sizes]
    out = []
    for k in range(n):
        idx = tuple(int(c[k]) for c in cols)
        out.append(tasks[idx])
    return out


def reference(task, rays: int, cache: Path) -> dict:
    """The simulation (two halves), its noise floor and the reference models (nonsep, the best fit)
    at the headline mu_a, cached in ``cache``/ref_<task>_<rays>.npz (independent of fiberlab2026)."""
    f = cache / f"ref_{task.key}_{rays}.npz"
    if f.exists():
        return dict(np.load(f))
    mus = list(PAPER_VALUES["mu_a"])
    fiber = fl.Fiber(eta=task.eta, beta=task.beta, alpha=task.alpha, mu_a=mus)
    n_a = rays // 2
    sa, sb = task.seeds
    half_a = fl.simulate(fiber, task.theta_i, rays=n_a, seed=sa)
    half_b = fl.simulate(fiber, task.theta_i, rays=rays - n_a, seed=sb)
    Sa, Sb = sim_images(half_a), sim_images(half_b)
    ref = 0.5 * (Sa + Sb)
    sim = half_a.copy()
    sim["S"] = (("lobe", "mu_a", "theta_o", "phi"), ref.transpose(1, 0, 2, 3))
    grid = LatLong(sim.sizes["phi"], sim.sizes["theta_o"])
    k = min(supersample_for(fiber, grid.n_theta), MAX_SUPERSAMPLE)
    head = [i for i, m in enumerate(mus) if any(abs(m - h) < 1e-12 for h in HEADLINE_MU)]
    others, _ = model_images(sim.isel(mu_a=head), ("nonsep", "bestfit_separable"), supersample=k)
    dO = grid.solid_angle[:, None]
    e_sim = (np.concatenate([ref, ref.sum(axis=1, keepdims=True)], axis=1) * dO).sum(axis=(-2, -1))
    out = dict(
        index=np.array(task.index), eta=task.eta, beta=task.beta, alpha=task.alpha, theta_i=task.theta_i,
        mu_a=np.array(mus), head=np.array(head), supersample=k, ref_head=ref[head].astype(np.float32),
        energy_sim=e_sim, total_stderr=0.5 * np.hypot(half_a["total_stderr"].values, half_b["total_stderr"].values),
        rel_l1_nonsep=measure_images(others["nonsep"], ref[head], grid)[0],
        rel_l1_bestfit=measure_images(others["bestfit_separable"], ref[head], grid)[0],
        floor=noise_floor(Sa, Sb, grid)[0],
    )
    np.savez(f, **out)
    return out


def run_task(task, rays: int, cache: Path, tag: str) -> dict:
    f = cache / f"fl26_{tag}_{task.key}_{rays}.npz"
    if f.exists():
        return dict(np.load(f))
    r = reference(task, rays, cache)
    mus = list(PAPER_VALUES["mu_a"])
    fiber = fl.Fiber(eta=task.eta, beta=task.beta, alpha=task.alpha, mu_a=mus)
    grid = LatLong(r["ref_head"].shape[-1], r["ref_head"].shape[-2])
    t0 = time.perf_counter()
    model = fl.models.get("fiberlab2026", fiber)
    build = time.perf_counter() - t0
    img = model.image(task.theta_i, resolution=(grid.n_phi, grid.n_theta), supersample=int(r["supersample"]))
    S26 = img["S"].sel(lobe=list(LOBES)).transpose("mu_a", "lobe", "theta_o", "phi").values
    seconds26 = time.perf_counter() - t0
    dO = grid.solid_angle[:, None]
    out = dict(rel_l1_26=measure_images(S26[r["head"]], r["ref_head"], grid)[0],
               energy_26=(np.concatenate([S26, S26.sum(axis=1, keepdims=True)], axis=1) * dO).sum(axis=(-2, -1)),
               build_seconds=build, seconds_26=seconds26)
    np.savez(f, **out)
    return out


def table_energies(task, cache: Path) -> np.ndarray:
    """fiberlab2026's exact lobe integrals at this trace, E_p(theta_i) from its energy table (R: the
    derived lobe's integral, FiberLab2026.reflection_energy), as (mu_a, lobe), cached: the image's sums differ from them by the image quadrature only."""
    from fiberlab.models import table_store

    f = cache / f"energies_{task.key}.npz"
    if f.exists():
        return np.load(f)["E"]
    fiber = fl.Fiber(eta=task.eta, beta=task.beta, alpha=task.alpha, mu_a=list(PAPER_VALUES["mu_a"]))
    E = table_store.table("fiberlab2026 table", fiber).at(task.theta_i)[:, :, 0].T          # (mu_a, lobe)
    E[:, 0] = fl.models.get("fiberlab2026", fiber).reflection_energy(task.theta_i)    # R: derived, not tabulated
    np.savez(f, E=E)
    return E


def energy_lines(rows, key: str, label: str) -> list[str]:
    ok = bad = 0
    worst = (0.0, None)
    for r in rows:
        for mi in range(len(r["mu_a"])):
            for li, lobe in enumerate(LOBES):
                es, em = r["energy_sim"][mi, li], r[key][mi, li]
                if es < LOBE_MIN:
                    continue
                if abs(em - es) <= ENERGY_REL * es + ENERGY_ABS:
                    ok += 1
                else:
                    bad += 1
                rel = abs(em - es) / es
                if rel > worst[0]:
                    worst = (rel, f"{lobe} beta {r['beta']:g} alpha {math.degrees(r['alpha']):+g} theta_i {r['theta_i']:g} "
                                  f"mu_a {r['mu_a'][mi]:g}: {em:.4f} vs {es:.4f}")
    tot = lambda r, mi: r[key][mi, :len(LOBES)].sum()         # noqa: E731
    mu0 = [tot(r, 0) for r in rows]
    cases = [(r, mi) for r in rows for mi in range(len(r["mu_a"])) if r["energy_sim"][mi, -1] > 1e-3]
    tot_rel = [abs(tot(r, mi) - r["energy_sim"][mi, -1]) / r["energy_sim"][mi, -1] for r, mi in cases]
    tot_ok = sum(abs(tot(r, mi) - r["energy_sim"][mi, -1]) <= 0.01 * r["energy_sim"][mi, -1] + 3 * r["total_stderr"][mi]
                 for r, mi in cases)
    i0 = int(np.argmax(mu0))
    return [f"{label}: lobe energies within 10 % + 2e-3 of the simulator's (all 14 mu_a, lobes R..rest, simulated "
            f"lobe >= 1e-3): {ok} of {ok + bad}; largest relative difference {worst[0]:.3f} ({worst[1]})",
            f"{label}: white furnace (mu_a = 0): max {max(mu0):.5f} (beta {rows[i0]['beta']:g} alpha "
            f"{math.degrees(rows[i0]['alpha']):+g} theta_i {rows[i0]['theta_i']:g}); total vs the simulator's (total >= 1e-3): "
            f"median {np.median(tot_rel):.4f}, max {max(tot_rel):.4f}, within 1 % + 3 standard errors: {tot_ok} of {len(tot_rel)}"]


def summarise(rows) -> str:
    lines = []
    L = list(LOBES_TOTAL)
    lobes = ["R", "TT", "TRT", "total"]
    med = {name: {} for name in ("fiberlab2026", "nonsep", "bestfit_separable")}
    better = {}
    for lobe in lobes:
        li = L.index(lobe)
        vals = {"fiberlab2026": [], "nonsep": [], "bestfit_separable": []}
        dec = {"fiberlab2026": [0, 0, 0], "nonsep": [0, 0, 0]}
        for r in rows:
            for j, mi in enumerate(r["head"]):
                if r["energy_sim"][mi, li] < LOBE_MIN:
                    continue
                e26, ens, ebf = r["rel_l1_26"][j, li], r["rel_l1_nonsep"][j, li], r["rel_l1_bestfit"][j, li]
                fl_ = r["floor"][mi, li]
                vals["fiberlab2026"].append(e26)
                vals["nonsep"].append(ens)
                vals["bestfit_separable"].append(ebf)
                for name, e in (("fiberlab2026", e26), ("nonsep", ens)):
                    d = dec[name]
                    if e < ebf - 2 * fl_:
                        d[0] += 1
                    elif e > ebf + 2 * fl_:
                        d[2] += 1
                    else:
                        d[1] += 1
        for name in med:
            med[name][lobe] = (float(np.median(vals[name])) if vals[name] else float("nan"), len(vals[name]))
        better[lobe] = dec
    lines.append(f"traces: {len(rows)}; relative L1 at mu_a in {HEADLINE_MU} where the simulation's lobe holds >= {LOBE_MIN:g}")
    lines.append("")
    lines.append("| model | R median | TT median | TRT median | total median |")
    lines.append("|---|---|---|---|---|")
    for name in med:
        lines.append(f"| {name} | " + " | ".join(f"{med[name][l][0]:.3f}" for l in lobes) + " |")
    lines.append(f"| (cases) | " + " | ".join(str(med['fiberlab2026'][l][1]) for l in lobes) + " |")
    floors = []
    for lobe in lobes:
        li = L.index(lobe)
        floors.append(np.median([r["floor"][mi, li] for r in rows for mi in r["head"] if r["energy_sim"][mi, li] >= LOBE_MIN]))
    lines.append("| MC noise floor (median) | " + " | ".join(f"{x:.3f}" for x in floors) + " |")
    lines.append("")
    lines.append("| vs best-fit separable: better / tie / worse (% better of decided) | R | TT | TRT | total |")
    lines.append("|---|---|---|---|---|")
    for name in ("fiberlab2026", "nonsep"):
        cells = []
        for l in lobes:
            b, t, w = better[l][name]
            cells.append(f"{b} / {t} / {w} ({100.0 * b / max(b + w, 1):.0f} %)")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines.append("")
    lines += energy_lines(rows, "energy_table", "exact (energy table)")
    lines += energy_lines(rows, "energy_26", "image quadrature")
    lines.append(f"model construction (energy table + tables), median {np.median([r['build_seconds'] for r in rows]):.2f} s; "
                 f"construction + image at 14 mu_a, median {np.median([r['seconds_26'] for r in rows]):.2f} s")
    return "\n".join(lines)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cache", required=True, type=Path)
    ap.add_argument("--traces", type=int, default=36)
    ap.add_argument("--rays", type=float, default=4e6)
    ap.add_argument("--limit-seconds", type=float, default=540.0)
    ap.add_argument("--worst", type=int, default=0, help="also list the N worst cases per lobe")
    ap.add_argument("--tag", default="final", help="name of this fiberlab2026 version in the cache")
    args = ap.parse_args()
    args.cache.mkdir(exist_ok=True)
    t0 = time.perf_counter()
    rows = []
    for task in pick_tasks(args.traces):
        have = (args.cache / f"fl26_{args.tag}_{task.key}_{int(args.rays)}.npz").exists()
        if not have and time.perf_counter() - t0 > args.limit_seconds:
            continue
        r = {**reference(task, int(args.rays), args.cache), **run_task(task, int(args.rays), args.cache, args.tag),
             "energy_table": table_energies(task, args.cache)}
        if not have:
            print(f"{task.describe()}: done ({r['seconds_26']:.1f} s)", flush=True)
        rows.append(r)
    missing = args.traces - len(rows)
    if missing:
        print(f"{missing} traces left (rerun to continue)")
    print(summarise(rows))
    if args.worst:
        L = list(LOBES_TOTAL)
        for lobe in ("R", "TT", "TRT"):
            li = L.index(lobe)
            cases = [(r["rel_l1_26"][j, li], r["rel_l1_nonsep"][j, li], r["rel_l1_bestfit"][j, li], r)
                     for r in rows for j, mi in enumerate(r["head"]) if r["energy_sim"][mi, li] >= LOBE_MIN and mi == r["head"][0]]
            cases.sort(key=lambda c: -c[0])
            for e, en, eb, r in cases[:args.worst]:
                print(f"  {lobe}: fl2026 {e:.3f} nonsep {en:.3f} bestfit {eb:.3f}  eta {r['eta']:.3f} beta {r['beta']:g} "
                      f"alpha {math.degrees(r['alpha']):+g} theta_i {r['theta_i']:g}")


if __name__ == "__main__":
    main()
