"""Bin-averaged images of the d'Eon 2011 family (deon2011, nonsep and its variants): the suite's
fast image path (:meth:`fiberlab.models.deon2011.DEon2011.image_bins`).

The simulator's histogram estimates the average of S over each lat-long bin. The point-sampled
:meth:`~fiberlab.models.base.FiberModel.image` averages k x k points per bin; for the narrow lobes of
small beta it needs k = 6 and still does not converge (docs/report.md), and every point runs the
h-quadrature of every order the azimuthal table cannot hold. This path computes the same average
(the same lobes: M_p from the model's own :meth:`longitudinal`, N_p from the d'Eon quadrature or
table) with the structure of the bins made explicit:

* rows: each theta_o bin is split into k sub-rows (uniform in sin theta, the current sample rows);
  N_p is taken at the sub-row centre (theta_d fixed), M_p is averaged over the sub-row with
  ``q`` points (:func:`fine_points`: enough to resolve the narrowest lobe, 1 for wide lobes) for
  R, TT and TRT and with :data:`ROW_POINTS_1D` points for the orders p >= 3, whose geometry is
  d'Eon 2011's constant one (one function of theta_o per order, shared by every model of the family).
* columns: N_p of an order the table does not hold is averaged over each column *exactly*
  (:func:`fiberlab.lobes.bin_average.azimuthal_columns`: the normal CDF per quadrature node)
  instead of at k points; tabulated orders are averaged over the k sub-column points (the table's
  own accuracy, as :meth:`image`). R, TT and TRT, whose geometry may depend on phi (nonsep), keep k
  sub-columns, M at each sub-column centre times the sub-column average of N_p. For the tabulated
  orders of TRRT and rest, the average over a bin's k x k sub-samples of M_p(sub-row) N_p is a
  weighted sum of table lookups, and the table's interpolation is linear in its values: it is
  computed as the table contracted with the summed interpolation weights
  (:meth:`~fiberlab.lobes.azimuthal_table.AzimuthalTable.weighted_sums`), at the cost of the
  table's size rather than of a lookup per sub-sample, order and channel.
* sharing: the azimuthal factors (N_R, N_TT, N_TRT on the sub-grid, the TRRT and rest lobes, which
  are d'Eon 2011's for every model of the family) depend on the material, theta_i and the grid
  only, so deon2011, nonsep, nonsep_printed and the best fit's azimuthal image compute them once per
  trace (a one-entry cache, :func:`azimuthal_factors`), all mu_a channels at once.

Accuracy against the point-sampled path and against a converged reference, next to the Monte
Carlo noise floor: docs/report.md "Image resolution and cost" and tests/test_binned_image.py.
"""
from __future__ import annotations

import math

import drjit as dr
import numpy as np
from scipy import sparse

from ..backend import channels_last
from ..cache import Cache
from ..grid import LOBES, LatLong
from ..jit_inputs import aligned
from ..lobes.azimuthal import smooth_reflection_azimuth
from ..lobes.bin_average import azimuthal_columns, tail_energy_rows

__all__ = ["binned_lobes", "azimuthal_factors", "fine_points", "ROW_POINTS_1D", "MAX_FINE_POINTS"]

#: points per sub-row for the theta-only M_p of the orders p >= 3 (1-D, cheap)
ROW_POINTS_1D = 16
#: the most points per sub-row for R, TT and TRT (their M is evaluated on the 2-D sub-grid)
MAX_FINE_POINTS = 8
#: fine points per narrowest-lobe std: q = ceil(FINE_PER_SIGMA x sub-row width / sigma_min)
FINE_PER_SIGMA = 1.5


def fine_points(fiber, n_theta: int, k: int) -> int:
    """Points per sub-row for averaging M of R, TT, TRT: the sub-row width (pi / (n_theta k))
    over the narrowest lobe std (TT: (eta - 1) beta, R: sqrt(2) beta) times FINE_PER_SIGMA, in
    [1, MAX_FINE_POINTS]."""
    sigma = max(min(abs(fiber.eta - 1.0), math.sqrt(2.0)) * fiber.beta, 1e-12)
    q = math.ceil(FINE_PER_SIGMA * (math.pi / (n_theta * k)) / sigma)
    return int(min(max(q, 1), MAX_FINE_POINTS))


def _rows(g: LatLong, k: int, q: int):
    """(sub-row centres (n_theta k,), fine points (n_theta k, q)), uniform in sin theta."""
    te = np.sin(g.theta_edges)
    d = np.diff(te)[:, None, None]
    centre = te[:-1, None, None] + d * ((np.arange(k)[None, :, None] + 0.5) / k)
    fine = te[:-1, None, None] + d * ((np.arange(k)[None, :, None] + (np.arange(q)[None, None, :] + 0.5) / q) / k)
    asin = lambda s: np.arcsin(np.clip(s, -1.0, 1.0))  # noqa: E731
    return asin(centre).reshape(-1), asin(fine).reshape(-1, q)


def _cols(g: LatLong, k: int) -> np.ndarray:
    """Sub-column centres (n_phi k,), uniform in phi."""
    pe = g.phi_edges
    return (pe[:-1, None] + np.diff(pe)[:, None] * ((np.arange(k)[None, :] + 0.5) / k)).reshape(-1)


def _separable_m(model, p: int, theta_i: float, fine: np.ndarray, centre: np.ndarray | None = None):
    """M_p averaged over each sub-row (orders whose geometry depends on theta_i alone): (rows,);
    with ``centre`` also its first moment about the sub-row centre, mean M (theta - centre)."""
    F = model.Float
    to = aligned(F, fine.ravel())
    n = dr.width(to)
    m = model.longitudinal(p, dr.opaque(F, theta_i, n), to, dr.zeros(F, n))
    m = np.asarray(m + dr.zeros(F, n), dtype=np.float64).reshape(fine.shape)
    if centre is None:
        return m.mean(axis=1)
    return m.mean(axis=1), (m * (fine - centre[:, None])).mean(axis=1)


def _row_slope(N: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """dN/dtheta along axis 0 (the sub-rows, theta increasing) by central differences, one-sided
    at the ends, in N's precision."""
    d = np.empty_like(N)
    w = (theta[2:] - theta[:-2]).astype(N.dtype)
    np.subtract(N[2:], N[:-2], out=d[1:-1])                   # in place: N is (sub-rows, sub-columns, ...)
    np.divide(d[1:-1], w.reshape((-1,) + (1,) * (N.ndim - 1)), out=d[1:-1])
    d[0] = (N[1] - N[0]) / N.dtype.type(theta[1] - theta[0])
    d[-1] = (N[-1] - N[-2]) / N.dtype.type(theta[-1] - theta[-2])
    return d


def _block_mean(m: np.ndarray, N: np.ndarray, g: LatLong, k: int) -> np.ndarray:
    """The mean of m x N over each bin's k x k sub-grid points: m (rows, cols), N (rows, cols,
    channels); (n_theta, n_phi, channels). One einsum: no (rows, cols, channels) temporary."""
    Nb = N.reshape(g.n_theta, k, g.n_phi, k, N.shape[-1])
    out = np.einsum("aibj,aibjc->abc", m.reshape(g.n_theta, k, g.n_phi, k), Nb)
    return out * out.dtype.type(1.0 / (k * k))


def _row_block_mean(m: np.ndarray, N_cols: np.ndarray, g: LatLong, k: int) -> np.ndarray:
    """:func:`_block_mean` for a factor constant along the sub-row, m (rows, 1), from N already
    summed over each bin's k sub-columns, N_cols (rows, n_phi, channels)."""
    out = np.einsum("ai,aibc->abc", m.reshape(g.n_theta, k), N_cols.reshape(g.n_theta, k, g.n_phi, -1))
    return out * out.dtype.type(1.0 / (k * k))


def _column_sums(N: np.ndarray, g: LatLong, k: int) -> np.ndarray:
    """N (rows, cols, channels) summed over each bin's k sub-columns: (rows, n_phi, channels). (An
    einsum: twice as fast as ndarray.sum over the middle axis.)"""
    return np.einsum("rbjc->rbc", N.reshape(N.shape[0], g.n_phi, k, N.shape[-1]))


class _Factors:
    """The azimuthal factors of one (material, theta_i, grid, k): see :func:`azimuthal_factors`."""

    def slope(self, p: int) -> np.ndarray:
        """dN_p/dtheta_o on the sub-grid (rows: sub-row centres), computed once."""
        if p not in self._slopes:
            self._slopes[p] = _row_slope(self.N[p], self.theta_r)
        return self._slopes[p]

    def column_sums(self, p: int, g: LatLong) -> tuple[np.ndarray, np.ndarray]:
        """N_p and its slope summed over each bin's sub-columns (what a lobe whose M does not depend
        on phi needs), computed once."""
        if p not in self._column_sums:
            self._column_sums[p] = (_column_sums(self.N[p], g, self.k), _column_sums(self.slope(p), g, self.k))
        return self._column_sums[p]

    def __init__(self, model, theta_i: float, g: LatLong, k: int):
        f = model.fiber
        self.k = k
        self._slopes, self._column_sums = {}, {}
        mus = list(f.mu_a)
        n_mu = len(mus)
        theta_r, fine1 = _rows(g, k, ROW_POINTS_1D)
        phi_c = _cols(g, k)
        self.theta_r, self.phi_c = theta_r, phi_c
        n_r, n_c = theta_r.size, phi_c.size
        theta_d = 0.5 * (theta_r - theta_i)
        F = model.Float
        # the grid of (sub-row centre, sub-column centre), row-major
        TD = aligned(F, np.repeat(theta_d, n_c))
        PH = aligned(F, np.tile(phi_c, n_r))
        cos_d = dr.cos(TD)
        table = model.table if model.azimuthal == "table" else None
        tabulated = set(table.grids) if table is not None else set()
        P = model.max_order
        # R: the smooth azimuth (no absorption)
        n_r_ = smooth_reflection_azimuth(PH, TD, f.eta)
        real = np.float32 if model.dtype == "float32" else np.float64     # the model's precision
        self.N = {0: np.asarray(n_r_, dtype=real).reshape(n_r, n_c, 1)}
        # TT, TRT: N_p on the sub-grid (channels last)
        for p in (1, 2):
            if p in tabulated:
                arr = channels_last(table.orders_at([p], PH, cos_d)[p], real).reshape(n_r, n_c, n_mu)
            else:
                arr = azimuthal_columns([(p, model.azimuthal_variance(p), None)], theta_d, n_c, f.eta, mus,
                                        model.n_nodes).astype(real)
            self.N[p] = arr
        # TRRT and rest: d'Eon 2011's constant geometry, M_p a function of theta_o only
        ms = {p: _separable_m(model, p, theta_i, fine1) for p in range(3, P + 2)}
        cos_r = np.cos(theta_d)
        col_mean = sparse.kron(sparse.eye(g.n_phi), np.full((1, k), 1.0 / k), format="csr")   # (n_phi, n_c)
        sub_rows = (np.arange(n_r) // k, np.arange(n_r))          # (bin, sub-row) of each sub-row
        self.S = {}
        for name, ps in (("TRRT", [3]), ("rest", list(range(4, P + 1)))):
            rows = np.zeros((n_r, g.n_phi, n_mu))
            tab = [p for p in ps if p in tabulated]
            quad = [p for p in ps if p not in tabulated]
            if quad:
                terms = [(p, model.azimuthal_variance(p), ms[p]) for p in quad]
                rows += azimuthal_columns(terms, theta_d, g.n_phi, f.eta, mus, model.n_nodes)
            if name == "rest":      # the closed-form remainder of the orders > P, uniform in phi
                tail = tail_energy_rows(P + 1, theta_d, f.eta, mus, model.n_nodes)
                rows += (ms[P + 1] / (2.0 * math.pi))[:, None, None] * tail[:, None, :]
            bins = rows.reshape(g.n_theta, k, g.n_phi, n_mu).mean(axis=1)
            if tab:                 # the bin mean of M_p(sub-row) x N_p, as a contraction of the table
                weights = {p: sparse.csr_matrix((ms[p] / k, sub_rows), shape=(g.n_theta, n_r)) for p in tab}
                bins += table.weighted_sums(weights, cos_r, col_mean, phi_c)
            self.S[name] = np.maximum(bins, 0.0)


#: one entry: a trace's models ask for the same factors in turn
_CACHE = Cache("binned image factors", 1)


def azimuthal_factors(model, theta_i: float, g: LatLong, k: int) -> _Factors:
    """The parts of the image every model of the d'Eon family shares at (material, theta_i, grid,
    k): N_R, N_TT and N_TRT on the k x k sub-grid (channels last) and the TRRT and rest lobes as
    bin averages. One entry is kept (a trace's models ask for the same one in turn)."""
    f = model.fiber
    # the parts of the orders computed here (TRRT and rest: their geometry, every order's v_N)
    parts = tuple(model.lobe_table[p].geometry for p in range(3, model.max_order + 2))
    variances = tuple(model.azimuthal_variance(p) for p in range(1, model.max_order + 1))
    key = (f.eta, parts, variances, f.alpha, tuple(f.mu_a), model.n_nodes, model.max_order, model.azimuthal,
           model.dtype, model.backend, float(theta_i), g.n_phi, g.n_theta, int(k))
    return _CACHE.get(key, lambda: _Factors(model, theta_i, g, k))


def binned_lobes(model, theta_i: float, g: LatLong, k: int, constant_geometry: bool = False) -> np.ndarray:
    """The bin averages of the model's lobes on ``g``: S (lobe, mu_a, theta_o, phi) in grid.LOBES
    order, zeros for lobes the model does not evaluate (module docstring for the method).
    ``constant_geometry``: every order's (theta_cone, v) is d'Eon 2011's constant one (the model
    keeps :meth:`DEon2011.geometry`), so that M_p depends on theta_o alone."""
    fac = azimuthal_factors(model, theta_i, g, k)
    n_mu = len(model.fiber.mu_a)
    q = fine_points(model.fiber, g.n_theta, k)
    _, fine = _rows(g, k, q)
    phi_c = fac.phi_c
    n_r, n_c = fine.shape[0], phi_c.size
    F = model.Float
    real = np.float32 if model.dtype == "float32" else np.float64     # the model's precision
    S = np.zeros((len(LOBES), n_mu, g.n_theta, g.n_phi))
    # d'Eon 2011's own geometry (deon2011, the best fit's azimuthal image) is constant: M of R, TT
    # and TRT is then a function of theta_o alone, averaged over ROW_POINTS_1D points per sub-row;
    # otherwise M_p on (fine theta point, sub-column centre), averaged over each sub-row's q points
    separable = bool(constant_geometry)
    if separable:
        _, fine1 = _rows(g, k, ROW_POINTS_1D)
    else:
        TO = aligned(F, np.repeat(fine.ravel(), n_c))
        PH = aligned(F, np.tile(phi_c, fine.size))
        TI = dr.opaque(F, theta_i, dr.width(TO))
    theta_r = fac.theta_r
    for p, name in enumerate(("R", "TT", "TRT")):
        if name not in model.lobe_names:
            continue
        # S averaged over a sub-row = mean(M) N(centre) + mean(M (theta - centre)) dN/dtheta:
        # N linear across the sub-row, M resolved by the fine points
        if separable:
            m0, m1 = _separable_m(model, p, theta_i, fine1, theta_r)
            m0, m1 = m0.astype(real)[:, None], m1.astype(real)[:, None]
        else:
            m = model.longitudinal(p, TI, TO, PH)
            m = np.asarray(m + dr.zeros(F, dr.width(TO)), dtype=real).reshape(n_r, q, n_c)
            m0 = m.mean(axis=1)
            m1 = np.einsum("rqc,rq->rc", m, (fine - theta_r[:, None]).astype(real)) * real(1.0 / q)
        if separable:
            N_cols, slope_cols = fac.column_sums(p, g)
            avg = _row_block_mean(m0, N_cols, g, k) + _row_block_mean(m1, slope_cols, g, k)
        else:
            avg = _block_mean(m0, fac.N[p], g, k) + _block_mean(m1, fac.slope(p), g, k)   # (theta, phi, channels)
        S[LOBES.index(name)] = np.moveaxis(np.broadcast_to(avg, (g.n_theta, g.n_phi, n_mu)), -1, 0)
    for name in ("TRRT", "rest"):
        if name in model.lobe_names:
            S[LOBES.index(name)] = np.moveaxis(fac.S[name], -1, 0)
    return S
