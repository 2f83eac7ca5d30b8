"""fiberlab2026's table, measured: every node of :func:`~fiberlab.models.fiberlab2026.energy_nodes`
simulated twice (the energy simulation and the shape tally of TT and TRT) and reduced to the
:class:`~fiberlab.models.fiberlab2026.FiberLab2026Table` the model reads.

Node k is ``fl.simulate(fiber, theta[k], rays, seed + k, resolution=(2, PROFILE_BINS))`` and its shape
tally ``fl.simulate(fiber with the one channel shape_mu_a, theta[k], shape_rays, shape_seed(k),
resolution=(SHAPE_PHI, SHAPE_THETA))``, bit for bit, whichever nodes share a wavefront of
:func:`fiberlab.simulator.simulate_incidences`: a table is a fixed, reproducible function of the
material (docs/fiberlab2026.md §1.1). An elliptical fiber's nodes are simulated averaged over its
orientation (``phi_i="uniform"``: the twisting fiber, docs/elliptical.md).

    table = build_table(fiber)                 # the complete table (64-80 nodes, about a second)
    fl.save(table.to_dataset(), "brown.nc")    # a file the model, the plugin and C++ read
"""
from __future__ import annotations

import math
import time

import numpy as np

from .. import backend as _backend
from ..fiber import UNIFORM_ORIENTATION, Fiber
from ..grid import LOBES, LatLong
from ..models.fiberlab2026.table import (ENERGY_SEED, FITTED_GEOMETRY, PROFILE_BINS, PROFILE_MIN_ENERGY,
                                         RAYS_PER_NODE, SHAPE_BINS, SHAPE_MIN_POWER, SHAPE_PHI, SHAPE_RAYS,
                                         SHAPE_THETA, FiberLab2026Table, fill_bins)
from ..simulator import simulate_incidences

__all__ = ["build_table", "shape_fiber"]


def shape_fiber(table: FiberLab2026Table) -> Fiber:
    """The fiber of the shape tally: the table's with the single channel ``table.shape_mu_a``."""
    return table.fiber.with_(mu_a=[table.shape_mu_a])


def orientation_of(fiber: Fiber):
    """The ``phi_i`` a table of ``fiber`` is measured at: the round fiber has none (0), an
    elliptical one is averaged over its orientation ("uniform")."""
    return 0.0 if fiber.is_round else UNIFORM_ORIENTATION


def build_table(fiber: Fiber, *, rays: int = RAYS_PER_NODE, shape_rays: int = SHAPE_RAYS, seed: int = ENERGY_SEED,
                backend: str = "llvm", nodes=None, table: FiberLab2026Table | None = None) -> FiberLab2026Table:
    """The table of ``fiber``: every node (or the indices ``nodes``), simulated in one wavefront per
    tally; ``table``: fill the nodes it lacks of this one instead of a new one (its measuring
    parameters are kept)."""
    tab = FiberLab2026Table.empty(fiber, rays, shape_rays, seed) if table is None else table
    wanted = range(tab.theta.size) if nodes is None else sorted(set(int(k) for k in nodes))
    todo = [k for k in wanted if np.isnan(tab.loss[0, k])]
    if not todo:
        return tab
    backend = _backend.plain(backend)
    t0 = time.perf_counter()
    thetas = [float(tab.theta[k]) for k in todo]
    phi_i = orientation_of(tab.fiber)
    ds = simulate_incidences(tab.fiber, thetas, rays=tab.rays, seeds=[tab.seed + k for k in todo],
                             resolution=(2, PROFILE_BINS), backend=backend, phi_i=phi_i)
    energy, stderr, loss = ds["energy"].values, ds["energy_stderr"].values, ds["loss"].values
    S = ds["S"].values                                       # (node, lobe, channel, theta, phi)
    for j, k in enumerate(todo):
        tab.energy[:, :, k] = energy[j]
        _profile_moments(tab, k, S[j])
        tab.stderr[:, :, k] = stderr[j]
        tab.loss[:, k] = loss[j]
    ds = simulate_incidences(shape_fiber(tab), thetas, rays=tab.shape_rays, seeds=[tab.shape_seed(k) for k in todo],
                             resolution=(SHAPE_PHI, SHAPE_THETA), backend=backend, phi_i=phi_i)
    S = ds["S"].values[:, :, 0]                              # (node, lobe, theta, phi)
    for j, k in enumerate(todo):
        _shape_moments(tab, k, S[j])
    tab.seconds += time.perf_counter() - t0
    return tab


def _shape_moments(tab: FiberLab2026Table, k: int, S: np.ndarray) -> None:
    """shape_power / shape_mean / shape_std of node k from its (lobe, theta_o, phi) shape image."""
    g = LatLong(SHAPE_PHI, SHAPE_THETA)
    n = SHAPE_BINS
    for s, li in enumerate(FITTED_GEOMETRY):
        P = S[li] * g.solid_angle[:, None]
        P = P[:, n:] + P[:, :n][:, ::-1]                          # fold phi <-> -phi: bin b is |phi| in [b, b + 1] pi / n
        pw = P.sum(axis=0)
        total = float(pw.sum())
        if total < PROFILE_MIN_ENERGY:
            continue
        ok = pw >= SHAPE_MIN_POWER * total
        w = P / np.maximum(pw, 1e-300)
        m = (w * g.theta[:, None]).sum(axis=0)
        var = (w * (g.theta[:, None] - m) ** 2).sum(axis=0) - (math.pi / SHAPE_THETA) ** 2 / 12.0
        sd = np.sqrt(np.maximum(var, (0.1 * math.pi / SHAPE_THETA) ** 2))
        tab.shape_power[s, :, k] = pw / total
        tab.shape_mean[s, :, k] = fill_bins(m, ok)
        tab.shape_std[s, :, k] = fill_bins(sd, ok)


def _profile_moments(tab: FiberLab2026Table, k: int, S: np.ndarray) -> None:
    """profile_mean / profile_std of node k from its (lobe, channel, theta_o, phi) image."""
    g = LatLong(2, PROFILE_BINS)
    prof = (S * g.solid_angle[None, None, :, None]).sum(axis=-1)
    tot = prof.sum(axis=-1, keepdims=True)                       # (lobe, channel, 1)
    p = (np.where(tot > 0, prof / np.maximum(tot, 1e-300), 0.0)).mean(axis=1)   # (lobe, theta)
    for li in range(len(LOBES)):
        if np.mean(tab.energy[li, :, k]) >= PROFILE_MIN_ENERGY and p[li].sum() > 0:
            w = p[li] / p[li].sum()
            m = float((w * g.theta).sum())
            var = float((w * (g.theta - m) ** 2).sum()) - (math.pi / PROFILE_BINS) ** 2 / 12.0
            tab.profile_mean[li, k] = m
            tab.profile_std[li, k] = math.sqrt(max(var, (0.1 * math.pi / PROFILE_BINS) ** 2))
