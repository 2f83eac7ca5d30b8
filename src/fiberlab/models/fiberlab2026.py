"""fiberlab2026: the rough cylinder's own R lobe; TT and TRT shaped per azimuth by the simulator,
the simulator's lobe energies for all but R.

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
  theta_o dtheta_o = 1 at every phi). TT and TRT (fitted, non-separable): the M whose mean and std
  of theta_o are those of the shape tally (a second node simulation imaged per azimuth bin,
  :class:`SimulatedEnergies`) in the folded bin of |phi|, read linearly in (theta_i, |phi|)
  (:mod:`fiberlab.lobes.longitudinal_moments`; :meth:`FiberLab2026.shape_tables`). TRRT d'Eon
  2011's; the rest lobe d'Eon's order-4 lobe.
* ``n_p(phi | theta_i)``: TT (fitted): the shape tally's azimuthal profile, its bins' powers read
  linearly in |phi| (a density: int n dphi = 1). TRT: nonsep's N_TRT (d'Eon's N_p from the
  material's AzimuthalTable, or the h-quadrature) at theta_d = (mean theta_o - theta_i) / 2 times
  the shape tally's power over N_TRT's per azimuth bin (fitted), divided by the product's integral.
  TRRT (derived shape): N_TRRT at its theta_d, divided by its integral over phi; the rest lobe is
  uniform in phi. The lobes' mean exit angles come from the energy simulation's theta_o profiles
  (:meth:`FiberLab2026.profile_theta_d`).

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
from dataclasses import dataclass, field

import drjit as dr
import numpy as np
from scipy.special import ndtr

from .. import backend as _backend
from ..fiber import Fiber
from ..microfacets import DISTRIBUTIONS
from ..grid import LOBES, LatLong
from ..lobes.longitudinal import longitudinal_scattering
from ..lobes.longitudinal_moments import NARROW_STD, geometry_from_moments
from ..lobes.nusselt import TTInverse
from ..lobes.azimuthal import attenuation, azimuthal_scattering_sum, smooth_reflection_azimuth
from ..lobes.rough_reflection import rough_reflection, rough_reflection_energy
from ..special import TINY_DENOMINATOR, gauss_legendre
from ..simulator import simulate_incidences
from ..frame import wrap_pi
from ..lobes.bin_average import azimuthal_columns
from ..jit_inputs import aligned
from .base import BACKEND, DTYPE, sub_sample_indices, sub_sample_points
from .lobe_parts import Lobe, deon_lobes
from .lobe_sum import ITERATIONS, N_NODES, ComposedModel
from .options import Option
from .nusselt_parts import V_MIN, NusseltCone

__all__ = ["FiberLab2026", "SimulatedEnergies", "energy_nodes", "CORE_STEP", "CORE_EDGE", "GRAZING_STEPS", "CUTOFF_NODES", "RAYS_PER_NODE",
           "DENSE_NODES", "ENERGY_SEED", "SAMPLED_ORDERS", "THETA_MAX", "FITTED_GEOMETRY", "SHAPE_PHI", "SHAPE_THETA",
           "SHAPE_BINS", "SHAPE_RAYS", "SHAPE_SEED", "SHAPE_MIN_POWER", "NARROW_BINS", "RATIO_MAX", "RATIO_SUB",
           "RATIO_SUPPORT", "bin_profile", "shape_mu_a", "R_NODES", "R_IMAGE_PER_BETA", "R_IMAGE_MAX_SUB",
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
#: lobes whose shape is the shape tally's (:class:`SimulatedEnergies`): the longitudinal geometry
#: (cone, width) per azimuth bin, and the azimuthal profile (TT: the tallied one; TRT: d'Eon's N_p
#: times the tallied-to-d'Eon ratio per azimuth bin)
FITTED_GEOMETRY = (1, 2)
#: the shape tally: a second simulation per node, one absorption channel (:func:`shape_mu_a`),
#: SHAPE_RAYS paths, seed SHAPE_SEED + node index, imaged at SHAPE_PHI x SHAPE_THETA bins (phi, theta_o);
#: the scattering is symmetric in phi <-> -phi, so the SHAPE_PHI bins fold to SHAPE_BINS bins of |phi|
SHAPE_PHI, SHAPE_THETA = 64, 180
SHAPE_BINS = SHAPE_PHI // 2
SHAPE_RAYS = 50_000
SHAPE_SEED = ENERGY_SEED + 1000
#: lobes narrower than NARROW_BINS shape-tally theta_o bins (std) take their mean and std from the
#: energy simulation's finer profile (PROFILE_BINS), wholly below NARROW_BINS, partly up to twice that
NARROW_BINS = 0.25
#: a folded azimuth bin's theta_o moments count where it holds at least this fraction of its lobe's
#: power (the others are interpolated from their neighbours in phi)
SHAPE_MIN_POWER = 2e-3
#: TRT's azimuthal correction: the tallied power of a bin over d'Eon's, capped at RATIO_MAX; its
#: integral against N_TRT on SHAPE_PHI x RATIO_SUB columns (each N's exact column integral)
RATIO_MAX, RATIO_SUB = 10.0, 8
#: a bin's ratio counts where d'Eon's N_TRT holds at least this fraction of the tallied power there
RATIO_SUPPORT = 0.1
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


#: the microfacet distribution is the fiber's (its R lobe and the simulated energies follow it)
MICROFACETS_OPTION = Option("microfacets", str, DISTRIBUTIONS[0], "microfacet distribution of the fiber",
                            choices=DISTRIBUTIONS, applies="fiber")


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


def shape_mu_a(fiber: Fiber) -> float:
    """The absorption coefficient of the shape tally: the median of the fiber's channels (the
    lobes' shapes change slowly with mu_a; their energies are tallied per channel)."""
    return float(np.median(np.asarray(fiber.mu_a, dtype=np.float64)))


def _fill_bins(values: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """values at the folded azimuth bins where ``ok``, linear in |phi| between them (constant beyond)."""
    c = (np.arange(values.size) + 0.5)
    return np.interp(c, c[ok], values[ok])


def bin_profile(values: np.ndarray, abs_phi: np.ndarray) -> np.ndarray:
    """values (..., SHAPE_BINS) at the folded azimuth bins' centres read at |phi| (numpy): linear
    between the centres, constant beyond the outer ones (the kernels' rule, :meth:`FiberLab2026.shape_lookup`)."""
    nb = values.shape[-1]
    w = np.clip(np.asarray(abs_phi, dtype=np.float64) * (nb / math.pi) - 0.5, 0.0, nb - 1.0)
    j = np.clip(np.floor(w), 0, nb - 2).astype(np.int64)
    f = w - j
    return values[..., j] * (1.0 - f) + values[..., j + 1] * f


def _lerp_nodes(a: np.ndarray, j: np.ndarray, f: np.ndarray) -> np.ndarray:
    """a (..., node) read at fractional positions between nodes j - 1 and j: linear where both are
    finite, the finite one where only one is, NaN where neither."""
    lo, hi = a[..., j - 1], a[..., j]
    both = (1.0 - f) * lo + f * hi
    return np.where(np.isfinite(lo) & np.isfinite(hi), both, np.where(np.isfinite(lo), lo, hi))


class SimulatedEnergies:
    """E_p(theta_i) per lobe and channel, measured by the simulator at :func:`energy_nodes`
    (RAYS_PER_NODE paths each, seed ENERGY_SEED + node index; the nodes of one request in one
    wavefront of :func:`fiberlab.simulator.simulate_incidences`, each bit-identical to its own
    :func:`fiberlab.simulator.simulate`), linear in theta_i between nodes; and the shape tally of
    TT and TRT: a second simulation of the same nodes (``shape_rays`` paths, seed SHAPE_SEED + node
    index, one channel, :func:`shape_mu_a`) imaged at SHAPE_PHI x SHAPE_THETA bins, kept as each
    lobe's power and theta_o moments per folded azimuth bin (``shape_power``, ``shape_mean``,
    ``shape_std``; :meth:`shape_at`).

    Nodes are simulated on first use: :meth:`at` simulates the (at most two) nodes around each
    incidence it is asked for -- an image at one theta_i costs two small simulations -- and
    :meth:`complete` all of them (what eval and sample need). A node's values do not depend on
    when or why it was simulated. Attributes: ``theta`` (nodes), ``energy`` (lobe, channel, node;
    NaN where not simulated yet), ``stderr``, ``loss`` (channel, node), ``seconds`` (simulation time
    so far).
    """

    def __init__(self, fiber: Fiber, rays: int = RAYS_PER_NODE, seed: int = ENERGY_SEED, backend: str = "llvm",
                 shape_rays: int = SHAPE_RAYS):
        self.fiber = fiber
        self.rays = int(rays)
        self.shape_rays = int(shape_rays)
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
        #: the shape tally per lobe of FITTED_GEOMETRY, folded azimuth bin and node: the lobe's power
        #: fraction in the bin (summing to 1 over bins), and its power-weighted mean and std of theta_o
        #: (bins holding < SHAPE_MIN_POWER interpolated from their neighbours); NaN where the lobe
        #: holds < PROFILE_MIN_ENERGY
        n_fit = len(FITTED_GEOMETRY)
        self.shape_power = np.full((n_fit, SHAPE_BINS, nodes), np.nan)
        self.shape_mean = np.full_like(self.shape_power, np.nan)
        self.shape_std = np.full_like(self.shape_power, np.nan)
        self.shape_mu_a = shape_mu_a(fiber)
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
            ds = simulate_incidences(self.shape_fiber(), [float(self.theta[k]) for k in todo], rays=self.shape_rays,
                                     seeds=[self.shape_seed(k) for k in todo],
                                     resolution=(SHAPE_PHI, SHAPE_THETA), backend=self.backend)
            S = ds["S"].values[:, :, 0]                              # (node, lobe, theta, phi)
            for j, k in enumerate(todo):
                self._shape_moments(k, S[j])
            self.seconds += time.perf_counter() - t0

    def shape_fiber(self) -> Fiber:
        """The fiber of the shape tally: this one with the single channel :func:`shape_mu_a`."""
        return self.fiber.with_(mu_a=[self.shape_mu_a])

    def shape_seed(self, k: int) -> int:
        """The seed of node k's shape tally (SHAPE_SEED + k for the default energy seed)."""
        return SHAPE_SEED + self.seed - ENERGY_SEED + int(k)

    def _shape_moments(self, k: int, S: np.ndarray) -> None:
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
            self.shape_power[s, :, k] = pw / total
            self.shape_mean[s, :, k] = _fill_bins(m, ok)
            self.shape_std[s, :, k] = _fill_bins(sd, ok)

    def bracket(self, theta_i) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(theta_i, j, f): the incidences as a float64 array, the index j of the node after each
        (nodes j - 1 and j around it, simulated here if they are not yet) and the fraction f in
        [0, 1] of the way from node j - 1 to j (clamped beyond the end nodes)."""
        t = np.atleast_1d(np.asarray(theta_i, dtype=np.float64))
        j = np.clip(np.searchsorted(self.theta, t), 1, self.theta.size - 1)
        self.ensure(np.concatenate([j - 1, j]))
        f = np.clip((t - self.theta[j - 1]) / (self.theta[j] - self.theta[j - 1]), 0.0, 1.0)
        return t, j, f

    def shape_at(self, theta_i):
        """(power, mean, std), each (len(FITTED_GEOMETRY), SHAPE_BINS, len(theta_i)), of the shape
        tally at incidences theta_i (numpy, linear between nodes; a node without the lobe gives way
        to its neighbour; NaN where neither holds it)."""
        _, j, f = self.bracket(theta_i)
        return tuple(_lerp_nodes(a, j, f) for a in (self.shape_power, self.shape_mean, self.shape_std))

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
        _, j, f = self.bracket(theta_i)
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
        t, _, _ = self.bracket(theta_i)
        return np.stack([np.stack([np.interp(t, self.theta, e) for e in lobe]) for lobe in self.energy])


@functools.lru_cache(maxsize=32)
def _energies(eta: float, beta: float, alpha: float, microfacets: str, mu_a: tuple, backend: str):
    return SimulatedEnergies(Fiber(eta=eta, beta=beta, alpha=alpha, mu_a=list(mu_a), microfacets=microfacets),
                             backend=backend)


def simulated_energies(fiber: Fiber, backend: str = "llvm") -> SimulatedEnergies:
    """The energy table of ``fiber`` (built on first use, shared by the models of one material)."""
    return _energies(fiber.eta, fiber.beta, fiber.alpha, fiber.microfacets, tuple(fiber.mu_a),
                     _backend.plain(backend))


@dataclass(frozen=True)
class TalliedCone:
    """The longitudinal geometry of TT or TRT from the shape tally (a lobe part): (theta_cone, v) of
    the M whose mean and std of theta_o are the tallied ones in the folded azimuth bin of |phi|,
    read from the dense shape table at (theta_i, |phi|) (:meth:`FiberLab2026.shape_lookup`); outside
    Dr.Jit kernels, nonsep's geometry."""

    order: int
    lookup: object = field(compare=False)
    fallback: NusseltCone = field(compare=False)
    depends_on: frozenset = frozenset({"phi"})

    def cone_and_variance(self, theta_i, theta_o, phi):
        if dr.is_jit_v(theta_i):
            phi = phi + 0.0 * theta_i
            cone, sd = self.lookup(theta_i, phi, (f"cone{self.order}", f"sd{self.order}"))
            return cone, dr.maximum(sd * sd, V_MIN)
        return self.fallback.cone_and_variance(theta_i, theta_o, phi)

    def longitudinal(self, theta_i, theta_o, phi):
        cone, v = self.cone_and_variance(theta_i, theta_o, phi)
        return longitudinal_scattering(v, cone, theta_o)


class FiberLab2026(ComposedModel):
    """The rough cylinder's R, the simulator's lobe energies and the tallied shapes of TT and TRT
    (module docstring).

    ====== ============================================= =========================================
    order  longitudinal geometry (M_p; the sampler's)    S_p
    ====== ============================================= =========================================
    R      nonsep's cone (the sampler's proposal)        the rough reflection integral S_R
    TT     the shape tally's (:class:`TalliedCone`)      E_TT M_TT n_TT (tallied profile)
    TRT    the shape tally's (:class:`TalliedCone`)      E_TRT M_TRT N_TRT x tallied ratio
    TRRT   d'Eon's constant cone                         E_TRRT M_TRRT N_TRRT (normalised)
    rest   d'Eon's order-4 cone                          E_rest M_4 / (2 pi)
    ====== ============================================= =========================================

    Every azimuthal profile part is d'Eon's N_p (the sampler's proposal draws R .. order 4 and the
    closed-form tail from it).
    """

    name = "fiberlab2026"
    lobe_names = LOBES
    options = (N_NODES, DTYPE, BACKEND, ITERATIONS, MICROFACETS_OPTION)

    def __init__(self, fiber, *, n_nodes: int = 70, dtype: str = "float32", backend: str = "llvm"):
        # max_order = SAMPLED_ORDERS: the lobes use N_p for p <= 3 only (the rest lobe is uniform in
        # phi), so the azimuthal table holds orders 1..4 and the sampler's proposal draws R..TRRT,
        # order 4 and the closed-form tail above it
        super().__init__(fiber, n_nodes=n_nodes, max_order=SAMPLED_ORDERS, azimuthal="table", dtype=dtype,
                         backend=backend)
        self.energies_table = simulated_energies(self.fiber, backend)
        self._weights = None
        self._weight_arrays = {}
        self._shape_dense = None
        self._shape_arrays = {}
        self._node_geom = None
        self.r_nodes = R_NODES

    def compose(self) -> dict[int, Lobe]:
        f = self.fiber
        lobes = deon_lobes(f, self.max_order)
        nonsep_cone = {p: NusseltCone(p, f.eta, f.beta, f.alpha, tables=True, tt_inverse=TTInverse(f.eta, self.backend))
                       for p in (0, 1, 2)}
        lobes[0] = Lobe(0, nonsep_cone[0], lobes[0].azimuthal)
        for p in FITTED_GEOMETRY:
            lobes[p] = Lobe(p, TalliedCone(p, self.shape_lookup, nonsep_cone[p]), lobes[p].azimuthal)
        return lobes

    def prepare(self, call: str) -> None:
        super().prepare(call)
        self._weight_data(self.Float)
        self._shape_data(self.Float)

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
            if p != 1:
                out.update(self.table.orders_at([p], phi, dr.cos(td[p])))
        for p in quad:
            if p != 1:
                out[p] = azimuthal_scattering_sum([(p, self.azimuthal_variance(p), None)], phi, td[p], f.eta,
                                                  list(f.mu_a), self.n_nodes)
        n_tt, ratio = self.shape_lookup(theta_i, phi, ("n1", "ratio2"))
        out[1] = [n_tt] * n
        out[2] = [v * ratio for v in out[2]]
        out[0] = [smooth_reflection_azimuth(phi, td[0], f.eta)] * n
        return out

    def profiles_by_quadrature(self, theta_i: float, phi: np.ndarray):
        """({p: [N_p(phi, theta_d,p) per channel, numpy]} for p = 0..3, and int N_p dphi (4, channel))
        at one incidence by the n_nodes-point h-quadrature (R: the smooth azimuth), float64."""
        f = self.fiber
        F64 = self.mod.Float64
        n_mu = len(f.mu_a)
        tds = self.profile_theta_d(theta_i)[:, 0]
        ph = aligned(F64, np.asarray(phi, dtype=np.float64))
        full = lambda n, x: dr.opaque(F64, float(x), n)             # noqa: E731
        out = {0: [np.asarray(smooth_reflection_azimuth(ph, full(dr.width(ph), tds[0]), f.eta), dtype=np.float64)] * n_mu}
        for p in (1, 2, 3):
            vals = azimuthal_scattering_sum([(p, self.azimuthal_variance(p), None)], ph, full(dr.width(ph), tds[p]),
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
            vals = self.table.orders_at([p], aligned(Float, X.ravel()), dr.cos(aligned(Float, T.ravel())))[p]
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
        out[2] = shapes["Z2"]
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
        E = self.energies_table.at(t)
        A = self.profile_integrals(t, shapes)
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

    # -- the shape tally's geometry and azimuthal profiles (TT, TRT) -------------------------------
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
          columns, each N's exact column integral by the h-quadrature times the ratio at its centre).
        """
        f = self.fiber
        t = np.atleast_1d(np.asarray(theta_i, dtype=np.float64))
        power, _, _ = self.energies_table.shape_at(t)
        _, j, fr = self.energies_table.bracket(t)
        node_cone, node_sd = self.node_geometry(np.concatenate([j - 1, j]))
        out = {}
        for s_, p in enumerate(FITTED_GEOMETRY):
            cone, sd = (_lerp_nodes(a[s_], j, fr).T for a in (node_cone, node_sd))
            ok = np.isfinite(cone) & np.isfinite(sd)
            cone = np.where(ok, cone, -t[:, None])
            sd = np.where(ok, sd, max(2.0 * f.beta, 0.02))
            out[p] = (cone, np.maximum(sd * sd, V_MIN))
        width = math.pi / SHAPE_BINS
        pw = power[0].T
        out["n1"] = np.where(np.isfinite(pw), np.nan_to_num(pw) / (2.0 * width), 0.5 / math.pi)
        # TRT: d'Eon's N at theta_d,TRT on fine columns (exact column integrals), its bin powers
        n_cols = SHAPE_PHI * RATIO_SUB
        td = self.profile_theta_d(t)[2]
        cols = azimuthal_columns([(2, self.azimuthal_variance(2), None)], td, n_cols, f.eta, list(f.mu_a),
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
                ratio[row] = np.clip(_fill_bins(pw[row] / np.maximum(dEon[row], TINY_DENOMINATOR), ok), 0.0, RATIO_MAX)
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
        tab = self.energies_table
        n_fit = len(FITTED_GEOMETRY)
        if self._node_geom is None:
            self._node_geom = (np.full((n_fit, SHAPE_BINS, tab.theta.size), np.nan),
                               np.full((n_fit, SHAPE_BINS, tab.theta.size), np.nan),
                               np.zeros(tab.theta.size, dtype=bool))
        cone_all, sd_all, done = self._node_geom
        todo = np.array(sorted(set(int(k) for k in np.atleast_1d(nodes)) - set(np.flatnonzero(done).tolist())),
                        dtype=np.int64)
        if todo.size:
            tab.ensure(todo)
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
            self.energies_table.complete()
            self._shape_dense = self.shape_tables(np.linspace(-0.5 * math.pi, 0.5 * math.pi, DENSE_NODES))
        return self._shape_dense

    #: the rows of the kernels' shape table, in order
    SHAPE_ROWS = ("cone1", "sd1", "cone2", "sd2", "n1", "ratio2")

    def _shape_data(self, Float):
        data = self._shape_arrays.get(Float)
        if data is None:
            d = self.dense_shapes
            rows = {"cone1": d[1][0], "sd1": np.sqrt(d[1][1]), "cone2": d[2][0], "sd2": np.sqrt(d[2][1]),
                    "n1": d["n1"], "ratio2": d["ratio2"]}
            data = self._shape_arrays[Float] = Float(np.concatenate([rows[r].ravel() for r in self.SHAPE_ROWS]))
            dr.eval(data)
        return data

    def shape_lookup(self, theta_i, phi, rows) -> list:
        """The shape table's ``rows`` (names of SHAPE_ROWS) at (theta_i, |phi|): bilinear, linear in
        theta_i on the DENSE_NODES nodes and in |phi| between the bins' centres (constant beyond)."""
        Float = type(theta_i)
        UInt = dr.uint32_array_t(Float)
        data = self._shape_data(Float)
        n, nb = DENSE_NODES, SHAPE_BINS
        u = (dr.clip(theta_i, -0.5 * math.pi, 0.5 * math.pi) + 0.5 * math.pi) * ((n - 1) / math.pi)
        i = dr.clip(dr.floor(u), 0.0, n - 2.0)
        ft = u - i
        w = dr.clip(dr.abs(wrap_pi(phi)) * (nb / math.pi) - 0.5, 0.0, nb - 1.0)
        j = dr.clip(dr.floor(w), 0.0, nb - 2.0)
        fp = w - j
        base = UInt(i) * nb + UInt(j)
        out = []
        for r in rows:
            k = base + self.SHAPE_ROWS.index(r) * (n * nb)
            a0, a1 = dr.gather(Float, data, k), dr.gather(Float, data, k + 1)
            b0, b1 = dr.gather(Float, data, k + nb), dr.gather(Float, data, k + (nb + 1))
            out.append(dr.lerp(dr.lerp(a0, a1, fp), dr.lerp(b0, b1, fp), ft))
        return out

    # -- evaluation ------------------------------------------------------------------------------------
    def lobes_2026(self, theta_i, theta_o, phi, ms=None, weights=None, profiles=None, reflection=None,
                   names=("R", "TT", "TRT", "TRRT", "rest")) -> dict[str, list]:
        """{lobe: [S per channel]} for the lobes ``names`` (no dr.eval: one kernel); ``ms`` = [M_0 ..
        M_{P+1}] if known; ``weights``: (lobe, channel) numbers of :meth:`weights_for` and
        ``profiles``: {p: [n_p per channel]} where every lane has the same theta_i (an image); else
        both are read from the material's tables. ``reflection``: S_R if already computed."""
        Float = self.Float
        theta_i, theta_o, phi = Float(theta_i), Float(theta_o), Float(phi)

        def M(p):
            return ms[p] if ms is not None else self.longitudinal(p, theta_i, theta_o, phi)
        # the weights of one incidence as opaque values: as literals, every theta_i would compile new kernels
        W = (self.weights_at(theta_i) if weights is None else
             [[dr.opaque(type(phi), float(w)) for w in row] for row in weights])
        N = self.azimuthal_profiles(theta_i, phi) if profiles is None else profiles
        out = {}
        if "R" in names:
            r = self.reflection(theta_i, theta_o, phi) if reflection is None else reflection
            out["R"] = [r] * len(self.fiber.mu_a)
        for p, name in enumerate(("TT", "TRT", "TRRT"), start=1):
            if name in names:
                m = M(p)
                out[name] = [m * (n * w) for n, w in zip(N[p], W[p])]
        if "rest" in names:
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

    def lobes_with(self, theta_i, theta_o, phi, ms=None) -> dict[str, list]:
        return self.lobes_2026(theta_i, theta_o, phi, ms)

    def image(self, theta_i: float, resolution=(400, 100), supersample: int = 3):
        """:meth:`FiberModel.image` with the lobe weights and shapes of this one theta_i (two energy
        nodes simulated, not the whole table): TRRT and rest at k x k point samples per bin, R by
        :meth:`reflection_image`, TT and TRT by :meth:`shaped_image`."""
        theta_i, g, th, ph = self._image_grid(theta_i, resolution, supersample)
        k = th.shape[1]
        F = self.Float
        i_theta, i_phi = sub_sample_indices(dr.uint32_array_t(F), g.n_theta, k, g.n_phi, k)
        TH, PH = dr.gather(F, F(th.ravel()), i_theta), dr.gather(F, F(ph.ravel()), i_phi)
        # n_TRRT(phi) at this theta_i on the image's phi sub-samples only (the h-quadrature, no table),
        # normalised by its own integral; every lane reads its column's value
        E = self.energies_table.at(theta_i)[:, :, 0]
        prof, A = self.profiles_by_quadrature(theta_i, ph.ravel())
        W = np.zeros_like(E)
        W[3] = np.where(A[3] > TINY_DENOMINATOR, E[3] / np.maximum(A[3], TINY_DENOMINATOR), 0.0)
        W[4] = E[4] / (2.0 * math.pi)
        profiles = {3: [dr.gather(F, F(v), i_phi) for v in prof[3]]}
        vals = self.lobes_2026(dr.opaque(F, theta_i, dr.width(TH)), TH, PH, weights=W, profiles=profiles,
                               names=("TRRT", "rest"))
        S = self.image_from_values(vals, g, k, theta_i)["S"].values.copy()
        S[LOBES.index("R")] = self.reflection_image(theta_i, resolution, k)[None]
        shaped = self.shaped_image(theta_i, g, k, E)
        for p, name in ((1, "TT"), (2, "TRT")):
            S[LOBES.index(name)] = shaped[p]
        return self._image_dataset(S, g, theta_i)

    def shaped_image(self, theta_i: float, g: LatLong, k: int, E: np.ndarray) -> dict:
        """Bin averages {p: (channel, n_theta, n_phi)} of TT and TRT at one incidence: n_p on k
        sub-columns per bin (TRT: d'Eon's N_TRT averaged over each sub-column exactly, by the
        h-quadrature's normal CDFs, times the ratio at its centre: point samples alias on the
        narrow caustics of small beta), the geometry of :meth:`shape_tables` at theta_i per
        sub-column, and M averaged over each theta_o row: its integral over the row by the normal
        CDF where the lobe is narrower than the rows' k sub-samples are apart (and than NARROW_STD,
        below which M cos theta_o is that normal to < 1 %), k points uniform in sin theta_o
        otherwise; M and n_p renormalised on these points so that each lobe's image integrates to
        E_p exactly (the model's own integral). k = 1: the values at the bins' centres
        (:meth:`FiberModel.image`), nothing averaged or renormalised (n_TRT's integral: Z2)."""
        shapes = self.shape_tables([theta_i])
        _, _, th, ph = self._image_grid(theta_i, (g.n_phi, g.n_theta), k)
        cols = ph.ravel()                                             # (n_phi k,)
        a_phi = np.abs(np.where(cols >= math.pi, cols - 2.0 * math.pi, cols))
        edges = g.theta_edges
        d_sin = np.diff(np.sin(edges))                                # row solid angle per unit phi
        F64 = self.mod.Float64
        n_mu = len(self.fiber.mu_a)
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
                m = longitudinal_scattering(aligned(F64, np.tile(v, th.size)), aligned(F64, np.tile(c, th.size)),
                                           aligned(F64, T))
                Mbar[:, ~narrow] = np.asarray(m, dtype=np.float64).reshape(g.n_theta, k, c.size).mean(axis=1)
            if k > 1:
                norm = (Mbar * d_sin[:, None]).sum(axis=0)
                Mbar = np.where(norm > TINY_DENOMINATOR, Mbar / np.maximum(norm, TINY_DENOMINATOR), 0.0)
            if p == 1:
                n = [bin_profile(shapes["n1"][0], a_phi)] * n_mu
                Z = np.ones(n_mu)
            else:
                f = self.fiber
                td = self.profile_theta_d(theta_i)[2]
                if k > 1:
                    n_trt = azimuthal_columns([(2, self.azimuthal_variance(2), None)], td, cols.size, f.eta,
                                              list(f.mu_a), self.n_nodes)[0]
                    n_trt = [n_trt[:, c_] for c_ in range(n_mu)]
                else:
                    n_trt = self.profiles_by_quadrature(theta_i, cols)[0][2]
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
