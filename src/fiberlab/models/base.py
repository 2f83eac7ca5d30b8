"""The interface every analytic fiber model implements (docs/interface.md).

A model subclasses :class:`FiberModel` and implements :meth:`lobes` (and, to be sampled,
:meth:`sample` and :meth:`pdf`); ``eval``, ``eval_and_pdf``, ``image`` and ``energies`` are built on
them here once, and a model overrides them only to compute the same numbers faster.

Angles: theta_i, theta_o in [-pi/2, pi/2], phi = phi_o - phi_i, both directions pointing away from
the fiber (axis +x).
"""
from __future__ import annotations

from typing import Sequence

import drjit as dr
import numpy as np

from .. import backend as _backend
from ..errors import FiberlabError
from ..fiber import Fiber, check_phi_i, check_resolution, check_theta, distinct_mu_a
from ..frame import angles
from ..grid import LOBES, LatLong
from ..jit_inputs import public_call
from .options import Option


__all__ = ["FiberModel", "sum_lobes", "DTYPE", "BACKEND"]

DTYPE = Option("dtype", str, "float32", "precision of the model's arrays", choices=("float32", "float64"), plugin=False)
BACKEND = Option("backend", str, "llvm", "Dr.Jit backend (the plugins take Mitsuba's variant's)", plugin=False)


def sum_lobes(per_lobe: dict[str, list]) -> list:
    """The sum over lobes of {lobe: [Float per channel]}, per channel (in the dict's order)."""
    total = None
    for chans in per_lobe.values():
        total = list(chans) if total is None else [a + b for a, b in zip(total, chans)]
    return total


def sub_sample_indices(UInt, n_theta: int, k_theta: int, n_phi: int, k_phi: int):
    """For every sub-sample of a lat-long image, ordered (theta bin, phi bin, theta sub-sample, phi
    sub-sample) so that each bin's points are contiguous (one block sum per bin): its index into
    the theta sub-samples (n_theta x k_theta, row-major) and into the phi sub-samples
    (n_phi x k_phi). Dr.Jit arrays computed in the kernel: no host array of every point."""
    i = dr.arange(UInt, n_theta * n_phi * k_theta * k_phi)
    rest = i // k_phi
    j_phi = i - rest * k_phi
    row = rest // k_theta
    j_theta = rest - row * k_theta
    b_theta = row // n_phi
    b_phi = row - b_theta * n_phi
    return b_theta * k_theta + j_theta, b_phi * k_phi + j_phi


def sub_sample_points(Float, th: np.ndarray, ph: np.ndarray):
    """(theta_o, phi) Dr.Jit arrays of every sub-sample in :func:`sub_sample_indices`' order, from
    th (n_theta, k_theta) and ph (n_phi, k_phi), the sub-sample angles per bin."""
    it, ip = sub_sample_indices(dr.uint32_array_t(Float), *th.shape, *ph.shape)
    return (dr.gather(Float, Float(np.ascontiguousarray(th).ravel()), it),
            dr.gather(Float, Float(np.ascontiguousarray(ph).ravel()), ip))


class FiberModel:
    """Base class: a far-field BCSDF S(theta_i, theta_o, phi) summed over lobes.

    Subclasses set ``name`` and implement :meth:`lobes`. Channels are the entries of
    ``fiber.mu_a`` (one per absorption coefficient; an RGB triple gives 3).
    """

    #: the model's name (what images record and the registry knows it by); a concrete model sets it,
    #: the abstract bases (this class, :class:`~fiberlab.models.lobe_sum.ComposedModel`) do not
    name: str
    #: the options the constructor (and ``sample``) take, declared once (:mod:`fiberlab.models.options`)
    options: tuple[Option, ...] = (DTYPE, BACKEND)
    #: whether the Mitsuba plugin ``fiberlab_<name>`` is registered for it (``fiberlab.mitsuba.register``)
    plugin: bool = True
    #: lobes this model evaluates explicitly (subset of grid.LOBES, in that order)
    lobe_names: tuple[str, ...] = LOBES
    #: whether the model reads the fiber's cross-section (``Fiber.aspect``); a model that does not
    #: is a model of round fibers, and given an elliptical fiber computes the round one's S (the
    #: suite scores it so, as a circular approximation; a renderer's plugin refuses: docs/elliptical.md)
    elliptical_fibers: bool = False
    #: whether S depends on an elliptical fiber's orientation phi_i, the azimuth of w_i from the
    #: fiber frame's y axis, which is the major axis (docs/elliptical.md): such a model reads it
    #: from w_i in eval/pdf/sample, and its lobes and images take ``phi_i`` (a number, or "uniform"
    #: for the twisting fiber). Every other model sees phi_o - phi_i alone: its images accept
    #: ``phi_i`` and do not depend on it
    oriented: bool = False

    def __init__(self, fiber: Fiber, *, dtype: str = "float32", backend: str = "llvm"):
        if not isinstance(fiber, Fiber):
            raise FiberlabError(f"expected a fiberlab.Fiber, got {type(fiber).__name__}")
        self.fiber = fiber
        self.dtype = DTYPE.check(dtype)
        self.mod = _backend.arrays(backend)
        self.Float = self.mod.Float if dtype == "float32" else self.mod.Float64

    def prepare(self, call: str) -> None:
        """Build what the public method ``call`` ('eval', 'pdf', 'eval_and_pdf', 'sample') reads
        (its tables) before it traces anything from its inputs. :func:`~fiberlab.jit_inputs.
        public_call` calls it first: a table built, and so evaluated, in the middle of a call's trace
        splits Dr.Jit's common-subexpression scope, and that first call's kernel would differ from
        every later call's. Models with tables built on first use override it."""

    # -- to implement ---------------------------------------------------------------------------
    def lobes(self, theta_i, theta_o, phi) -> dict[str, list]:
        """Per-lobe S per steradian: {lobe: [Float per channel]} at arrays of equal width."""
        raise NotImplementedError

    # -- importance sampling (each model implements it beside its eval) --------------------------
    #: number of uniform random numbers sample() consumes per direction
    sample_dimensions: int = 0
    #: orders whose longitudinal geometry (theta_cone, v) depends on the exit direction, so that a
    #: sampler drawing theta_o from it must iterate (the fixed-point sampler of
    #: :mod:`fiberlab.sampling.fixed_point` recomputes them at every update; separable lobes: none)
    iterated_orders: tuple[int, ...] = ()
    #: of those, the orders whose geometry depends on the azimuth alone, which a sampler can draw
    #: exactly without iterating (azimuth first, then theta_o; see fiberlab.sampling.fixed_point)
    azimuth_first_orders: tuple[int, ...] = ()

    @public_call
    def sample(self, wi, u):
        """Draw an exit direction for the incident direction ``wi``.

        ``u``: a list of ``sample_dimensions`` Floats in [0, 1). Returns ``(wo, weight, pdf)``:
        wo a tuple (x, y, z) of Floats (unit vector, fiber frame), weight a list (one Float per
        channel) = S(wi, wo) / pdf, pdf the solid-angle density of wo (what :meth:`pdf` returns).
        """
        raise NotImplementedError(f"{self.name} has no sampler")

    @public_call
    def pdf(self, wi, wo):
        """Solid-angle density with which :meth:`sample` draws ``wo`` given ``wi``."""
        raise NotImplementedError(f"{self.name} has no sampler")

    # -- built on lobes(), sample() and pdf() -------------------------------------------------------
    @public_call
    def eval(self, wi, wo) -> list:
        """S(wi, wo) per steradian, one Float per channel; wi, wo unit Array3f in the fiber frame."""
        ti, pi_ = angles(wi[0], wi[1], wi[2])
        to, po = angles(wo[0], wo[1], wo[2])
        return sum_lobes(self.lobes(ti, to, po - pi_))

    @public_call
    def eval_and_pdf(self, wi, wo) -> tuple[list, object]:
        """(:meth:`eval`, :meth:`pdf`) at the same directions; a model overrides it where the two
        share work (deon2011 and nonsep: the longitudinal functions)."""
        return self.eval(wi, wo), self.pdf(wi, wo)

    def image(self, theta_i: float, resolution: Sequence[int] = (400, 100), supersample: int = 3,
              phi_i=0.0) -> "xr.Dataset":
        """The model on the simulator's lat-long grid: a Dataset with S (lobe, mu_a, theta_o, phi).

        Each bin holds the bin-average of S (``supersample``^2 points per bin, uniform in phi and
        in sin theta), which is what the simulator's histogram estimates; set supersample=1 for
        the value at the bin centre. ``phi_i``: the orientation of an elliptical fiber, as the
        simulator's (read by :attr:`oriented` models only).
        """
        theta_i, g, th, ph = self.image_grid(theta_i, resolution, supersample, phi_i)
        TH, PH = sub_sample_points(self.Float, th, ph)
        vals = self.lobes(dr.opaque(self.Float, theta_i, dr.width(TH)), TH, PH)
        return self.image_from_values(vals, g, th.shape[1], theta_i)

    def image_from_values(self, vals: dict[str, list], g: LatLong, k: int, theta_i: float) -> "xr.Dataset":
        """The :meth:`image` Dataset from per-lobe values at :func:`sub_sample_points` (bin averages)."""
        n_mu = len(self.fiber.mu_a)
        S = np.zeros((len(LOBES), n_mu, g.n_theta, g.n_phi))
        for li, name in enumerate(LOBES):
            if name not in vals:
                continue
            means = [dr.block_sum(vals[name][c], k * k) * (1.0 / (k * k)) if k > 1 else vals[name][c]
                     for c in range(n_mu)]
            dr.eval(means)
            for c in range(n_mu):
                S[li, c] = np.asarray(means[c], dtype=np.float64).reshape(g.n_theta, g.n_phi)
        return self.image_dataset(S, g, theta_i)

    def image_bins(self, theta_i: float, resolution: Sequence[int] = (400, 100), supersample: int = 3,
                   phi_i=0.0) -> "xr.Dataset":
        """The bin averages of S on the simulator's grid, as :meth:`image` returns them (same
        Dataset), computed by whatever is the model's most accurate affordable way: this default is
        :meth:`image` itself (``supersample``^2 points per bin); the d'Eon family integrates N_p over
        each phi bin exactly and M_p over finer theta rows (:mod:`fiberlab.models.binned`). The
        suite's metrics call this."""
        return self.image(theta_i, resolution=resolution, supersample=supersample, phi_i=phi_i)

    def image_grid(self, theta_i, resolution, supersample, phi_i=0.0):
        """(theta_i, grid, theta sub-samples (n_theta, k), phi sub-samples (n_phi, k)) of :meth:`image`:
        k points per bin and axis, uniform in phi and in sin theta (equal solid angle); ``phi_i``
        is checked (a number or "uniform")."""
        theta_i = check_theta("theta_i", theta_i)
        check_phi_i(phi_i)
        n_phi, n_theta = check_resolution(resolution)
        distinct_mu_a(self.fiber.mu_a)
        self.prepare("eval")            # the tables first: none is built in the middle of the image's trace
        g = LatLong(n_phi, n_theta)
        k = max(1, int(supersample))
        sub = (np.arange(k) + 0.5) / k
        pe, te = g.phi_edges, np.sin(g.theta_edges)
        ph = pe[:-1, None] + np.diff(pe)[:, None] * sub[None, :]
        st = te[:-1, None] + np.diff(te)[:, None] * sub[None, :]
        return theta_i, g, np.arcsin(np.clip(st, -1, 1)), ph

    def image_dataset(self, S: np.ndarray, g: LatLong, theta_i: float) -> "xr.Dataset":
        """The Dataset of :meth:`image` from bin averages S (lobe, mu_a, theta_o, phi)."""
        import xarray as xr     # on first use: building or checking a model needs none of it

        ds = xr.Dataset(
            {"S": (("lobe", "mu_a", "theta_o", "phi"), S)},
            coords={"lobe": list(LOBES), "mu_a": list(self.fiber.mu_a), **g.coords()},
        )
        ds["energy"] = (("lobe", "mu_a"), np.einsum("lmtp,t->lm", S, g.solid_angle))
        ds.attrs.update(model=self.name, eta=self.fiber.eta, beta=self.fiber.beta, alpha=self.fiber.alpha,
                        aspect=self.fiber.aspect, theta_i=float(theta_i), **self.describe())
        return ds

    def energies(self, theta_i: float, resolution: Sequence[int] = (800, 400), phi_i=0.0) -> dict[str, list[float]]:
        """Fraction of incident power in each lobe, {lobe: [per channel]}, by quadrature of S."""
        ds = self.image(theta_i, resolution=resolution, supersample=2, phi_i=phi_i)
        return {l: [float(x) for x in ds["energy"].sel(lobe=l).values] for l in ds.lobe.values}

    def describe(self) -> dict:
        """Model options recorded in image attrs (strings/numbers only)."""
        return {}

    def __repr__(self) -> str:
        f = self.fiber
        return f"{type(self).__name__}(eta={f.eta}, beta={f.beta}, alpha={f.alpha:.4g}, mu_a={f.mu_a})"
