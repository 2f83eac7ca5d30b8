"""Reproducible accumulation of traced paths into the lat-long tally, every μ_a at once.

Each path contributes w·exp(-μ_k L) to its slot for every absorption coefficient μ_k. Floating-point
atomic adds are not associative, so their sum depends on thread scheduling; here every batch is
accumulated in *integers* (fixed point, uint64), which makes the tally bit-for-bit reproducible for
a given seed on any core count. The scale is chosen per batch and per (lobe or loss cause, μ_k)
group from that group's largest possible contribution, so the fixed-point resolution is ~1e-12 of
the largest contribution and tiny heavily-absorbed lobes keep full float32 relative precision.
Batch sums are converted to float64 and accumulated there (float32 would lose counts: its 24-bit
mantissa cannot hold the sums of ~1e7 paths exactly); the conversion and the accumulation run as a
Dr.Jit kernel, and the totals reach the host once, when a result is asked for.

The attenuations exp(-μ_k ΔL) are not 14 exponentials: a μ_k that is exactly twice an earlier one
takes the square of that one's attenuation (the paper's μ_a list needs 3 exponentials). See
:func:`attenuation_plan` for the rounding this costs.

One packet scatter of up to 16 values per path (μ innermost) with ReduceMode.Expand keeps the
tally cheap. The second moments per group give the Monte Carlo standard
error of every lobe energy.
"""
from __future__ import annotations

import math

import drjit as dr
import numpy as np

from ..special import TINY_LOG_ARGUMENT
from .tracer import LOSS_CAUSES, Layout, tally_group

_LOG_TARGET = 62 * math.log(2.0)  # batch sums stay below 2^62 < 2^64
#: largest exponent of a float32 per-group scale exp(A_g) (float32 overflows at e^88.72)
_MAX_LOG_SCALE = 88.0
#: longest chain of squarings from one exponential (relative error grows ~2^depth ulp, docs/simulator.md)
MAX_SQUARINGS = 6


def _packets(n_mu: int) -> list[tuple[int, int]]:
    """Split the μ axis into (start, width) packets of power-of-two width <= 16."""
    out, start = [], 0
    while start < n_mu:
        rem = n_mu - start
        width = 16 if rem >= 16 else 1 << (rem - 1).bit_length()
        out.append((start, width))
        start += width
    return out


def attenuation_plan(mu: tuple[float, ...]) -> list[tuple[str, int | None]]:
    """How each attenuation exp(-μ_k ΔL) is formed, in increasing μ: ("one", None) for μ_k = 0,
    ("copy", j) for a value repeated at j, ("square", j) where μ_k = 2 μ_j exactly (j's attenuation
    squared; float32 doubles exactly, so the argument is the same) and j sits fewer than
    MAX_SQUARINGS squarings from an exponential, ("exp", None) otherwise. Returned in the order of
    ``mu``."""
    plan: list = [None] * len(mu)
    depth: dict[int, int] = {}
    first_of: dict[float, int] = {}
    for k in sorted(range(len(mu)), key=lambda i: mu[i]):
        m = mu[k]
        if m in first_of and plan[first_of[m]][0] != "one":     # a repeated value: the same attenuation
            j = first_of[m]
            plan[k], depth[k] = ("copy", j), depth[j]
            continue
        first_of.setdefault(m, k)
        j = first_of.get(0.5 * m)
        if m == 0.0:
            plan[k], depth[k] = ("one", None), 0
        elif j is not None and plan[j][0] != "one" and depth[j] < MAX_SQUARINGS:
            plan[k], depth[k] = ("square", j), depth[j] + 1
        else:
            plan[k], depth[k] = ("exp", None), 0
    return plan


def attenuations(mu: tuple[float, ...], dL):
    """exp(-μ_k ΔL) for every μ_k (float32 Dr.Jit arrays, ΔL >= 0), following :func:`attenuation_plan`."""
    out: list = [None] * len(mu)
    plan = attenuation_plan(mu)
    for k in sorted(range(len(mu)), key=lambda i: mu[i]):
        how, j = plan[k]
        if how == "one":
            out[k] = None                       # exactly 1: the caller skips the multiplication
        elif how == "exp":
            out[k] = dr.exp(-mu[k] * dL)
        elif how == "square":
            out[k] = out[j] * out[j]
        else:
            out[k] = out[j]
    return out


class Tally:
    """float64 totals over batches: per-slot sums and per-group sums of squares, for each μ_k."""

    def __init__(self, mod, layout: Layout, mu_a: tuple[float, ...]):
        self.mod = mod
        self.lay = layout
        self.mu = tuple(float(m) for m in mu_a)
        self.n_groups = layout.n_lobes + len(LOSS_CAUSES)
        # per-slot sums, slot-major with μ innermost, accumulated by Dr.Jit (float64) across batches
        self._acc = dr.zeros(mod.Float64, layout.n_slots * len(self.mu))
        self._sums = None
        self._group_energy = None
        self.squares = np.zeros((self.n_groups, len(self.mu)))
        self.rays = 0

    def _group(self, slot):
        return tally_group(self.lay, slot)

    def add(self, paths, zero_absorption: bool = False) -> None:
        """Accumulate one batch of traced paths (tracer.trace_batch). ``zero_absorption`` tallies
        every μ channel as if L = 0 (for analog absorption, already applied by the tracer)."""
        mod, F, U64, UInt32 = self.mod, self.mod.Float, self.mod.UInt64, self.mod.UInt32
        slot = paths.slot
        w, L = paths.w, (dr.zeros(F, dr.width(paths.w)) if zero_absorption else paths.L)
        n = dr.width(slot)
        G = self.n_groups
        n_mu = len(self.mu)
        group = self._group(slot)
        # per-group bounds of a contribution, max w and min L, in one packet reduction of (w, -L)
        # (a third of the cost of two separate ones); the tracer reduces them as the paths end
        bounds = paths.bounds
        if bounds is None or zero_absorption:
            bounds = dr.full(F, -1e30, 2 * G)
            dr.scatter_reduce(dr.ReduceOp.Max, bounds, mod.ArrayXf([w, -L]), group, mode=dr.ReduceMode.Expand)
        dr.eval(bounds)
        b = np.asarray(bounds, dtype=np.float64).reshape(G, 2)
        wmax_h, lmin_h = b[:, 0], -b[:, 1]
        cnt_h = np.full(G, float(n))          # the batch size bounds every group's path count
        # The scale of group g at μ_k is S_g exp(μ_k B_g) with
        #   S_g = exp(A_g),  A_g = 62 ln 2 - ln(n) - ln(max w in g),  B_g = min L in g,
        # so that n * (largest contribution) * scale <= 2^62 and no uint64 sum overflows; the
        # resolution is n 2^-62 ~ 2e-12 of the group's largest contribution. S_g is rounded to
        # float32 once, and the host divides by that float32 value exactly.
        A = _LOG_TARGET - np.log(cnt_h) - np.log(np.maximum(wmax_h, TINY_LOG_ARGUMENT))
        S32 = np.exp(np.minimum(A, _MAX_LOG_SCALE)).astype(np.float32)
        B = np.minimum(lmin_h, 1e4).astype(np.float32)
        c = w * dr.gather(F, F(S32), group)                                 # w S_g
        dL = L - dr.gather(F, F(B), group)                                  # L - B_g >= 0
        att = attenuations(self.mu, dL)
        # squares: (scaled value)^2 * count_g / 2^62 keeps their sums below 2^62 as well
        sq_factor = (cnt_h / 2.0**62).astype(np.float32)
        sqf = dr.gather(F, F(sq_factor), group)
        zero = w <= 0.0
        log_S = np.log(S32.astype(np.float64))
        B64 = B.astype(np.float64)
        Packet = mod.ArrayXu64
        for start, width in _packets(n_mu):
            k_end = min(start + width, n_mu)
            vals, sq = [], []
            for k in range(start, start + width):
                if k >= k_end:                                  # padding of the packet
                    vals.append(dr.zeros(U64, n))
                    sq.append(dr.zeros(U64, n))
                    continue
                q = dr.select(zero, 0.0, c if att[k] is None else c * att[k])
                vals.append(U64(q + 0.5))
                sq.append(U64(q * q * sqf + 0.5))
            tgt = dr.zeros(U64, self.lay.n_slots * width)
            tsq = dr.zeros(U64, G * width)
            v, v2 = (vals[0], sq[0]) if width == 1 else (Packet(vals), Packet(sq))
            dr.scatter_reduce(dr.ReduceOp.Add, tgt, v, slot, mode=dr.ReduceMode.Expand)
            dr.scatter_reduce(dr.ReduceOp.Add, tsq, v2, group, mode=dr.ReduceMode.Expand)
            dr.eval(tgt, tsq)
            nk = k_end - start
            mu = np.asarray(self.mu[start:k_end])
            log_scale = log_S[:, None] + mu[None, :] * B64[:, None]                  # (G, k)
            log_scale_sq = 2.0 * log_scale + np.log(sq_factor.astype(np.float64))[:, None]
            # integer sums to float64 on the Dr.Jit side: every slot of a group shares its scale.
            # Each total receives exactly one addition per packet, so it is a plain elementwise add
            # (no atomics); a μ outside this packet adds 0 to a total >= 0, which leaves it unchanged.
            inv = mod.Float64(np.exp(-log_scale).ravel())
            idx = dr.arange(UInt32, self.lay.n_slots * n_mu)
            s = idx // n_mu
            kk = idx - s * n_mu - start
            mine = (kk >= 0) & (kk < nk) if n_mu > nk else True      # kk is unsigned: k < start wraps
            ints = mod.Float64(dr.gather(U64, tgt, s * width + kk, mine))
            self._acc = self._acc + ints * dr.gather(mod.Float64, inv, self._group(s) * nk + kk, mine)
            ints_sq = np.asarray(tsq, dtype=np.uint64).reshape(G, width)[:, :nk]
            self.squares[:, start:k_end] += ints_sq.astype(np.float64) * np.exp(-log_scale_sq)
        dr.eval(self._acc)
        self._sums = None
        self.rays += n

    @property
    def sums(self) -> np.ndarray:
        """float64 per-slot totals, shape (slot, mu)."""
        if self._sums is None:
            self._sums = np.asarray(self._acc, dtype=np.float64).reshape(self.lay.n_slots, len(self.mu))
            self._group_energy = None
        return self._sums

    # -- results -----------------------------------------------------------------------------------
    def histogram(self, solid_angle: np.ndarray | None = None) -> np.ndarray:
        """Per-bin power fractions, shape (lobe, mu, theta, phi); divided by ``solid_angle`` (per
        theta_o row) when given. One Dr.Jit gather from the slot-major totals (no host transpose)."""
        lay, mod = self.lay, self.mod
        n_mu, per = len(self.mu), lay.n_theta * lay.n_phi
        UInt32, F64 = mod.UInt32, mod.Float64
        # read the totals in their order and write each value once to its place in the result
        # (sequential reads, n_mu write streams; cheaper than gathering with stride n_mu)
        i = dr.arange(UInt32, lay.n_bins * n_mu)
        s = i // n_mu
        k = i - s * n_mu
        lobe = s // per
        b = s - lobe * per
        h = dr.gather(F64, self._acc, i) / dr.opaque(F64, float(max(self.rays, 1)))
        if solid_angle is not None:
            sa = F64(np.ascontiguousarray(solid_angle, dtype=np.float64))
            h = h / dr.gather(F64, sa, b // lay.n_phi)
        out = dr.empty(F64, lay.n_bins * n_mu)
        dr.scatter(out, h, (lobe * n_mu + k) * per + b)
        return np.asarray(out, dtype=np.float64).reshape(lay.n_lobes, n_mu, lay.n_theta, lay.n_phi)

    def group_energy(self) -> np.ndarray:
        """(group, mu) fraction of incident power per lobe and loss cause."""
        sums = self.sums
        if self._group_energy is None:
            lay = self.lay
            lobes = sums[: lay.n_bins].reshape(lay.n_lobes, -1, len(self.mu)).sum(axis=1)
            self._group_energy = np.concatenate([lobes, sums[lay.n_bins:]]) / max(self.rays, 1)
        return self._group_energy.copy()

    def total_stderr(self) -> np.ndarray:
        """Standard error of the total (all lobes + loss) per μ_k. Each path ends in exactly one
        group, so the second moment of the total is the sum of the groups' second moments."""
        n = max(self.rays, 1)
        mean = self.group_energy().sum(axis=0)
        var = np.maximum(self.squares.sum(axis=0) / n - mean**2, 0.0)
        return np.sqrt(var / n)

    def group_stderr(self) -> np.ndarray:
        """Monte Carlo standard error of group_energy (per-path second moments)."""
        n = max(self.rays, 1)
        mean = self.group_energy()
        var = np.maximum(self.squares / n - mean**2, 0.0)
        return np.sqrt(var / n)
