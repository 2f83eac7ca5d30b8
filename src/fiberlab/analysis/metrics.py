"""Every model against one simulation: the suite's per-task metrics (docs/report.md).

:func:`model_metrics` images each model of :data:`MODELS` on the simulation's grid, all absorption
values as channels of one image, and measures it against the simulation with
:func:`fiberlab.analysis.measures.measure_images` -- the same function that gives the store's noise
floors, so a model error and its floor are comparable number for number.

=====================  ========================================================================
``nonsep``             the paper's model, default (derived) widths
``nonsep_printed``     the paper's model with the widths as printed (``widths="printed"``)
``deon2011``           d'Eon et al. 2011 (constant widths and shifts from beta and alpha)
``chiang2016``         Chiang et al. 2016 as pbrt-v4 / Mitsuba 3 implement it
``bestfit_separable``  d'Eon 2011 with cone and width of R, TT, TRT fitted to this simulation
                       (:mod:`fiberlab.analysis.bestfit`)
=====================  ========================================================================

A model that cannot be evaluated for the fiber (its constructor raises FiberlabError, e.g. eta <= 1)
gets NaN metrics.
"""
from __future__ import annotations

import math
import time
from typing import Sequence

import numpy as np
import xarray as xr

from ..errors import FiberlabError
from ..grid import LOBES, LatLong
from ..fiber import Fiber, check_phi_i
from .bestfit import AzimuthalOnly, BestFit, fit_separable
from .measures import LOBES_TOTAL, MEASURES, measure_images

__all__ = ["MODELS", "VARIANTS", "scored_models", "model_spec", "IMAGE_PATHS", "model_metrics", "measure_models", "model_images",
           "supersample_for", "sim_images", "fiber_of"]

#: the built-in scored configurations, in the suite store's order: each registered model by its name,
#: nonsep with the printed widths, and the fitted separable model of the report (analysis.bestfit)
MODELS = ("nonsep", "nonsep_printed", "deon2011", "chiang2016", "bestfit_separable", "huang2022", "fiberlab2026")
#: scored configurations that are a registered model with options: name -> (model, options)
VARIANTS = {"nonsep_printed": ("nonsep", {"widths": "printed"})}
#: the fitted model (scored beside the analytic ones; not a registered model)
FITTED = "bestfit_separable"


def scored_models() -> tuple[str, ...]:
    """What the suite and ``fiberlab compare`` score: :data:`MODELS`, then every other registered
    model (``fiberlab.models.register``), by its name."""
    from .. import models

    return MODELS + tuple(n for n in models.names() if n not in MODELS)


def model_spec(name: str) -> tuple[str, dict]:
    """(registered model, options) of a scored configuration (not the fitted one)."""
    return VARIANTS.get(name, (name, {}))
#: image sub-samples per bin and axis, by the narrowest lobe std relative to the theta_o bin
#: (docs/report.md "image resolution": the measured discretisation error of each choice)
SUPERSAMPLE_STEPS = ((1.5, 2), (0.5, 3), (0.25, 4), (0.0, 6))


def fiber_of(sim: xr.Dataset, mu_a: Sequence[float] | None = None) -> Fiber:
    """The Fiber a simulation was run for (its attributes; ``mu_a`` overrides its absorption values)."""
    a = sim.attrs
    try:
        return Fiber(eta=float(a["eta"]), beta=float(a["beta"]), alpha=float(a["alpha"]),
                     mu_a=list(sim.mu_a.values) if mu_a is None else list(mu_a),
                     # stores written before GGX existed are Beckmann, before ellipses round
                     microfacets=str(a.get("microfacets", "beckmann")), aspect=float(a.get("aspect", 1.0)))
    except KeyError as e:
        raise FiberlabError(f"the dataset lacks the attribute {e} (not a fiberlab simulation)") from None


def supersample_for(fiber, n_theta: int) -> int:
    """Sub-samples per bin and axis for the model images of ``fiber``, from the narrowest lobe's
    std (TT: (eta - 1) beta; R: sqrt(2) beta) in theta_o bins: 2 from 1.5 bins, 3 from half a bin,
    4 from a quarter, 6 below (SUPERSAMPLE_STEPS)."""
    sigma = min(abs(fiber.eta - 1.0), math.sqrt(2.0)) * fiber.beta
    ratio = sigma / (math.pi / n_theta)
    for threshold, k in SUPERSAMPLE_STEPS:
        if ratio >= threshold:
            return k
    return SUPERSAMPLE_STEPS[-1][1]


def sim_images(sim: xr.Dataset) -> np.ndarray:
    """The simulation's S as (mu_a, lobe, theta_o, phi), float64, lobes in grid.LOBES order."""
    return np.asarray(sim["S"].sel(lobe=list(LOBES)).transpose("mu_a", "lobe", "theta_o", "phi").values,
                      dtype=np.float64)


#: how model_metrics images a model: "bins" (FiberModel.image_bins: each model's bin averages,
#: the d'Eon family's exact phi-bin integral and finer theta rows; default) or "points"
#: (FiberModel.image: k x k points per bin for every model, the reference the fast path is tested
#: against)
IMAGE_PATHS = ("bins", "points")


def _image(model, theta_i: float, res, k: int, images: str = "bins", phi_i=0.0) -> np.ndarray:
    make = model.image_bins if images == "bins" else model.image
    S = make(theta_i, resolution=res, supersample=k, phi_i=phi_i)["S"]
    if list(S.lobe.values) != list(LOBES):             # (the models' images are in LOBES order: no copy)
        S = S.sel(lobe=list(LOBES))
    return S.transpose("mu_a", "lobe", "theta_o", "phi").values


def model_images(sim: xr.Dataset, models: Sequence[str] | None = None, supersample: int | None = None,
                 seconds: dict | None = None, images: str = "bins",
                 progress=None) -> tuple[dict[str, np.ndarray | None], BestFit | None]:
    """Each model's image on ``sim``'s grid and absorption values, {name: (mu_a, lobe, theta_o,
    phi) or None where the model cannot be evaluated}, and the best fit (or None).

    ``seconds``, if given, receives the wall time of each model (the best fit's includes its
    azimuthal image and the fit, not the d'Eon 2011 image it reuses). ``images``: one of
    IMAGE_PATHS. ``progress(done, total)`` after each model of ``models`` (default: every
    :func:`scored_models`).
    """
    scored = scored_models()
    models = scored if models is None else models
    for name in models:
        if name not in scored:
            raise FiberlabError(f"unknown suite model {name!r}; available: {', '.join(scored)}")
    if images not in IMAGE_PATHS:
        raise FiberlabError(f"images must be one of {', '.join(IMAGE_PATHS)}, got {images!r}")
    from .. import models as _models

    fib = fiber_of(sim)
    theta_i = float(sim.attrs["theta_i"])
    phi_i = check_phi_i(sim.attrs.get("phi_i", 0.0))       # (simulations before ellipses: round)
    grid = LatLong(sim.sizes["phi"], sim.sizes["theta_o"])
    res = (grid.n_phi, grid.n_theta)
    k = supersample_for(fib, grid.n_theta) if supersample is None else int(supersample)
    seconds = {} if seconds is None else seconds
    wanted = list(models)
    if "bestfit_separable" in wanted and "deon2011" not in wanted:
        wanted.insert(0, "deon2011")
    out: dict[str, np.ndarray | None] = {}
    for name in wanted:
        if name == "bestfit_separable":
            continue
        reg, opts = model_spec(name)
        t0 = time.perf_counter()
        try:
            out[name] = _image(_models.get(reg, fib, **opts), theta_i, res, k, images, phi_i)
        except FiberlabError:
            out[name] = None
        seconds[name] = time.perf_counter() - t0
        if progress is not None and name in models:
            progress(sum(1 for m in out if m in models), len(models))
    fit = None
    if "bestfit_separable" in models:
        t0 = time.perf_counter()
        if out["deon2011"] is None:
            out["bestfit_separable"] = None
        else:
            az = _image(AzimuthalOnly(fib), theta_i, res, k, images)[:, :3]
            fit = fit_separable(sim_images(sim), az, out["deon2011"], theta_i, fib, grid)
            out["bestfit_separable"] = fit.image
        seconds["bestfit_separable"] = time.perf_counter() - t0
        if progress is not None:
            progress(len(models), len(models))
    return {m: out[m] for m in models}, fit


def model_metrics(sim: xr.Dataset, models: Sequence[str] | None = None, supersample: int | None = None,
                  seconds: dict | None = None, max_supersample: int | None = None,
                  mu_a: Sequence[float] | None = None, images: str = "bins", progress=None) -> xr.DataArray:
    """Every measure of every model against ``sim`` (the format fiberlab.simulate returns).

    Returns a DataArray (model, measure, mu_a, lobe_total) with the coordinates of the suite store;
    NaN where a model cannot be evaluated. attrs: ``supersample`` and ``seconds_<model>``.
    ``max_supersample`` caps the automatic sub-sampling (``suite run --max-supersample``); ``mu_a``
    restricts the metrics to these absorption values (``suite run --metrics-mu-a``; the rest NaN).
    ``images``: "bins" (default, :meth:`FiberModel.image_bins`) or "points" (the k x k point-sampled
    :meth:`FiberModel.image` of every model; docs/report.md compares the two). ``progress(done,
    total)`` after each model. This is the one computation of the error numbers: the suite's
    metrics, ``fiberlab compare`` and :func:`fiberlab.metrics` call it.
    """
    if not isinstance(sim, xr.Dataset) or "S" not in sim or "theta_i" not in sim.attrs:
        raise FiberlabError("model_metrics needs a simulation dataset (S and the theta_i attribute), got "
                            + (type(sim).__name__ if not isinstance(sim, xr.Dataset) else "a Dataset without them"))
    if isinstance(models, str):
        models = (models,)
    if mu_a is not None:      # only these absorption values (the others NaN): the cost grows with the
        wanted = [float(m) for m in mu_a]         # channels and, through max_order, with weak absorption
        have = [m for m in sim.mu_a.values if any(abs(m - w) <= 1e-9 * max(1.0, abs(w)) for w in wanted)]
        if not have:
            raise FiberlabError(f"none of the metrics' mu_a {wanted} is in the simulation ({list(sim.mu_a.values)})")
        part = model_metrics(sim.sel(mu_a=have), models, supersample, seconds, max_supersample, images=images,
                             progress=progress)
        return part.reindex(mu_a=sim.mu_a.values).assign_attrs(part.attrs)
    seconds = {} if seconds is None else seconds
    fib = fiber_of(sim)
    k = supersample_for(fib, sim.sizes["theta_o"]) if supersample is None else int(supersample)
    if max_supersample is not None:       # a cap for large runs: narrow lobes keep some discretisation error
        k = max(1, min(k, int(max_supersample)))
    imgs, _ = model_images(sim, models, k, seconds, images, progress=progress)
    da = measure_models(sim, imgs)
    da.attrs["supersample"] = k
    da.attrs["images"] = images
    for name, s in seconds.items():
        da.attrs[f"seconds_{name}"] = float(s)
    return da


def measure_models(sim: xr.Dataset, images: dict[str, np.ndarray | None]) -> xr.DataArray:
    """Every measure (:func:`fiberlab.analysis.measures.measure_images`) of each model image of
    :func:`model_images` against ``sim``: a DataArray (model, measure, mu_a, lobe_total), NaN for
    a model without an image."""
    ref = sim_images(sim)
    grid = LatLong(sim.sizes["phi"], sim.sizes["theta_o"])
    shape = (len(MEASURES), ref.shape[0], len(LOBES_TOTAL))
    values = [np.full(shape, np.nan) if img is None else measure_images(img, ref, grid) for img in images.values()]
    return xr.DataArray(np.stack(values), dims=("model", "measure", "mu_a", "lobe_total"),
                        coords={"model": list(images), "measure": list(MEASURES),
                                "mu_a": sim.mu_a.values, "lobe_total": list(LOBES_TOTAL)},
                        name="metrics")
