"""Tabulated azimuthal functions N_p(phi; theta_d) for fast model evaluation (docs/theory.md §1.5).

d'Eon 2011's N_p(phi) = 1/2 int A(p, h) D(phi - Phi(p, h); v_N) dh costs one Gauss-Legendre pass
over h (70 nodes) per evaluation. For one material (eta, the v_N of each order, mu_a, the node
count) N_p depends on phi and theta_d only, so it can be computed once on a grid and interpolated:
the idea of Tungsten's ``PrecomputedAzimuthalLobe`` (64 x 64 over phi x cos theta_d, bilinear).
The table values ARE the quadrature: :func:`~fiberlab.lobes.azimuthal.azimuthal_scattering_sum`
(orders p >= 1; on the table's grid by :func:`~fiberlab.lobes.azimuthal.azimuthal_scattering_grid`,
the same numbers bit for bit) and :func:`~fiberlab.lobes.azimuthal.residual_energy` (the
closed-form tail, a function of theta_d only) evaluated in float64 with the same n_nodes; there is
no second formula.

Layout and interpolation
------------------------
* Axes: x = |wrap(phi)| in [0, pi] (N_p(-phi) = N_p(phi): h is integrated over [-1, 1]) and a row
  coordinate s in [0, 1] with cos theta_d = (s + s^2) / 2 (rows twice as dense toward grazing,
  where the energy of the high orders sits). N_p depends on theta_d through cos and sin^2 only, so
  theta_d and -theta_d share a row. Nodes at both ends of both axes.
* phi: linear. On the uniform grid of the periodic, even N_p the integral of the interpolant is
  the trapezoid rule of the node values, equal to the quadrature's int N_p dphi to
  ~exp(-2 pi^2 / K_PHI^2): the energy of every row is kept.
* theta_d: linear, or cubic (Catmull-Rom over 4 rows, one ghost row at each end by quadratic
  extrapolation, clamped at 0) when the linear table would be large (beta <~ 0.15). The caustic of p >= 2 (width
  sigma_p = sqrt(v_N)) moves across phi as theta_d changes, by ~1.3 (p - 1) rad per unit
  cos theta_d: linear rows must keep that shift <= ~0.1 sigma_p per row, Catmull-Rom <= ~0.4 sigma_p
  (3x fewer rows, twice the gathers). Both sets of weights sum to 1 (row energies interpolate).
* Both interpolations are linear in the table values, so a weighted sum of many lookups (a bin
  average of the suite's images) is the table contracted with the summed interpolation weights
  (:meth:`AzimuthalTable.weighted_sums`, float64, sparse weights), without a lookup per point.
* The device copy holds the plain values (float32 or float64), the channels of a node side by
  side: a lookup's channels share a cache line. Storing each float32 row as 64-bit words of the
  nodes (j, j + 1), one gather per phi pair, doubles the footprint; at the sizes of real tables
  (0.14-0.4 M values for RGB, more with the sampler's per-level table beside them) that costs more
  in cache misses than the gathers it saves: eval and sample of nonsep ran 9-13 % faster with plain
  values (docs/benchmarks.md).

Resolution rule (:func:`grid_size`; sigma_p = sqrt(v_N): beta/sqrt 2 for TT, sqrt 2 beta above)
----------------------------------------------------------------------------------------------------
    n_phi = ceil(pi / (K_PHI sigma_p)) + 1                 dphi = 0.1 sigma_p
    n_cos = ceil(K_COS (min(p, P_SAT) - 1) / sigma_p)       p >= 2, K_COS = 6.5 (cubic rows)
    n_cos = max(N_COS_TT, ceil(K_COS_TT / sigma_TT))        TT (no caustic; the comb of the n_nodes
                                                            Gaussians moves once beta is small)
    linear variant: LINEAR_ROWS x the cubic rows, used when order P_SAT's linear grid has
    <= LINEAR_MAX_CELLS cells (beta >~ 0.15).

Orders above P_SAT = 5 get the rows of order 5 (each carries a few % of the rest lobe or less).
Orders are tabulated from p = 1 upward while their full-resolution grids fit in MAX_CELLS cells per
channel (build time ~0.05 s per million cells, all channels, on one core) and N_PHI_MAX / N_COS_MAX; the orders
that do not fit (:attr:`AzimuthalTable.quadrature_orders`: only for small beta) are left to the
models' h-quadrature, so a table never degrades the accuracy -- it only stops speeding things up.

Accuracy metric (:func:`table_errors`; ``tests/test_azimuthal_table.py``)
-------------------------------------------------------------------------
Per channel and angle theta_d (test values in [0, 1.5], between the table rows), on a phi grid 4x
finer than the table's:

* ``l1``  = int |N_table - N_quad| dphi / int N_quad dphi (relative L1 of the row);
* ``max`` = max |N_table - N_quad| / N_quad where N_quad >= 1 % of the row's maximum;

for TT, TRT, TRRT and the rest lobe's sum over p = 4..P (what the rest lobe is made of). Target:
l1 <= 0.5 % (measured <= 0.31 % for beta in {0.01, 0.04, 0.3}, eta in {1.55, 1.55/1.33},
mu_a in {0, 0.5}); ``max`` is 0.3-6 % (a linear interpolant of a Gaussian tail at 1 % of the
peak needs dphi <= 0.07 sigma for 0.5 %; not a target).

Limits: with n_nodes = 70 the quadrature itself is a comb of 70 Gaussians once the node spacing
in Phi exceeds ~1.5 sigma_p (TT below beta ~ 0.06, order p below beta ~ 0.02 p): 115 % L1 from
the converged integral for TT at beta = 0.01, 6 % at 0.04. The table reproduces that comb (its
teeth move with theta_d, hence K_COS_TT), it does not fix it: raise n_nodes for small beta.
"""
from __future__ import annotations

import math
import time
from typing import Sequence

import drjit as dr
import numpy as np
from scipy import sparse

from .. import backend as _backend
from ..backend import interleave
from ..frame import wrap_pi
from ..jit_inputs import aligned
from ..special import TINY_DENOMINATOR, TINY_FLOAT64
from .azimuthal import azimuthal_scattering_grid, azimuthal_scattering_sum, residual_energy
from ..cache import Cache, DeviceCopies
from .tables import cell

__all__ = ["AzimuthalTable", "ChannelBands", "get_table", "grid_size", "table_errors", "K_PHI", "K_COS", "P_SAT",
           "MAX_CELLS"]

#: phi step in units of the order's azimuthal std sigma_p = sqrt(v_N)
K_PHI = 0.1
#: rows (cubic) in cos theta_d for p >= 2: K_COS (min(p, P_SAT) - 1) / sigma_p
K_COS = 6.5
#: orders above P_SAT get the rows of order P_SAT
P_SAT = 5
#: rows in cos theta_d for TT: max(N_COS_TT, K_COS_TT / sigma_TT)
N_COS_TT = 48
K_COS_TT = 3.5
#: rows of the linear variant per cubic row (same accuracy, measured 2.5-3x), used when order
#: P_SAT's linear grid has <= LINEAR_MAX_CELLS cells (beta >~ 0.15; 2 gathers per pair instead of 4)
LINEAR_ROWS = 3
LINEAR_MAX_CELLS = 60_000
#: bounds on the grid sizes of one order (an order beyond them is left to the quadrature)
N_MIN = 33
N_PHI_MAX = 8193
N_COS_MAX = 1025
N_COS_MAX_LINEAR = 3 * N_COS_MAX
#: cells per channel (all tabulated orders): orders are tabulated from p = 1 up while they fit
MAX_CELLS = 4_000_000
#: rows of the 1-D table of the closed-form tail (a function of cos theta_d only; linear)
N_TAIL = 2049


def grid_size(p: int, v_n: float) -> tuple[int, int]:
    """(n_phi, n_cos) of the cubic-in-theta_d table of order p, azimuthal variance v_n (unclamped)."""
    sigma = math.sqrt(max(float(v_n), TINY_DENOMINATOR))
    n_phi = max(math.ceil(math.pi / (K_PHI * sigma)) + 1, N_MIN)
    if p == 1:
        n_cos = max(N_COS_TT, math.ceil(K_COS_TT / sigma))
    else:
        n_cos = max(math.ceil(K_COS * (min(p, P_SAT) - 1) / sigma), N_MIN)
    return int(n_phi), int(n_cos)


#: row coordinate s in [0, 1] of c = cos theta_d: c = (s + s^2) / 2
def _cos_of_row(s):
    return 0.5 * s * (1.0 + s)


def _row_of_cos(c):
    return dr.sqrt(0.25 + 2.0 * c) - 0.5


def _catmull_rom(t):
    """Catmull-Rom weights of rows k-1, k, k+1, k+2 at fraction t of [k, k+1] (they sum to 1)."""
    t2 = t * t
    t3 = t2 * t
    return (0.5 * (-t3 + 2.0 * t2 - t),
            0.5 * (3.0 * t3 - 5.0 * t2 + 2.0),
            0.5 * (-3.0 * t3 + 4.0 * t2 + t),
            0.5 * (t3 - t2))


def _phi_cell(x, n_phi: int):
    """(node j as UInt32, fraction in [j, j + 1]) of x = |phi| on the n_phi nodes over [0, pi]."""
    return cell(x * ((n_phi - 1) / math.pi), n_phi)


def _row_cell(s, n_cos: int, cubic: bool):
    """(first stored row read as UInt32, the rows' weights) at row coordinate s. Stored row = row + 1
    (ghost row 0): cubic reads rows k-1 .. k+2 = stored k .. k+3, linear rows k, k+1 = stored k+1, k+2."""
    k, f = cell(s * (n_cos - 1.0), n_cos)
    return (k, _catmull_rom(f)) if cubic else (k + 1, (1.0 - f, f))


def _interpolate(data, idx, fu, w, row: int, step: int):
    """The interpolant at node idx of ``data`` (clamped at 0): linear in phi between idx and
    idx + step, the rows idx + m row weighted by w[m]."""
    Float = type(fu)
    acc = 0.0
    for m in range(len(w)):
        a = dr.gather(Float, data, idx + m * row)
        b = dr.gather(Float, data, idx + (m * row + step))
        acc = acc + w[m] * dr.fma(fu, b - a, a)
    return dr.maximum(acc, 0.0)


def _first_stored_row(c: float, n_cos: int, cubic: bool) -> int:
    """:func:`_row_cell`'s first stored row at cos theta_d = c, in float64 on the host."""
    t = _row_of_cos(min(max(float(c), 0.0), 1.0)) * (n_cos - 1.0)
    return min(max(math.floor(t), 0), n_cos - 2) + (0 if cubic else 1)


def _cells(grids) -> int:
    return sum(n_phi * (n_cos + 2) for n_phi, n_cos in grids.values())


class AzimuthalTable:
    """N_p(phi, cos theta_d) for the orders of ``terms`` = [(p, v_N), ...] (ascending p) and each
    mu_a channel, plus (optionally) ``residual_energy(tail_order, theta_d)``.

    ``resolution``: None (the rule of the module docstring) or {p: (n_phi, n_cos)} (exactly these
    orders and grids); ``interpolation``: None (rule), "linear" or "cubic" (in cos theta_d).
    Attributes: ``orders`` (tabulated), ``quadrature_orders`` (left to the quadrature), ``grids``,
    ``interpolation``, ``build_seconds``. Read with :meth:`orders_at` and :meth:`tail_at`.
    """

    def __init__(self, eta: float, terms: Sequence[tuple[int, float]], mu_a: Sequence[float],
                 n_nodes: int = 70, tail_order: int | None = None, resolution=None,
                 interpolation: str | None = None, backend: str = "llvm", node_weights=None):
        t0 = time.perf_counter()
        self.eta = float(eta)
        self.terms = sorted((int(p), float(v)) for p, v in terms)
        self.mu_a = tuple(float(m) for m in mu_a)
        #: None (N_p: weights A(p, h_k)) or the per-(channel, node, order) weights of the mixture
        #: (azimuthal_scattering_sum's ``node_weights``; the sampler's pdf table)
        self.node_weights = None if node_weights is None else np.asarray(node_weights, dtype=np.float64)
        self.n_nodes = int(n_nodes)
        self.tail_order = None if tail_order is None else int(tail_order)
        self.backend = backend
        if interpolation not in (None, "linear", "cubic"):
            raise ValueError(f"interpolation must be 'linear' or 'cubic', got {interpolation!r}")
        if resolution:
            grids = {p: tuple(int(a) for a in resolution[p]) for p, _ in self.terms if p in resolution}
            self.interpolation = interpolation or "cubic"
        else:
            grids, self.interpolation = self._rule_grids(interpolation)
        self.grids = grids
        self.orders = [p for p, _ in self.terms if p in grids]
        self.quadrature_orders = [p for p, _ in self.terms if p not in grids]
        F64 = _backend.arrays(_backend.plain(backend)).Float64
        chunks = []
        for p, v in self.terms:
            if p not in grids:
                continue
            n_phi, n_cos = grids[p]
            x = np.linspace(0.0, math.pi, n_phi)
            c = _cos_of_row(np.linspace(0.0, 1.0, n_cos))
            vals = azimuthal_scattering_grid([(p, v, None)], aligned(F64, x), aligned(F64, np.arccos(c)), self.eta, list(self.mu_a),
                                             self.n_nodes, self.node_weights)
            for ch in range(len(self.mu_a)):
                a = np.asarray(vals[ch], dtype=np.float64).reshape(n_cos, n_phi)
                # ghost rows (s = -ds and 1 + ds) by quadratic extrapolation, for Catmull-Rom
                lo = 3.0 * a[0] - 3.0 * a[1] + a[2]
                hi = 3.0 * a[-1] - 3.0 * a[-2] + a[-3]
                chunks.append(np.concatenate([lo[None], a, hi[None]]))
        self._blocks = chunks                     # (n_cos + 2, n_phi) per (order, channel)
        self.tail64 = None
        if self.tail_order is not None:
            c = np.linspace(0.0, 1.0, N_TAIL)
            res = residual_energy(self.tail_order, aligned(F64, np.arccos(c)), self.eta, list(self.mu_a), self.n_nodes)
            self.tail64 = np.concatenate([np.asarray(r, dtype=np.float64) for r in res])
        self._device = DeviceCopies()
        self.build_seconds = time.perf_counter() - t0

    # -- resolution ------------------------------------------------------------------------------
    def _rule_grids(self, interpolation):
        """Full-resolution grids of the orders p = 1, 2, ... that fit (module docstring)."""
        cubic = {p: grid_size(p, v) for p, v in self.terms}
        linear = {p: (n_phi, LINEAR_ROWS * n_cos) for p, (n_phi, n_cos) in cubic.items()}
        if interpolation is None:
            # decided on order P_SAT (the most rows) alone, so that an order's grid does not
            # depend on which other orders the table holds (max_order)
            vs = dict(self.terms)
            v_sat = next((v for p, v in self.terms if p >= 2), 4.0 * vs.get(1, 0.25))
            n_phi, n_cos = grid_size(P_SAT, v_sat)
            small = n_phi * (LINEAR_ROWS * n_cos + 2) <= LINEAR_MAX_CELLS
            interpolation = "linear" if small else "cubic"
        full = linear if interpolation == "linear" else cubic
        n_cos_max = N_COS_MAX_LINEAR if interpolation == "linear" else N_COS_MAX
        grids = {}
        for p, _ in self.terms:
            n_phi, n_cos = full[p]
            if n_phi > N_PHI_MAX or n_cos > n_cos_max or _cells(grids) + n_phi * (n_cos + 2) > MAX_CELLS:
                break                              # this order and all above: quadrature
            grids[p] = (n_phi, n_cos)
        return grids, interpolation

    @property
    def cells(self) -> int:
        """Stored values (all tabulated orders and channels, ghost rows included)."""
        return int(sum(b.size for b in self._blocks))

    def describe(self) -> dict:
        return {"grids": {p: list(g) for p, g in self.grids.items()}, "interpolation": self.interpolation,
                "quadrature_orders": list(self.quadrature_orders), "n_nodes": self.n_nodes,
                "cells": self.cells, "build_seconds": round(self.build_seconds, 3)}

    # -- lookup ------------------------------------------------------------------------------------
    def device_arrays(self, Float):
        """(table, tail, offsets) as Dr.Jit arrays for ``Float`` (converted once per type).

        Each order's block holds the channels of one node side by side (index (row * n + j) *
        n_channels + channel), so that the channels of a lookup read neighbouring values (one cache
        line instead of one per channel); ``offsets[p]`` is where order p's block starts."""
        def build():
            dtype = np.float32 if dr.type_v(Float) == dr.VarType.Float32 else np.float64
            n_mu = len(self.mu_a)
            offsets, offset = {}, 0
            for i, p in enumerate(self.orders):
                offsets[p] = offset
                offset += self._blocks[i * n_mu].size * n_mu
            values = np.empty(offset, dtype=dtype) if offset else np.zeros(1, dtype=dtype)
            for i, p in enumerate(self.orders):     # the channels interleaved in place, order by order
                blocks = self._blocks[i * n_mu:(i + 1) * n_mu]
                size = blocks[0].size * n_mu
                interleave(blocks, out=values[offsets[p]:offsets[p] + size].reshape(-1, n_mu))
            data = Float(values)
            tail = None if self.tail64 is None else Float(self.tail64.astype(dtype))
            dr.eval(data, tail)
            return data, tail, offsets
        return self._device.get(Float, build)

    def orders_at(self, orders: Sequence[int], phi, cos_d, channel=None) -> dict[int, list]:
        """{p: [N_p(phi, cos_d) per channel]} for tabulated orders ``orders`` (one kernel, no eval).

        ``channel``: None (every channel) or a UInt32 array choosing one channel per lane; then
        {p: [value]}."""
        Float = type(phi)
        data, _, offsets = self.device_arrays(Float)
        n_mu = len(self.mu_a)
        cubic = self.interpolation == "cubic"
        x = dr.abs(wrap_pi(phi))
        s = _row_of_cos(dr.clip(cos_d, 0.0, 1.0))
        out, cache_phi, cache_row = {}, {}, {}
        for p in orders:
            if p not in self.grids:
                raise KeyError(f"order {p} is not tabulated (quadrature orders: {self.quadrature_orders})")
            n_phi, n_cos = self.grids[p]
            if n_phi not in cache_phi:
                cache_phi[n_phi] = _phi_cell(x, n_phi)
            j, fu = cache_phi[n_phi]
            if n_cos not in cache_row:
                cache_row[n_cos] = _row_cell(s, n_cos, cubic)
            k, w = cache_row[n_cos]
            row = n_phi * n_mu
            base = k * row + j * n_mu
            chans = []
            for ch in (range(n_mu) if channel is None else (None,)):
                idx = base + (offsets[p] + (channel if ch is None else ch))
                chans.append(_interpolate(data, idx, fu, w, row, n_mu))
            out[p] = chans
        return out

    def weighted_sums(self, row_weights: dict, cos_d: np.ndarray, col_weights, phi: np.ndarray) -> np.ndarray:
        """sum over the orders p of ``row_weights`` = {p: W_p} of
        sum_{r, j} W_p[a, r] col_weights[b, j] N_p(phi[j], cos_d[r]), per channel: an array
        (a, b, channels), float64, from the float64 table values (the interpolant of
        :meth:`orders_at`, without its clamp at 0, which only touches the far tails of the cubic).

        The interpolation is linear in the table values, so a weighted sum of lookups is the table
        contracted with the summed interpolation weights: (W_p R) T_p (col_weights Phi)^T, with R
        and Phi the sparse row and phi weights of each lookup (shared by the orders of one grid).
        That gives the suite's bin averages (weights: the sub-samples of a bin) at the cost of the
        table's size, not of one lookup per sub-sample, order and channel. W_p (a, len(cos_d)),
        col_weights (b, len(phi)): dense or scipy sparse."""
        n_mu = len(self.mu_a)
        s = np.sqrt(0.25 + 2.0 * np.clip(np.asarray(cos_d, dtype=np.float64).ravel(), 0.0, 1.0)) - 0.5
        x = np.abs(np.remainder(np.asarray(phi, dtype=np.float64).ravel() + math.pi, 2.0 * math.pi) - math.pi)
        cols = sparse.csr_matrix(col_weights)
        rows_of, right_of, out = {}, {}, None
        for p, W in row_weights.items():
            if p not in self.grids:
                raise KeyError(f"order {p} is not tabulated (quadrature orders: {self.quadrature_orders})")
            n_phi, n_cos = self.grids[p]
            if n_cos not in rows_of:      # stored row (ghost row 0 included) and weight of each lookup
                t = s * (n_cos - 1.0)
                k = np.clip(np.floor(t), 0.0, n_cos - 2.0)
                f = t - k
                k = k.astype(np.int64)
                if self.interpolation == "cubic":
                    idx, wts = [k + m for m in range(4)], _catmull_rom(f)
                else:
                    idx, wts = [k + 1, k + 2], (1.0 - f, f)
                rows_of[n_cos] = sparse.csr_matrix(
                    (np.concatenate(wts), (np.tile(np.arange(s.size), len(idx)), np.concatenate(idx))),
                    shape=(s.size, n_cos + 2))
            if n_phi not in right_of:     # linear between the nodes of |wrap(phi)| in [0, pi]
                u = x * ((n_phi - 1) / math.pi)
                j = np.clip(np.floor(u), 0.0, n_phi - 2.0)
                fu = u - j
                j = j.astype(np.int64)
                Phi = sparse.csr_matrix((np.concatenate([1.0 - fu, fu]),
                                         (np.tile(np.arange(x.size), 2), np.concatenate([j, j + 1]))),
                                        shape=(x.size, n_phi))
                right_of[n_phi] = (cols @ Phi).T.tocsr()                  # (n_phi, b)
            left = sparse.csr_matrix(W) @ rows_of[n_cos]                  # (a, stored rows)
            right = right_of[n_phi]
            if out is None:
                out = np.zeros((left.shape[0], right.shape[1], n_mu))
            i = self.orders.index(p)
            for ch in range(n_mu):      # per channel block (stored rows, n_phi): no copy of the table
                out[:, :, ch] += (left @ self._blocks[i * n_mu + ch]) @ right
        return out

    def channel_bands(self, orders: Sequence[int], bands: Sequence[tuple[float, float]]) -> "ChannelBands":
        """These orders with channel c stored only on the rows a lookup at cos theta_d in
        ``bands[c]`` = (lo, hi) reads (:class:`ChannelBands`)."""
        return ChannelBands(self, orders, bands)

    def tail_at(self, cos_d) -> list:
        """[residual_energy(tail_order, theta_d) per channel] (linear in cos theta_d)."""
        if self.tail64 is None:
            raise ValueError("this table has no tail")
        Float = type(cos_d)
        _, tail, _ = self.device_arrays(Float)
        k, f = cell(dr.clip(cos_d, 0.0, 1.0) * (N_TAIL - 1.0), N_TAIL)
        out = []
        for ch in range(len(self.mu_a)):
            a = dr.gather(Float, tail, k + ch * N_TAIL)
            b = dr.gather(Float, tail, k + (ch * N_TAIL + 1))
            out.append(dr.maximum(dr.fma(f, b - a, a), 0.0))
        return out


class ChannelBands:
    """Orders of an :class:`AzimuthalTable` read with one channel per lane, where the caller knows
    the band of cos theta_d at which each channel is read: channel c stored on its own, on the rows
    a lookup in its band can read, channel after channel.

    The table keeps a node's channels side by side, so a one-channel lookup uses one value of each
    cache line it loads and the lookups of all lanes touch the whole table. The sampler's pdf reads
    such lookups: its channel is the proxy level of theta_i, and a level reads only its band of
    theta_i (the orders drawn azimuth first, read at cos theta_i: ~1/8 of the rows) or of theta_d
    (the others: |theta_d| <= (pi/2 + |theta_i|) / 2; docs/sampling.md "Speed"). The values and the
    interpolation are the table's, so :meth:`orders_at` returns bit for bit what the table's returns
    in the band; a lookup outside its channel's band reads the band's nearest rows instead.
    """

    #: rows kept beyond each end of a band: a float32 cos theta_d rounded across a row boundary
    #: still finds its rows in the band
    MARGIN_ROWS = 1

    def __init__(self, table: AzimuthalTable, orders: Sequence[int], bands: Sequence[tuple[float, float]]):
        n_ch = len(table.mu_a)
        if len(bands) != n_ch:
            raise ValueError(f"ChannelBands: {len(bands)} bands for {n_ch} channels")
        self.orders = [int(p) for p in orders]
        self.grids = {p: table.grids[p] for p in self.orders}
        self.interpolation = table.interpolation
        self.n_channels = n_ch
        cubic = self.interpolation == "cubic"
        reads = 4 if cubic else 2
        first, last, start, blocks, offset = [], [], [], [], 0
        for p in self.orders:
            i = table.orders.index(p)
            n_phi, n_cos = table.grids[p]
            top = n_cos - 2 + (0 if cubic else 1)           # the last first-row a lookup can have
            for c, (lo, hi) in enumerate(bands):
                r0 = max(_first_stored_row(lo, n_cos, cubic) - self.MARGIN_ROWS, 0 if cubic else 1)
                r1 = min(_first_stored_row(hi, n_cos, cubic) + self.MARGIN_ROWS, top)
                block = table._blocks[i * n_ch + c][r0:r1 + reads]
                first.append(r0)
                last.append(r1)
                start.append(offset)
                blocks.append(block.ravel())
                offset += block.size
        self._first, self._last, self._start = first, last, start
        self._values = np.concatenate(blocks)
        self._device = DeviceCopies()

    @property
    def cells(self) -> int:
        """Stored values (all orders and channels)."""
        return int(self._values.size)

    def device_arrays(self, Float):
        """(values, first, last, start) as Dr.Jit arrays for ``Float`` (converted once per type)."""
        def build():
            UInt = dr.uint32_array_t(Float)
            dtype = np.float32 if dr.type_v(Float) == dr.VarType.Float32 else np.float64
            arrays = (Float(self._values.astype(dtype)), UInt(self._first), UInt(self._last), UInt(self._start))
            dr.eval(arrays)
            return arrays
        return self._device.get(Float, build)

    def orders_at(self, orders: Sequence[int], phi, cos_d, channel) -> dict[int, list]:
        """{p: [N_p(phi, cos_d) of channel ``channel``]} (UInt32, one channel per lane), as
        :meth:`AzimuthalTable.orders_at` with ``channel``."""
        Float = type(phi)
        data, first, last, start = self.device_arrays(Float)
        cubic = self.interpolation == "cubic"
        x = dr.abs(wrap_pi(phi))
        s = _row_of_cos(dr.clip(cos_d, 0.0, 1.0))
        out, cache_phi, cache_row = {}, {}, {}
        for p in orders:
            n_phi, n_cos = self.grids[p]
            if n_phi not in cache_phi:
                cache_phi[n_phi] = _phi_cell(x, n_phi)
            j, fu = cache_phi[n_phi]
            if n_cos not in cache_row:
                cache_row[n_cos] = _row_cell(s, n_cos, cubic)
            k, w = cache_row[n_cos]
            band = self.orders.index(p) * self.n_channels + channel
            r0 = dr.gather(type(k), first, band)
            k = dr.clip(k, r0, dr.gather(type(k), last, band))      # a no-op in the band
            idx = dr.gather(type(k), start, band) + (k - r0) * n_phi + j
            out[p] = [_interpolate(data, idx, fu, w, n_phi, 1)]
        return out


def table_errors(table: AzimuthalTable, orders: Sequence[int], theta_d, oversample: int = 4) -> dict:
    """The accuracy metric of the module docstring for the sum over ``orders`` (one order, or
    4..P for the rest lobe; all tabulated) at the angles ``theta_d`` (numpy array), per channel.

    phi: ``oversample`` points per cell of the finest of those orders' phi grids, over [0, pi]. The
    reference is the float64 quadrature. Returns {"l1": (channel, theta_d), "max": (channel,
    theta_d), "energy": (channel, theta_d)} with energy = |int N_table / int N_quad - 1|."""
    F64 = _backend.arrays(_backend.plain(table.backend)).Float64
    n_phi = max(table.grids[p][0] for p in orders)
    x = np.linspace(0.0, math.pi, oversample * (n_phi - 1) + 1)
    td = np.asarray(theta_d, dtype=np.float64)
    T, X = np.meshgrid(td, x, indexing="ij")
    phi, th = aligned(F64, X.ravel()), aligned(F64, T.ravel())
    vn = dict(table.terms)
    ref = azimuthal_scattering_sum([(p, vn[p], None) for p in orders], phi, th, table.eta,
                                   list(table.mu_a), table.n_nodes, table.node_weights)
    got = table.orders_at(list(orders), phi, dr.cos(th))
    l1, mx, en = [], [], []
    for ch in range(len(table.mu_a)):
        r = np.asarray(ref[ch], dtype=np.float64).reshape(T.shape)
        g = sum(np.asarray(got[p][ch], dtype=np.float64) for p in orders).reshape(T.shape)
        err = np.abs(g - r)
        tot = np.maximum(r.sum(axis=1), TINY_FLOAT64)
        l1.append(err.sum(axis=1) / tot)
        en.append(np.abs(g.sum(axis=1) / tot - 1.0))
        big = r >= 0.01 * r.max(axis=1, keepdims=True)
        mx.append(np.where(big, err / np.maximum(r, TINY_FLOAT64), 0.0).max(axis=1))
    return {"l1": np.array(l1), "max": np.array(mx), "energy": np.array(en)}


#: materials whose tables are kept for the next model of the same material (:func:`get_table`). A
#: model keeps its own table alive, so the cache only serves the next construction; a suite worker
#: visits the materials one after another. A table of small beta holds ~5e7 values: five such
#: materials grew a process by ~0.5 GB each (0.8 -> 2.7 GB), so that sixteen kept would hold ~8 GB
#: per worker, and every new table faulted in fresh pages (seconds of system time here).
TABLES_KEPT = 4
_CACHE = Cache("azimuthal tables", TABLES_KEPT)


def get_table(eta, terms, mu_a, n_nodes=70, tail_order=None, resolution=None, interpolation=None,
              backend="llvm", node_weights=None) -> AzimuthalTable:
    """An :class:`AzimuthalTable`, built once per distinct argument set (a small LRU cache), so that
    models of the same material (nonsep and its d'Eon tail, repeated constructions) share it."""
    weights_key = None
    if node_weights is not None:
        node_weights = np.ascontiguousarray(node_weights, dtype=np.float64)
        weights_key = (node_weights.shape, node_weights.tobytes())
    key = (float(eta), tuple(sorted((int(p), float(v)) for p, v in terms)), tuple(float(m) for m in mu_a),
           int(n_nodes), tail_order, None if resolution is None else tuple(sorted(resolution.items())),
           interpolation, backend, weights_key)
    return _CACHE.get(key, lambda: AzimuthalTable(
        eta, terms, mu_a, n_nodes=n_nodes, tail_order=tail_order, resolution=resolution,
        interpolation=interpolation, backend=backend, node_weights=node_weights))
