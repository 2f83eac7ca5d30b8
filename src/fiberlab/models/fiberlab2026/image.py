"""fiberlab2026's image on the simulator's lat-long grid at one incidence: R by its own sub-sampled
integral (:func:`reflection_image`), TT and TRT from the table's shapes with M and n_p averaged over
each bin (:func:`shaped_image`), TRRT and rest at point samples (docs/fiberlab2026.md §2). The
model's ``image`` (and so its ``image_bins``, what the suite scores) is :func:`image`.
"""
from __future__ import annotations

import math

import drjit as dr
import numpy as np
from scipy.special import ndtr

from ...grid import LOBES, LatLong
from ...jit_inputs import aligned
from ...lobes.bin_average import azimuthal_columns
from ...lobes.longitudinal import longitudinal_scattering
from ...lobes.longitudinal_moments import NARROW_STD
from ...special import TINY_DENOMINATOR
from ..base import sub_sample_indices, sub_sample_points
from .table import FITTED_GEOMETRY, R_IMAGE_MAX_SUB, R_IMAGE_PER_BETA, bin_profile

__all__ = ["image", "shaped_image", "reflection_image"]


def image(model, theta_i: float, resolution=(400, 100), supersample: int = 3, phi_i=0.0):
    """:meth:`~fiberlab.models.base.FiberModel.image` with the lobe weights and shapes of this one theta_i (two energy
    nodes simulated, not the whole table): TRRT and rest at k x k point samples per bin, R by
    :func:`reflection_image`, TT and TRT by :func:`shaped_image`."""
    theta_i, g, th, ph = model.image_grid(theta_i, resolution, supersample, phi_i)
    k = th.shape[1]
    F = model.Float
    i_theta, i_phi = sub_sample_indices(dr.uint32_array_t(F), g.n_theta, k, g.n_phi, k)
    TH, PH = dr.gather(F, F(th.ravel()), i_theta), dr.gather(F, F(ph.ravel()), i_phi)
    # n_TRRT(phi) at this theta_i on the image's phi sub-samples only (the h-quadrature, no table),
    # normalised by its own integral; every lane reads its column's value
    E = model.energies_table.at(theta_i)[:, :, 0]
    prof, A = model.dense.profiles_by_quadrature(theta_i, ph.ravel())
    W = np.zeros_like(E)
    W[3] = np.where(A[3] > TINY_DENOMINATOR, E[3] / np.maximum(A[3], TINY_DENOMINATOR), 0.0)
    W[4] = E[4] / (2.0 * math.pi)
    profiles = {3: [dr.gather(F, F(v), i_phi) for v in prof[3]]}
    vals = model.lobes_2026(dr.opaque(F, theta_i, dr.width(TH)), TH, PH, weights=W, profiles=profiles,
                           names=("TRRT", "rest"))
    S = model.image_from_values(vals, g, k, theta_i)["S"].values.copy()
    S[LOBES.index("R")] = reflection_image(model, theta_i, resolution, k)[None]
    shaped = shaped_image(model, theta_i, g, k, E)
    for p, name in ((1, "TT"), (2, "TRT")):
        S[LOBES.index(name)] = shaped[p]
    return model.image_dataset(S, g, theta_i)


def shaped_image(model, theta_i: float, g: LatLong, k: int, E: np.ndarray) -> dict:
    """Bin averages {p: (channel, n_theta, n_phi)} of TT and TRT at one incidence: n_p on k
    sub-columns per bin (TRT: d'Eon's N_TRT averaged over each sub-column exactly, by the
    h-quadrature's normal CDFs, times the ratio at its centre: point samples alias on the
    narrow caustics of small beta), the geometry of :meth:`~.assembly.DenseTables.shape_tables` at theta_i per
    sub-column, and M averaged over each theta_o row: its integral over the row by the normal
    CDF where the lobe is narrower than the rows' k sub-samples are apart (and than NARROW_STD,
    below which M cos theta_o is that normal to < 1 %), k points uniform in sin theta_o
    otherwise; M and n_p renormalised on these points so that each lobe's image integrates to
    E_p exactly (the model's own integral). k = 1: the values at the bins' centres
    (:meth:`~fiberlab.models.base.FiberModel.image`), nothing averaged or renormalised (n_TRT's integral: Z2)."""
    shapes = model.dense.shape_tables([theta_i])
    _, _, th, ph = model.image_grid(theta_i, (g.n_phi, g.n_theta), k)
    cols = ph.ravel()                                             # (n_phi k,)
    a_phi = np.abs(np.where(cols >= math.pi, cols - 2.0 * math.pi, cols))
    edges = g.theta_edges
    d_sin = np.diff(np.sin(edges))                                # row solid angle per unit phi
    F64 = model.mod.Float64
    n_mu = len(model.fiber.mu_a)
    d_phi = 2.0 * math.pi / cols.size
    spacing = math.pi / (g.n_theta * k)                          # of the theta_o sub-samples
    out = {}
    for p in FITTED_GEOMETRY:
        cone = bin_profile(shapes[p][0][0], a_phi)
        sd = np.sqrt(bin_profile(shapes[p][1][0], a_phi))
        narrow = sd < min(NARROW_STD, spacing) if k > 1 else np.zeros(cols.size, dtype=bool)
        Mbar = np.zeros((g.n_theta, cols.size))
        if np.any(narrow):
            z = (edges[:, None] - cone[None, narrow]) / sd[None, narrow]
            Mbar[:, narrow] = np.diff(ndtr(z), axis=0) / d_sin[:, None]
        if not np.all(narrow):
            c, v = cone[~narrow], sd[~narrow] ** 2
            T = np.repeat(th.ravel(), c.size)
            mv = longitudinal_scattering(aligned(F64, np.tile(v, th.size)), aligned(F64, np.tile(c, th.size)),
                                       aligned(F64, T))
            Mbar[:, ~narrow] = np.asarray(mv, dtype=np.float64).reshape(g.n_theta, k, c.size).mean(axis=1)
        if k > 1:
            norm = (Mbar * d_sin[:, None]).sum(axis=0)
            Mbar = np.where(norm > TINY_DENOMINATOR, Mbar / np.maximum(norm, TINY_DENOMINATOR), 0.0)
        if p == 1 or model.dense.tallied_trt:
            n = [bin_profile(shapes[f"n{p}"][0], a_phi)] * n_mu
            Z = np.ones(n_mu)
        else:
            f = model.fiber
            td = model.dense.profile_theta_d(theta_i)[2]
            if k > 1:
                n_trt = azimuthal_columns([(2, model.azimuthal_variance(2), None)], td, cols.size, f.eta,
                                          list(f.mu_a), model.n_nodes)[0]
                n_trt = [n_trt[:, c_] for c_ in range(n_mu)]
            else:
                n_trt = model.dense.profiles_by_quadrature(theta_i, cols)[0][2]
            r = bin_profile(shapes["ratio2"][0], a_phi)
            n = [n_trt[c_] * r for c_ in range(n_mu)]
            Z = shapes["Z2"][:, 0]
        img = np.zeros((n_mu, g.n_theta, g.n_phi))
        for c_ in range(n_mu):
            z = float(n[c_].sum() * d_phi) if k > 1 else float(Z[c_])
            if z > TINY_DENOMINATOR and E[p, c_] > 0.0:
                col = (Mbar * (n[c_] * (E[p, c_] / z))[None, :]).reshape(g.n_theta, g.n_phi, k)
                img[c_] = col.mean(axis=2)
        out[p] = img
    return out


def reflection_image(model, theta_i: float, resolution, supersample: int) -> np.ndarray:
    """Bin averages (n_theta, n_phi) of S_R on the image grid: ``supersample`` points per bin in phi
    and, in sin theta_o, enough that they are spaced at most 1 / R_IMAGE_PER_BETA beta in theta_o
    (at most R_IMAGE_MAX_SUB per bin): the R lobe is a cone ~2 beta wide, narrower than a bin at
    small beta, and coarser point samples alias on it."""
    n_phi, n_theta = int(resolution[0]), int(resolution[1])
    k = max(1, int(supersample))
    k_t = int(min(R_IMAGE_MAX_SUB, max(k, math.ceil(R_IMAGE_PER_BETA * (math.pi / n_theta) / model.fiber.beta))))
    theta_i, g, th, _ = model.image_grid(theta_i, resolution, k_t)
    _, _, _, ph = model.image_grid(theta_i, resolution, k)
    F = model.Float
    TH, PH = sub_sample_points(F, th, ph)
    r = model.reflection(dr.opaque(F, theta_i, dr.width(TH)), TH, PH)
    r = dr.block_sum(r, k_t * k) * (1.0 / (k_t * k))
    return np.asarray(r, dtype=np.float64).reshape(n_theta, n_phi)
