"""fiberlab2026: the rough cylinder's own R lobe; the paper's non-separable shapes carrying the
simulator's lobe energies for the others.

    S_R(w_i, w_o) = 1/2 int D F G1(i) G1(o) / (4 i.n_s) cos g dg      (derived, no fitted number)
    S_p(theta_i, theta_o, phi) = E_p(theta_i) M_p(theta_o | phi) n_p(phi | theta_i),   p = TT .. rest

* ``S_R``: single reflection from the rough (Beckmann / GGX), tilted-scale surface integrated over
  the offset h as the simulator traces it (:mod:`fiberlab.lobes.rough_reflection`: R_NODES
  Gauss-Legendre nodes centred on the half vector's peak along the arc); its energy is the
  derived integral, the simulator's R energy to the Monte Carlo noise (docs/fiberlab2026.md §2.5).
* ``E_p(theta_i)`` (fitted): the fraction of the incident power that leaves the fiber in lobe p (TT,
  TRT, TRRT, rest; the table holds R too, unused by the lobes) per absorption channel, measured by
  the project's simulator on the incidences of :func:`energy_nodes` per material
  (:class:`SimulatedEnergies`; every channel from the same paths) and read linearly in theta_i. It
  holds what the smooth-fiber attenuation A(p, h) of d'Eon 2011 / nonsep misses: Fresnel and
  transmission averaged over the rough, tilted scales, Smith shadowing, and total internal
  reflection at tilted exits, which sends TT and TRT power into higher orders and out as loss
  (docs/fiberlab2026.md, measured).
* ``M_p(theta_o | phi)``: d'Eon's longitudinal function, a normalised density in theta_o (int M cos
  theta_o dtheta_o = 1 at every phi). TRT (fitted): the M whose mean and std of theta_o are those of
  the node simulations' TRT profile (:mod:`fiberlab.lobes.longitudinal_moments`). TT: nonsep's
  non-separable geometry (paper §2.4, derived) up to |theta_i| = TT_FIT_RAMP[0], the fitted one from
  TT_FIT_RAMP[1] on, cone and std blended linearly between. TRRT d'Eon 2011's; the rest lobe d'Eon's
  order-4 lobe.
* ``n_p(phi | theta_i)`` (derived shape): nonsep's azimuthal function N_p (TT, TRT, TRRT: d'Eon's
  N_p from the material's AzimuthalTable, or the h-quadrature for an image) at theta_d,p = (mean
  theta_o,p - theta_i) / 2, the lobe's mean exit angle from the node simulations
  (:meth:`FiberLab2026.profile_theta_d`), divided by its integral over phi, so that int n_p dphi =
  1; the rest lobe is uniform in phi.

Hence int S_p dw = E_p(theta_i) exactly (up to float32) for p = TT .. rest, R integrates to the
derived energy (less the R_NODES rule's -0.3 .. -2.1 %), the white furnace is the simulator's total
escaping power (<= 1), and the lobe energies are the simulator's wherever the table resolves them.
Sampling is nonsep's explicit sampler (:mod:`fiberlab.sampling.fixed_point`, exact pdf; R drawn
from nonsep's R proposal) with the eval / pdf weight, unbiased for these lobes because the pdf is
the density drawn.
"""
from __future__ import annotations

import functools
import math
import threading
import time

import drjit as dr
import numpy as np

from .. import backend as _backend
from ..fiber import Fiber
from ..grid import LOBES, LatLong
from ..lobes.longitudinal import longitudinal_scattering
from ..lobes.longitudinal_moments import geometry_from_moments
from ..lobes.azimuthal import attenuation, azimuthal_scattering_sum, azimuthal_variance, smooth_reflection_azimuth
from ..lobes.rough_reflection import rough_reflection, rough_reflection_energy
from ..special import TINY_DENOMINATOR, gauss_legendre
from ..simulator import simulate_incidences
from ..frame import angles
from .base import sub_sample_indices, sub_sample_points, sum_lobes
from .nonseparable import V_MIN, NonSeparable

__all__ = ["FiberLab2026", "SimulatedEnergies", "energy_nodes", "CORE_STEP", "CORE_EDGE", "GRAZING_STEPS", "CUTOFF_NODES", "RAYS_PER_NODE",
           "DENSE_NODES", "ENERGY_SEED", "SAMPLED_ORDERS", "THETA_MAX", "FITTED_GEOMETRY", "TT_FIT_RAMP", "R_NODES", "R_IMAGE_PER_BETA", "R_IMAGE_MAX_SUB",
           "simulated_energies"]

#: node spacing of the energy table for |theta_i| < CORE_EDGE, and steps from there to THETA_MAX
CORE_STEP, CORE_EDGE, GRAZING_STEPS = 0.12, 0.96, 24
#: nodes toward the back-facing cutoff of a tilted fiber: the first CUTOFF_FIRST before it, each next
#: gap CUTOFF_RATIO times smaller, the last CUTOFF_PAST beyond it (where the energies are 0)
CUTOFF_NODES, CUTOFF_FIRST, CUTOFF_RATIO, CUTOFF_PAST = 16, 0.1, 1.6, 1e-6
#: the outermost nodes (the simulator needs |theta_i| < pi/2)
THETA_MAX = 0.999 * 0.5 * math.pi
#: paths per incidence node (relative error of a lobe holding a fraction f of the power:
#: sqrt((1 - f) / (f RAYS_PER_NODE)), 0.48 % at f = 0.3, 1.7 % at f = 0.03, where the path weights
#: are tame; rough fibers' multi-bounce lobes have rare heavy-weight paths, docs/fiberlab2026.md §1.1).
#: The complete table (64-80 nodes, one wavefront) then builds in 0.5-1.0 s of CPU for tilted or
#: rough fibers, 1.2-2.3 s for smooth untilted ones (scripts/fiberlab2026_table.py)
RAYS_PER_NODE = 100_000
#: seed of node k: ENERGY_SEED + k (the table is a fixed, reproducible function of the material)
ENERGY_SEED = 2026
#: theta_o bins of the node simulations' lobe profiles (0.0044 rad)
PROFILE_BINS = 720
#: a lobe's profile moments are kept where it holds at least this fraction of the power (channel mean)
PROFILE_MIN_ENERGY = 1e-3
#: lobes whose longitudinal geometry (cone, width) is fitted to the node simulations' profiles:
#: TRT everywhere; TT from |theta_i| = TT_FIT_RAMP[1] on, blended with nonsep's non-separable TT
#: geometry (which is better at moderate incidence) linearly in |theta_i| over TT_FIT_RAMP
FITTED_GEOMETRY = (1, 2)
TT_FIT_RAMP = (0.8, 1.0)
#: Gauss-Legendre nodes of the derived R lobe (:func:`~fiberlab.lobes.rough_reflection.rough_reflection`;
#: node count against error measured in docs/fiberlab2026.md §2.5)
R_NODES = 4
#: theta_o sub-samples per image bin for the R lobe: R_IMAGE_PER_BETA per beta of theta_o (its width is
#: ~2 beta: point samples spaced wider alias on the narrow cone), at least the image's own, at most
#: R_IMAGE_MAX_SUB (measured in docs/fiberlab2026.md §2.5)
R_IMAGE_PER_BETA, R_IMAGE_MAX_SUB = 4.0, 32
#: explicit orders of the sampler's proposal (and of the azimuthal table)
SAMPLED_ORDERS = 4
#: nodes of the uniform theta_i table the kernels read (E_p / int N_p, linear between nodes)
DENSE_NODES = 257


def energy_nodes(alpha: float = 0.0) -> np.ndarray:
    """The incidences of the energy table of a fiber with scale tilt ``alpha``: spacing CORE_STEP for
    |theta| <= CORE_EDGE (offset by half a step, so that theta = 0 lies between two nodes), then
    GRAZING_STEPS equal steps out to THETA_MAX on each side, where the energies change fastest
    (TIR thresholds of tilted scales); and, for alpha != 0, CUTOFF_NODES nodes closing in
    geometrically on the cutoff theta_c = -sign(alpha) (pi/2 - |alpha|), past which every ray meets
    the back of the tilted scales and nothing escapes: the escaping power falls like
    sqrt(theta_c - theta) there (measured in docs/fiberlab2026.md)."""
    core = CORE_STEP * (np.arange(round(CORE_EDGE / CORE_STEP)) + 0.5)
    graz = np.linspace(core[-1], THETA_MAX, GRAZING_STEPS + 1)[1:]
    half = np.concatenate([core, graz])
    nodes = np.concatenate([-half[::-1], half])
    if alpha != 0.0:
        tc = 0.5 * math.pi - abs(float(alpha))
        gaps = CUTOFF_FIRST * CUTOFF_RATIO ** -np.arange(CUTOFF_NODES - 1)
        near = np.concatenate([tc - gaps, [tc + CUTOFF_PAST]]) * -math.copysign(1.0, alpha)
        keep = np.min(np.abs(nodes[:, None] - near[None, :]), axis=1) > 0.5 * gaps[-1]
        nodes = np.sort(np.concatenate([nodes[keep], near]))
    return nodes


class SimulatedEnergies:
    """E_p(theta_i) per lobe and channel, measured by the simulator at :func:`energy_nodes`
    (RAYS_PER_NODE paths each, seed ENERGY_SEED + node index; the nodes of one request in one
    wavefront of :func:`fiberlab.simulator.simulate_incidences`, each bit-identical to its own
    :func:`fiberlab.simulator.simulate`), linear in theta_i between nodes.

    Nodes are simulated on first use: :meth:`at` simulates the (at most two) nodes around each
    incidence it is asked for -- an image at one theta_i costs two small simulations -- and
    :meth:`complete` all of them (what eval and sample need). A node's values do not depend on
    when or why it was simulated. Attributes: ``theta`` (nodes), ``energy`` (lobe, channel, node;
    NaN where not simulated yet), ``stderr``, ``loss`` (channel, node), ``seconds`` (simulation time
    so far).
    """

    def __init__(self, fiber: Fiber, rays: int = RAYS_PER_NODE, seed: int = ENERGY_SEED, backend: str = "llvm"):
        self.fiber = fiber
        self.rays = int(rays)
        self.seed = int(seed)
        self.backend = _backend.plain(backend)
        self.theta = energy_nodes(fiber.alpha)
        nodes = self.theta.size
        n_mu = len(fiber.mu_a)
        self.energy = np.full((len(LOBES), n_mu, nodes), np.nan)
        self.stderr = np.full_like(self.energy, np.nan)
        self.loss = np.full((n_mu, nodes), np.nan)
        #: per lobe and node, the power-weighted mean and std of theta_o (channels averaged, each
        #: normalised); NaN where the lobe holds < PROFILE_MIN_ENERGY
        self.profile_mean = np.full((len(LOBES), nodes), np.nan)
        self.profile_std = np.full((len(LOBES), nodes), np.nan)
        self.seconds = 0.0
        self._lock = threading.Lock()

    def ensure(self, nodes) -> None:
        """Simulate the nodes (indices) not simulated yet, all in one wavefront
        (:func:`fiberlab.simulator.simulate_incidences`: node k's numbers are those of
        ``fl.simulate`` at theta[k] with seed + k, bit for bit, whichever nodes share the call)."""
        with self._lock:
            todo = [k for k in sorted(set(int(i) for i in nodes)) if np.isnan(self.loss[0, k])]
            if not todo:
                return
            t0 = time.perf_counter()
            ds = simulate_incidences(self.fiber, [float(self.theta[k]) for k in todo], rays=self.rays,
                                     seeds=[self.seed + k for k in todo], resolution=(2, PROFILE_BINS),
                                     backend=self.backend)
            energy, stderr, loss = ds["energy"].values, ds["energy_stderr"].values, ds["loss"].values
            S = ds["S"].values                                       # (node, lobe, channel, theta, phi)
            for j, k in enumerate(todo):
                self.energy[:, :, k] = energy[j]
                self._profile_moments(k, S[j])
                self.stderr[:, :, k] = stderr[j]
                self.loss[:, k] = loss[j]
            self.seconds += time.perf_counter() - t0

    def _profile_moments(self, k: int, S: np.ndarray) -> None:
        """profile_mean / profile_std of node k from its (lobe, channel, theta_o, phi) image."""
        g = LatLong(2, PROFILE_BINS)
        prof = (S * g.solid_angle[None, None, :, None]).sum(axis=-1)
        tot = prof.sum(axis=-1, keepdims=True)                       # (lobe, channel, 1)
        p = (np.where(tot > 0, prof / np.maximum(tot, 1e-300), 0.0)).mean(axis=1)   # (lobe, theta)
        for li in range(len(LOBES)):
            if np.mean(self.energy[li, :, k]) >= PROFILE_MIN_ENERGY and p[li].sum() > 0:
                w = p[li] / p[li].sum()
                m = float((w * g.theta).sum())
                var = float((w * (g.theta - m) ** 2).sum()) - (math.pi / PROFILE_BINS) ** 2 / 12.0
                self.profile_mean[li, k] = m
                self.profile_std[li, k] = math.sqrt(max(var, (0.1 * math.pi / PROFILE_BINS) ** 2))

    def profile_at(self, theta_i, lobe: int):
        """(mean, std) of theta_o of ``lobe`` at incidences theta_i (numpy, linear between nodes; NaN
        where a neighbouring node has no profile)."""
        t = np.atleast_1d(np.asarray(theta_i, dtype=np.float64))
        j = np.clip(np.searchsorted(self.theta, t), 1, self.theta.size - 1)
        self.ensure(np.concatenate([j - 1, j]))
        f = (t - self.theta[j - 1]) / (self.theta[j] - self.theta[j - 1])
        f = np.clip(f, 0.0, 1.0)
        out = []
        for a in (self.profile_mean[lobe], self.profile_std[lobe]):
            out.append((1.0 - f) * a[j - 1] + f * a[j])
        return out[0], out[1]

    def complete(self) -> "SimulatedEnergies":
        self.ensure(range(self.theta.size))
        return self

    def at(self, theta_i) -> np.ndarray:
        """(lobe, channel, len(theta_i)) energies at incidences theta_i (numpy, linear in theta_i;
        the end nodes' values beyond them)."""
        t = np.atleast_1d(np.asarray(theta_i, dtype=np.float64))
        j = np.clip(np.searchsorted(self.theta, t), 1, self.theta.size - 1)
        self.ensure(np.concatenate([j - 1, j]))
        return np.stack([np.stack([np.interp(t, self.theta, e) for e in lobe]) for lobe in self.energy])


@functools.lru_cache(maxsize=32)
def _energies(eta: float, beta: float, alpha: float, microfacets: str, mu_a: tuple, backend: str):
    return SimulatedEnergies(Fiber(eta=eta, beta=beta, alpha=alpha, mu_a=list(mu_a), microfacets=microfacets),
                             backend=backend)


def simulated_energies(fiber: Fiber, backend: str = "llvm") -> SimulatedEnergies:
    """The energy table of ``fiber`` (built on first use, shared by the models of one material)."""
    return _energies(fiber.eta, fiber.beta, fiber.alpha, fiber.microfacets, tuple(fiber.mu_a),
                     _backend.plain(backend))


class FiberLab2026(NonSeparable):
    """nonsep's lobe shapes with the simulator's lobe energies (module docstring)."""

    name = "fiberlab2026"
    lobe_names = LOBES

    def __init__(self, fiber, *, n_nodes: int = 70, dtype: str = "float32", backend: str = "llvm"):
        # max_order = SAMPLED_ORDERS: the lobes use N_p for p <= 3 only (the rest lobe is uniform in
        # phi), so the azimuthal table holds orders 1..4 and the sampler's proposal draws R..TRRT,
        # order 4 and the closed-form tail above it
        super().__init__(fiber, widths="derived", n_nodes=n_nodes, max_order=SAMPLED_ORDERS, azimuthal="table",
                         dtype=dtype, backend=backend)
        self.energies_table = simulated_energies(self.fiber, backend)
        self._weights = None
        self._weight_arrays = {}
        self._geometry_tables = None
        self._geometry_arrays = {}
        self.r_nodes = R_NODES

    def describe(self) -> dict:
        return {"energy_nodes": int(self.energies_table.theta.size), "rays_per_node": RAYS_PER_NODE, "n_nodes": self.n_nodes}

    # -- the azimuthal profile at each lobe's theta_d and its integral --------------------------------
    def profile_orders(self):
        """(tabulated, quadrature) orders among TT, TRT, TRRT."""
        grids = self.table.grids
        return [p for p in (1, 2, 3) if p in grids], [p for p in (1, 2, 3) if p not in grids]

    def profile_theta_d(self, theta_i) -> np.ndarray:
        """theta_d at which lobe p = 0..3 takes its azimuthal profile, (4, len(theta_i)) (numpy):
        (mean theta_o - theta_i) / 2 with the lobe's mean exit angle from the node simulations, the
        specular -theta_i where the lobe holds < PROFILE_MIN_ENERGY."""
        t = np.atleast_1d(np.asarray(theta_i, dtype=np.float64))
        out = np.empty((4, t.size))
        for p in range(4):
            mean, _ = self.energies_table.profile_at(t, p)
            out[p] = np.where(np.isfinite(mean), 0.5 * (np.nan_to_num(mean) - t), -t)
        return out

    def azimuthal_profiles(self, theta_i, phi) -> dict[int, list]:
        """{p: [N_p(phi, theta_d,p) per channel]} for p = 0 (smooth R, one entry per channel) .. 3,
        unnormalised, theta_d,p of :meth:`profile_theta_d` read from the dense table."""
        f = self.fiber
        n = len(f.mu_a)
        td = self.theta_d_at(theta_i)
        tab, quad = self.profile_orders()
        out = {}
        for p in tab:
            out.update(self.table.orders_at([p], phi, dr.cos(td[p])))
        for p in quad:
            out[p] = azimuthal_scattering_sum([(p, azimuthal_variance(p, f.beta), None)], phi, td[p], f.eta,
                                              list(f.mu_a), self.n_nodes)
        out[0] = [smooth_reflection_azimuth(phi, td[0], f.eta)] * n
        return out

    def profiles_by_quadrature(self, theta_i: float, phi: np.ndarray):
        """({p: [N_p(phi, theta_d,p) per channel, numpy]} for p = 0..3, and int N_p dphi (4, channel))
        at one incidence by the n_nodes-point h-quadrature (R: the smooth azimuth), float64."""
        f = self.fiber
        F64 = self.mod.Float64
        n_mu = len(f.mu_a)
        tds = self.profile_theta_d(theta_i)[:, 0]
        ph = F64(np.asarray(phi, dtype=np.float64))
        full = lambda n, x: F64(np.full(n, float(x)))               # noqa: E731
        out = {0: [np.asarray(smooth_reflection_azimuth(ph, full(dr.width(ph), tds[0]), f.eta), dtype=np.float64)] * n_mu}
        for p in (1, 2, 3):
            vals = azimuthal_scattering_sum([(p, azimuthal_variance(p, f.beta), None)], ph, full(dr.width(ph), tds[p]),
                                            f.eta, list(f.mu_a), self.n_nodes)
            out[p] = [np.asarray(v, dtype=np.float64) for v in vals]
        xs, ws = gauss_legendre(self.n_nodes)
        xs, ws = np.asarray(xs, dtype=np.float64), np.asarray(ws, dtype=np.float64)
        h = F64(xs)
        A = np.zeros((4, n_mu))
        xr_, wr = gauss_legendre(max(self.n_nodes, 256))     # R: 1/2 int F dh (F is steep near |h| = 1)
        hr = F64(np.asarray(xr_, dtype=np.float64))
        A[0] = 0.5 * float((np.asarray(attenuation(0, hr, full(len(xr_), tds[0]), f.eta, 0.0), dtype=np.float64)
                            * np.asarray(wr)).sum())
        for p in (1, 2, 3):
            a = attenuation(p, h, full(xs.size, tds[p]), f.eta, list(f.mu_a))
            A[p] = [0.5 * float((np.asarray(x, dtype=np.float64) * ws).sum()) for x in a]
        return out, A

    def profile_integrals(self, theta_i: np.ndarray) -> np.ndarray:
        """int N_p(phi, theta_d,p) dphi, shape (4, channel, len(theta_i)) for p = 0..3: exact for the
        tabulated orders (the trapezoid rule on the table's own phi nodes, where it is linear), the
        Gauss-Legendre sum 1/2 sum_k w_k A(p, h_k) for the others and for R (1/2 int F dh)."""
        f = self.fiber
        F64 = self.mod.Float64
        n_mu = len(f.mu_a)
        t = np.asarray(theta_i, dtype=np.float64)
        tds = self.profile_theta_d(t)
        out = np.zeros((4, n_mu, t.size))
        tab, quad = self.profile_orders()
        Float = self.Float
        for p in tab:
            n_phi = self.table.grids[p][0]
            x = np.linspace(0.0, math.pi, n_phi)
            T, X = np.meshgrid(tds[p], x, indexing="ij")
            vals = self.table.orders_at([p], Float(X.ravel()), dr.cos(Float(T.ravel())))[p]
            w = np.full(n_phi, math.pi / (n_phi - 1))
            w[0] = w[-1] = 0.5 * w[0]
            for c in range(n_mu):
                out[p, c] = 2.0 * (np.asarray(vals[c], dtype=np.float64).reshape(T.shape) * w).sum(axis=1)
        xs, ws = gauss_legendre(max(self.n_nodes, 256))
        xs, ws = np.asarray(xs, dtype=np.float64), np.asarray(ws, dtype=np.float64)
        for p in [0] + quad:
            H, T = np.meshgrid(xs, tds[p])
            h_arr, td_arr = F64(H.ravel()), F64(T.ravel())
            a = attenuation(p, h_arr, td_arr, f.eta, list(f.mu_a) if p else 0.0)
            a = a if p else [a] * n_mu
            for c in range(n_mu):
                out[p, c] = 0.5 * (np.asarray(a[c], dtype=np.float64).reshape(H.shape) * ws).sum(axis=1)
        return out

    @property
    def lobe_weights(self) -> np.ndarray:
        """E_p(theta_i) / int n_p dphi on DENSE_NODES uniform nodes of theta_i in [-pi/2, pi/2],
        (lobe, channel, node); the rest lobe's profile is 1/(2 pi)."""
        if self._weights is None:
            self.energies_table.complete()
            self._weights = self.weights_for(np.linspace(-0.5 * math.pi, 0.5 * math.pi, DENSE_NODES))
        return self._weights

    def weights_for(self, theta_i) -> np.ndarray:
        """E_p(theta_i) / int n_p dphi at the incidences theta_i (numpy), (lobe, channel, len(theta_i))."""
        t = np.atleast_1d(np.asarray(theta_i, dtype=np.float64))
        E = self.energies_table.at(t)
        A = self.profile_integrals(t)
        W = np.zeros_like(E)
        W[:4] = np.where(A > TINY_DENOMINATOR, E[:4] / np.maximum(A, TINY_DENOMINATOR), 0.0)
        W[4] = E[4] / (2.0 * math.pi)
        return W

    def _weight_data(self, Float):
        data = self._weight_arrays.get(Float)
        if data is None:
            td = self.profile_theta_d(np.linspace(-0.5 * math.pi, 0.5 * math.pi, DENSE_NODES))
            data = self._weight_arrays[Float] = (Float(self.lobe_weights.ravel()), Float(td.ravel()))
            dr.eval(data)
        return data

    def _dense_at(self, theta_i, data, rows: int) -> list:
        """Linear reads of ``rows`` consecutive DENSE_NODES-node rows of ``data`` at theta_i."""
        Float = type(theta_i)
        UInt = dr.uint32_array_t(Float)
        n = DENSE_NODES
        u = (dr.clip(theta_i, -0.5 * math.pi, 0.5 * math.pi) + 0.5 * math.pi) * ((n - 1) / math.pi)
        i = dr.clip(dr.floor(u), 0.0, n - 2.0)
        f = u - i
        i = UInt(i)
        out = []
        for r in range(rows):
            a = dr.gather(Float, data, i + r * n)
            b = dr.gather(Float, data, i + (r * n + 1))
            out.append(dr.fma(f, b - a, a))
        return out

    def theta_d_at(self, theta_i) -> list:
        """[theta_d,p(theta_i) for p = 0..3] (:meth:`profile_theta_d`, linear on the dense table)."""
        return self._dense_at(theta_i, self._weight_data(type(theta_i))[1], 4)

    def weights_at(self, theta_i) -> list[list]:
        """[[W_p,c(theta_i) per channel] per lobe] (linear in theta_i on the dense table)."""
        n_mu = len(self.fiber.mu_a)
        flat = self._dense_at(theta_i, self._weight_data(type(theta_i))[0], len(LOBES) * n_mu)
        return [flat[li * n_mu:(li + 1) * n_mu] for li in range(len(LOBES))]

    # -- the fitted longitudinal geometry (TRT) -----------------------------------------------------
    def fitted_geometry(self, p: int, theta_i) -> tuple[np.ndarray, np.ndarray]:
        """(theta_cone, v) of lobe p fitted to the node simulations' theta_o profiles at incidences
        theta_i (numpy): the M whose mean and std of theta_o are the profile's (interpolated
        linearly between nodes, :func:`~fiberlab.lobes.longitudinal_moments.geometry_from_moments`);
        nonsep's geometry where a neighbouring node's lobe holds < PROFILE_MIN_ENERGY."""
        t = np.atleast_1d(np.asarray(theta_i, dtype=np.float64))
        mean, std = self.energies_table.profile_at(t, p)
        ok = np.isfinite(mean) & np.isfinite(std)
        cone = np.zeros_like(t)
        v = np.zeros_like(t)
        if np.any(ok):
            cone[ok], v[ok] = geometry_from_moments(mean[ok], std[ok])
        if not np.all(ok):
            F64 = self.mod.Float64
            tt = F64(t[~ok])
            c0, v0 = NonSeparable.geometry(self, p, tt, -tt, 0.0 * tt)
            cone[~ok] = np.asarray(c0 + 0.0 * tt, dtype=np.float64)
            v[~ok] = np.asarray(v0 + 0.0 * tt, dtype=np.float64)
        return cone, np.maximum(v, V_MIN)

    def _geometry_lookup(self, p: int, theta_i):
        Float = type(theta_i)
        UInt = dr.uint32_array_t(Float)
        if self._geometry_tables is None:
            self.energies_table.complete()
            t = np.linspace(-0.5 * math.pi, 0.5 * math.pi, DENSE_NODES)
            self._geometry_tables = {q: self.fitted_geometry(q, t) for q in FITTED_GEOMETRY}
        key = (p, Float)
        data = self._geometry_arrays.get(key)
        if data is None:
            cone, v = self._geometry_tables[p]
            data = self._geometry_arrays[key] = (Float(cone), Float(np.sqrt(v)))
            dr.eval(data)
        n = DENSE_NODES
        u = (dr.clip(theta_i, -0.5 * math.pi, 0.5 * math.pi) + 0.5 * math.pi) * ((n - 1) / math.pi)
        i = dr.clip(dr.floor(u), 0.0, n - 2.0)
        f = u - i
        i = UInt(i)
        c = dr.lerp(dr.gather(Float, data[0], i), dr.gather(Float, data[0], i + 1), f)
        sd = dr.lerp(dr.gather(Float, data[1], i), dr.gather(Float, data[1], i + 1), f)
        return c, dr.maximum(sd * sd, V_MIN)

    @staticmethod
    def fit_share(p: int, theta_i):
        """How much of lobe p's geometry is the fitted one (1 for TRT; TT: 0 below |theta_i| =
        TT_FIT_RAMP[0], 1 above TT_FIT_RAMP[1], linear between). Numbers or arrays."""
        if p == 2:
            return 1.0
        lo, hi = TT_FIT_RAMP
        a = dr.abs(theta_i) if dr.is_jit_v(theta_i) else abs(float(theta_i))
        return dr.clip((a - lo) * (1.0 / (hi - lo)), 0.0, 1.0) if dr.is_jit_v(a) else min(max((a - lo) / (hi - lo), 0.0), 1.0)

    def blend_geometry(self, p: int, fitted, theta_i, theta_o, phi):
        """(theta_cone, v) of lobe p from its fitted geometry and nonsep's, by :meth:`fit_share`
        (cone and std interpolated)."""
        share = self.fit_share(p, theta_i)
        if isinstance(share, float) and share >= 1.0:
            return fitted
        c_n, v_n = super().geometry(p, theta_i, theta_o, phi)
        if isinstance(share, float) and share <= 0.0:
            return c_n, v_n
        c_f, v_f = fitted
        sd = dr.lerp(dr.sqrt(v_n), dr.sqrt(v_f + 0.0 * v_n), share)
        return dr.lerp(c_n, c_f + 0.0 * c_n, share), dr.maximum(sd * sd, V_MIN)

    def geometry(self, p: int, theta_i, theta_o, phi):
        """(theta_cone, v) of lobe p: for the lobes of FITTED_GEOMETRY the fitted geometry (a
        function of theta_i alone, read from a DENSE_NODES table) blended with nonsep's by
        :meth:`fit_share`; nonsep's otherwise."""
        if p in FITTED_GEOMETRY and dr.is_jit_v(theta_i):
            return self.blend_geometry(p, self._geometry_lookup(p, theta_i), theta_i, theta_o, phi)
        return super().geometry(p, theta_i, theta_o, phi)

    # -- evaluation ------------------------------------------------------------------------------------
    def lobes_2026(self, theta_i, theta_o, phi, ms=None, weights=None, profiles=None,
                   geometry=None, reflection=None) -> dict[str, list]:
        """{lobe: [S per channel]} (no dr.eval: one kernel); ``ms`` = [M_0 .. M_{P+1}] if known;
        ``weights``: (lobe, channel) numbers of :meth:`weights_for`, ``profiles``: {p: [n_p per
        channel]} and ``geometry``: {p: (theta_cone, v)} of the fitted lobes where every lane has the
        same theta_i (an image); else all are read from the material's tables. ``reflection``: S_R
        if already computed."""
        Float = self.Float
        theta_i, theta_o, phi = Float(theta_i), Float(theta_o), Float(phi)
        fixed = geometry or {}

        def M(p):
            if ms is not None:
                return ms[p]
            if p in fixed:
                cone, v = self.blend_geometry(p, (Float(fixed[p][0]), Float(fixed[p][1])), theta_i, theta_o, phi)
                return longitudinal_scattering(v, cone + 0.0 * theta_o, theta_o)
            return self.longitudinal(p, theta_i, theta_o, phi)
        W = self.weights_at(theta_i) if weights is None else [[float(w) for w in row] for row in weights]
        N = self.azimuthal_profiles(theta_i, phi) if profiles is None else profiles
        r = self.reflection(theta_i, theta_o, phi) if reflection is None else reflection
        out = {"R": [r] * len(self.fiber.mu_a)}
        for p, name in enumerate(("TT", "TRT", "TRRT"), start=1):
            m = M(p)
            out[name] = [m * (n * w) for n, w in zip(N[p], W[p])]
        m_rest = M(4)
        out["rest"] = [m_rest * w for w in W[4]]
        return out

    def reflection(self, theta_i, theta_o, phi):
        """S_R: single reflection from the rough, tilted-scale surface integrated over the offset h
        (:func:`~fiberlab.lobes.rough_reflection.rough_reflection`, R_NODES nodes), the simulator's R
        lobe in shape and energy (the same for every absorption channel)."""
        f = self.fiber
        return rough_reflection(theta_i, theta_o, phi, f.eta, f.beta, f.alpha, f.microfacets, self.r_nodes)

    def reflection_energy(self, theta_i: float) -> float:
        """int S_R dw at one incidence, integrated over the tracer's own variables (offset h and
        facet slopes; :func:`~fiberlab.lobes.rough_reflection.rough_reflection_energy`, float64):
        the R lobe's energy, the simulator's to its noise (docs/fiberlab2026.md §2.5)."""
        f = self.fiber
        return rough_reflection_energy(self.mod.Float64, float(theta_i), f.eta, f.beta, f.alpha, f.microfacets)

    def lobes(self, theta_i, theta_o, phi) -> dict[str, list]:
        out = self.lobes_2026(theta_i, theta_o, phi)
        dr.eval(out)
        return out

    def image_bins(self, theta_i: float, resolution=(400, 100), supersample: int = 3):
        """The suite's bin averages: this model's own :meth:`image`. The d'Eon family's binned path
        (inherited through nonsep) evaluates the d'Eon lobes and would drop the simulated energies."""
        return self.image(theta_i, resolution=resolution, supersample=supersample)

    def image(self, theta_i: float, resolution=(400, 100), supersample: int = 3):
        """:meth:`FiberModel.image` with the lobe weights of this one theta_i (two energy nodes
        simulated, not the whole table)."""
        theta_i, g, th, ph = self._image_grid(theta_i, resolution, supersample)
        k = th.shape[1]
        F = self.Float
        i_theta, i_phi = sub_sample_indices(dr.uint32_array_t(F), g.n_theta, k, g.n_phi, k)
        TH, PH = dr.gather(F, F(th.ravel()), i_theta), dr.gather(F, F(ph.ravel()), i_phi)
        # n_p(phi) at this theta_i on the image's phi sub-samples only (the h-quadrature, no table),
        # normalised by its own integral; every lane reads its column's value
        E = self.energies_table.at(theta_i)[:, :, 0]
        prof, A = self.profiles_by_quadrature(theta_i, ph.ravel())
        W = np.zeros_like(E)
        W[:4] = np.where(A > TINY_DENOMINATOR, E[:4] / np.maximum(A, TINY_DENOMINATOR), 0.0)
        W[4] = E[4] / (2.0 * math.pi)
        profiles = {p: [dr.gather(F, F(v), i_phi) for v in chans] for p, chans in prof.items()}
        geometry = {}
        for p in FITTED_GEOMETRY:
            cone, v = self.fitted_geometry(p, theta_i)
            geometry[p] = (float(cone[0]), float(v[0]))
        vals = self.lobes_2026(dr.opaque(F, theta_i, dr.width(TH)), TH, PH, weights=W,
                               profiles=profiles, geometry=geometry)
        del vals["R"]                                           # R: its own, finer theta_o sub-samples
        S = self.image_from_values(vals, g, k, theta_i)["S"].values.copy()
        S[LOBES.index("R")] = self.reflection_image(theta_i, resolution, k)[None]
        return self._image_dataset(S, g, theta_i)

    def reflection_image(self, theta_i: float, resolution, supersample: int) -> np.ndarray:
        """Bin averages (n_theta, n_phi) of S_R on the image grid: ``supersample`` points per bin in phi
        and, in sin theta_o, enough that they are spaced at most 1 / R_IMAGE_PER_BETA beta in theta_o
        (at most R_IMAGE_MAX_SUB per bin): the R lobe is a cone ~2 beta wide, narrower than a bin at
        small beta, and coarser point samples alias on it."""
        n_phi, n_theta = int(resolution[0]), int(resolution[1])
        k = max(1, int(supersample))
        k_t = int(min(R_IMAGE_MAX_SUB, max(k, math.ceil(R_IMAGE_PER_BETA * (math.pi / n_theta) / self.fiber.beta))))
        theta_i, g, th, _ = self._image_grid(theta_i, resolution, k_t)
        _, _, _, ph = self._image_grid(theta_i, resolution, k)
        F = self.Float
        TH, PH = sub_sample_points(F, th, ph)
        r = self.reflection(dr.opaque(F, theta_i, dr.width(TH)), TH, PH)
        r = dr.block_sum(r, k_t * k) * (1.0 / (k_t * k))
        return np.asarray(r, dtype=np.float64).reshape(n_theta, n_phi)

    def eval(self, wi, wo) -> list:
        ti, pi_ = angles(wi[0], wi[1], wi[2])
        to, po = angles(wo[0], wo[1], wo[2])
        return sum_lobes(self.lobes_2026(ti, to, po - pi_))

    def eval_with_longitudinals(self, theta_i, theta_o, phi, ms) -> list:
        return sum_lobes(self.lobes_2026(theta_i, theta_o, phi, ms))
