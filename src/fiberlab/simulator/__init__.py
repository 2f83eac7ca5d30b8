"""Ground-truth Monte Carlo simulation of a rough dielectric fiber (the paper's §2.1).

    sim = fiberlab.simulate(fiber, theta_i=0.5, rays=10_000_000, seed=0)

returns an xarray Dataset:

=================  =========================  ====================================================
``S``              (lobe, mu_a, theta_o, phi)  scattering function per steradian: power fraction
                                               in the bin / bin solid angle (h ~ U[-1, 1])
``energy``         (lobe, mu_a)                fraction of incident power in each lobe
``energy_stderr``  (lobe, mu_a)                its Monte Carlo standard error
``loss``           (mu_a,)                     power lost to shadowing, back-facing scales and
                                               truncation (sum of ``loss_cause``)
``loss_cause``     (cause, mu_a)               the loss split by cause
``total_stderr``   (mu_a,)                     standard error of energy.sum("lobe") + loss
=================  =========================  ====================================================

attrs: eta, beta, alpha, microfacets, aspect, phi_i, theta_i, rays, seed, version, seconds, backend,
and the tracer's limits.

An elliptical fiber (``Fiber(aspect=...)``) is lit at the azimuth ``phi_i`` from its major axis:

    sim = fiberlab.simulate(fiber.with_(aspect=0.7), theta_i=0.5, phi_i=math.pi / 4)

``phi_i="uniform"`` averages over a uniformly distributed orientation (a twisting fiber); the
image's phi is phi_o - phi_i either way, and S is normalised by the power the fiber intercepts
(docs/elliptical.md). The circle has no orientation: its results do not depend on phi_i.

Many incidences in one wavefront:

    sims = fiberlab.simulator.simulate_incidences(fiber, theta_i=[0.1, 0.5, 1.2], rays=200_000, seeds=[7, 8, 9])

traces every incidence's paths in the same kernel launches and returns the same variables with a
leading ``incidence`` dimension (coordinates ``theta_i`` and ``seed`` along it);
``sims.isel(incidence=k)`` is bit for bit ``simulate(fiber, theta_i[k], rays, seeds[k])``. A
simulation's cost at small β is mostly the loop over interactions (one kernel launch per pass of
the few trapped paths, whatever their number), which the incidences then share.
"""
from __future__ import annotations

import time
from typing import Callable, Iterable, Sequence

import numpy as np
import xarray as xr

from .. import backend as _backend
from ..errors import FiberlabError
from ..fiber import Fiber, as_mu_a, check_phi_i, check_rays, distinct_mu_a, check_resolution, check_theta
from ..grid import LOBES, LatLong
from . import tracer
from .tally import Tally
from .tracer import LOSS_CAUSES, Layout

#: rays per batch; part of the definition of a run (h is stratified per batch), so fixed
BATCH = 1 << 23
#: most paths of one wavefront of :func:`simulate_incidences` (all its incidences together; ~120
#: bytes of tracer state per path); more incidences are traced in several wavefronts
WAVEFRONT = 1 << 24


def _seed_state(seed: int) -> int:
    """The run's 64-bit seed state from a user seed (splitmix64's first output for that seed);
    each path's stream is hashed from it and the path number (:func:`tracer.path_rng`)."""
    return tracer.mix64((int(seed) + 0x9E3779B97F4A7C15) & 0xFFFFFFFFFFFFFFFF)


def simulate(fiber: Fiber, theta_i: float, rays: int = 10_000_000, seed: int = 0, *,
             mu_a: float | Iterable[float] | None = None, resolution: Sequence[int] = (400, 100),
             backend: str = "llvm", progress: Callable[[int, int], None] | None = None,
             analog_absorption: bool = False, phi_i: float | str = 0.0) -> xr.Dataset:
    """Trace ``rays`` paths through the rough fiber at incidence ``theta_i`` (radians).

    ``mu_a`` overrides ``fiber.mu_a``; every value is tallied from the same paths. ``resolution``
    is (n_phi, n_theta). ``progress(done, total)`` is called after every batch. The result is
    deterministic for a given seed (bit for bit, on any number of cores).

    ``analog_absorption=True`` (one μ_a value only) absorbs photons by killing them instead of
    weighting by exp(-μ_a L); it is slower and noisier and exists to validate the reweighting.

    ``phi_i`` (radians from the major axis, or "uniform") orients an elliptical fiber (module
    docstring); a round one ignores it.
    """
    if not isinstance(fiber, Fiber):
        raise FiberlabError(f"expected a fiberlab.Fiber, got {type(fiber).__name__}")
    theta_i = check_theta("theta_i", theta_i)
    phi_i = check_phi_i(phi_i)
    rays = check_rays(rays)
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise FiberlabError(f"seed must be a non-negative integer, got {seed!r}")
    mus = distinct_mu_a(fiber.mu_a if mu_a is None else as_mu_a(mu_a))
    n_phi, n_theta = check_resolution(resolution)
    if analog_absorption and len(mus) != 1:
        raise FiberlabError("analog_absorption needs exactly one mu_a value")
    analog_mu = mus[0] if analog_absorption else None
    mod = _backend.arrays(backend)
    lay = Layout(len(LOBES), n_theta, n_phi)
    tally = Tally(mod, lay, mus)
    state = _seed_state(seed)

    t0 = time.perf_counter()
    done = 0
    while done < rays:
        count = min(BATCH, rays - done)
        paths = tracer.trace_batch(mod, done, count, state, theta_i, fiber.eta, fiber.beta, fiber.alpha, lay,
                                   analog_mu=analog_mu, microfacets=fiber.microfacets, aspect=fiber.aspect,
                                   phi_i=phi_i)
        tally.add(paths, zero_absorption=analog_absorption)
        done += count
        if progress is not None:
            progress(done, rays)
    seconds = time.perf_counter() - t0
    ds = _dataset(tally, lay, fiber, theta_i, rays, seed, mus, seconds, backend, phi_i)
    ds.attrs["absorption"] = "analog" if analog_absorption else "reweighted"
    return ds


def simulate_incidences(fiber: Fiber, theta_i: Sequence[float], rays: int = 10_000_000,
                        seeds: int | Sequence[int] = 0, *, mu_a: float | Iterable[float] | None = None,
                        resolution: Sequence[int] = (400, 100), backend: str = "llvm",
                        progress: Callable[[int, int], None] | None = None,
                        phi_i: float | str = 0.0) -> xr.Dataset:
    """:func:`simulate` at every incidence of ``theta_i`` (radians), ``rays`` paths each, traced
    together: up to WAVEFRONT paths (all incidences) share each wavefront's kernel launches.

    ``seeds`` is one seed for every incidence or one per incidence. The result has the variables of
    :func:`simulate` with a leading ``incidence`` dimension and the coordinates ``theta_i`` and
    ``seed`` along it; ``.isel(incidence=k)`` equals ``simulate(fiber, theta_i[k], rays, seeds[k],
    mu_a=mu_a, resolution=resolution)`` bit for bit (the same per-path random states and strata of
    h, the same fixed-point tally per incidence). attrs: those of :func:`simulate` but theta_i and
    seed; ``seconds`` is the whole call's. ``progress(done, total)`` counts paths of all incidences.
    One ``phi_i`` (as :func:`simulate`'s) orients every incidence.
    """
    if not isinstance(fiber, Fiber):
        raise FiberlabError(f"expected a fiberlab.Fiber, got {type(fiber).__name__}")
    phi_i = check_phi_i(phi_i)
    if isinstance(theta_i, (str, bytes)) or not isinstance(theta_i, (Sequence, np.ndarray)):
        raise FiberlabError(f"theta_i must be a sequence of incidences (radians), got {theta_i!r}")
    thetas = [check_theta("theta_i", t) for t in np.asarray(theta_i, dtype=object).ravel()]
    if not thetas:
        raise FiberlabError("theta_i must hold at least one incidence")
    rays = check_rays(rays)
    seed_list = [seeds] * len(thetas) if isinstance(seeds, (int, np.integer)) else seeds
    if isinstance(seed_list, (str, bytes)) or not isinstance(seed_list, (Sequence, np.ndarray)):
        raise FiberlabError(f"seeds must be a non-negative integer or one per incidence, got {seeds!r}")
    seed_list = list(np.asarray(seed_list, dtype=object).ravel())
    if len(seed_list) != len(thetas):
        raise FiberlabError(f"seeds must be one per incidence: {len(seed_list)} seeds for {len(thetas)} incidences")
    for sd in seed_list:
        if isinstance(sd, bool) or not isinstance(sd, (int, np.integer)) or sd < 0:
            raise FiberlabError(f"seeds must be non-negative integers, got {sd!r}")
    seed_list = [int(sd) for sd in seed_list]
    mus = distinct_mu_a(fiber.mu_a if mu_a is None else as_mu_a(mu_a))
    n_phi, n_theta = check_resolution(resolution)
    mod = _backend.arrays(backend)
    lay = Layout(len(LOBES), n_theta, n_phi)
    n_inc = len(thetas)
    tally = Tally(mod, lay, mus, nodes=n_inc)
    states = [_seed_state(sd) for sd in seed_list]

    t0 = time.perf_counter()
    done = 0
    while done < rays:
        count = min(BATCH, rays - done)
        per_wave = max(1, WAVEFRONT // count)
        for k0 in range(0, n_inc, per_wave):
            k1 = min(k0 + per_wave, n_inc)
            paths = tracer.trace_batch(mod, done, count, states[k0:k1], thetas[k0:k1], fiber.eta, fiber.beta,
                                       fiber.alpha, lay, microfacets=fiber.microfacets, aspect=fiber.aspect,
                                       phi_i=phi_i)
            tally.add(paths, first_node=k0, n_nodes=k1 - k0)
            if progress is not None:
                progress(done * n_inc + count * k1, rays * n_inc)
        done += count
    seconds = time.perf_counter() - t0
    ds = _dataset(tally, lay, fiber, thetas, rays, seed_list, mus, seconds, backend, phi_i)
    ds.attrs["absorption"] = "reweighted"
    return ds


def _dataset(tally: Tally, lay: Layout, fiber: Fiber, theta_i, rays, seed, mus, seconds, backend,
             phi_i=0.0) -> xr.Dataset:
    """The result Dataset; with ``theta_i`` and ``seed`` sequences (one per tally node), the
    variables carry a leading ``incidence`` dimension."""
    from ..version import __version__

    g = LatLong(lay.n_phi, lay.n_theta)
    multi = isinstance(theta_i, list)
    nodes = range(tally.nodes)
    lead = ("incidence",) if multi else ()
    pick = (lambda per_node: np.stack([per_node(k) for k in nodes])) if multi else (lambda per_node: per_node(0))
    # power fraction per bin / solid angle
    S = tally.histogram(g.solid_angle, node=None) if multi else tally.histogram(g.solid_angle)
    ge, gs = pick(tally.group_energy), pick(tally.group_stderr)
    nl = lay.n_lobes
    coords = {"lobe": list(LOBES), "mu_a": list(mus), "cause": list(LOSS_CAUSES), **g.coords()}
    if multi:
        coords.update(theta_i=("incidence", np.asarray(theta_i, dtype=np.float64)),
                      seed=("incidence", np.asarray(seed, dtype=np.int64)))
    ds = xr.Dataset(
        {
            "S": (lead + ("lobe", "mu_a", "theta_o", "phi"), S),
            "energy": (lead + ("lobe", "mu_a"), ge[..., :nl, :]),
            "energy_stderr": (lead + ("lobe", "mu_a"), gs[..., :nl, :]),
            "loss": (lead + ("mu_a",), pick(lambda k: tally.group_energy(k)[nl:].sum(axis=0))),
            "loss_cause": (lead + ("cause", "mu_a"), ge[..., nl:, :]),
            "total_stderr": (lead + ("mu_a",), pick(tally.total_stderr)),
        },
        coords=coords,
    )
    ds["S"].attrs.update(units="1/sr", long_name="scattering function S(theta_i, theta_o, phi)")
    ds["theta_o"].attrs.update(units="rad", long_name="exit longitudinal angle (bin centre)")
    ds["phi"].attrs.update(units="rad", long_name="azimuth phi_o - phi_i (bin centre)")
    ds["mu_a"].attrs.update(long_name="absorption coefficient per unit fiber radius")
    ds.attrs.update(kind="simulation", eta=fiber.eta, beta=fiber.beta, alpha=fiber.alpha, microfacets=fiber.microfacets,
                    aspect=fiber.aspect, phi_i=phi_i if isinstance(phi_i, str) else float(phi_i))
    if not multi:
        ds.attrs.update(theta_i=float(theta_i))
    ds.attrs.update(rays=int(rays))
    if not multi:
        ds.attrs.update(seed=int(seed))
    ds.attrs.update(version=__version__, random_streams=tracer.RANDOM_STREAMS, seconds=float(seconds), backend=backend,
                    batch=tracer_batch(), max_interactions=tracer.MAX_INTERACTIONS)
    return ds


def tracer_batch() -> int:
    return BATCH


__all__ = ["simulate", "simulate_incidences", "LOSS_CAUSES"]
