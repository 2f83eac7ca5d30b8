"""fiberlab2026's table: what the simulator measured of one material, as a data object with a file.

A :class:`FiberLab2026Table` holds, at the incidences of :func:`energy_nodes`, the lobe energies E_p
per absorption channel (with their standard errors and the lost power), each lobe's mean and std
of theta_o, and the shape tally of TT and TRT (power, mean and std of theta_o per folded azimuth
bin). Nothing here simulates: :mod:`fiberlab.tables.fiberlab2026` builds a table (a layer above the
models, which may use the simulator); the model reads one (:mod:`.model`), and
:meth:`FiberLab2026Table.to_dataset` / :meth:`FiberLab2026Table.from_dataset` are its file format
through ``fl.save`` / ``fl.load`` (docs/fiberlab2026.md "The table file").
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ...errors import FiberlabError
from ...fiber import Fiber
from ...grid import LOBES

__all__ = ["FiberLab2026Table", "TABLE_KIND", "TABLE_VERSION", "energy_nodes", "shape_mu_a", "fill_bins",
           "bin_profile", "lerp_nodes", "CORE_STEP", "CORE_EDGE", "GRAZING_STEPS", "CUTOFF_NODES", "THETA_MAX",
           "RAYS_PER_NODE", "ENERGY_SEED", "PROFILE_BINS", "PROFILE_MIN_ENERGY", "FITTED_GEOMETRY", "SHAPE_PHI",
           "SHAPE_THETA", "SHAPE_BINS", "SHAPE_RAYS", "SHAPE_SEED", "NARROW_BINS", "SHAPE_MIN_POWER", "RATIO_MAX",
           "RATIO_SUB", "RATIO_SUPPORT", "R_NODES", "R_IMAGE_PER_BETA", "R_IMAGE_MAX_SUB", "SAMPLED_ORDERS",
           "DENSE_NODES"]

#: what a table file says it is (its ``kind`` attribute) and the layout version it was written with
TABLE_KIND = "fiberlab2026 table"
TABLE_VERSION = 1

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
#: lobes whose shape is the shape tally's (:class:`FiberLab2026Table`): the longitudinal geometry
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


def fill_bins(values: np.ndarray, ok: np.ndarray) -> np.ndarray:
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


def lerp_nodes(a: np.ndarray, j: np.ndarray, f: np.ndarray) -> np.ndarray:
    """a (..., node) read at fractional positions between nodes j - 1 and j: linear where both are
    finite, the finite one where only one is, NaN where neither."""
    lo, hi = a[..., j - 1], a[..., j]
    both = (1.0 - f) * lo + f * hi
    return np.where(np.isfinite(lo) & np.isfinite(hi), both, np.where(np.isfinite(lo), lo, hi))


#: the arrays of a table: name -> dims (node: the incidences of energy_nodes; fit: FITTED_GEOMETRY)
_ARRAYS = {
    "energy": ("lobe", "mu_a", "node"), "stderr": ("lobe", "mu_a", "node"), "loss": ("mu_a", "node"),
    "profile_mean": ("lobe", "node"), "profile_std": ("lobe", "node"),
    "shape_power": ("fit", "bin", "node"), "shape_mean": ("fit", "bin", "node"), "shape_std": ("fit", "bin", "node"),
}


@dataclass(eq=False)
class FiberLab2026Table:
    """One material's measured lobes (module docstring). Arrays (NaN where a node was not built):

    * ``theta`` (node,): the incidences, :func:`energy_nodes` of the fiber's tilt;
    * ``energy``, ``stderr`` (lobe, channel, node): E_p and its standard error; ``loss`` (channel, node);
    * ``profile_mean``, ``profile_std`` (lobe, node): each lobe's power-weighted mean and std of
      theta_o (channels averaged, each normalised; NaN where it holds < PROFILE_MIN_ENERGY);
    * ``shape_power``, ``shape_mean``, ``shape_std`` (lobe of FITTED_GEOMETRY, folded azimuth bin,
      node): the shape tally: the lobe's power fraction per bin (summing to 1 over bins) and its
      mean and std of theta_o there (bins under SHAPE_MIN_POWER filled from their neighbours).

    ``rays``, ``shape_rays``, ``seed``: how it was measured (node k: seed + k, its shape tally
    SHAPE_SEED + seed - ENERGY_SEED + k, channel :func:`shape_mu_a`); ``seconds``: the simulation time.
    """

    fiber: Fiber
    theta: np.ndarray
    energy: np.ndarray
    stderr: np.ndarray
    loss: np.ndarray
    profile_mean: np.ndarray
    profile_std: np.ndarray
    shape_power: np.ndarray
    shape_mean: np.ndarray
    shape_std: np.ndarray
    rays: int = RAYS_PER_NODE
    shape_rays: int = SHAPE_RAYS
    seed: int = ENERGY_SEED
    seconds: float = 0.0

    @classmethod
    def empty(cls, fiber: Fiber, rays: int = RAYS_PER_NODE, shape_rays: int = SHAPE_RAYS,
              seed: int = ENERGY_SEED) -> "FiberLab2026Table":
        """A table of ``fiber`` with no node built yet (every array NaN)."""
        theta = energy_nodes(fiber.alpha)
        n, n_mu, n_fit = theta.size, len(fiber.mu_a), len(FITTED_GEOMETRY)
        nan = lambda *shape: np.full(shape, np.nan)  # noqa: E731
        return cls(fiber, theta, nan(len(LOBES), n_mu, n), nan(len(LOBES), n_mu, n), nan(n_mu, n),
                   nan(len(LOBES), n), nan(len(LOBES), n), nan(n_fit, SHAPE_BINS, n), nan(n_fit, SHAPE_BINS, n),
                   nan(n_fit, SHAPE_BINS, n), int(rays), int(shape_rays), int(seed))

    @property
    def shape_mu_a(self) -> float:
        return shape_mu_a(self.fiber)

    def built(self) -> np.ndarray:
        """Which nodes hold their simulation (bool per node)."""
        return ~np.isnan(self.loss[0])

    def is_complete(self) -> bool:
        return bool(self.built().all())

    def shape_seed(self, k: int) -> int:
        """The seed of node k's shape tally (SHAPE_SEED + k for the default energy seed)."""
        return SHAPE_SEED + self.seed - ENERGY_SEED + int(k)

    # -- readers (numpy, linear in theta_i between nodes) --------------------------------------------
    def bracket(self, theta_i) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(theta_i, j, f): the incidences as a float64 array, the index j of the node after each
        (nodes j - 1 and j around it) and the fraction f in [0, 1] of the way from node j - 1 to j
        (clamped beyond the end nodes). Those nodes must be built."""
        t = np.atleast_1d(np.asarray(theta_i, dtype=np.float64))
        j = np.clip(np.searchsorted(self.theta, t), 1, self.theta.size - 1)
        if not self.built()[np.concatenate([j - 1, j])].all():
            raise FiberlabError("this fiberlab2026 table lacks the nodes around the incidence asked for "
                                "(build the complete table: fiberlab.tables.fiberlab2026.build_table)")
        f = np.clip((t - self.theta[j - 1]) / (self.theta[j] - self.theta[j - 1]), 0.0, 1.0)
        return t, j, f

    def shape_at(self, theta_i):
        """(power, mean, std), each (len(FITTED_GEOMETRY), SHAPE_BINS, len(theta_i)), of the shape
        tally at incidences theta_i (a node without the lobe gives way to its neighbour; NaN where
        neither holds it)."""
        _, j, f = self.bracket(theta_i)
        return tuple(lerp_nodes(a, j, f) for a in (self.shape_power, self.shape_mean, self.shape_std))

    def profile_at(self, theta_i, lobe: int):
        """(mean, std) of theta_o of ``lobe`` at incidences theta_i (NaN where a neighbouring node
        has no profile)."""
        _, j, f = self.bracket(theta_i)
        out = []
        for a in (self.profile_mean[lobe], self.profile_std[lobe]):
            out.append((1.0 - f) * a[j - 1] + f * a[j])
        return out[0], out[1]

    def at(self, theta_i) -> np.ndarray:
        """(lobe, channel, len(theta_i)) energies at incidences theta_i (the end nodes' values beyond them)."""
        t, _, _ = self.bracket(theta_i)
        return np.stack([np.stack([np.interp(t, self.theta, e) for e in lobe]) for lobe in self.energy])

    # -- the file format ------------------------------------------------------------------------------
    def to_dataset(self):
        """The table as an xarray Dataset (``fl.save`` writes it; :meth:`from_dataset` reads it back)."""
        import xarray as xr

        from ...version import __version__

        f = self.fiber
        data = {name: (dims, np.asarray(getattr(self, name), dtype=np.float64)) for name, dims in _ARRAYS.items()}
        ds = xr.Dataset(data, coords={"theta_i": ("node", np.asarray(self.theta, dtype=np.float64)),
                                      "lobe": list(LOBES), "mu_a": ("mu_a", list(f.mu_a)),
                                      "fit": [LOBES[p] for p in FITTED_GEOMETRY]})
        ds.attrs.update(kind=TABLE_KIND, table_version=TABLE_VERSION, version=__version__, eta=f.eta, beta=f.beta,
                        alpha=f.alpha, microfacets=f.microfacets, aspect=f.aspect, rays=int(self.rays), shape_rays=int(self.shape_rays),
                        seed=int(self.seed), seconds=float(self.seconds), shape_bins=SHAPE_BINS)
        return ds

    @classmethod
    def from_dataset(cls, ds, where: str = "the table") -> "FiberLab2026Table":
        """A table from :meth:`to_dataset`'s Dataset (FiberlabError if it is not one of this version)."""
        a = ds.attrs
        if a.get("kind") != TABLE_KIND:
            raise FiberlabError(f"{where}: not a fiberlab2026 table (kind {a.get('kind')!r})")
        if a.get("table_version") != TABLE_VERSION:
            raise FiberlabError(f"{where}: a fiberlab2026 table of layout {a.get('table_version')}, this fiberlab "
                                f"reads layout {TABLE_VERSION}: build it again")
        try:
            fiber = Fiber(eta=float(a["eta"]), beta=float(a["beta"]), alpha=float(a["alpha"]),
                          mu_a=[float(m) for m in ds["mu_a"].values], microfacets=str(a["microfacets"]),
                          aspect=float(a.get("aspect", 1.0)))          # tables of before ellipses: round
            arrays = {name: np.asarray(ds[name].transpose(*dims).values, dtype=np.float64)
                      for name, dims in _ARRAYS.items()}
            theta = np.asarray(ds["theta_i"].values, dtype=np.float64)
        except (KeyError, ValueError) as e:
            raise FiberlabError(f"{where}: an incomplete fiberlab2026 table ({e})") from None
        if not np.array_equal(theta, energy_nodes(fiber.alpha)):
            raise FiberlabError(f"{where}: its incidences are not this fiberlab's nodes for alpha = {fiber.alpha}")
        return cls(fiber, theta, rays=int(a["rays"]), shape_rays=int(a["shape_rays"]), seed=int(a["seed"]),
                   seconds=float(a.get("seconds", 0.0)), **arrays)

    def check_fiber(self, fiber: Fiber, where: str = "the table") -> None:
        """FiberlabError unless this table was measured for ``fiber``."""
        if self.fiber != fiber:
            f, g = self.fiber, fiber
            raise FiberlabError(f"{where} is for the fiber eta {f.eta:g}, beta {f.beta:g}, alpha {f.alpha:.6g}, "
                                f"mu_a {list(f.mu_a)}, {f.microfacets}, aspect {f.aspect:g}; the model's is eta "
                                f"{g.eta:g}, beta {g.beta:g}, alpha {g.alpha:.6g}, mu_a {list(g.mu_a)}, {g.microfacets}, "
                                f"aspect {g.aspect:g}")
