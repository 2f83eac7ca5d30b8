"""The evaluator, image path and sampler hookup of models composed of lobe parts
(:mod:`fiberlab.models.lobe_parts`): every order p = 0 .. P + 1 of such a model is a
:class:`~fiberlab.models.lobe_parts.Lobe` (its longitudinal geometry and azimuthal profile), order
P + 1 standing for the closed-form tail of the orders above P = ``max_order``.

* :class:`ComposedModel` holds the parts and everything that talks to them whatever the lobes'
  formula: the longitudinal functions M_p, the azimuthal table of N_p (p = 1 .. P, built once per
  material), and the fixed-point sampler (:mod:`fiberlab.sampling.fixed_point`) with its exact pdf.
  Which orders the sampler draws azimuth first or iterates follows from each geometry's declared
  ``depends_on``. A model states its lobes in :meth:`ComposedModel.compose` and its formula for S
  in :meth:`ComposedModel.lobes_with`.
* :class:`ProductModel` is the formula S_p = M_p N_p of d'Eon 2011 and nonsep (N_p from the table
  or by the h-quadrature at every call), with the exact-in-phi image path of
  :mod:`fiberlab.models.binned`.

Neither is a model by itself; deon2011, nonsep and fiberlab2026 are (each a short table of parts).
"""
from __future__ import annotations


import drjit as dr
import numpy as np

from ..cache import cached
from ..errors import FiberlabError
from ..frame import angles
from ..grid import LOBES
from ..jit_inputs import aligned, public_call
from ..lobes.azimuthal import (attenuation_residual, azimuthal_scattering_sum, residual_energy,
                               smooth_reflection_azimuth)
from ..lobes.azimuthal_table import get_table
from ..sampling import fixed_point
from ..special import gauss_legendre
from .base import BACKEND, DTYPE, FiberModel, sum_lobes
from .lobe_parts import AzimuthalProfile, Lobe, LongitudinalGeometry
from .options import Option

__all__ = ["ComposedModel", "ProductModel", "auto_max_order", "AZIMUTHAL", "RESIDUAL_TOLERANCE",
           "RESIDUAL_THETA_D_MAX", "AUTO_ORDER_RANGE", "N_NODES", "MAX_ORDER", "AZIMUTHAL_OPTION", "ITERATIONS"]

#: ways of evaluating N_p: tabulated once per material (default) or by quadrature at every call
AZIMUTHAL = ("table", "quadrature")

#: bound on the residual (orders > max_order) used by the automatic choice of max_order
RESIDUAL_TOLERANCE = 1e-4
#: the automatic choice of max_order enforces the bound for |theta_d| up to this angle (radians)
RESIDUAL_THETA_D_MAX = 1.4
#: range of the automatic max_order
AUTO_ORDER_RANGE = (4, 64)


N_NODES = Option("n_nodes", int, 70, "Gauss-Legendre nodes of the azimuthal integrals in h (the paper's 70)",
                 low=2, high=2000)
MAX_ORDER = Option("max_order", int, None, "last explicit order of the rest lobe; none: the smallest that leaves "
                   "<= 1e-4 of the power to the closed-form remainder", low=3, high=500, optional=True)
AZIMUTHAL_OPTION = Option("azimuthal", str, "table", "N_p from a table built once per material, or by the "
                          "h-quadrature at every call (the reference)", choices=AZIMUTHAL, plugin=False)
ITERATIONS = Option("iterations", int, fixed_point.DEFAULT_ITERATIONS, "cap of the fixed-point sampler's updates "
                    "(the paper's Fig. 7; the default explicit scheme does not iterate)",
                    low=1, high=fixed_point.MAX_ITERATIONS, applies="sample")


@cached("automatic max_order", 64)
def auto_max_order(Float64, eta: float, mu_a: tuple, n_nodes: int) -> int:
    """Smallest P in AUTO_ORDER_RANGE whose remainder sum_{p>P} is <= RESIDUAL_TOLERANCE of the
    scattered power for |theta_d| <= RESIDUAL_THETA_D_MAX (all channels; bisection, the
    remainder decreases with P). A function of the material's eta and mu_a only: cached, because
    every model of the d'Eon family at every theta_i of a material asks for the same P."""
    x, w = gauss_legendre(n_nodes)
    td = np.linspace(0.0, RESIDUAL_THETA_D_MAX, 36)
    H, TD = np.meshgrid(x, td)                               # (n_theta_d, n_nodes)
    h_arr, td_arr = aligned(Float64, H.ravel()), aligned(Float64, TD.ravel())
    mus = list(mu_a)

    def energy(p_min):   # 1/2 sum_k w_k sum_{p >= p_min} A(p, h_k), per channel and theta_d
        res = attenuation_residual(p_min, h_arr, td_arr, eta, mus)
        return [0.5 * (np.asarray(r, dtype=np.float64).reshape(H.shape) * w).sum(axis=1) for r in res]

    # R energy 1/2 sum w F = 1 - 1/2 sum w (1 - F), since sum w = 2 and (1 - F) = sum_{p>=1} A at mu_a = 0
    one_minus_f = np.asarray(attenuation_residual(1, h_arr, td_arr, eta, 0.0), dtype=np.float64)
    r_energy = 1.0 - 0.5 * (one_minus_f.reshape(H.shape) * w).sum(axis=1)
    total = [r_energy + e for e in energy(1)]

    def ok(P):
        return all(np.all(e <= RESIDUAL_TOLERANCE * t) for e, t in zip(energy(P + 1), total))

    lo, hi = AUTO_ORDER_RANGE
    if ok(lo):
        return lo
    if not ok(hi):
        return hi
    while hi - lo > 1:          # invariant: ok(hi), not ok(lo)
        mid = (lo + hi) // 2
        if ok(mid):
            hi = mid
        else:
            lo = mid
    return hi


class ComposedModel(FiberModel):
    """A model whose orders are lobe parts, sampled by the fixed-point sampler (module docstring).

    Subclasses set ``name`` and implement :meth:`compose` (the table of parts) and
    :meth:`lobes_with` (the formula of S from the parts). Options shared by every such model:
    ``n_nodes`` (Gauss-Legendre nodes in h, paper: 70), ``max_order`` (last explicit order P >= 3;
    None = automatic, :func:`auto_max_order`), ``azimuthal`` ("table" or "quadrature"), ``dtype``,
    ``backend``.
    """

    lobe_names = LOBES
    options = (N_NODES, MAX_ORDER, AZIMUTHAL_OPTION, DTYPE, BACKEND, ITERATIONS)

    def __init__(self, fiber, *, n_nodes: int = 70, max_order: int | None = None, azimuthal: str = "table",
                 dtype: str = "float32", backend: str = "llvm"):
        azimuthal = AZIMUTHAL_OPTION.check(azimuthal)
        super().__init__(fiber, dtype=dtype, backend=backend)
        self.azimuthal = azimuthal
        self.backend = backend
        self._table = None
        self._pdf_tables = None
        f = self.fiber
        if f.eta <= 1.0:
            raise FiberlabError(
                f"{self.name} needs eta > 1 (the analytic lobes assume a denser fiber; got eta = {f.eta}); "
                "use the simulator for eta <= 1")
        if f.beta <= 0.0:
            raise FiberlabError(
                f"{self.name} needs beta > 0 (its lobe widths are proportional to beta; got beta = {f.beta}); "
                "use a small positive roughness such as 1e-3")
        self.n_nodes = N_NODES.check(n_nodes)
        max_order = MAX_ORDER.check(max_order)
        self.max_order = (auto_max_order(self.mod.Float64, f.eta, tuple(float(m) for m in f.mu_a), self.n_nodes)
                          if max_order is None else max_order)
        self.lobe_table = self._checked(self.compose())

    # -- the parts ----------------------------------------------------------------------------------
    def compose(self) -> dict[int, Lobe]:
        """{p: Lobe} for p = 0 .. max_order + 1: the model's lobes as parts."""
        raise NotImplementedError(f"{type(self).__name__} states no lobes (compose)")

    def _checked(self, lobes) -> dict[int, Lobe]:
        want = list(range(self.max_order + 2))
        if not isinstance(lobes, dict) or sorted(lobes) != want:
            raise FiberlabError(f"{self.name}: compose() must give a Lobe for each order 0 .. {want[-1]}")
        for p, lobe in lobes.items():
            if not isinstance(lobe.geometry, LongitudinalGeometry) or not isinstance(lobe.azimuthal, AzimuthalProfile):
                raise FiberlabError(f"{self.name}: order {p}'s parts lack the LongitudinalGeometry or "
                                    "AzimuthalProfile interface (fiberlab.models.lobe_parts)")
            if not set(lobe.geometry.depends_on) <= {"phi", "theta_o"}:
                raise FiberlabError(f"{self.name}: order {p}'s geometry depends_on must be a subset of "
                                    "{'phi', 'theta_o'}")
        return dict(lobes)

    def geometry(self, p: int, theta_i, theta_o, phi):
        """(theta_cone, v) of order p, from its part."""
        return self.lobe_table[p].geometry.cone_and_variance(theta_i, theta_o, phi)

    def longitudinal(self, p: int, theta_i, theta_o, phi):
        """M_p of order p, from its part."""
        return self.lobe_table[p].geometry.longitudinal(theta_i, theta_o, phi)

    def azimuthal_variance(self, p: int) -> float:
        """v_N of order p's azimuthal profile (what the sampler draws the azimuthal offset with)."""
        return self.lobe_table[p].azimuthal.variance

    @property
    def iterated_orders(self) -> tuple:
        """Orders whose (theta_cone, v) change while the fixed-point sampler iterates: a geometry
        that depends on theta_o, or on phi for an order whose azimuth moves with theta_d (p >= 1;
        R's azimuth -2 asin h is fixed by the offset)."""
        return tuple(p for p, lobe in self.lobe_table.items()
                     if "theta_o" in lobe.geometry.depends_on or (p >= 1 and "phi" in lobe.geometry.depends_on))

    @property
    def azimuth_first_orders(self) -> tuple:
        """Orders p >= 1 whose geometry depends on phi alone: the explicit sampler draws their azimuth
        first (at theta_d = -theta_i) and theta_o from M_p(phi, .)."""
        return tuple(p for p, lobe in self.lobe_table.items() if p >= 1 and set(lobe.geometry.depends_on) == {"phi"})

    def describe(self) -> dict:
        return {"n_nodes": self.n_nodes, "max_order": self.max_order, "azimuthal": self.azimuthal}

    @property
    def table(self):
        """The :class:`~fiberlab.lobes.azimuthal_table.AzimuthalTable` of this material: N_p for
        p = 1..max_order and the remainder energy of the orders > max_order (built on first use,
        shared between models of the same material)."""
        if self._table is None:
            f = self.fiber
            terms = [(p, self.azimuthal_variance(p)) for p in range(1, self.max_order + 1)]
            self._table = get_table(f.eta, terms, tuple(f.mu_a), n_nodes=self.n_nodes,
                                    tail_order=self.max_order + 1, backend=self.backend)
        return self._table

    def prepare(self, call: str) -> None:
        if self.azimuthal == "table":
            self.table.device_arrays(self.Float)
        if call != "eval":
            fixed_point.prepare(self)

    # -- evaluation -----------------------------------------------------------------------------------
    def lobes_with(self, theta_i, theta_o, phi, ms=None) -> dict[str, list]:
        """{lobe: [S per channel]} at these angles, not evaluated (one kernel where the formula
        allows); ``ms``: [M_0 .. M_{P+1}] at these angles where already computed (the sampler)."""
        raise NotImplementedError(f"{type(self).__name__} has no formula for its lobes (lobes_with)")

    def lobes(self, theta_i, theta_o, phi) -> dict[str, list]:
        out = self.lobes_with(theta_i, theta_o, phi)
        dr.eval(out)
        return out

    @public_call
    def eval(self, wi, wo) -> list:
        """S(wi, wo) (as :meth:`FiberModel.eval`), with the lobes left unevaluated so that the
        table path is a single kernel from the directions to the sum."""
        ti, pi_ = angles(wi[0], wi[1], wi[2])
        to, po = angles(wo[0], wo[1], wo[2])
        return sum_lobes(self.lobes_with(ti, to, po - pi_))

    def eval_with_longitudinals(self, theta_i, theta_o, phi, ms) -> list:
        """S per channel from given longitudinal functions ``ms`` = [M_0 .. M_{P+1}] at these
        angles (the sampler computes them once for the pdf and the weight)."""
        return sum_lobes(self.lobes_with(theta_i, theta_o, phi, ms))

    # -- sampling (the fixed-point sampler, fiberlab.sampling.fixed_point) ---------------------------
    sample_dimensions = fixed_point.SAMPLE_DIMENSIONS

    @public_call
    def sample(self, wi, u, iterations: int | None = None, weights: str = "eval", stop: bool = True,
               scheme: str | None = None):
        """The sampler of :mod:`fiberlab.sampling.fixed_point`: by default its explicit scheme, whose
        pdf is the density drawn (d'Eon et al. 2013 for separable lobes); ``scheme="fixed_point"``
        is the paper's iteration, ``iterations`` capping its updates (default 6, paper Fig. 7).
        Returns (wo, weight, pdf)."""
        return fixed_point.sample(self, wi, u,
                                  iterations=fixed_point.DEFAULT_ITERATIONS if iterations is None else iterations,
                                  weights=weights, stop=stop, scheme=scheme)

    @public_call
    def pdf(self, wi, wo):
        return fixed_point.pdf(self, wi, wo)

    @public_call
    def eval_and_pdf(self, wi, wo):
        """(S(wi, wo) per channel, pdf(wi, wo)), the longitudinal functions computed once for both."""
        theta_i, theta_o, phi = fixed_point.pair_angles(self, wi, wo)
        ms = fixed_point.longitudinals(self, theta_i, theta_o, phi)
        return (self.eval_with_longitudinals(theta_i, theta_o, phi, ms),
                fixed_point.pdf_from_longitudinals(self, theta_i, theta_o, phi, ms))

    @property
    def pdf_tables(self) -> fixed_point.PdfTables:
        """The sampler's tables of this material (built on first use, shared between models of the
        same material)."""
        if self._pdf_tables is None:
            self._pdf_tables = fixed_point.pdf_tables(self)
        return self._pdf_tables


class ProductModel(ComposedModel):
    """S_p = M_p N_p with d'Eon 2011's N_p (paper eqs. 4-5): R with the smooth azimuth, TT .. TRRT
    explicit, the rest lobe the orders 4 .. P and the closed-form tail (d'Eon 2011's model, nonsep)."""

    def lobes_with(self, theta_i, theta_o, phi, ms=None) -> dict[str, list]:
        if self.azimuthal == "table":
            Float = self.Float
            if ms is None:
                theta_i, theta_o, phi = Float(theta_i), Float(theta_o), Float(phi)
            return self._table_lobes(theta_i, theta_o, phi, self.lobe_names, ms)
        return self._quadrature_lobes(theta_i, theta_o, phi)

    def image_bins(self, theta_i: float, resolution=(400, 100), supersample: int = 3, phi_i=0.0):
        """:meth:`FiberModel.image_bins` by :func:`fiberlab.models.binned.binned_lobes`: N_p
        integrated over each phi bin exactly (orders the table does not hold) and M_p averaged over
        finer theta rows, the azimuthal factors shared by every model of this formula at the same
        material and theta_i. Same Dataset as :meth:`image`."""
        from .binned import binned_lobes

        theta_i, g, _, _ = self.image_grid(theta_i, resolution, 1, phi_i)
        constant = all(not self.lobe_table[p].geometry.depends_on for p in (0, 1, 2))
        S = binned_lobes(self, theta_i, g, max(1, int(supersample)), constant_geometry=constant)
        return self.image_dataset(S, g, theta_i)

    def _table_lobes(self, theta_i, theta_o, phi, which, ms=None) -> dict[str, list]:
        """The lobes in ``which``, every N_p read from :attr:`table` (no dr.eval: one kernel), except
        the orders the table leaves to the quadrature (small beta: ``table.quadrature_orders``).
        ``ms``: precomputed [M_0 .. M_{P+1}] (else computed here)."""
        f = self.fiber
        M = (lambda p: ms[p]) if ms is not None else (lambda p: self.longitudinal(p, theta_i, theta_o, phi))
        mus = list(f.mu_a)
        n = len(mus)
        P = self.max_order
        table = self.table
        theta_d = 0.5 * (theta_o - theta_i)
        cos_d = dr.cos(theta_d)
        orders = [p for name, p in (("TT", 1), ("TRT", 2), ("TRRT", 3)) if name in which]
        if "rest" in which:
            orders += list(range(4, P + 1))
        N = table.orders_at([p for p in orders if p in table.grids], phi, cos_d)

        def quadrature(ps, ms):               # sum_p M_p N_p by the h-quadrature (orders not tabulated)
            dr.eval(ms)
            terms = [(p, self.azimuthal_variance(p), m) for p, m in zip(ps, ms)]
            return azimuthal_scattering_sum(terms, phi, theta_d, f.eta, mus, self.n_nodes)

        out = {}
        if "R" in which:
            s_r = M(0) * smooth_reflection_azimuth(phi, theta_d, f.eta)
            out["R"] = [s_r] * n
        for p, name in ((1, "TT"), (2, "TRT"), (3, "TRRT")):
            if name in which:
                m = M(p)
                out[name] = [m * v for v in N[p]] if p in N else quadrature([p], [m])
        if "rest" in which:
            acc = [0.0] * n
            slow = [p for p in range(4, P + 1) if p not in N]
            for p in range(4, P + 1):
                if p in N:
                    m = M(p)
                    acc = [dr.fma(m, v, a) for v, a in zip(N[p], acc)]
            if slow:
                acc = [a + q for a, q in zip(acc, quadrature(slow, [M(p) for p in slow]))]
            m_tail = M(P + 1) * dr.inv_two_pi
            out["rest"] = [dr.fma(m_tail, t, a) for t, a in zip(table.tail_at(cos_d), acc)]
        return out

    def _quadrature_lobes(self, theta_i, theta_o, phi) -> dict[str, list]:
        f = self.fiber
        Float = self.Float
        theta_i, theta_o, phi = Float(theta_i), Float(theta_o), Float(phi)
        mus = list(f.mu_a)
        n = len(mus)
        theta_d = 0.5 * (theta_o - theta_i)
        eta, P, nodes = f.eta, self.max_order, self.n_nodes

        out = {}
        # R: no azimuthal roughness (smooth R azimuth, docs/theory.md §1.5); no absorption.
        s_r = self.longitudinal(0, theta_i, theta_o, phi) * smooth_reflection_azimuth(phi, theta_d, eta)
        dr.eval(s_r)
        out["R"] = [s_r] * n
        # TT, TRT, TRRT: M_p N_p (paper eqs. 4-5).
        for p, name in ((1, "TT"), (2, "TRT"), (3, "TRRT")):
            m = self.longitudinal(p, theta_i, theta_o, phi)
            dr.eval(m)
            out[name] = azimuthal_scattering_sum([(p, self.azimuthal_variance(p), m)],
                                                 phi, theta_d, eta, mus, nodes)
        # rest: explicit orders 4..P plus the closed-form remainder p > P (uniform in phi).
        ms = [self.longitudinal(p, theta_i, theta_o, phi) for p in range(4, P + 1)]
        m_tail = self.longitudinal(P + 1, theta_i, theta_o, phi)
        dr.eval(ms, m_tail)
        terms = [(p, self.azimuthal_variance(p), m) for p, m in zip(range(4, P + 1), ms)]
        explicit = (azimuthal_scattering_sum(terms, phi, theta_d, eta, mus, nodes) if terms
                    else [dr.zeros(Float, dr.width(phi)) for _ in mus])
        tail = residual_energy(P + 1, theta_d, eta, mus, nodes)
        out["rest"] = [e + m_tail * dr.inv_two_pi * t for e, t in zip(explicit, tail)]
        dr.eval(out["rest"])
        return out
