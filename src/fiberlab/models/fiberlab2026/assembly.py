"""fiberlab2026's table assembled into what its kernels and its image read (NumPy, float64): the
lobes' geometry per folded azimuth bin, TT's tallied profile and TRT's correction of d'Eon's
N_TRT, the profiles' integrals and the lobe weights E_p / int n_p dphi, at the table's nodes and on
DENSE_NODES uniform nodes of theta_i (docs/fiberlab2026.md). A :class:`DenseTables` is built from a
complete :class:`~.table.FiberLab2026Table` and the material's azimuthal table; the model holds one
(:mod:`.model`) and uploads its dense arrays once per Dr.Jit type.
"""
from __future__ import annotations

import math

import drjit as dr
import numpy as np

from ...errors import FiberlabError
from ...jit_inputs import aligned
from ...lobes.azimuthal import attenuation, azimuthal_scattering_sum, smooth_reflection_azimuth
from ...lobes.bin_average import azimuthal_columns
from ...lobes.longitudinal_moments import geometry_from_moments
from ...special import TINY_DENOMINATOR, gauss_legendre
from ..nusselt_parts import V_MIN
from .table import (DENSE_NODES, FITTED_GEOMETRY, NARROW_BINS, RATIO_MAX, RATIO_SUB,
                    RATIO_SUPPORT, SHAPE_BINS, SHAPE_PHI, SHAPE_THETA, FiberLab2026Table, bin_profile, fill_bins,
                    lerp_nodes)

__all__ = ["DenseTables"]


class DenseTables:
    """What fiberlab2026's kernels read, assembled from ``table`` (complete) with the material's
    azimuthal table ``azimuthal`` (N_p of orders 1 .. 4), ``n_nodes`` h-quadrature nodes and the
    azimuthal parts' ``variances`` {p: v_N}; ``Float`` is the model's float type (the azimuthal
    table's reads of the profile integrals), ``F64`` its backend's float64."""

    def __init__(self, table: FiberLab2026Table, azimuthal, n_nodes: int, variances: dict, Float, F64):
        if not table.is_complete():
            raise FiberlabError("fiberlab2026 needs a complete table (every node built)")
        self.table = table
        self.fiber = table.fiber
        self.azimuthal = azimuthal
        self.n_nodes = int(n_nodes)
        self.variances = dict(variances)
        self.trt_variance = self.variances[2]
        self.Float, self.F64 = Float, F64
        #: TRT's azimuthal profile: d'Eon's N_TRT times the tallied ratio on the round fiber; the
        #: tallied density itself (as TT's) on an elliptical one, whose TRT caustics lie outside
        #: N_TRT's support (docs/elliptical.md §4)
        self.tallied_trt = not self.fiber.is_round
        self._weights = None
        self._shape_dense = None
        self._node_geom = None

    def profile_orders(self):
        """(tabulated, quadrature) orders among TT, TRT, TRRT."""
        grids = self.azimuthal.grids
        return [p for p in (1, 2, 3) if p in grids], [p for p in (1, 2, 3) if p not in grids]

    def profile_theta_d(self, theta_i) -> np.ndarray:
        """theta_d at which lobe p = 0..3 takes its azimuthal profile, (4, len(theta_i)) (numpy):
        (mean theta_o - theta_i) / 2 with the lobe's mean exit angle from the node simulations, the
        specular -theta_i where the lobe holds < PROFILE_MIN_ENERGY."""
        t = np.atleast_1d(np.asarray(theta_i, dtype=np.float64))
        out = np.empty((4, t.size))
        for p in range(4):
            mean, _ = self.table.profile_at(t, p)
            out[p] = np.where(np.isfinite(mean), 0.5 * (np.nan_to_num(mean) - t), -t)
        return out

    def profiles_by_quadrature(self, theta_i: float, phi: np.ndarray):
        """({p: [N_p(phi, theta_d,p) per channel, numpy]} for p = 0..3, and int N_p dphi (4, channel))
        at one incidence by the n_nodes-point h-quadrature (R: the smooth azimuth), float64."""
        f = self.fiber
        F64 = self.F64
        n_mu = len(f.mu_a)
        tds = self.profile_theta_d(theta_i)[:, 0]
        ph = aligned(F64, np.asarray(phi, dtype=np.float64))
        full = lambda n, x: dr.opaque(F64, float(x), n)             # noqa: E731
        out = {0: [np.asarray(smooth_reflection_azimuth(ph, full(dr.width(ph), tds[0]), f.eta), dtype=np.float64)] * n_mu}
        for p in (1, 2, 3):
            vals = azimuthal_scattering_sum([(p, self.variances[p], None)], ph, full(dr.width(ph), tds[p]),
                                            f.eta, list(f.mu_a), self.n_nodes)
            out[p] = [np.asarray(v, dtype=np.float64) for v in vals]
        xs, ws = gauss_legendre(self.n_nodes)
        xs, ws = np.asarray(xs, dtype=np.float64), np.asarray(ws, dtype=np.float64)
        h = aligned(F64, xs)
        A = np.zeros((4, n_mu))
        xr_, wr = gauss_legendre(max(self.n_nodes, 256))     # R: 1/2 int F dh (F is steep near |h| = 1)
        hr = aligned(F64, np.asarray(xr_, dtype=np.float64))
        A[0] = 0.5 * float((np.asarray(attenuation(0, hr, full(len(xr_), tds[0]), f.eta, 0.0), dtype=np.float64)
                            * np.asarray(wr)).sum())
        for p in (1, 2, 3):
            a = attenuation(p, h, full(xs.size, tds[p]), f.eta, list(f.mu_a))
            A[p] = [0.5 * float((np.asarray(x, dtype=np.float64) * ws).sum()) for x in a]
        return out, A

    def profile_integrals(self, theta_i: np.ndarray, shapes: dict | None = None) -> np.ndarray:
        """int n_p(phi) dphi as the kernels evaluate it, shape (4, channel, len(theta_i)) for p =
        0..3: TT 1 (the tallied profile is a density), TRT int N_TRT ratio dphi (``shapes``: the
        :meth:`shape_tables` at theta_i); R and TRRT int N_p(phi, theta_d,p) dphi, exact for the
        tabulated orders (the trapezoid rule on the table's own phi nodes, where it is linear), the
        Gauss-Legendre sum 1/2 sum_k w_k A(p, h_k) for the others and for R (1/2 int F dh)."""
        f = self.fiber
        F64 = self.F64
        n_mu = len(f.mu_a)
        t = np.asarray(theta_i, dtype=np.float64)
        tds = self.profile_theta_d(t)
        out = np.zeros((4, n_mu, t.size))
        tab, quad = self.profile_orders()
        Float = self.Float
        for p in tab:
            n_phi = self.azimuthal.grids[p][0]
            x = np.linspace(0.0, math.pi, n_phi)
            T, X = np.meshgrid(tds[p], x, indexing="ij")
            vals = self.azimuthal.orders_at([p], aligned(Float, X.ravel()), dr.cos(aligned(Float, T.ravel())))[p]
            w = np.full(n_phi, math.pi / (n_phi - 1))
            w[0] = w[-1] = 0.5 * w[0]
            for c in range(n_mu):
                out[p, c] = 2.0 * (np.asarray(vals[c], dtype=np.float64).reshape(T.shape) * w).sum(axis=1)
        xs, ws = gauss_legendre(max(self.n_nodes, 256))
        xs, ws = np.asarray(xs, dtype=np.float64), np.asarray(ws, dtype=np.float64)
        for p in [0] + quad:
            H, T = np.meshgrid(xs, tds[p])
            h_arr, td_arr = aligned(F64, H.ravel()), aligned(F64, T.ravel())
            a = attenuation(p, h_arr, td_arr, f.eta, list(f.mu_a) if p else 0.0)
            a = a if p else [a] * n_mu
            for c in range(n_mu):
                out[p, c] = 0.5 * (np.asarray(a[c], dtype=np.float64).reshape(H.shape) * ws).sum(axis=1)
        shapes = self.shape_tables(t) if shapes is None else shapes
        out[1] = 1.0
        out[2] = 1.0 if self.tallied_trt else shapes["Z2"]
        return out

    @property
    def lobe_weights(self) -> np.ndarray:
        """E_p(theta_i) / int n_p dphi on DENSE_NODES uniform nodes of theta_i in [-pi/2, pi/2],
        (lobe, channel, node); the rest lobe's profile is 1/(2 pi)."""
        if self._weights is None:
            self._weights = self.weights_for(np.linspace(-0.5 * math.pi, 0.5 * math.pi, DENSE_NODES),
                                             self.dense_shapes)
        return self._weights

    def weights_for(self, theta_i, shapes: dict | None = None) -> np.ndarray:
        """E_p(theta_i) / int n_p dphi at the incidences theta_i (numpy), (lobe, channel, len(theta_i))."""
        t = np.atleast_1d(np.asarray(theta_i, dtype=np.float64))
        E = self.table.at(t)
        A = self.profile_integrals(t, shapes)
        W = np.zeros_like(E)
        W[:4] = np.where(A > TINY_DENOMINATOR, E[:4] / np.maximum(A, TINY_DENOMINATOR), 0.0)
        W[4] = E[4] / (2.0 * math.pi)
        return W

    def shape_tables(self, theta_i) -> dict:
        """The lobes' shapes at incidences theta_i (numpy), on the folded azimuth bins' centres
        |phi| = (b + 1/2) pi / SHAPE_BINS, arrays (len(theta_i), SHAPE_BINS), read linearly in |phi|
        between the centres (constant beyond the outer ones) by the kernels:

        * ``p`` in FITTED_GEOMETRY: (theta_cone, v) of the M whose mean and std of theta_o are the
          shape tally's in that bin, inverted at the energy nodes and read linearly between them
          (:meth:`node_geometry`, also for lobes far narrower than the tally's bins); where the lobe
          holds < PROFILE_MIN_ENERGY the cone -theta_i, width max(2 beta, 0.02);
        * ``"n1"``: TT's azimuthal density (per radian): the tallied power of the bin over its width
          (both halves); its piecewise-linear interpolant integrates to 1 over [-pi, pi] exactly
          (the trapezoids between the centres and the two constant ends sum to the bins' powers);
          uniform where the lobe holds < PROFILE_MIN_ENERGY;
        * ``"ratio2"``: TRT's correction, the tallied power of the bin over that of d'Eon's N_TRT at
          theta_d,TRT (channels averaged, each normalised; at most RATIO_MAX; bins where N_TRT
          holds < RATIO_SUPPORT of the tallied power take their neighbours'; 1 without the lobe);
        * ``"Z2"`` (channel, len(theta_i)): int N_TRT ratio dphi per channel (SHAPE_PHI x RATIO_SUB
          columns, each N's exact column integral by the h-quadrature times the ratio at its centre);
        * ``"n2"``: TRT's tallied azimuthal density, as ``"n1"`` (what an elliptical fiber's TRT
          reads instead of N_TRT x ratio2: :attr:`tallied_trt`; ratio2 and Z2 are then 1).
        """
        f = self.fiber
        t = np.atleast_1d(np.asarray(theta_i, dtype=np.float64))
        power, _, _ = self.table.shape_at(t)
        _, j, fr = self.table.bracket(t)
        node_cone, node_sd = self.node_geometry(np.concatenate([j - 1, j]))
        out = {}
        for s_, p in enumerate(FITTED_GEOMETRY):
            cone, sd = (lerp_nodes(a[s_], j, fr).T for a in (node_cone, node_sd))
            ok = np.isfinite(cone) & np.isfinite(sd)
            cone = np.where(ok, cone, -t[:, None])
            sd = np.where(ok, sd, max(2.0 * f.beta, 0.02))
            out[p] = (cone, np.maximum(sd * sd, V_MIN))
        width = math.pi / SHAPE_BINS
        pw = power[0].T
        out["n1"] = np.where(np.isfinite(pw), np.nan_to_num(pw) / (2.0 * width), 0.5 / math.pi)
        pw = power[1].T
        out["n2"] = np.where(np.isfinite(pw), np.nan_to_num(pw) / (2.0 * width), 0.5 / math.pi)
        if self.tallied_trt:                 # TRT reads n2: no ratio to d'Eon's N_TRT (its rows hold 1)
            out["ratio2"] = np.ones_like(pw)
            out["Z2"] = np.ones((len(f.mu_a), t.size))
            return out
        # TRT: d'Eon's N at theta_d,TRT on fine columns (exact column integrals), its bin powers
        n_cols = SHAPE_PHI * RATIO_SUB
        td = self.profile_theta_d(t)[2]
        cols = azimuthal_columns([(2, self.trt_variance, None)], td, n_cols, f.eta, list(f.mu_a),
                                 self.n_nodes) * (2.0 * math.pi / n_cols)          # (T, n_cols, channel)
        tot = cols.sum(axis=1, keepdims=True)
        shape = np.where(tot > TINY_DENOMINATOR, cols / np.maximum(tot, TINY_DENOMINATOR), 1.0 / n_cols).mean(axis=2)
        bins = shape.reshape(t.size, SHAPE_PHI, RATIO_SUB).sum(axis=2)
        dEon = bins[:, SHAPE_BINS:] + bins[:, :SHAPE_BINS][:, ::-1]
        pw = power[1].T
        ratio = np.ones_like(dEon)
        for row in np.flatnonzero(np.isfinite(pw).all(axis=1)):
            # bins where d'Eon's N holds under RATIO_SUPPORT of the tallied power cannot carry it: their
            # ratio is their neighbours' (a large ratio there would leak, through the interpolation,
            # onto the caustic next to them)
            ok = dEon[row] >= RATIO_SUPPORT * pw[row]
            if np.any(ok):
                ratio[row] = np.clip(fill_bins(pw[row] / np.maximum(dEon[row], TINY_DENOMINATOR), ok), 0.0, RATIO_MAX)
        out["ratio2"] = ratio
        centres = -math.pi + (np.arange(n_cols) + 0.5) * (2.0 * math.pi / n_cols)
        r_cols = bin_profile(ratio, np.abs(centres))                                  # (T, n_cols)
        out["Z2"] = np.einsum("tkc,tk->ct", cols, r_cols)
        return out

    def node_geometry(self, nodes) -> tuple[np.ndarray, np.ndarray]:
        """(theta_cone, sqrt v) of TT and TRT per folded azimuth bin at the energy nodes, arrays
        (len(FITTED_GEOMETRY), SHAPE_BINS, node) holding the nodes ``nodes`` (NaN elsewhere and where
        the lobe holds < PROFILE_MIN_ENERGY): the M whose theta_o moments are the shape tally's
        (:func:`~fiberlab.lobes.longitudinal_moments.geometry_from_moments`, a nearest match on a
        grid of cones and widths: inverted at the nodes and read linearly between them, so that
        every reader -- the image at one theta_i, the kernels' dense table -- interpolates the same
        node values). A lobe far narrower than the tally's theta_o bins (std of the energy
        simulation's finer profile below NARROW_BINS bins, partly up to twice that) takes that
        profile's mean (the per-bin means shifted to it) and std: a bin-wide tally puts a narrow
        lobe's mean at its bin's centre."""
        tab = self.table
        n_fit = len(FITTED_GEOMETRY)
        if self._node_geom is None:
            self._node_geom = (np.full((n_fit, SHAPE_BINS, tab.theta.size), np.nan),
                               np.full((n_fit, SHAPE_BINS, tab.theta.size), np.nan),
                               np.zeros(tab.theta.size, dtype=bool))
        cone_all, sd_all, done = self._node_geom
        todo = np.array(sorted(set(int(k) for k in np.atleast_1d(nodes)) - set(np.flatnonzero(done).tolist())),
                        dtype=np.int64)
        if todo.size:
            bin_width = math.pi / SHAPE_THETA
            for s_, p in enumerate(FITTED_GEOMETRY):
                pw, m, sd = (a[s_][:, todo] for a in (tab.shape_power, tab.shape_mean, tab.shape_std))
                fine_m, fine_sd = tab.profile_mean[p, todo], tab.profile_std[p, todo]
                narrow = np.clip(2.0 - np.nan_to_num(fine_sd, nan=1.0) / (NARROW_BINS * bin_width), 0.0, 1.0)
                shift = np.nan_to_num(fine_m - np.nansum(pw * m, axis=0))
                m = m + narrow * shift
                sd = (1.0 - narrow) * sd + narrow * np.nan_to_num(fine_sd)
                ok = np.isfinite(m) & np.isfinite(sd)
                cone, v = np.full(m.shape, np.nan), np.full(m.shape, np.nan)
                if np.any(ok):
                    cone[ok], v[ok] = geometry_from_moments(m[ok], sd[ok])
                cone_all[s_][:, todo] = cone
                sd_all[s_][:, todo] = np.sqrt(v)
            done[todo] = True
        return cone_all, sd_all

    @property
    def dense_shapes(self) -> dict:
        """:meth:`shape_tables` on DENSE_NODES uniform nodes of theta_i in [-pi/2, pi/2] (the
        complete table: every node simulated), what the kernels read."""
        if self._shape_dense is None:
            self._shape_dense = self.shape_tables(np.linspace(-0.5 * math.pi, 0.5 * math.pi, DENSE_NODES))
        return self._shape_dense
