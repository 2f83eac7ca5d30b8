"""The suite report: a static HTML page (index.html + PNGs, relative links, nothing fetched from the
network) regenerated from a suite store (the store's format: docs/store_format.md; the page: docs/report.md).

Contents: the paper's Figs. 2, 3, 4, 5 and 7 from the store's simulations and the models evaluated
at the same points; heat maps of each model's relative L1 error per lobe over (beta, theta_i), one
row per alpha; the headline table (median / mean error per model and lobe, and how often nonsep is
better than deon2011 and than the best-fit separable reference by more than the noise floor); the
run's provenance. A figure whose grid point is not in the store (or not done) is replaced by a
visible note.

A store of an elliptical grid (docs/elliptical.md) is reported per cross-section: the headline
numbers of every (aspect, phi_i) in one table and each one's error maps, each computed on that
slice of the store exactly as a round store's; the paper's figures (round fibers) are left out.
"""
from __future__ import annotations

import datetime as _dt
import html
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import xarray as xr

from ..errors import FiberlabError
from ..grid import LOBES, LatLong
from ..special import TINY_DENOMINATOR
from . import store as _store
from .grid import ELLIPTICAL_TASK_AXES, phi_i_label

__all__ = ["open_suite", "task_sim", "build_report", "headline_table", "BEATS_SIGMAS"]

#: a model "beats" another where its rel L1 is lower by more than this many noise floors
BEATS_SIGMAS = 2.0
#: lobes of the heat maps and of the headline table
REPORT_LOBES = ("R", "TT", "TRT", "total")
#: samples drawn for the "sampled" column of Fig. 7 (the paper: 1 million)
FIG7_SAMPLES = 1_000_000
TOL = 1e-6


# --- reading the store --------------------------------------------------------------------------

def open_suite(path) -> tuple[xr.Dataset, dict[str, dict]]:
    """(lazy Dataset, {task key "ie-ib-ia-it": marker}) of a suite store; FiberlabError if ``path``
    is not one."""
    path = Path(path)
    if not path.is_dir():
        raise FiberlabError(f"{path}: no such suite store (a Zarr directory written by `fiberlab suite run`)")
    ds, status = _store.open_store(path), _store.task_status(path)
    missing = [v for v in ("S", "noise", "metrics") if v not in ds]
    if missing:
        raise FiberlabError(f"{path}: not a suite store (missing {', '.join(missing)})")
    _store.check_intact(path, status, "suite report")
    ds.attrs[_PATH_ATTR] = str(path)
    return ds, status


_PATH_ATTR = "_fiberlab_report_store"
#: what zarr / numcodecs raise for a damaged chunk (blosc: RuntimeError; truncated or foreign bytes:
#: ValueError; unreadable files: OSError)
_READ_ERRORS = (RuntimeError, ValueError, OSError)


def _load(obj, what: str):
    """``obj.load()`` of data from the store; a damaged chunk is a FiberlabError naming the store."""
    try:
        return obj.load()
    except FiberlabError:
        raise
    except _READ_ERRORS as e:
        store = obj.attrs.get(_PATH_ATTR) or "the suite store"
        msg = str(e).splitlines()[0] if str(e) else ""
        raise FiberlabError(f"{store}: cannot read {what} (a damaged chunk? {type(e).__name__}: {msg})") from None


def _index(values: np.ndarray, x: float) -> int | None:
    hit = np.flatnonzero(np.abs(np.asarray(values, float) - x) <= TOL * max(1.0, abs(x)))
    return int(hit[0]) if hit.size else None


def task_key(ds: xr.Dataset, eta: float, beta: float, alpha: float, theta_i: float) -> str | None:
    idx = [_index(ds[c].values, x) for c, x in (("eta", eta), ("beta", beta), ("alpha", alpha), ("theta_i", theta_i))]
    return None if None in idx else "-".join(str(i) for i in idx)


def done_keys(status: dict) -> list[str]:
    return [k for k, m in status.items() if m.get("status") == "done"]


def _point(ds, key: str) -> dict:
    ie, ib, ia, it = (int(x) for x in key.split("-"))
    return dict(eta=ie, beta=ib, alpha=ia, theta_i=it)


def task_sim(ds: xr.Dataset, status: dict, eta: float, beta: float, alpha: float, theta_i: float) -> xr.Dataset | None:
    """The done task at this grid point as a simulation Dataset (fiberlab.simulate's format), or None."""
    key = task_key(ds, eta, beta, alpha, theta_i)
    if key is None or status.get(key, {}).get("status") != "done":
        return None
    return _sim_of(ds, key)


def _sim_of(ds: xr.Dataset, key: str) -> xr.Dataset:
    t = ds.isel(_point(ds, key))
    sim = xr.Dataset({"S": t["S"].astype(np.float64).transpose("lobe", "mu_a", "theta_o", "phi"),
                      "energy": t["energy"].transpose("lobe", "mu_a")}, attrs=ds.attrs)
    sim = _load(sim, f"task {key}")
    sim.attrs = {}
    sim.attrs.update(kind="simulation", eta=float(t.eta), beta=float(t.beta), alpha=float(t.alpha),
                     microfacets=_store.store_microfacets(ds.attrs), theta_i=float(t.theta_i),
                     rays=int(t["rays"]), seed=int(t["seed"]))
    return sim


# --- figures ------------------------------------------------------------------------------------

@dataclass
class Section:
    title: str
    text: str = ""
    images: list[tuple[str, str]] = field(default_factory=list)     # (file name, caption)
    notes: list[str] = field(default_factory=list)
    html: str = ""


def _plt():
    from ..analysis import figures  # noqa: F401  (selects the Agg backend)
    import matplotlib.pyplot as plt

    return plt


#: model images of the report being built, {(point, model, mu_a values): image}: the figures share them
_IMAGES: dict = {}


def _model_image(sim: xr.Dataset, name: str, mu: list[float]) -> np.ndarray | None:
    """(mu, lobe, theta, phi) of a suite model at ``sim``'s point and the absorption values ``mu``."""
    from ..analysis.metrics import model_images

    key = (tuple(float(sim.attrs[k]) for k in ("eta", "beta", "alpha", "theta_i")), name, tuple(mu))
    if key not in _IMAGES:
        images, _ = model_images(sim.sel(mu_a=mu), [name])
        _IMAGES[key] = images[name]
    return _IMAGES[key]


def _lobe_rows(out: Path, fname: str, rows, lobe: str, models=("nonsep", "deon2011")) -> None:
    """One row per simulation: MC | models for one lobe at mu_a = its first value."""
    from ..analysis.figures import colorbar, draw_latlong, label_axes, title_of

    plt = _plt()
    li = LOBES.index(lobe)
    fig, axes = plt.subplots(len(rows), 1 + len(models), figsize=(2.7 * (1 + len(models)), 1.7 * len(rows) + 0.5),
                             squeeze=False, constrained_layout=True)
    for r, sim in enumerate(rows):
        mu = float(sim.mu_a.values[0])
        mc = sim["S"].sel(lobe=lobe, mu_a=mu).values
        vmax = float(np.nanmax(mc)) if np.isfinite(mc).any() else 1.0
        panels = [("MC", mc)]
        for m in models:
            img = _model_image(sim, m, [mu])
            panels.append((m, None if img is None else img[0, li]))
        for c, (name, img) in enumerate(panels):
            ax = axes[r, c]
            if img is None:
                ax.text(0.5, 0.5, f"{name}: n/a", ha="center", transform=ax.transAxes)
                ax.set_axis_off()
                continue
            im = draw_latlong(ax, img, vmax, 0.5, f"{name}" if r == 0 else None, fontsize=6)
        colorbar(fig, im, axes[r, :], label="S [1/sr]", fontsize=6)
    label_axes(axes, fontsize=6)
    for r, sim in enumerate(rows):
        axes[r, 0].set_ylabel(title_of(sim).replace("  ", "\n") + "\nθo [rad]", fontsize=6)
    fig.savefig(out / fname, dpi=100)
    plt.close(fig)


def _paper_rows(ds, status, eta, beta, alpha_degs, thetas):
    rows, missing = [], []
    for a in alpha_degs:
        for t in thetas:
            sim = task_sim(ds, status, eta, beta, math.radians(a), t)
            label = f"η={eta:g}, β={beta:g}, α={a:+g}°, θi={t:g}"
            (missing.append(label) if sim is None else rows.append(sim))
    return rows, missing


def fig_lobes(ds, status, out: Path, number: int, lobe: str, beta: float, alpha_degs, thetas, caption: str) -> Section:
    sec = Section(f"Fig. {number}: {lobe} lobe", caption)
    rows, missing = _paper_rows(ds, status, 1.55, beta, alpha_degs, thetas)
    sec.notes += [f"skipped {m}: not in the store (or not done)" for m in missing]
    if rows:
        fname = f"fig{number}_{lobe}.png"
        _lobe_rows(out, fname, rows, lobe)
        sec.images.append((fname, f"MC | nonsep | deon2011, {lobe}, μa = {float(rows[0].mu_a[0]):g}"))
    return sec


def _rgb(S: np.ndarray, scale: float) -> np.ndarray:
    """(3, theta, phi) -> (theta, phi, 3) displayable: S / scale, gamma 1/2.2, clipped."""
    return np.clip(np.moveaxis(S, 0, -1) / max(scale, TINY_DENOMINATOR), 0, 1) ** (1 / 2.2)


def fig5(ds, status, out: Path) -> Section:
    mus = [0.12, 0.25, 0.5]
    sec = Section("Fig. 5: R + TRT colour",
                  "R + TRT at β = 0.06, η = 1.55, θi = 1.1, α = −2°, with μa = 0.12, 0.25, 0.5 as the red, "
                  "green and blue channels (one exposure for all panels: the MC's 99.5th percentile maps to 1).")
    sim = task_sim(ds, status, 1.55, 0.06, math.radians(-2.0), 1.1)
    have = sim is not None and all(_index(sim.mu_a.values, m) is not None for m in mus)
    if not have:
        sec.notes.append("skipped: the point η 1.55, β 0.06, α −2°, θi 1.1 with μa 0.12, 0.25, 0.5 is not in the store")
        return sec
    mu_vals = [float(sim.mu_a.values[_index(sim.mu_a.values, m)]) for m in mus]
    s = sim.sel(mu_a=mu_vals)
    mc = (s["S"].sel(lobe="R") + s["S"].sel(lobe="TRT")).transpose("mu_a", "theta_o", "phi").values
    panels = [("MC", mc)]
    for m in ("nonsep", "deon2011"):
        img = _model_image(sim, m, mu_vals)
        if img is not None:
            panels.append((m, img[:, LOBES.index("R")] + img[:, LOBES.index("TRT")]))
    scale = float(np.percentile(mc, 99.5))
    plt = _plt()
    from ..analysis.figures import EXTENT

    fig, axes = plt.subplots(1, len(panels), figsize=(3.2 * len(panels), 2.2), constrained_layout=True)
    for ax, (name, img) in zip(np.atleast_1d(axes), panels):
        ax.imshow(_rgb(img, scale), origin="lower", extent=EXTENT, aspect="auto", interpolation="nearest")
        ax.set_title(name, fontsize=9)
        ax.set_xticks([-math.pi, 0, math.pi], ["−π", "0", "π"])
        ax.set_yticks([-math.pi / 2, 0, math.pi / 2], ["−π/2", "0", "π/2"])
        ax.tick_params(labelsize=7)
        ax.set_xlabel("φ [rad]", fontsize=7)
    np.atleast_1d(axes)[0].set_ylabel("θo [rad]", fontsize=7)
    fig.savefig(out / "fig5_colour.png", dpi=100)
    plt.close(fig)
    sec.images.append(("fig5_colour.png", "MC | nonsep | deon2011"))
    return sec


def fig7(ds, status, out: Path, samples: int = FIG7_SAMPLES, max_rows: int = 6) -> Section:
    from .. import models as _models
    from ..analysis.metrics import fiber_of
    from ..analysis.figures import colorbar, draw_latlong, label_axes, title_of
    from ..analysis.sample_study import splat

    sec = Section("Fig. 7: validation of the model and its sampling",
                  f"Each row, all lobes summed at μa = first value: MC | nonsep sampled ({samples:.3g} draws of "
                  "model.sample, 6 fixed-point iterations, splatted with the paper's lobe weights) | nonsep "
                  "evaluated | |MC − eval| (same scale) | deon2011.")
    keys = done_keys(status)
    wanted = [(1.55, b, -2.0, t) for b in (0.02, 0.04, 0.08, 0.3) for t in (0.5, 1.0)]
    picked = [k for k in (task_key(ds, e, b, math.radians(a), t) for e, b, a, t in wanted) if k in keys]
    if not picked:
        picked = keys[:max_rows]
        if keys:
            sec.notes.append("the paper's Fig. 7 points (η 1.55, α −2°, β 0.02–0.3, θi 0.5, 1) are not in the store; "
                             "showing the first done tasks instead")
    if not picked:
        sec.notes.append("skipped: no task is done")
        return sec
    rows = [_sim_of(ds, k) for k in picked[:max_rows]]
    plt = _plt()
    fig, axes = plt.subplots(len(rows), 5, figsize=(13.5, 1.7 * len(rows) + 0.5), squeeze=False, constrained_layout=True)
    for r, sim in enumerate(rows):
        mu = float(sim.mu_a.values[0])
        mc = sim["S"].sel(mu_a=mu).sum("lobe").values
        g = LatLong(sim.sizes["phi"], sim.sizes["theta_o"])
        model = _models.get("nonsep", fiber_of(sim, [mu]))
        sampled = splat(model, float(sim.attrs["theta_i"]), 6, samples, res=(g.n_phi, g.n_theta), seed=r)
        ev = _model_image(sim, "nonsep", [mu])[0].sum(axis=0)
        de = _model_image(sim, "deon2011", [mu])
        vmax = float(np.nanmax(mc))
        panels = [("MC", mc), ("sampled", sampled), ("eval", ev), ("|MC − eval|", np.abs(mc - ev)),
                  ("deon2011", None if de is None else de[0].sum(axis=0))]
        for c, (name, img) in enumerate(panels):
            ax = axes[r, c]
            if img is None:
                ax.set_axis_off()
                continue
            im = draw_latlong(ax, img, vmax, 0.5, name if r == 0 else None, fontsize=6)
        colorbar(fig, im, axes[r, :], label="S [1/sr]", fontsize=6)
    label_axes(axes, fontsize=6)
    for r, sim in enumerate(rows):
        axes[r, 0].set_ylabel(title_of(sim).replace("  ", "\n") + "\nθo [rad]", fontsize=6)
    fig.savefig(out / "fig7_validation.png", dpi=100)
    plt.close(fig)
    sec.images.append(("fig7_validation.png", "MC | sampled | eval | |difference| | deon2011"))
    return sec


# --- metrics over the grid -------------------------------------------------------------------------

def _metrics(ds: xr.Dataset, status: dict) -> tuple[xr.DataArray, xr.DataArray, np.ndarray]:
    """(rel_l1 metrics (eta, beta, alpha, theta_i, model, mu_a, lobe_total), rel_l1 noise
    (..., mu_a, lobe_total), mask of tasks done with metrics) loaded from the store."""
    m = _load(ds["metrics"].sel(measure="rel_l1").assign_attrs(ds.attrs), "the metrics")
    n = _load(ds["noise"].sel(measure="rel_l1").assign_attrs(ds.attrs), "the noise floors")
    done = np.zeros([ds.sizes[d] for d in ("eta", "beta", "alpha", "theta_i")], bool)
    for k in done_keys(status):
        ie, ib, ia, it = (int(x) for x in k.split("-"))
        done[ie, ib, ia, it] = True
    return m, n, done


def _first_measured_mu_a(m: xr.DataArray) -> float:
    """The first absorption value with any finite metric (``suite run --metrics-mu-a`` may leave the
    others NaN); the store's first value when none is."""
    for mu in m.mu_a.values:
        if bool(np.isfinite(m.sel(mu_a=mu).values).any()):
            return float(mu)
    return float(m.mu_a.values[0])


#: a lobe enters the headline numbers where the simulation puts at least this fraction of the
#: incident power into it: rel L1 divides by the MC lobe's energy, and lobes of a few hundred
#: photons (TT at grazing incidence, TRT of a strongly absorbing fiber) would dominate any mean
HEADLINE_MIN_ENERGY = 1e-3


def heatmaps(ds, status, out: Path) -> Section:
    from matplotlib.colors import LogNorm

    m, _, done = _metrics(ds, status)
    mu0 = _first_measured_mu_a(m)
    sec = Section("Error maps", "Relative L1 error Σ|S_model − S_MC| dΩ / Σ S_MC dΩ per lobe over (β, θi), one row "
                  f"per scale tilt α, at each η and μa = {mu0:g} (the first absorption value with metrics); "
                  "grey: not done or no metrics. Shared logarithmic colour scale.")
    if not done.any():
        sec.notes.append("skipped: no task is done")
        return sec
    plt = _plt()
    betas, thetas, alphas = ds.beta.values, ds.theta_i.values, ds.alpha.values
    for ie, eta in enumerate(ds.eta.values):
        for model in ds.model.values:
            vals = m.isel(eta=ie).sel(model=model, mu_a=mu0)
            fig, axes = plt.subplots(len(alphas), len(REPORT_LOBES),
                                     figsize=(3.1 * len(REPORT_LOBES) + 0.8, 2.2 * len(alphas) + 0.8),
                                     squeeze=False, constrained_layout=True)
            for ia, alpha in enumerate(alphas):
                for il, lobe in enumerate(REPORT_LOBES):
                    z = vals.isel(alpha=ia).sel(lobe_total=lobe).transpose("beta", "theta_i").values.astype(float)
                    z = np.where(done[ie, :, ia, :] & np.isfinite(z) & (z > 0), z, np.nan)
                    ax = axes[ia, il]
                    ax.set_facecolor("0.8")
                    im = ax.imshow(z, origin="lower", aspect="auto", cmap="viridis", norm=LogNorm(1e-2, 2.0),
                                   interpolation="nearest")
                    ax.set_xticks(range(len(thetas)), [f"{t:g}" for t in thetas], fontsize=7, rotation=45)
                    ax.set_yticks(range(len(betas)), [f"{b:g}" for b in betas], fontsize=7)
                    ax.set_title(f"{lobe}, α={math.degrees(alpha):+g}°", fontsize=8)
                    if il == 0:
                        ax.set_ylabel("β (RMS slope)", fontsize=8)
                    if ia == len(alphas) - 1:
                        ax.set_xlabel("θi [rad]", fontsize=8)
            cb = fig.colorbar(im, ax=axes, shrink=0.9, aspect=25, pad=0.01)
            cb.set_label("relative L1 error (log scale)", fontsize=8)
            cb.ax.tick_params(labelsize=7)
            fig.suptitle(f"{model}, η = {eta:.4g}, μa = {mu0:g}", fontsize=9)
            fname = f"heat_{model}_eta{eta:.4g}.png"
            fig.savefig(out / fname, dpi=90)
            plt.close(fig)
            sec.images.append((fname, f"{model}, η = {eta:.4g}"))
    return sec


#: the comparisons of the headline table, (model, other): how often model's rel L1 is lower than
#: other's; a pair enters where both models are in the store
BEATS_PAIRS = (("nonsep", "deon2011"), ("nonsep", "bestfit_separable"), ("huang2022", "nonsep"),
               ("huang2022", "bestfit_separable"), ("fiberlab2026", "nonsep"), ("fiberlab2026", "huang2022"),
               ("fiberlab2026", "bestfit_separable"))
#: a lobe energy is "right" where |E_model - E_MC| <= ENERGY_REL_TOL * E_MC + ENERGY_ABS_TOL
ENERGY_REL_TOL, ENERGY_ABS_TOL = 0.10, 2e-3


def headline_table(ds: xr.Dataset, status: dict) -> dict:
    """The headline numbers over every done task and absorption value with finite metrics, where the
    simulation puts at least HEADLINE_MIN_ENERGY of the power into the lobe:

    * ``models``: {model: {lobe: (median, mean, n)}} of the relative L1 error;
    * ``energy``: {model: {lobe: (median |dE| / E_MC, fraction within ENERGY_REL_TOL E_MC +
      ENERGY_ABS_TOL, n)}} of the lobe energy;
    * ``beats``: {(model, other): {lobe: (better, tie, worse, n)}} for the pairs of BEATS_PAIRS in the
      store, where model is "better" if its rel L1 is lower than other's by more than BEATS_SIGMAS x
      the noise floor, "worse" if higher by more, "tie" otherwise.
    """
    m, n, done = _metrics(ds, status)
    mask = xr.DataArray(done, dims=("eta", "beta", "alpha", "theta_i"),
                        coords={d: ds[d].values for d in ("eta", "beta", "alpha", "theta_i")})
    energy = _load(ds["energy"].assign_attrs(ds.attrs), "the energies")
    energy = xr.concat([energy, energy.sum("lobe").expand_dims(lobe=["total"])], dim="lobe")
    energy = energy.rename(lobe="lobe_total")
    mask = mask & (energy >= HEADLINE_MIN_ENERGY)
    d_energy = _load(ds["metrics"].sel(measure="energy_error").assign_attrs(ds.attrs), "the energy errors")
    out = {"models": {}, "energy": {}, "beats": {}}
    for model in m.model.values:
        out["models"][str(model)], out["energy"][str(model)] = {}, {}
        for lobe in REPORT_LOBES:
            keep = mask.sel(lobe_total=lobe)
            v = m.sel(model=model, lobe_total=lobe).where(keep).values.ravel()
            v = v[np.isfinite(v)]
            out["models"][str(model)][lobe] = (float(np.median(v)) if v.size else math.nan,
                                               float(np.mean(v)) if v.size else math.nan, int(v.size))
            # xarray arithmetic aligns the two by dimension name (their dimension orders differ)
            de = abs(d_energy.sel(model=model, lobe_total=lobe)).where(keep)
            e_mc = energy.sel(lobe_total=lobe)
            rel = (de / e_mc).values.ravel()
            within = (de <= ENERGY_REL_TOL * e_mc + ENERGY_ABS_TOL).where(np.isfinite(de)).values.ravel()
            rel, within = rel[np.isfinite(rel)], within[np.isfinite(within)]
            out["energy"][str(model)][lobe] = (float(np.median(rel)) if rel.size else math.nan,
                                               float(within.mean()) if within.size else math.nan, int(rel.size))
    for model, other in BEATS_PAIRS:
        if model not in m.model.values or other not in m.model.values:
            continue
        out["beats"][(model, other)] = {}
        for lobe in REPORT_LOBES:
            a = m.sel(model=model, lobe_total=lobe).where(mask.sel(lobe_total=lobe))
            b = m.sel(model=other, lobe_total=lobe).where(mask.sel(lobe_total=lobe))
            floor = BEATS_SIGMAS * n.sel(lobe_total=lobe)
            ok = np.isfinite(a) & np.isfinite(b) & np.isfinite(floor)
            gap = (b - a).where(ok)
            better = int((gap > floor).sum())
            worse = int((gap < -floor).sum())
            total = int(ok.sum())
            out["beats"][(model, other)][lobe] = (better, total - better - worse, worse, total)
    return out


def table_section(ds, status) -> Section:
    t = headline_table(ds, status)
    sec = Section("Headline numbers", "Over every done task and absorption value with metrics (n = simulations × μa), "
                  f"where the simulation puts at least {HEADLINE_MIN_ENERGY:g} of the incident power into the lobe: "
                  "the relative L1 error (median / mean); the lobe energy's error |E_model − E_MC| / E_MC (median) and "
                  f"the fraction of cases within {ENERGY_REL_TOL:.0%} + {ENERGY_ABS_TOL:g}; and 'A vs B': how often A's "
                  f"relative L1 is lower than B's by more than {BEATS_SIGMAS:g} × the MC noise floor of that simulation "
                  "(better), higher by more (worse), or within it (tie).")
    rows = ["<table><tr><th>model</th>" + "".join(f"<th>{l} rel L1 median</th><th>{l} mean</th>" for l in REPORT_LOBES)
            + "<th>n</th></tr>"]
    for model, per in t["models"].items():
        cells = "".join(f"<td>{v[0]:.3f}</td><td>{v[1]:.3f}</td>" for v in (per[l] for l in REPORT_LOBES))
        rows.append(f"<tr><td>{html.escape(model)}</td>{cells}<td>{per['total'][2]}</td></tr>")
    rows.append("</table>")
    rows.append("<table><tr><th>model</th>" + "".join(f"<th>{l} energy error median</th><th>{l} within</th>"
                                                      for l in REPORT_LOBES) + "</tr>")
    for model, per in t["energy"].items():
        cells = "".join(f"<td>{v[0]:.3f}</td><td>{v[1]:.0%}</td>" for v in (per[l] for l in REPORT_LOBES))
        rows.append(f"<tr><td>{html.escape(model)}</td>{cells}</tr>")
    rows.append("</table>")
    if t["beats"]:
        rows.append("<table><tr><th>A vs B</th>" + "".join(f"<th>{l}: better / tie / worse</th>" for l in REPORT_LOBES) + "</tr>")
        for (model, other), per in t["beats"].items():
            cells = "".join(f"<td>{b} / {ti} / {w} (of {n})</td>" for b, ti, w, n in (per[l] for l in REPORT_LOBES))
            rows.append(f"<tr><td>{html.escape(model)} vs {html.escape(other)}</td>{cells}</tr>")
        rows.append("</table>")
    if not any(v["total"][2] for v in t["models"].values()):
        sec.notes.append("no metrics in the store yet (tasks pending, or their metrics not computed)")
    sec.notes.extend(coverage_notes(ds, status))
    sec.html = "\n".join(rows)
    return sec


def coverage_notes(ds: xr.Dataset, status: dict) -> list[str]:
    """What the headline n leaves out, in words: the grid's tasks not done, failed or without
    metrics, and per model the cases whose metrics are NaN (so that no case drops silently)."""
    counts = {"done": 0, "pending": 0, "failed": 0}
    no_metrics = 0
    for m in status.values():
        st_ = m.get("status") if m.get("status") in counts else "pending"
        counts[st_] += 1
        no_metrics += st_ == "done" and not m.get("metrics")
    n_mu = ds.sizes["mu_a"]
    with_metrics = counts["done"] - no_metrics
    notes = [f"the grid has {len(status)} tasks × {n_mu} μa = {len(status) * n_mu} cases: {with_metrics} tasks "
             f"done with metrics ({with_metrics * n_mu} cases), {no_metrics} done without metrics, "
             f"{counts['pending']} pending, {counts['failed']} failed; a table's n also leaves out the cases "
             f"where the simulation puts less than {HEADLINE_MIN_ENERGY:g} of the power into the lobe"]
    m, _, _ = _metrics(ds, status)
    scored = np.zeros([ds.sizes[d] for d in ("eta", "beta", "alpha", "theta_i")], bool)
    for k, marker in status.items():
        if marker.get("status") == "done" and marker.get("metrics"):
            scored[tuple(int(x) for x in k.split("-"))] = True
    total = m.sel(lobe_total="total").transpose("eta", "beta", "alpha", "theta_i", "mu_a", "model").values[scored]
    measured = np.isfinite(total).any(axis=-1)                   # (scored tasks, mu_a): any model has a number
    if measured.size and not measured.all():
        left = [float(mu) for mu, any_ in zip(ds["mu_a"].values, measured.any(axis=0)) if not any_]
        notes.append(f"{int((~measured).sum())} of {measured.size} cases of the scored tasks have no metrics for any "
                     "model" + (f" (μa {', '.join(f'{x:g}' for x in left)} not measured: `suite run --metrics-mu-a`)"
                                if left else ""))
    for i, model in enumerate(m.model.values):
        nan = int((np.isnan(total[..., i]) & measured).sum())
        if nan:
            notes.append(f"{model}: NaN in {nan} of the {int(measured.sum())} measured cases (the model cannot "
                         "represent the fiber, or its metrics failed)")
    return notes


def provenance(ds, status) -> Section:
    sec = Section("Provenance")
    counts: dict[str, int] = {}
    for mk in status.values():
        counts[mk.get("status", "?")] = counts.get(mk.get("status", "?"), 0) + 1
    total = int(np.prod([ds.sizes[d] for d in ELLIPTICAL_TASK_AXES if d in ds.dims]))
    done = [mk for mk in status.values() if mk.get("status") == "done"]
    hosts = sorted({str(mk.get("host", "?")) for mk in done})
    versions = sorted({str(mk.get("version", "?")) for mk in done})
    seconds = sum(float(mk.get("seconds", 0.0)) for mk in done)
    rays = sorted({int(mk.get("rays", 0)) for mk in done})
    finished = sorted(str(mk.get("finished", "")) for mk in done if mk.get("finished"))
    items = [("fiberlab version (store)", ds.attrs.get("fiberlab_version", ds.attrs.get("version", "?"))),
             ("versions of the done tasks", ", ".join(versions) or "–"),
             ("store created", ds.attrs.get("created", ds.attrs.get("creation_time", "?"))),
             ("tasks", f"{total} in the grid: " + ", ".join(f"{v} {k}" for k, v in sorted(counts.items()))
              + (f", {total - len(status)} pending" if total > len(status) else "")),
             ("hosts", ", ".join(hosts) or "–"), ("rays per task", ", ".join(f"{r:.3g}" for r in rays) or "–"),
             ("simulation seconds (sum)", f"{seconds:.1f}"),
             ("first / last task finished", f"{finished[0]} / {finished[-1]}" if finished else "–"),
             ("grid", f"η {list(map(float, ds.eta.values))}, β {list(map(float, ds.beta.values))}, "
                      f"α° {[round(math.degrees(a), 3) for a in ds.alpha.values]}, θi {list(map(float, ds.theta_i.values))}, "
                      f"μa {list(map(float, ds.mu_a.values))}"),
             ("microfacets", _store.store_microfacets(ds.attrs)),
             *([("cross-sections", f"aspect {list(map(float, ds.aspect.values))}, φi "
                                   f"{[phi_i_label(float(p)) for p in ds.phi_i.values]}")] if "aspect" in ds.dims else []),
             ("report written", _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"))]
    sec.html = "<table>" + "".join(f"<tr><th>{html.escape(k)}</th><td>{html.escape(str(v))}</td></tr>" for k, v in items) + "</table>"
    return sec


# --- the page -----------------------------------------------------------------------------------------

CSS = """body{font-family:sans-serif;max-width:1400px;margin:1em auto;padding:0 1em;color:#222}
img{max-width:100%;border:1px solid #ccc;margin:.3em 0}table{border-collapse:collapse;margin:.5em 0}
td,th{border:1px solid #ccc;padding:.2em .5em;font-size:.85em;text-align:right}th{background:#f3f3f3}
.note{color:#8a4b00;background:#fff4e0;padding:.3em .6em;border-left:4px solid #e0a040;margin:.3em 0}
figure{margin:.5em 0}figcaption{font-size:.85em;color:#555}"""


def _render(sections: list[Section], title: str) -> str:
    parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
             f"<style>{CSS}</style></head><body><h1>{html.escape(title)}</h1>"]
    parts.append("<ul>" + "".join(f"<li><a href='#s{i}'>{html.escape(s.title)}</a></li>" for i, s in enumerate(sections)) + "</ul>")
    for i, s in enumerate(sections):
        parts.append(f"<h2 id='s{i}'>{html.escape(s.title)}</h2>")
        if s.text:
            parts.append(f"<p>{html.escape(s.text)}</p>")
        parts += [f"<p class='note'>{html.escape(n)}</p>" for n in s.notes]
        parts.append(s.html)
        parts += [f"<figure><img src='{html.escape(f)}' alt='{html.escape(c)}'><figcaption>{html.escape(c)}</figcaption></figure>"
                  for f, c in s.images]
    parts.append("</body></html>")
    return "\n".join(parts)


def cross_sections(ds: xr.Dataset, status: dict):
    """[(label, folder, slice Dataset, its status keyed as a round store's)] of an elliptical store,
    one per (aspect, phi_i)."""
    out = []
    for c, aspect in enumerate(ds.aspect.values):
        for o, phi in enumerate(ds.phi_i.values):
            prefix = f"{c}-{o}-"
            sub = {k[len(prefix):]: m for k, m in status.items() if k.startswith(prefix)}
            label = f"aspect {float(aspect):g}, φi {phi_i_label(float(phi))}"
            out.append((label, f"aspect{float(aspect):g}_phi{phi_i_label(float(phi))}", ds.isel(aspect=c, phi_i=o), sub))
    return out


def cross_section_table(ds, status) -> Section:
    """The headline numbers of every cross-section of an elliptical store, one row per (aspect,
    phi_i, model)."""
    sec = Section("Headline numbers per cross-section",
                  "Per aspect and orientation φi (uniform: the twisting fiber), over its done tasks and absorption "
                  f"values with metrics where the simulation puts at least {HEADLINE_MIN_ENERGY:g} of the power into "
                  "the lobe: the median relative L1 error, and the fraction of lobe energies within "
                  f"{ENERGY_REL_TOL:.0%} + {ENERGY_ABS_TOL:g}. The round models see no aspect: on ellipses they are "
                  "scored as a circular approximation; huang2022 is the paper's ellipse at the task's orientation; "
                  "fiberlab2026's table on an ellipse is the twisting fiber's.")
    rows = ["<table><tr><th>cross-section</th><th>model</th>"
            + "".join(f"<th>{l} rel L1 median</th>" for l in REPORT_LOBES)
            + "".join(f"<th>{l} energy within</th>" for l in REPORT_LOBES) + "<th>n</th></tr>"]
    for label, _, sub_ds, sub in cross_sections(ds, status):
        t = headline_table(sub_ds, sub)
        for model, per in t["models"].items():
            e = t["energy"][model]
            rows.append(f"<tr><td>{html.escape(label)}</td><td>{html.escape(model)}</td>"
                        + "".join(f"<td>{per[l][0]:.3f}</td>" for l in REPORT_LOBES)
                        + "".join(f"<td>{e[l][1]:.0%}</td>" for l in REPORT_LOBES)
                        + f"<td>{per['total'][2]}</td></tr>")
    rows.append("</table>")
    sec.html = "\n".join(rows)
    return sec


def cross_section_heatmaps(ds, status, out: Path) -> Section:
    """Each cross-section's error maps (:func:`heatmaps` on its slice), in a folder of its own."""
    sec = Section("Error maps per cross-section", "As a round store's error maps, for every (aspect, φi).")
    for label, folder, sub_ds, sub in cross_sections(ds, status):
        (out / folder).mkdir()
        part = heatmaps(sub_ds, sub, out / folder)
        sec.notes += [f"{label}: {n}" for n in part.notes]
        sec.images += [(f"{folder}/{f}", f"{label}: {c}") for f, c in part.images]
    return sec


def build_report(store, out_dir, progress: Callable[[int, int], None] | None = None,
                 fig7_samples: int = FIG7_SAMPLES, overwrite: bool = False) -> Path:
    """Write ``out_dir``/index.html and its PNGs from the suite store ``store``; returns the page.

    ``out_dir``'s parent must exist; an existing non-empty ``out_dir`` is replaced only with
    ``overwrite=True``. The report is built in a temporary sibling directory that is renamed to
    ``out_dir`` at the end: a failure (a damaged store, an interrupt) leaves no report folder, or
    the old one untouched. ``progress(done, total)`` is called after every step."""
    from ..outputs import atomic_output, check_output

    ds, status = open_suite(store)
    out_final = check_output(out_dir, overwrite=overwrite, what="report directory", directory=True,
                             hint="overwrite=True")
    with atomic_output(out_final, directory=True) as out:
        steps = [
            ("table", lambda: cross_section_table(ds, status)),
            ("error maps", lambda: cross_section_heatmaps(ds, status, out)),
            ("provenance", lambda: provenance(ds, status)),
        ] if "aspect" in ds.dims else [
            ("Fig. 2", lambda: fig_lobes(ds, status, out, 2, "R", 0.08, (4.0, -4.0), (0.5,),
                                         "R lobe: MC | nonsep | deon2011; η = 1.55, β = 0.08, θi = 0.5, α = +4° (top) and −4°.")),
            ("Fig. 3", lambda: fig_lobes(ds, status, out, 3, "TT", 0.04, (-2.0,), (0.0, 0.5, 1.0, 1.4),
                                         "TT lobe: MC | nonsep | deon2011; η = 1.55, α = −2°, β = 0.04, θi = 0, 0.5, 1, 1.4.")),
            ("Fig. 4", lambda: fig_lobes(ds, status, out, 4, "TRT", 0.04, (-2.0,), (0.0, 0.5, 1.0, 1.4),
                                         "TRT lobe: MC | nonsep | deon2011; η = 1.55, α = −2°, β = 0.04, θi = 0, 0.5, 1, 1.4.")),
            ("Fig. 5", lambda: fig5(ds, status, out)),
            ("Fig. 7", lambda: fig7(ds, status, out, samples=fig7_samples)),
            ("error maps", lambda: heatmaps(ds, status, out)),
            ("table", lambda: table_section(ds, status)),
            ("provenance", lambda: provenance(ds, status)),
        ]
        sections = []
        _IMAGES.clear()
        try:
            for i, (name, make) in enumerate(steps):
                sections.append(make())
                if progress:
                    progress(i + 1, len(steps))
        finally:
            _IMAGES.clear()
        (out / "index.html").write_text(_render(sections, f"fiberlab validation suite: {Path(store).name}"),
                                        encoding="utf-8")
    return out_final / "index.html"
