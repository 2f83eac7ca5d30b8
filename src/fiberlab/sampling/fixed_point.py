"""The importance sampler of nonsep (the paper's §3, made exact) and deon2011 (d'Eon et al. 2013).

Per sample (all random numbers drawn once, u = (u_h, u_p, u_g1, u_g2, u_m1, u_m2)):

1. h = 2 u_h - 1 (uniform offset);
2. the order p from the attenuation proxy P(p | h) = Ā_p(h) / Σ_q Ā_q(h), Ā the channel mean of
   A(p, h) at θ_d = -θ_i (the exit angle is not known yet; docs/theory.md §2.2 step 2), with |θ_i|
   rounded to the nearest of PROXY_LEVELS and read from a table in h (:class:`PdfTables`);
3. for the explicit orders 1 .. P the offset is redrawn from the pdf's Gauss-Legendre nodes given p,
   k with probability ∝ w_k P(p | h_k), with the rescaled remainder of u_p (R keeps the continuous
   h, whose image -2 asin h is its azimuth; the closed-form tail does not use h);
4. a Gaussian offset g (Box-Muller) for the azimuth;
5. the angles, scheme "explicit" (default): θ_o from M_p, then φ = Φ(p, h; η'(θ_d)) + sqrt(v_p,N) g
   at the θ_d of that θ_o, for every order whose geometry does not change with the exit direction;
   for the orders whose geometry depends on φ alone (``azimuth_first_orders``: nonsep's TT) φ first,
   at θ_d = -θ_i, then θ_o from M_p(φ, ·). Scheme "fixed_point" (the paper's, for its studies):
   start on the specular cone θ_r = -θ_i and iterate
       θ_d = (θ_r - θ_i)/2  →  φ = Φ(p, h; η'(θ_d)) + sqrt(v_p,N) g
       →  (θ_cone, v) at φ  →  θ_r = sampleM(u_m1, u_m2; v, θ_cone),
   with a last φ update so that φ and θ_r are consistent.

R has no azimuthal roughness (φ = Φ(0, h) exactly), the closed-form tail of orders above
``max_order`` is uniform in φ (as the models define them).

The pdf of the explicit scheme is the density it draws (docs/sampling.md "Exact pdf"):

    pdf(ω_o) = M_0 P(0 | h(φ)) cos(φ/2) / 4 + Σ_{p=1..P} M_p(θ_o; φ) Q_p(φ, θ_d,p) + M_{P+1} π_{P+1} / 2π,
    Q_p(φ, θ_d) = (π_p / ν_p) · ½ Σ_k w_k P(p | h_k) D_p(φ - Φ(p, h_k; η'(θ_d)))

with θ_d,p = -θ_i for the azimuth-first orders, π_p = ½ ∫ P(p | h) dh and ν_p = ½ Σ_k w_k P(p | h_k);
Q_p is tabulated per proxy level like N_p (:class:`PdfTables`; docs/sampling.md "Speed"). The
fixed-point scheme's density has the paper's residual (Appendix A) on top and is undefined where
the iteration has no fixed point; its ``pdf`` is the formula above at the final θ_d. Weights:
``"eval"`` (default) is S(ω_i, ω_o) / pdf, unbiased because pdf is the density drawn, which is
what multiple importance sampling needs; ``"paper"`` is A(p, h) / (P(p | h) π_p / ν_p) with A at the
final θ_d (the paper's pseudo-code), biased where θ_d moves A. Both are measured in
tests/test_sampling_fixed_point.py and docs/sampling.md.

What the sampler reads from a model (a :class:`~fiberlab.models.lobe_sum.ComposedModel`: deon2011,
nonsep and fiberlab2026 call it from their ``sample``, ``pdf`` and ``eval_and_pdf``), all public and
all from the model's lobe parts (:mod:`fiberlab.models.lobe_parts`):

* ``fiber``, ``Float``, ``mod``, ``backend``, ``n_nodes``, ``max_order`` (the explicit orders
  0 .. max_order, order max_order + 1 standing for the closed-form tail);
* ``geometry(p, theta_i, theta_o, phi)`` -> (theta_cone, v) and ``longitudinal(p, ...)`` -> M_p, the
  order's ``LongitudinalGeometry`` part; ``azimuthal_variance(p)``, its ``AzimuthalProfile``'s v_N;
* ``iterated_orders`` and ``azimuth_first_orders``, derived from the parts' declared
  ``depends_on``: the orders whose geometry is recomputed at every fixed-point update, and those
  the explicit scheme draws azimuth first;
* ``eval_and_pdf(wi, wo)`` for the default weights and ``pdf_tables`` (this module's
  :class:`PdfTables` of the material, which the model keeps once built by :func:`pdf_tables`).
"""
from __future__ import annotations

import math

import drjit as dr
import numpy as np

from ..errors import FiberlabError
from ..frame import angles, direction, eta_perp, wrap_pi
from ..jit_inputs import aligned
from ..lobes.azimuthal import attenuation, attenuation_residual, azimuthal_shift
from ..lobes.azimuthal_table import ChannelBands, get_table
from ..lobes.longitudinal import prepare_longitudinal_sample, sample_longitudinal_prepared
from ..lobes.nusselt import h_from_phi_r
from ..lobes.quadrature import node_loop
from ..cache import Cache, DeviceCopies
from ..lobes.tables import uniform_cell
from ..special import TINY_DENOMINATOR, TINY_FLOAT64, TINY_LOG_ARGUMENT, gauss_legendre, wrapped_gaussian

__all__ = ["SAMPLE_DIMENSIONS", "DEFAULT_ITERATIONS", "MAX_ITERATIONS", "PROXY_LEVELS", "sample", "pdf",
           "pdf_from_longitudinals", "longitudinals", "pair_angles", "orders", "proxy_level", "incidence_bands",
           "exit_bands",
           "pdf_tables", "PdfTables", "prepare"]

SAMPLE_DIMENSIONS = 6
#: iteration cap (the paper's Fig. 7 uses a fixed 6)
DEFAULT_ITERATIONS = 6
#: the most fixed-point updates a caller may ask for
MAX_ITERATIONS = 64
#: a lane stops once an update moves θ_r by less than this (radians; a lat-long bin is 0.031)
DEFAULT_TOLERANCE = 1e-5
WEIGHTS = ("eval", "paper")
SCHEMES = ("explicit", "fixed_point")
#: the largest float32 below 1 (a rescaled uniform must stay in [0, 1))
_ONE_MINUS_ULP = 1.0 - 2.0 ** -24


# --- what the sampler needs to know about a model ---------------------------------------------------

def orders(model) -> int:
    """Explicit orders sampled: 0 .. max_order; order max_order + 1 stands for the closed-form tail."""
    return int(model.max_order)


def azimuth_first_orders(model) -> tuple:
    """Orders whose longitudinal geometry depends on the azimuth only: the explicit scheme draws
    their azimuth first, at the specular θ_d = -θ_i, and θ_o from M_p(φ, ·) (nonsep's TT)."""
    return tuple(model.azimuth_first_orders)


def explicit_possible(model) -> bool:
    """Whether every order can be drawn without iterating: its geometry depends on nothing
    (θ_o first, then φ at θ_d(θ_o)) or on φ alone (:func:`azimuth_first_orders`)."""
    return set(model.iterated_orders) <= set(azimuth_first_orders(model))


def default_scheme(model) -> str:
    """"explicit" where :func:`explicit_possible`, else "fixed_point" (nonsep's printed widths)."""
    return "explicit" if explicit_possible(model) else "fixed_point"


def lobe_geometry(model, p: int, theta_i, theta_o, phi):
    """(θ_cone, v) of order p from the model's part (nonsep: non-separable R/TT/TRT), as arrays."""
    cone, v = model.geometry(p, theta_i, theta_o, phi)
    return cone + 0.0 * phi, v + 0.0 * phi


# --- the lobe proxy P(p | h) -------------------------------------------------------------------------
#
# The proxy is the attenuation at theta_d = -theta_i (the exit angle is not known when p is chosen).
# It is taken at |theta_i| rounded to the nearest of PROXY_LEVELS: the proxy only steers samples
# (any positive proxy is unbiased with eval weights), and with finitely many proxy angles the pdf's
# azimuthal factor 1/2 sum_k w_k P(p | h_k) D_p(phi - Phi(p, h_k; theta_d)) is, per level, a
# function of (phi, theta_d) alone, tabulated like N_p (lobes/azimuthal_table.py).

#: |theta_i| values at which the proxy is evaluated (radians; nearest level is used)
PROXY_LEVELS = (0.0, 0.3, 0.6, 0.85, 1.05, 1.2, 1.35, 1.5)


def proxy_level(theta_i):
    """(level index q as UInt32, proxy angle sign(theta_i) * PROXY_LEVELS[q]) for each lane."""
    Float = type(theta_i)
    UInt = dr.uint32_array_t(Float)
    a = dr.abs(theta_i)
    q = dr.zeros(UInt, dr.width(theta_i))
    level = Float(PROXY_LEVELS[0]) + 0.0 * a
    edges = _level_edges()
    for k in range(1, len(PROXY_LEVELS)):
        above = a >= edges[k]
        q = dr.select(above, k, q)
        level = dr.select(above, PROXY_LEVELS[k], level)
    return q, dr.copysign(level, theta_i)


def _level_edges() -> list[float]:
    """|theta_i| at the edges of the proxy levels: level q holds edges[q] <= |theta_i| < edges[q + 1]."""
    return [0.0] + [0.5 * (a + b) for a, b in zip(PROXY_LEVELS, PROXY_LEVELS[1:])] + [0.5 * math.pi]


def incidence_bands() -> list[tuple[float, float]]:
    """Per proxy level, the band (lo, hi) of cos theta_i of the |theta_i| that :func:`proxy_level`
    rounds to it: where the pdf reads the orders drawn azimuth first (:meth:`PdfTables.q_lookup`)."""
    e = _level_edges()
    return [(math.cos(b), math.cos(a)) for a, b in zip(e, e[1:])]


def exit_bands() -> list[tuple[float, float]]:
    """Per proxy level, the band of cos theta_d with theta_d = (theta_o - theta_i) / 2 at that level:
    |theta_o| <= pi/2, so |theta_d| <= (pi/2 + |theta_i|) / 2 (:meth:`PdfTables.q_lookup`)."""
    e = _level_edges()
    return [(math.cos(0.5 * (0.5 * math.pi + b)), 1.0) for b in e[1:]]


def _proxy_weights(model, h, theta_i):
    """[Ā_0, ..., Ā_P, Ā_tail] at offset h, θ_d = -θ_i (channel means)."""
    f = model.fiber
    mus = list(f.mu_a)
    n = len(mus)
    P = orders(model)
    theta = -theta_i
    out = [attenuation(0, h, theta, f.eta, 0.0)]
    for p in range(1, P + 1):
        a = attenuation(p, h, theta, f.eta, mus)
        out.append(sum(a[1:], a[0]) * (1.0 / n))
    tail = attenuation_residual(P + 1, h, theta, f.eta, mus)
    out.append(sum(tail[1:], tail[0]) * (1.0 / n))
    return out


def _lobe_probabilities(model, h, theta_i):
    """P(p | h) for p = 0 .. P + 1 (the last: the closed-form tail) at the proxy angle theta_i."""
    w = _proxy_weights(model, h, theta_i)
    total = w[0]
    for x in w[1:]:
        total = total + x
    inv = 1.0 / dr.maximum(total, TINY_DENOMINATOR)
    return [x * inv for x in w]


#: nodes of the proxy's piecewise-linear table in h (per level and order)
PROXY_NODES = 513


class PdfTables:
    """What the sampler and its pdf read, per model and proxy level q:

    * the proxy P(p | h; q) for p = 0 .. P + 1, piecewise linear in h on PROXY_NODES nodes (the
      proxy IS this interpolant; it is only a sampling density, so nothing is approximated);
    * the lobe masses pi_p(q) = 1/2 int P(p | h; q) dh, exact for the piecewise-linear proxy (the
      trapezoid rule on its nodes): the probability that the sampler picks order p;
    * for p = 1 .. P the discrete distribution of the offset given p, k with probability
      w_k P(p | h_k; q) / sum_j w_j P(p | h_j; q) over the Gauss-Legendre nodes h_k (its CDF,
      :meth:`node`): the sampler draws h from the nodes the pdf sums over, so that the pdf's sum is
      the density drawn and not an approximation of it (docs/sampling.md "Exact pdf");
    * Q_p(phi, theta_d; q) = pi_p(q) sum_k [w_k P(p | h_k; q) / sum_j w_j P(p | h_j; q)]
      D_p(phi - Phi(p, h_k; theta_d)) for p = 1..P, the azimuthal density of order p
      (:class:`~fiberlab.lobes.azimuthal_table.AzimuthalTable` with the levels as channels and node
      weights P(p | h_k; q) pi_p / nu_p, nu_p = 1/2 sum_k w_k P(p | h_k; q));
    * the tail's pi_{P+1}(q) (its azimuth is uniform, its offset plays no role).
    """

    def __init__(self, model):
        P = orders(model)
        x, w = gauss_legendre(model.n_nodes)
        x, w = np.asarray(x, dtype=np.float64), np.asarray(w, dtype=np.float64)
        F64 = model.mod.Float64
        K = len(PROXY_LEVELS)
        grid = np.linspace(-1.0, 1.0, PROXY_NODES)
        H = aligned(F64, np.tile(grid, K))
        T = aligned(F64, np.repeat(np.asarray(PROXY_LEVELS, dtype=np.float64), PROXY_NODES))
        proxy = np.stack([np.asarray(pr, dtype=np.float64).reshape(K, PROXY_NODES)
                          for pr in _lobe_probabilities(model, H, T)], axis=1)    # (K, P + 2, nodes)
        Float = model.Float
        f32 = Float is model.mod.Float
        self.proxy = Float(proxy.astype(np.float32 if f32 else np.float64).ravel())
        # the interpolant at the quadrature nodes, as the sampler (which reads the same table) draws
        probs = np.stack([[np.interp(x, grid, proxy[q, p]) for p in range(P + 2)] for q in range(K)],
                         axis=0).transpose(0, 2, 1)                                 # (K, n, P + 2)
        # pi_p: the integral of the piecewise-linear proxy (trapezoid rule on its own nodes, exact)
        dx = grid[1] - grid[0]
        mass = 0.5 * dx * (proxy.sum(axis=2) - 0.5 * (proxy[:, :, 0] + proxy[:, :, -1]))   # (K, P + 2)
        wp = probs[:, :, 1:P + 1] * w[None, :, None]                                # (K, n, P)
        nu = 0.5 * wp.sum(axis=1)                                                   # (K, P)
        scale = np.where(nu > 0.0, mass[:, 1:P + 1] / np.maximum(nu, TINY_FLOAT64), 0.0)
        #: pi_p / nu_p per level and order p = 1 .. P (the paper weights divide by it)
        self.scale = Float(np.concatenate([np.ones((K, 1)), scale, np.ones((K, 1))], axis=1).ravel())
        #: node weights of Q_p: P(p | h_k; q) pi_p / nu_p for p = 1 .. P, shape (K, n_nodes, P)
        self.node_weights = np.ascontiguousarray(probs[:, :, 1:P + 1] * scale[:, None, :])
        terms = [(p, model.azimuthal_variance(p)) for p in range(1, P + 1)]
        self.table = get_table(model.fiber.eta, terms, tuple(float(a) for a in PROXY_LEVELS),
                               n_nodes=model.n_nodes, backend=model.backend, node_weights=self.node_weights)
        self.mass = mass
        self.tail = Float(mass[:, P + 1])
        self.weights = Float(self.node_weights.ravel())          # for orders left to the quadrature
        # CDF over the nodes of the offset given the order, laid out (K, P, n); an order that is never
        # picked at a level gets a uniform CDF (it is never read)
        total = wp.sum(axis=1, keepdims=True)
        cdf = np.where(total > 0.0, np.cumsum(wp, axis=1) / np.maximum(total, TINY_FLOAT64),
                       (np.arange(1, len(x) + 1, dtype=np.float64) / len(x))[None, :, None])
        cdf[:, -1, :] = 1.0
        self.node_cdf = Float(np.ascontiguousarray(cdf.transpose(0, 2, 1)).astype(np.float32 if f32 else np.float64).ravel())
        self.nodes = Float(x.astype(np.float32 if f32 else np.float64))
        # 1/2 int_{-1}^{h_j} P(p | h) dh / pi_p at the proxy nodes h_j, p = 1 .. P, laid out (K, P, nodes):
        # the CDF of the continuous offset given the order (:meth:`node_uniform`)
        part = 0.25 * dx * (proxy[:, 1:P + 1, 1:] + proxy[:, 1:P + 1, :-1])
        cum = np.concatenate([np.zeros((K, P, 1)), np.cumsum(part, axis=2)], axis=2)
        self.offset_cdf = Float((cum / np.maximum(mass[:, 1:P + 1, None], TINY_FLOAT64)).astype(np.float32 if f32 else np.float64).ravel())
        self.inv_mass = Float((1.0 / np.maximum(mass, TINY_FLOAT64)).astype(np.float32 if f32 else np.float64).ravel())
        dr.eval(self.proxy, self.tail, self.weights, self.scale, self.node_cdf, self.nodes, self.offset_cdf, self.inv_mass)
        self.P, self.n_nodes = P, len(x)
        self._banded = DeviceCopies()

    def q_lookup(self, orders, at: str) -> ChannelBands:
        """The Q_p of ``orders`` (tabulated) as the pdf reads them: at level q, at cos theta_i
        (``at="incidence"``: the orders drawn azimuth first) or at cos theta_d (``at="exit"``), each
        level's band of rows on its own (:class:`~fiberlab.lobes.azimuthal_table.ChannelBands`, the
        table's values bit for bit; docs/sampling.md "Speed")."""
        if at not in ("incidence", "exit"):
            raise ValueError(f"q_lookup: at must be 'incidence' or 'exit', got {at!r}")
        key = (tuple(orders), at)
        bands = incidence_bands() if at == "incidence" else exit_bands()
        return self._banded.get(key, lambda: self.table.channel_bands(key[0], bands))

    def probabilities(self, h, q) -> list:
        """[P(p | h; q) for p = 0 .. P + 1] (the proxy table, linear in h)."""
        Float = type(h)
        j, f = uniform_cell(h, -1.0, 1.0, PROXY_NODES)
        base = q * ((self.P + 2) * PROXY_NODES) + j
        out = []
        for p in range(self.P + 2):
            a = dr.gather(Float, self.proxy, base + p * PROXY_NODES)
            b = dr.gather(Float, self.proxy, base + (p * PROXY_NODES + 1))
            out.append(dr.fma(f, b - a, a))
        return out

    def node_uniform(self, h, q, p):
        """F_p(h) = 1/2 int_{-1}^{h} P(p | h') dh' / pi_p for the orders p (1 .. P, clamped) of the
        lanes: given the order, the continuous offset's CDF, so uniform on [0, 1) and as finely
        resolved as h itself (the rescaled remainder of u_p is not, with a 12-bit u_p in a renderer)."""
        Float = type(h)
        pc = dr.clip(p, 1, self.P)
        j, f = uniform_cell(h, -1.0, 1.0, PROXY_NODES)
        row = q * ((self.P + 2) * PROXY_NODES) + pc * PROXY_NODES + j
        a = dr.gather(Float, self.proxy, row)
        b = dr.gather(Float, self.proxy, row + 1)
        c0 = dr.gather(Float, self.offset_cdf, (q * self.P + pc - 1) * PROXY_NODES + j)
        inv = dr.gather(Float, self.inv_mass, q * (self.P + 2) + pc)
        # the proxy is linear in the cell: its integral from the cell's left node is dx f (a + (b - a) f / 2)
        part = (0.5 * 2.0 / (PROXY_NODES - 1)) * f * dr.fma(0.5 * f, b - a, a)
        return dr.clip(dr.fma(part, inv, c0), 0.0, _ONE_MINUS_ULP)

    def node(self, q, p, u):
        """The offset h_k drawn for order p (1 .. P; other values are clamped) at level q from the
        uniform u: the first node whose CDF exceeds u (a binary search over the n_nodes nodes)."""
        Float = type(u)
        UInt = dr.uint32_array_t(Float)
        n = self.n_nodes
        pc = dr.clip(p, 1, self.P) - 1
        base = (q * self.P + pc) * n
        k = dr.binary_search(0, n - 1, lambda i: dr.gather(Float, self.node_cdf, base + i) <= u)
        return dr.gather(Float, self.nodes, UInt(k))

    def order_scale(self, q, p):
        """pi_p / nu_p at level q for the orders p of the lanes (1 for R and the tail)."""
        return dr.gather(type(self.tail), self.scale, q * (self.P + 2) + p)


#: the tables of recent materials (:func:`pdf_tables`)
_PDF_TABLES = Cache("sampler tables", 16)


def pdf_tables(model) -> PdfTables:
    """The :class:`PdfTables` of the model's material, shared by models of the same material (they
    depend on eta, beta, mu_a, the node count and the orders only; a small LRU cache)."""
    f = model.fiber
    variances = tuple(model.azimuthal_variance(p) for p in range(1, orders(model) + 1))
    key = (f.eta, variances, tuple(f.mu_a), model.n_nodes, orders(model), model.backend, model.Float)
    return _PDF_TABLES.get(key, lambda: PdfTables(model))


def prepare(model) -> None:
    """Build every table :func:`sample` and :func:`pdf` read for ``model`` (its PdfTables, their
    banded Q lookups for both schemes, on the device), so that none is built in the middle of a
    call's trace (:meth:`fiberlab.models.base.FiberModel.prepare`)."""
    tabs = model.pdf_tables
    orders_ = tabs.table.orders
    first = azimuth_first_orders(model) if explicit_possible(model) else ()
    lookups = {(tuple(orders_), "exit")}
    if first:
        lookups |= {(tuple(p for p in orders_ if p not in first), "exit"),
                    (tuple(p for p in orders_ if p in first), "incidence")}
    for ords, at in sorted(lookups):
        if ords:
            tabs.q_lookup(list(ords), at).device_arrays(model.Float)
    tabs.table.device_arrays(model.Float)


def _evaluate(*args):
    """dr.eval outside symbolic regions (wavefront mode: one kernel per step keeps kernels small);
    inside a recorded loop or call (a Mitsuba plugin) the whole computation is one kernel."""
    if not dr.flag(dr.JitFlag.SymbolicScope):
        dr.eval(*args)


# --- sampling ------------------------------------------------------------------------------------------

def sample(model, wi, u, iterations: int = DEFAULT_ITERATIONS, weights: str = "eval", tolerance: float | None = None,
           stop: bool = True, return_info: bool = False, scheme: str | None = None):
    """Draw exit directions for ``wi`` (module docstring).

    ``scheme``: "explicit" (the default where :func:`default_scheme` allows it: every order drawn
    in an order of its two angles that needs no iteration, and the returned pdf is the density
    drawn) or "fixed_point" (the paper's iteration, for its studies: its pdf omits the residual
    and is undefined where the iteration has no fixed point; docs/sampling.md "Exact pdf").
    ``iterations`` caps the fixed-point updates (the explicit scheme ignores it); with ``stop``
    (default) a lane stops once an update moves θ_r by less than ``tolerance`` (default
    DEFAULT_TOLERANCE rad), with ``stop=False`` every lane runs all ``iterations`` (the paper's
    fixed count). Returns (wo, weight, pdf), plus a dict (order p, offset h, the update at which
    |Δθ_r| first fell below ``tolerance``) when ``return_info``.
    """
    scheme = default_scheme(model) if scheme is None else scheme
    if scheme not in SCHEMES:
        raise FiberlabError(f"scheme must be one of {SCHEMES}, got {scheme!r}")
    if scheme == "explicit" and not explicit_possible(model):
        raise FiberlabError(f"{model.name} ({model.describe()}) cannot be sampled explicitly: an order's "
                            "longitudinal geometry depends on theta_o; use scheme='fixed_point'")
    if weights not in WEIGHTS:
        raise FiberlabError(f"weights must be one of {WEIGHTS}, got {weights!r}")
    if len(u) != SAMPLE_DIMENSIONS:
        raise FiberlabError(f"sample needs {SAMPLE_DIMENSIONS} uniform numbers per direction, got {len(u)}")
    iterations = int(iterations)
    if not 1 <= iterations <= MAX_ITERATIONS:
        raise FiberlabError(f"iterations must be in [1, {MAX_ITERATIONS}], got {iterations}")
    Float = model.Float
    UInt32, Bool = model.mod.UInt32, model.mod.Bool
    f = model.fiber
    u = [Float(x) for x in u]
    theta_i, phi_i = angles(Float(wi[0]), Float(wi[1]), Float(wi[2]))
    P = orders(model)
    h = dr.clip(2.0 * u[0] - 1.0, -1.0, 1.0)
    tabs = model.pdf_tables
    q = proxy_level(theta_i)[0]
    probs = tabs.probabilities(h, q)
    # choose p by the cumulative probabilities
    cdf = Float(0.0)
    p_sel = dr.zeros(UInt32, dr.width(h))
    for k, pk in enumerate(probs[:-1]):
        cdf = cdf + pk
        p_sel = dr.select(u[1] >= cdf, k + 1, p_sel)
    # orders 1 .. P: the offset is redrawn from the quadrature nodes given p (PdfTables), so that the
    # pdf's node sum is the azimuthal density drawn; R keeps the continuous h (its azimuth is h's
    # image, -2 asin h), the tail does not use h
    explicit_h = (p_sel >= 1) & (p_sel <= P)
    h = dr.select(explicit_h, tabs.node(q, p_sel, tabs.node_uniform(h, q, p_sel)), h)
    # Box-Muller normal for the azimuthal offset; u2 doubles as the tail's uniform azimuth
    g = dr.sqrt(-2.0 * dr.log(dr.maximum(1.0 - u[2], TINY_LOG_ARGUMENT))) * dr.cos(dr.two_pi * u[3])
    # per-lane constants of the chosen order: Phi(p, h) takes p as an array; the offset's std and,
    # for the orders whose geometry does not depend on phi, (theta_cone, v)
    p_f = Float(p_sel)
    std_n = Float(0.0) * h
    for p in range(1, P + 1):
        std_n = dr.select(p_sel == p, math.sqrt(model.azimuthal_variance(p)), std_n)

    # lane constants: everything the iteration reads is loop state, so that evaluated loops can
    # compress it to the lanes still running
    lane = (theta_i, p_sel, p_f, h, g, std_n, u[2]) + prepare_longitudinal_sample(u[4], u[5])

    def azimuth(theta_d, theta_i, p_sel, p_f, h, g, std_n, u2, *_):
        phi = azimuthal_shift(p_f, h, eta_perp(f.eta, theta_d)) + std_n * g
        return dr.select(p_sel == P + 1, dr.two_pi * u2 - dr.pi, wrap_pi(phi))

    # the geometry of the orders that the iteration does not change, once (at the start: θ_r = -θ_i,
    # where the explicit scheme takes the azimuth of the orders drawn azimuth first)
    theta_r = -theta_i
    varying = tuple(p for p in model.iterated_orders if p <= P) if scheme == "fixed_point" else ()
    phi0 = azimuth(0.5 * (theta_r - theta_i), *lane)
    cone_c, v_c = Float(0.0) * h, Float(1.0) + 0.0 * h
    for p in range(P + 2):
        if p not in varying:
            cone, v = lobe_geometry(model, p, theta_i, theta_r, phi0)
            sel = p_sel == p
            cone_c, v_c = dr.select(sel, cone, cone_c), dr.select(sel, v, v_c)
    # the fixed-point scheme materialises the lane constants here, for its loop and the final
    # azimuth, exit direction and eval + pdf. The explicit scheme draws, evaluates and takes the pdf
    # in one kernel: its eval + pdf shares the incident angles, the proxy level and what depends on
    # theta_i alone with the draw (common subexpressions), and the lane constants never go through
    # memory (docs/sampling.md "Speed")
    if scheme != "explicit":
        _evaluate(p_sel, g, std_n, cone_c, v_c, theta_i, phi_i, h, *lane[7:10])
    lane = lane + (cone_c, v_c)

    def step(theta_r, *lane):            # one fixed-point update θ_r ← sampleM(v(φ), θ_cone(φ)), φ(θ_d)
        theta_i, p_sel, _, _, _, _, _, la, l1, c2, cone, v = lane
        phi = azimuth(0.5 * (theta_r - theta_i), *lane)
        for p in varying:
            cp, vp = lobe_geometry(model, p, theta_i, theta_r, phi)
            sel = p_sel == p
            cone, v = dr.select(sel, cp, cone), dr.select(sel, vp, v)
        return sample_longitudinal_prepared((la, l1, c2), v, cone)

    tol = DEFAULT_TOLERANCE if tolerance is None else float(tolerance)
    symbolic = dr.flag(dr.JitFlag.SymbolicScope)
    start = theta_r
    iterated = dr.zeros(Bool, dr.width(h))      # lanes of an iterated order
    for p in varying:
        iterated = iterated | (p_sel == p)
    not_yet = iterations                  # converged_at == iterations also means: not converged
    converged_at = dr.select(iterated, UInt32(not_yet), UInt32(1)) if iterations > 1 else dr.full(UInt32, 1, dr.width(h))
    if symbolic or not varying or iterations == 1:
        # the first update, for every lane: exact for the orders the iteration does not change
        theta_r = step(theta_r, *lane)
    else:
        # bulk calls: the other orders need no geometry here; the iterated ones start in the loop
        theta_r = sample_longitudinal_prepared(lane[7:10], v_c, cone_c)

    def cond(theta_r, it, converged_at, *lane):
        go = it < iterations
        return go & (converged_at == not_yet) if stop else go

    def body(theta_r, it, converged_at, *lane):
        new_r = step(theta_r, *lane)
        done = dr.abs(new_r - theta_r) < tol
        converged_at = dr.select(done & (converged_at == not_yet), it + 1, converged_at)
        return (new_r, it + 1, converged_at) + lane

    if varying and iterations > 1:
        one = dr.full(UInt32, 1, dr.width(h))
        if symbolic:
            # recorded into the caller's kernel (a Mitsuba plugin): a SIMD packet leaves the loop as
            # soon as all its lanes have converged; lanes of other orders start out converged
            theta_r, _, converged_at, *_ = dr.while_loop(
                (theta_r, one, converged_at) + lane,
                lambda *state: cond(*state) & iterated, body,
                label="fiberlab.fixed_point", mode="symbolic")
        else:
            # bulk calls: iterate only the lanes still running, gathered into dense arrays after
            # every update (a few gathers per lane are far cheaper than a geometry evaluation)
            dr.eval(theta_r, converged_at)
            running = iterated
            sub = lane
            if len(varying) == 1:       # one iterated order (TT): its lane constants are numbers
                p1 = varying[0]
                sub = ((theta_i, p1, float(p1), h, g, math.sqrt(model.azimuthal_variance(p1)) if p1 else 0.0, 0.0)
                       + lane[7:10] + (0.0, 1.0))
            state = (start, dr.zeros(UInt32, dr.width(h)), converged_at) + sub
            idx = dr.arange(UInt32, dr.width(h))
            for _ in range(iterations):
                keep = dr.compress(running)
                if dr.width(keep) == 0:
                    break
                idx = dr.gather(UInt32, idx, keep)
                state = body(*[dr.gather(type(x), x, keep) if dr.is_jit_v(x) else x for x in state])
                dr.scatter(theta_r, state[0], idx)
                dr.scatter(converged_at, state[2], idx)
                running = cond(*state)
                dr.eval(theta_r, converged_at, running, [x for x in state if dr.is_jit_v(x)])
    # final azimuth consistent with the sampled θ_r, except for the orders drawn azimuth first
    # (explicit scheme), whose azimuth is the one their θ_r was drawn with
    phi = azimuth(0.5 * (theta_r - theta_i), *lane)
    if scheme == "explicit":
        first = dr.zeros(Bool, dr.width(h))
        for p in azimuth_first_orders(model):
            first = first | (p_sel == p)
        phi = dr.select(first, phi0, phi)
    wo = direction(theta_r, phi_i + phi)
    if weights == "eval" and scheme == default_scheme(model):
        S, pd = model.eval_and_pdf(wi, wo)
    elif weights == "eval":
        S, pd = model.eval(wi, wo), pdf(model, wi, wo, scheme=scheme)
    else:
        pd = pdf(model, wi, wo, scheme=scheme)
    if weights == "eval":
        w = [dr.select(pd > 0.0, s / dr.maximum(pd, TINY_DENOMINATOR), 0.0) for s in S]
    else:
        w = _paper_weight(model, p_sel, h, theta_i, theta_r, tabs.probabilities(h, q), P, tabs.order_scale(q, p_sel))
    if return_info:
        return wo, w, pd, {"p": p_sel, "h": h, "converged_at": converged_at}
    return wo, w, pd


def _paper_weight(model, p_sel, h, theta_i, theta_r, probs, P, scale):
    """A(p, h) / (P(p | h) pi_p / nu_p), A at the final θ_d (the paper's "A(p,h) / w_p"; the factor
    pi_p / nu_p is the ratio of the continuous to the node probability of order p, PdfTables)."""
    f = model.fiber
    mus = list(f.mu_a)
    theta_d = 0.5 * (theta_r - theta_i)
    out = [dr.zeros(model.Float, dr.width(h)) for _ in mus]
    for p in range(P + 2):
        sel = p_sel == p
        if p == 0:
            a = [attenuation(0, h, theta_d, f.eta, 0.0)] * len(mus)
        elif p <= P:
            a = attenuation(p, h, theta_d, f.eta, mus)
        else:
            a = attenuation_residual(P + 1, h, theta_d, f.eta, mus)
        for c in range(len(mus)):
            out[c] = dr.select(sel, a[c] / dr.maximum(probs[p] * scale, TINY_DENOMINATOR), out[c])
    return out


# --- pdf -------------------------------------------------------------------------------------------------

def pdf_from_longitudinals(model, theta_i, theta_o, phi, Ms, scheme: str | None = None):
    """pdf from the longitudinal functions ``Ms`` = [M_0 .. M_{P+1}] at (θ_o, φ): the density the
    sampler draws with ``scheme`` (default :func:`default_scheme`; docs/sampling.md "Exact pdf")."""
    Float = type(phi)
    P = orders(model)
    f = model.fiber
    scheme = default_scheme(model) if scheme is None else scheme
    q, _ = proxy_level(theta_i)
    theta_d = 0.5 * (theta_o - theta_i)
    # the explicit scheme draws these orders' azimuth at the specular θ_d = -θ_i
    first = azimuth_first_orders(model) if scheme == "explicit" else ()
    tabs = model.pdf_tables
    # R: φ = -2 asin h exactly, so its azimuthal density is P(0|h(φ)) |dh/dφ| / 2 = P(0|h) cos(φ/2) / 4
    h_r = h_from_phi_r(phi)
    p0 = tabs.probabilities(h_r, q)[0]
    total = Ms[0] * p0 * 0.25 * dr.maximum(dr.cos(0.5 * phi), 0.0)
    # p >= 1: Q_p(φ, θ_d; q) from the table; the tail: uniform in φ
    table = tabs.table
    at_theta_d = [p for p in table.orders if p not in first]
    Q = tabs.q_lookup(at_theta_d, "exit").orders_at(at_theta_d, phi, dr.cos(theta_d), q) if at_theta_d else {}
    at_specular = [p for p in table.orders if p in first]
    if at_specular:
        Q.update(tabs.q_lookup(at_specular, "incidence").orders_at(at_specular, phi, dr.cos(theta_i), q))
    for p in table.orders:
        total = dr.fma(Ms[p], Q[p][0], total)
    total = dr.fma(Ms[P + 1], dr.gather(Float, tabs.tail, q) * dr.inv_two_pi, total)
    slow = table.quadrature_orders
    if slow:   # orders too narrow to tabulate (small beta): sum_k w_k P(p|h_k; q) pi_p / nu_p D_p / 2 by quadrature
        eta_d = eta_perp(f.eta, theta_d)
        eta_s = eta_perp(f.eta, -theta_i) if any(p in first for p in slow) else None
        total = _node_sum(model, tabs, slow, first, phi, q, Ms, eta_d, eta_s, total)
    return total


def _node_sum(model, tabs, slow, first, phi, q, Ms, eta_d, eta_s, total):
    """total + the quadrature orders' densities, summed over the nodes in one symbolic loop (one
    kernel whatever the node count; a launch per node made small-beta pdfs launch-bound)."""
    Float = type(phi)
    P = orders(model)
    x, w = gauss_legendre(model.n_nodes)
    nodes, half_w = Float(x), Float(0.5 * np.asarray(w))
    variances = {p: model.azimuthal_variance(p) for p in slow}
    row = q * (tabs.n_nodes * P)
    _evaluate(total, eta_d, *(() if eta_s is None else (eta_s,)))

    def step(k, acc):
        hk, wk = dr.gather(Float, nodes, k), dr.gather(Float, half_w, k)
        for p in slow:
            eta_p = eta_s if p in first else eta_d
            wp = dr.gather(Float, tabs.weights, row + (k * P + p - 1))
            D = wrapped_gaussian(phi - azimuthal_shift(p, hk, eta_p), variances[p])
            acc = dr.fma(wk * wp * Ms[p], D, acc)
        return acc

    return node_loop(Float, model.n_nodes, dr.width(total), total, step, "fiberlab.sampling.pdf_nodes")


def longitudinals(model, theta_i, theta_o, phi):
    """[M_0 .. M_{P+1}] at (θ_o, φ): the model's own longitudinal functions (as its eval)."""
    return [model.longitudinal(p, theta_i, theta_o, phi) for p in range(orders(model) + 2)]


def pair_angles(model, wi, wo):
    """(θ_i, θ_o, φ = φ_o - φ_i wrapped to [-π, π)) of a direction pair in the model's Float."""
    Float = model.Float
    theta_i, phi_i = angles(Float(wi[0]), Float(wi[1]), Float(wi[2]))
    theta_o, phi_o = angles(Float(wo[0]), Float(wo[1]), Float(wo[2]))
    return theta_i, theta_o, wrap_pi(phi_o - phi_i)


def pdf(model, wi, wo, scheme: str | None = None):
    """Solid-angle density of :func:`sample` with ``scheme`` (exact for "explicit"; docs/sampling.md)."""
    theta_i, theta_o, phi = pair_angles(model, wi, wo)
    return pdf_from_longitudinals(model, theta_i, theta_o, phi, longitudinals(model, theta_i, theta_o, phi),
                                  scheme=scheme)
