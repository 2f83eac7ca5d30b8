"""The best-fit separable reference: d'Eon 2011 lobes with a constant cone and width fitted to a
simulation by least squares.

The question it answers: is the non-separable model better than d'Eon 2011 only because d'Eon's
constant widths and shifts are badly chosen, or better than *any* separable lobe of that form?

For each simulation, absorption value and lobe p in R, TT, TRT the reference is

    S_p(theta_o, phi) = M(v_p, theta_cone_p, theta_o) N_p(phi; theta_d)

with N_p exactly d'Eon 2011's (:class:`~fiberlab.models.deon2011.DEon2011`, including its
attenuation, so also exactly nonsep's N_p) and M its longitudinal function
(:func:`fiberlab.lobes.longitudinal.longitudinal_scattering`), and two free constants per lobe:
the cone angle theta_cone_p (reported as the shift theta_cone_p + theta_i, which d'Eon fixes at
s_p alpha) and the width sigma_p = sqrt(v_p). The lobe's scale is not fitted: N_p carries the
attenuation both models share, M integrates to one for every (cone, v), so the fit changes where
and how wide the lobe is, not how much power it has -- exactly what nonsep changes. TRRT and the
higher orders are d'Eon 2011's, as in nonsep. The fit minimises the solid-angle-weighted squared
difference to the simulation, sum (S_p - S_MC,p)^2 dOmega, lobe by lobe.

On the lat-long grid a bin of the reference is Mbar_j(cone, v) x Nbar_jk: Mbar_j the bin average of
M over FIT_SUBROWS rows uniform in sin theta (1-D and cheap, so the fit resolves lobes narrower
than a bin), Nbar_jk the bin average of N_p from d'Eon's own image with M replaced by 1
(:class:`AzimuthalOnly`). That factorisation neglects only N_p's change with theta_d inside one
bin. With it the objective is sum_j dOmega_j (Mbar_j^2 b_j - 2 Mbar_j a_j) + const with
a_j = sum_k Nbar_jk S_jk and b_j = sum_k Nbar_jk^2, so a candidate costs one M row: the fit is a
coarse-to-fine grid search over (cone, ln sigma), all lobes and absorption values at once.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import drjit as dr
import numpy as np

from ..cache import cached
from .. import backend as _backend
from ..grid import LOBES, LatLong
from ..lobes.longitudinal import lobe_terms, longitudinal_from_terms
from ..models.lobe_parts import FlatLongitudinal, Lobe, cone_shift, deon_lobes, longitudinal_std
from ..models.lobe_sum import ProductModel
from .measures import longitudinal_profile, profile_peak, profile_width

__all__ = ["FITTED_LOBES", "AzimuthalOnly", "BestFit", "fit_separable", "longitudinal_rows"]

#: the lobes whose cone and width are fitted (d'Eon 2011's orders beyond TRT are kept)
FITTED_LOBES = ("R", "TT", "TRT")
#: rows per theta_o bin of the 1-D bin average of M
FIT_SUBROWS = 16
#: the fitted width sigma = sqrt(v) is searched in this range (radians)
SIGMA_RANGE = (2e-4, 1.5)
#: coarse grid (cone x ln sigma) shared by all lobes, then this many zoom levels of ZOOM_POINTS^2
COARSE = (49, 25)
ZOOM_LEVELS = 6
ZOOM_POINTS = 9


class AzimuthalOnly(ProductModel):
    """d'Eon 2011 with M_p = 1 for R, TT and TRT (:class:`~fiberlab.models.lobe_parts.FlatLongitudinal`):
    its image is the bin average of N_p alone (the factor the fit keeps). Only those three lobes are
    evaluated."""

    name = "deon2011_azimuthal"
    lobe_names = FITTED_LOBES

    def compose(self) -> dict[int, Lobe]:
        lobes = deon_lobes(self.fiber, self.max_order)
        for p in (0, 1, 2):
            lobes[p] = Lobe(p, FlatLongitudinal(), lobes[p].azimuthal)
        return lobes


def longitudinal_rows(cone: np.ndarray, sigma: np.ndarray, grid: LatLong, subrows: int = FIT_SUBROWS,
                      backend: str = "llvm") -> np.ndarray:
    """Bin averages of M(sigma^2, cone, theta_o) over the theta_o rows of ``grid``, ``subrows`` points
    per row uniform in sin theta: (n,) cone and sigma -> (n, n_theta), float64."""
    cone, sigma = np.broadcast_arrays(np.asarray(cone, float).ravel(), np.asarray(sigma, float).ravel())
    te = np.sin(grid.theta_edges)
    sub = (np.arange(subrows) + 0.5) / subrows
    th = np.arcsin(np.clip(te[:-1, None] + np.diff(te)[:, None] * sub[None, :], -1, 1)).ravel()
    n, m = cone.size, th.size
    mod = _backend.arrays(backend)
    F, UInt = mod.Float64, mod.UInt32
    # M's factors of a candidate alone and cos theta_o of a sub-row alone are computed once each
    # (half the kernel's transcendental functions); the (candidate, sub-row) grid is built and
    # averaged inside the kernel: only the row means come back to numpy, the same float64 numbers
    terms = lobe_terms(F(sigma ** 2), F(cone))
    theta_o = F(th)
    cos_o = dr.cos(theta_o)
    dr.eval(terms, cos_o)
    idx = dr.arange(UInt, n * m)
    cand, row = idx // m, idx % m
    vals = longitudinal_from_terms([dr.gather(F, t, cand) for t in terms], dr.gather(F, theta_o, row),
                                   dr.gather(F, cos_o, row))
    means = dr.block_sum(vals, subrows) * (1.0 / subrows)
    return np.asarray(means, dtype=np.float64).reshape(n, grid.n_theta)


def _coarse_candidates():
    """The coarse search grid (cone, log sigma): axes and (COARSE) meshes."""
    cc = np.linspace(-0.5 * math.pi, 0.5 * math.pi, COARSE[0])
    ls = np.linspace(math.log(SIGMA_RANGE[0]), math.log(SIGMA_RANGE[1]), COARSE[1])
    C, L = np.meshgrid(cc, ls, indexing="ij")
    return cc, ls, C, L


@cached("best-fit coarse rows", 8)
def _coarse_rows(n_phi: int, n_theta: int, backend: str) -> np.ndarray:
    """:func:`longitudinal_rows` of every coarse candidate on the grid: the same for every
    simulation on it, so computed once (read-only)."""
    _, _, C, L = _coarse_candidates()
    rows = longitudinal_rows(C.ravel(), np.exp(L.ravel()), LatLong(n_phi, n_theta), backend=backend)
    rows.setflags(write=False)
    return rows


@dataclass
class BestFit:
    """The fitted lobes of one simulation: cone angle and width per (mu_a, fitted lobe), and the
    reference image (mu_a, lobe, theta_o, phi) on the simulation's grid."""

    cone: np.ndarray        # (mu_a, 3) radians; the shift is cone + theta_i
    sigma: np.ndarray       # (mu_a, 3) radians
    fitted: np.ndarray      # (mu_a, 3) bool: False where the simulation's lobe has no power
    image: np.ndarray       # (mu_a, lobe, theta_o, phi)


def _initial(S: np.ndarray, grid: LatLong):
    """Cone and width of each MC lobe's longitudinal profile (peak, power-weighted std), as the
    centre of the first zoom level next to the coarse grid's best."""
    prof = longitudinal_profile(S, grid)
    peak = profile_peak(prof, grid.theta)
    width = profile_width(prof, grid.theta)
    bin_ = math.pi / grid.n_theta
    return np.nan_to_num(peak), np.clip(np.nan_to_num(width, nan=bin_), bin_ / 4, SIGMA_RANGE[1])


def fit_separable(sim_S: np.ndarray, azimuthal: np.ndarray, deon_image: np.ndarray, theta_i: float,
                  fiber, grid: LatLong, backend: str = "llvm") -> BestFit:
    """Fit the constant-cone, constant-width lobes (module docstring) to ``sim_S``.

    sim_S, deon_image: (mu_a, lobe, theta_o, phi) on ``grid`` (lobes of grid.LOBES);
    azimuthal: (mu_a, 3, theta_o, phi), the image of :class:`AzimuthalOnly` (Nbar);
    deon_image provides the unfitted lobes (TRRT, rest) and the fallback where a lobe is empty.
    """
    n_mu = sim_S.shape[0]
    li = [LOBES.index(l) for l in FITTED_LOBES]
    S = sim_S[:, li]                                            # (mu, 3, theta, phi)
    w = grid.solid_angle                                        # (theta,)
    a = (azimuthal * S).sum(axis=-1)                            # (mu, 3, theta)
    b = (azimuthal * azimuthal).sum(axis=-1)
    power = (S.sum(axis=-1) * w).sum(axis=-1)                   # (mu, 3)
    fitted = power > 0

    def objective(M, a_, b_):       # sum_theta w (M^2 b - 2 M a): M (..., cand, theta), a_, b_ (..., theta)
        return (np.einsum("...ct,...t->...c", M * M, w * b_, optimize=True)
                - 2.0 * np.einsum("...ct,...t->...c", M, w * a_, optimize=True))

    # identical fits (same a, b and start: e.g. R, which no absorption changes, at every mu_a of
    # one simulation) are run once: (mu, 3) -> (unique, 1), scattered back after the search
    c0_all, s0_all = _initial(S, grid)
    keys = np.concatenate([a.reshape(n_mu * 3, -1), b.reshape(n_mu * 3, -1),
                           c0_all.reshape(-1, 1), s0_all.reshape(-1, 1)], axis=1)
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    full_shape = (n_mu, 3)
    n_u = first.size
    a = a.reshape(n_mu * 3, -1)[first][:, None]
    b = b.reshape(n_mu * 3, -1)[first][:, None]
    c0, s0 = c0_all.reshape(-1)[first][:, None], s0_all.reshape(-1)[first][:, None]

    # coarse grid, shared by every lobe: one M row per candidate
    cc, ls, C, L = _coarse_candidates()
    lo_s, hi_s = ls[0], ls[-1]                                  # the log sigma range (linspace's exact ends)
    Mc = _coarse_rows(grid.n_phi, grid.n_theta, backend)                               # (cand, theta)
    obj = objective(Mc, a, b)                                                          # (unique, 1, cand)
    best = np.argmin(obj, axis=-1)
    cone, lsig = C.ravel()[best], L.ravel()[best]
    best_obj = np.take_along_axis(obj, best[..., None], axis=-1)[..., 0]
    # the profile's own moments as a second start; keep whichever is better
    M0 = longitudinal_rows(c0.ravel(), s0.ravel(), grid, backend=backend).reshape(n_u, 1, -1)
    o0 = objective(M0[:, :, None], a, b)[..., 0]
    take = o0 < best_obj
    cone, lsig, best_obj = np.where(take, c0, cone), np.where(take, np.log(s0), lsig), np.minimum(o0, best_obj)
    # zoom: a ZOOM_POINTS^2 grid around the best, shrinking by 2.5 per level
    dc = np.full_like(cone, cc[1] - cc[0])
    dl = np.full_like(cone, ls[1] - ls[0])
    u = np.linspace(-1.0, 1.0, ZOOM_POINTS)
    U, V = np.meshgrid(u, u, indexing="ij")
    for _ in range(ZOOM_LEVELS):
        dc = np.minimum(dc, 3.0 * np.exp(lsig))                 # the cone step never exceeds the width
        cand_c = np.clip(cone[..., None] + dc[..., None] * U.ravel(), -0.5 * math.pi, 0.5 * math.pi)
        cand_l = np.clip(lsig[..., None] + dl[..., None] * V.ravel(), lo_s, hi_s)
        M = longitudinal_rows(cand_c.ravel(), np.exp(cand_l.ravel()), grid, backend=backend)
        M = M.reshape(n_u, 1, -1, grid.n_theta)
        o = objective(M, a, b)
        k = np.argmin(o, axis=-1)
        ok = np.take_along_axis(o, k[..., None], axis=-1)[..., 0] < best_obj
        cone = np.where(ok, np.take_along_axis(cand_c, k[..., None], axis=-1)[..., 0], cone)
        lsig = np.where(ok, np.take_along_axis(cand_l, k[..., None], axis=-1)[..., 0], lsig)
        best_obj = np.minimum(best_obj, np.take_along_axis(o, k[..., None], axis=-1)[..., 0])
        dc, dl = dc / 2.5, dl / 2.5
    cone = cone[:, 0][inverse.ravel()].reshape(full_shape)
    lsig = lsig[:, 0][inverse.ravel()].reshape(full_shape)
    # empty lobes keep d'Eon 2011's own geometry
    for j, p in enumerate(range(3)):
        cone[:, j] = np.where(fitted[:, j], cone[:, j], -(theta_i - cone_shift(p) * fiber.alpha))
        lsig[:, j] = np.where(fitted[:, j], lsig[:, j], math.log(longitudinal_std(p, fiber.eta, fiber.beta)))
    sigma = np.exp(lsig)
    rows = longitudinal_rows(cone.ravel(), sigma.ravel(), grid, backend=backend).reshape(n_mu, 3, grid.n_theta)
    image = np.array(deon_image, dtype=np.float64, copy=True)
    image[:, li] = rows[..., None] * azimuthal
    return BestFit(cone=cone, sigma=sigma, fitted=fitted, image=image)
