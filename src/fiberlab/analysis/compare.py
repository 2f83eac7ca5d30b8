"""Models against the simulator: per-lobe error numbers and the paper-style side-by-side picture
(MC | nonsep | deon2011 | chiang2016, one row per lobe). The numbers are the suite's
(:func:`fiberlab.analysis.metrics.model_metrics`): one computation, whichever command prints them."""
from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Sequence

import numpy as np
import xarray as xr

from ..errors import FiberlabError
from ..grid import LOBES, LatLong
from .measures import MEASURES
from .metrics import measure_models, model_images, scored_models

DEFAULT_MODELS = ("nonsep", "deon2011", "chiang2016")
COMPARED_LOBES = ("R", "TT", "TRT")


def compare(sim: xr.Dataset, models: Sequence[str] = DEFAULT_MODELS, mu_a: float | None = None,
            lobes: Sequence[str] = COMPARED_LOBES, progress=None):
    """Each model against ``sim`` at one absorption value (``models``: names of
    :data:`fiberlab.analysis.metrics.MODELS`).

    Returns (table, images, metrics): ``table[model][lobe]`` = relative L1 (the suite's rel_l1),
    plus "MC noise" (the error of a simulation of the same size against the truth, estimated from
    the Poisson noise of the bins); ``images[model]`` = (lobe, theta_o, phi) in grid.LOBES order;
    ``metrics`` = every measure, the DataArray (model, measure, lobe_total) of
    :func:`~fiberlab.analysis.metrics.measure_models`.
    """
    from .figures import pick_mu_a

    for name in models:
        if name not in scored_models():
            raise FiberlabError(f"unknown model {name!r}; available: {', '.join(scored_models())}")
    mu = pick_mu_a(sim, mu_a)           # exactly a stored value (an error lists them), never the nearest
    unknown = [l for l in lobes if l not in [str(x) for x in sim.lobe.values]]
    if unknown:
        raise FiberlabError(f"unknown lobe {unknown[0]!r}; available: {', '.join(map(str, sim.lobe.values))}")
    # every absorption value of sim, as the suite images them (a model's orders depend on the
    # weakest absorption): the numbers are the suite's to the last bit
    imgs, _ = model_images(sim, models, progress=progress)
    for name, img in imgs.items():
        if img is None:
            raise FiberlabError(f"{name} cannot be evaluated for this fiber (eta={sim.attrs['eta']:g}, "
                                f"beta={sim.attrs['beta']:g})")
    c = [float(m) for m in sim.mu_a.values].index(float(mu))
    metrics = measure_models(sim, imgs).isel(mu_a=c)
    s = sim.sel(mu_a=mu)
    g = LatLong(sim.sizes["phi"], sim.sizes["theta_o"])
    rel = metrics.sel(measure="rel_l1")
    table = {name: {l: float(rel.sel(model=name, lobe_total=l)) for l in lobes} for name in models}
    table["MC noise"] = {l: noise_floor(s, l, g) for l in lobes}
    return table, {name: img[c] for name, img in imgs.items()}, metrics


def write_table(path, metrics: xr.DataArray, lobes: Sequence[str], about: dict) -> Path:
    """Every measure of ``metrics`` (model, measure, lobe_total) for ``lobes`` as .csv (one row
    per model and lobe) or .json (``about`` and the same rows)."""
    path = Path(path)
    rows = [{"model": str(m), "lobe": l, **{meas: float(metrics.sel(model=m, lobe_total=l, measure=meas))
                                             for meas in MEASURES}}
            for m in metrics.model.values for l in lobes]
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w", newline="") as f:
        if path.suffix.lower() == ".csv":
            w = csv.DictWriter(f, fieldnames=["model", "lobe", *MEASURES])
            w.writeheader()
            w.writerows(rows)
        else:
            json.dump({**about, "measures": list(MEASURES), "rows": rows}, f, indent=1)
    tmp.replace(path)
    return path


def noise_floor(s: xr.Dataset, lobe: str, g: LatLong) -> float:
    """Expected relative L1 of an MC image against its own mean, from binomial bin noise:
    E|X - p| ~ sqrt(2/pi) sigma per bin with sigma^2 = p / N (weights ~ 1)."""
    n = float(s.attrs["rays"])
    P = s["S"].sel(lobe=lobe).values * g.solid_angle[:, None]      # power fraction per bin
    total = P.sum()
    if total <= 0:
        return float("nan")
    return float(np.sqrt(2 / np.pi) * np.sqrt(np.maximum(P, 0) / n).sum() / total)


def format_table(table: dict, title: str = "") -> str:
    lobes = list(next(iter(table.values())).keys())
    lines = [title] if title else []
    lines.append("relative L1 error " + " ".join(f"{l:>8}" for l in lobes))
    for name, row in table.items():
        lines.append(f"{name:<18}" + " ".join(f"{row[l]:8.3f}" for l in lobes))
    return "\n".join(lines)


def compare_figure(sim: xr.Dataset, path, models: Sequence[str] = DEFAULT_MODELS, mu_a: float | None = None,
                   lobes: Sequence[str] = COMPARED_LOBES, gamma: float = 0.5, progress=None, table_path=None):
    """Write the side-by-side picture (.png, .pdf, .svg; its directory must exist; an existing
    picture is replaced, atomically); returns (path, printable error table). ``progress(done,
    total)`` is called after each model's image; ``table_path`` (.csv / .json), if given, receives
    every measure (:func:`write_table`)."""
    import matplotlib.pyplot as plt

    from .figures import (FIGURE_SUFFIXES, check_output, colorbar, draw_latlong, label_axes, pick_mu_a, title_of,
                          write_figure)

    check_output(path, FIGURE_SUFFIXES, overwrite=True, what="figure")       # before the work, not after
    table, images, metrics = compare(sim, models, mu_a, lobes, progress=progress)
    mu = pick_mu_a(sim, mu_a)
    s = sim.sel(mu_a=mu)
    if table_path is not None:
        attrs = {k: (v.item() if isinstance(v, np.generic) else v) for k, v in sim.attrs.items()}
        write_table(table_path, metrics, lobes, {"simulation": {k: v for k, v in attrs.items()
                                                                if isinstance(v, (str, int, float))},
                                                 "mu_a": float(mu)})
    cols = [("MC", s["S"])] + [(k, xr.DataArray(v, dims=("lobe", "theta_o", "phi"), coords={"lobe": list(LOBES)}))
                               for k, v in images.items()]
    fig, axes = plt.subplots(len(lobes), len(cols), figsize=(2.7 * len(cols) + 0.8, 1.75 * len(lobes) + 0.7),
                             squeeze=False, constrained_layout=True)
    for r, lobe in enumerate(lobes):
        vmax = float(np.nanmax(s["S"].sel(lobe=lobe).values))
        for c, (name, S) in enumerate(cols):
            err = "" if name == "MC" else f"  L1 {table[name][lobe]:.3f}"
            im = draw_latlong(axes[r, c], S.sel(lobe=lobe).values, vmax, gamma, f"{lobe}: {name}{err}")
        colorbar(fig, im, axes[r, :], label=f"{lobe}: S [1/sr]")     # the row's one shared scale (the MC's max)
    label_axes(axes)
    fig.suptitle(title_of(sim, float(s.mu_a)) + "   (one colour scale per row, shown at its right; colour S^%g)" % gamma,
                 fontsize=9)
    path = write_figure(fig, path)
    return path, format_table(table, title_of(sim, float(s.mu_a)))
