"""Huang, Hullin & Hanika 2022, "A Microfacet-based Hair Scattering Model" (CGF 41(4), EGSR),
as a far-field model on the simulator's physics (docs/huang2022.md).

The fiber is the simulator's: a unit circle cross-section whose surface carries microfacets
(Beckmann or GGX, width beta) around the shading normal tilted by alpha toward +x; at every
interface a photon meets a facet m drawn from D(m)|m.n_s|, reflects with probability F(i.m),
is masked and shadowed by Smith's separable G1(i) G1(o), and must leave the macro surface on the
chosen side; inside, it is absorbed with exp(-mu_a L) along the exact chords. The far-field S
averages the offset h over [-1, 1] (density 1/2).

S is a quadrature of that process over the offset and the microfacets, with the *last*
interface evaluated analytically for the requested exit direction (its facet is fixed by the
generalised half vector; the photon's density per solid angle there is Walter's BSDF times
|o.n_s|, :func:`~fiberlab.lobes.rough_interface.scattered_density`):

* **R** (p = 0) has no internal event and its half vector does not depend on the entry point, so
  S_R is one integral over the visible arc of entry points (the macro and the shading normal both
  face w_i). It is done with ``r_nodes`` nodes that follow the lobe: g = g* + s tan t, midpoints in
  t, with g* the point whose shading normal is nearest the half vector and s the width in g over
  which D falls by 1/e (:meth:`Huang2022._reflection`). The error does not grow as beta shrinks
  (docs/huang2022.md §4.1).
* **TT and above** (p >= 1): N nodes g_j, the midpoint rule in g over the visible arc (weight
  (1/2) cos g_j dg, as dh = cos g dg); order p's path at node j meets its first p facets (the entry refraction and p - 1
  internal reflections) at the uniforms u_d(j) = radical inverse of j in the d-th prime base (with
  the nodes, a Hammersley set), mapped by ``microfacets.sample_slope`` and weighted exactly as
  the simulator weights them (facet weight, Fresnel, G1 of the scattered ray, the side
  conditions): the throughput T_jp(mu_a) up to the last interface, and

      S_p(w_i, w_o) = sum_j w_j T_jp f_jp(w_o).

  N = clip(ceil(pi / (spacing beta)), n_min, n_max) (256 at beta >= 0.025). With ``stochastic``
  the lattice (the node offset and every facet uniform) is rotated by a pseudo-random shift
  hashed from w_i's bits, on ``stochastic_nodes`` nodes (16): each call is then an unbiased
  estimate of the continuous model (Cranley-Patterson rotation) at a sixteenth of the cost, the
  renderer's choice (Cycles also draws one facet set per call); scoring uses the fixed lattice.
  Orders above ``max_order`` are not evaluated; orders 4 ... max_order are the ``rest`` lobe.

**Sampling** is O(1) in the node count: u0 picks R with probability c_R(theta_i) (R's share of a
smooth fiber's R + TT energy, a table) or the rest, and, rescaled, either R's entry offset h
uniformly over the visible arc, or a node j uniformly (the node weights' cos g_j is left to the
sample weight) and then an order p >= 1 with probability
P(p|j) = T_jp / sum_q T_jq (channel means). u1, u2 draw the last facet from the normals visible
from the path's direction (``microfacets.sample_visible``: VNDF, exact for both distributions),
which reflects (R) or refracts the path out, reflecting where it totally reflects. The density
of w_o is

      pdf = c_R int (cos g / (2 sin g_v)) D_i(h_R) J_R dg + (1 - c_R) (1/N) sum_j sum_p P(p|j) q_jp(w_o),

the first integral by R's nodes, the sum in the loop of S (``eval_and_pdf`` does both in one
pass), with D_i the visible-normal density and J the Jacobians; weight = S / pdf. A node whose
path transmits nothing gives no sample (a NaN direction, weight and pdf 0: the pdf is the density
of the draws that give one), as does an incidence that sees no surface at all.

**Energy compensation** (``energy_compensation=True``, off by default) divides every interface
event by the directional albedo E(|i.n_s|) of a flat interface with the same microfacets
(reflection plus transmission, single scattering), as Cycles does with its tabulated glass
albedo: the energy the single-scattering microfacet model loses to masking and shadowing is put
back, as a stand-in for multiple scattering between facets. The simulator is single-scattering,
so comparisons with it use the default.

**Elliptical fibers** (``Fiber(aspect=a)``, the paper's cross-section): the model works in the frame
turned by phi_i about the axis, where w_i = (sin theta_i, cos theta_i, 0) as on the circle and the
ellipse is turned by -phi_i (:class:`fiberlab.ellipse.RotatedEllipse`); phi_i is w_i's azimuth from
the fiber frame's y axis, the major axis (``eval``, ``pdf``, ``sample``) or the ``phi_i`` of
``lobes`` and the images. Every node is still an outward normal angle g in [-g_v, g_v] (the
visibility conditions depend on the normal alone); the node's point is the ellipse's point of that
normal, its weight (1 / 2W) rho(g) cos g dg (dh = rho cos g dg, rho the radius of curvature, 2W the
intercepted width), the chords the ellipse's, and R's offset draw uniform in h over the visible
points' offsets. ``phi_i="uniform"`` in the images is the twisting fiber: the orientations'
average weighted by W (:data:`ORIENTATION_NODES` midpoints over [0, pi), as S(phi_i + pi) = S(phi_i)).
The circle runs its old formulas (:class:`fiberlab.ellipse.Circle`).
"""
from __future__ import annotations

import math

import drjit as dr
import numpy as np
from scipy import sparse

from ..ellipse import Circle, RotatedEllipse, projected_width
from ..errors import FiberlabError
from ..fiber import UNIFORM_ORIENTATION, check_phi_i
from ..frame import direction
from ..grid import LOBES, bin_index
from ..lobes.rough_interface import (dot, facet_weight, half_vector_reflection, half_vector_refraction,
                                     jacobian_reflection, jacobian_refraction, reflect, refract, sample_facet,
                                     sample_visible_facet, scattered_density, shading_frame, surface_event)
from ..microfacets import DISTRIBUTIONS, ndf_log_derivative, smith_g1, visible_density
from ..optics import fresnel_dielectric
from ..special import TINY_DENOMINATOR, mix32
from ..jit_inputs import public_call
from .base import BACKEND, DTYPE, FiberModel, sub_sample_points
from .options import Option

__all__ = ["Huang2022", "radical_inverse", "PRIMES"]

#: orientations of the twisting fiber's image (``phi_i="uniform"``): midpoints over [0, pi)
ORIENTATION_NODES = 16
#: cosine grid of the energy-compensation tables
_E_TABLE_SIZE = 65
#: last-event facets per order of :meth:`Huang2022.image_bins` (shared out among the nodes) for
#: beta <= IMAGE_FACETS_BETA, and in proportion to beta above it up to IMAGE_FACETS_MAX: a wider
#: lobe spreads them over proportionally more bins (the measured error: docs/huang2022.md §6)
IMAGE_FACETS_PER_ORDER = 1 << 20
IMAGE_FACETS_BETA = 0.02
IMAGE_FACETS_MAX = 1 << 23
#: the R2 sequence's increments (1/g, 1/g^2, g the plastic number): the per-node shift of the facet set
_R2 = (0.7548776662466927, 0.5698402909980532)
#: largest float32 below 1 (a uniform must stay in [0, 1))
_ONE_MINUS = 0.99999994


#: bases of the radical inverses of the internal facets' uniforms (two per facet, orders up to 8)
PRIMES = (2, 3, 5, 7, 11, 13, 17, 19, 23, 29, 31, 37, 41, 43, 47, 53)


def radical_inverse(j, base: int, digits: int, Float):
    """Van der Corput's radical inverse of the UInt32 array j in ``base`` (``digits`` digits): the
    digits of j mirrored about the radix point, in [0, 1)."""
    r = Float(0.0)
    f = 1.0 / base
    x = j
    for _ in range(digits):
        r = r + Float(x % base) * f
        x = x // base
        f /= base
    return r


def _bucket(p: int) -> str:
    return LOBES[min(p, len(LOBES) - 1)]


class _Path:
    """State of one order's path at a node when it reaches its last interface: the direction i
    toward where the light came from, the shading frame, the outward macro normal (cos g, sin g),
    whether the point is inside, the geometric throughput, the internal length and G1 of i there
    (None: not computed; the interface's exit and its internal reflection share it)."""

    __slots__ = ("i", "frame", "cg", "sg", "inside", "T", "L", "g1")

    def __init__(self, i, frame, cg, sg, inside, T, L, g1=None):
        self.i, self.frame, self.cg, self.sg, self.inside, self.T, self.L = i, frame, cg, sg, inside, T, L
        self.g1 = g1


MAX_ORDER = Option("max_order", int, 4, "highest internal order evaluated (TRRT and above fill the rest lobe)",
                   low=1, high=8)
R_NODES = Option("r_nodes", int, 24, "nodes of R's quadrature, placed about the specular point by the lobe's "
                 "width", low=4, high=1 << 12)
SPACING = Option("spacing", float, 0.5, "node spacing in h for TT and above, in units of beta", low=0.0, high=4.0,
                 low_open=True, plugin=False)
N_MIN = Option("n_min", int, 256, "fewest nodes in h for TT and above", low=4, high=1 << 16, plugin=False)
N_MAX = Option("n_max", int, 2048, "most nodes in h for TT and above (>= n_min)", low=4, high=1 << 16, plugin=False)
STOCHASTIC = Option("stochastic", bool, False, "TT and above on stochastic_nodes nodes, their lattice rotated by "
                    "a pseudo-random shift per incident direction (unbiased; for rendering)")
STOCHASTIC_NODES = Option("stochastic_nodes", int, 16, "nodes for TT and above with stochastic", low=1,
                          high=1 << 16)
ENERGY_COMPENSATION = Option("energy_compensation", bool, False, "Cycles-style compensation of the facets' "
                             "single-scattering loss")
MICROFACETS = Option("microfacets", str, DISTRIBUTIONS[0], "microfacet distribution of the fiber",
                     choices=DISTRIBUTIONS, applies="fiber")

#: |sin theta_i| cells of the sampler's R share (module docstring, "Sampling")
_R_SHARE_SIZE = 33
#: bounds of the R share: neither group is ever starved of samples
_R_SHARE_MIN, _R_SHARE_MAX = 0.05, 0.95
#: width of R's node map in gamma never below this (radians): the map stays finite at tiny beta
_R_SCALE_MIN = 1e-4


class Huang2022(FiberModel):
    """The microfacet fiber model of Huang, Hullin & Hanika 2022 (module docstring).

    Options: ``max_order`` (highest internal order evaluated, default 4), ``r_nodes`` (R's nodes,
    24), ``spacing`` (TT+ node spacing in units of beta, 0.5), ``n_min``/``n_max`` (bounds of the TT+
    node count, 256 / 2048), ``stochastic`` / ``stochastic_nodes`` (False / 16),
    ``energy_compensation`` (False), ``dtype``, ``backend``.
    """

    name = "huang2022"
    sample_dimensions = 3
    elliptical_fibers = True
    oriented = True
    options = (MAX_ORDER, R_NODES, SPACING, N_MIN, N_MAX, STOCHASTIC, STOCHASTIC_NODES, ENERGY_COMPENSATION,
               DTYPE, BACKEND, MICROFACETS)

    def __init__(self, fiber, *, max_order: int = 4, r_nodes: int = 24, spacing: float = 0.5, n_min: int = 256,
                 n_max: int = 2048, stochastic: bool = False, stochastic_nodes: int = 16,
                 energy_compensation: bool = False, dtype: str = "float32", backend: str = "llvm"):
        super().__init__(fiber, dtype=dtype, backend=backend)
        if not fiber.eta > 1.0:
            raise FiberlabError(f"huang2022 needs eta > 1 (a fiber denser than its medium), got {fiber.eta}")
        if not fiber.beta > 0.0:
            raise FiberlabError(f"huang2022 needs beta > 0 (a smooth fiber has no microfacet lobe), got {fiber.beta}")
        self.max_order = MAX_ORDER.check(max_order)
        self.r_nodes = R_NODES.check(r_nodes)
        self.spacing = spacing = SPACING.check(spacing)
        self.n_min = N_MIN.check(n_min)
        self.n_max = N_MAX.check(n_max)
        if self.n_max < self.n_min:
            raise FiberlabError(f"n_max must be >= n_min = {self.n_min}, got {n_max!r}")
        self.stochastic = STOCHASTIC.check(stochastic)
        self.stochastic_nodes = STOCHASTIC_NODES.check(stochastic_nodes)
        self.energy_compensation = ENERGY_COMPENSATION.check(energy_compensation)
        if self.stochastic:
            self.n_nodes = self.stochastic_nodes
        else:
            self.n_nodes = int(min(max(math.ceil(math.pi / (spacing * fiber.beta)), self.n_min), self.n_max))
        # the fiber's numbers as opaque JIT variables: models of other fibers reuse the same kernels
        F, UInt32 = self.Float, self.mod.UInt32
        self._p = dict(beta=dr.opaque(F, fiber.beta), eta=dr.opaque(F, fiber.eta),
                       sin_a=dr.opaque(F, math.sin(fiber.alpha)), cos_a=dr.opaque(F, math.cos(fiber.alpha)),
                       tan_a=dr.opaque(F, math.tan(fiber.alpha)), n=dr.opaque(UInt32, self.n_nodes),
                       inv_n=dr.opaque(F, 1.0 / self.n_nodes), r_n=dr.opaque(UInt32, self.r_nodes),
                       inv_r_n=dr.opaque(F, 1.0 / self.r_nodes),
                       mu=[dr.opaque(F, mu) for mu in fiber.mu_a])
        # the ellipse's a^2 and 1 / a^2, opaque as the fiber's other numbers (None: the circle's formulas)
        a2 = fiber.aspect * fiber.aspect
        self._aspect2 = None if fiber.is_round else (dr.opaque(F, a2), dr.opaque(F, 1.0 / a2))
        self.lobe_names = tuple(dict.fromkeys(_bucket(p) for p in range(self.max_order + 1)))
        self._lattice_table = self._lattice_uniforms()
        self._r_share_table = self._r_shares()
        self._E = None
        if self.energy_compensation:
            self._E = (self._albedo_table(fiber.eta), self._albedo_table(1.0 / fiber.eta))

    def describe(self) -> dict:
        return {"max_order": self.max_order, "r_nodes": self.r_nodes, "spacing": self.spacing,
                "n_nodes": self.n_nodes, "stochastic": int(self.stochastic), "microfacets": self.fiber.microfacets,
                "energy_compensation": int(self.energy_compensation)}

    # -- tables of the construction -------------------------------------------------------------------
    def _lattice_uniforms(self):
        """The internal facets' uniforms u_d(j), node-major (2 max_order per node): the radical
        inverse of j in the d-th prime base (with the nodes' (j + 1/2) / N, a Hammersley set)."""
        UInt32, F64 = self.mod.UInt32, self.mod.Float64
        j = dr.arange(UInt32, self.n_nodes)
        dims = 2 * self.max_order
        cols = []
        for d in range(dims):
            digits = max(1, math.ceil(math.log(max(self.n_nodes, 2)) / math.log(PRIMES[d])) + 1)
            cols.append(np.asarray(radical_inverse(j, PRIMES[d], digits, F64), dtype=np.float64))
        table = np.minimum(np.stack(cols, axis=1).ravel(), _ONE_MINUS)
        return self.Float(table.astype(np.float32 if self.dtype == "float32" else np.float64))

    def _r_shares(self):
        """The sampler's probability of drawing R, on a grid of |sin theta_i|: R's share of a smooth
        fiber's R + TT energy (Fresnel at the untilted normal; TT attenuated along its chord by the
        channels' mean transmittance). Any function of theta_i would give an exact pdf; this one
        keeps the weights near the lobes' albedos."""
        eta, mu = self.fiber.eta, np.asarray(self.fiber.mu_a, dtype=np.float64)
        h = (np.arange(64) + 0.5) / 64 * 2.0 - 1.0
        F64 = self.mod.Float64
        out = []
        for st in np.linspace(0.0, 1.0, _R_SHARE_SIZE):
            ct = math.sqrt(max(1.0 - st * st, 0.0))
            f = np.asarray(fresnel_dielectric(F64(ct * np.sqrt(1.0 - h * h)), eta), dtype=np.float64)
            if ct <= 0.0:
                out.append(_R_SHARE_MAX)
                continue
            eta_p = math.sqrt(eta * eta - st * st) / ct
            cos_tt = math.sqrt(max(1.0 - (st / eta) ** 2, 1e-12))
            chord = 2.0 * np.sqrt(np.maximum(1.0 - (h / eta_p) ** 2, 0.0)) / cos_tt
            e_r = f.mean()
            e_t = ((1.0 - f) ** 2 * np.exp(-np.outer(mu, chord)).mean(axis=0)).mean()
            out.append(min(max(e_r / max(e_r + e_t, 1e-12), _R_SHARE_MIN), _R_SHARE_MAX))
        return self.Float(np.asarray(out, dtype=np.float32 if self.dtype == "float32" else np.float64))

    def _r_share(self, st_i):
        x = dr.clip(dr.abs(st_i), 0.0, 1.0) * (_R_SHARE_SIZE - 1)
        i0 = dr.minimum(self.mod.UInt32(dr.floor(x)), _R_SHARE_SIZE - 2)
        t = x - self.Float(i0)
        return dr.lerp(dr.gather(self.Float, self._r_share_table, i0),
                       dr.gather(self.Float, self._r_share_table, i0 + 1), t)

    # -- energy compensation ------------------------------------------------------------------------
    def _albedo_table(self, eta_t_over_i: float):
        """E(mu) on a uniform grid of mu = |i.n| in [0, 1]: the single-scattering albedo (R + T)
        of a flat interface with these microfacets, by a 256 x 256 midpoint rule over the facets
        (float64, one kernel for the whole table)."""
        F64, UInt32 = self.mod.Float64, self.mod.UInt32
        f = self.fiber
        k = 256
        idx = dr.arange(UInt32, _E_TABLE_SIZE * k * k)
        row = idx // (k * k)
        u1 = (F64(idx % (k * k) // k) + 0.5) / k
        u2 = (F64(idx % k) + 0.5) / k
        mu = dr.maximum(F64(row) / (_E_TABLE_SIZE - 1), 1e-4)
        zero = F64(0.0) * mu
        frame = ((zero, zero, zero + 1.0), (zero + 1.0, zero, zero), (zero, zero + 1.0, zero))
        i = (dr.sqrt(1.0 - mu * mu), zero, mu)
        m = sample_facet(frame, u1, u2, f.beta, f.microfacets)
        c = dot(i, m)
        w = facet_weight(c, mu, m[2], f.beta, f.microfacets)
        fr = fresnel_dielectric(c, eta_t_over_i)
        o_r = reflect(i, m)
        o_t, ok = refract(i, m, 1.0 / eta_t_over_i)
        e = w * (fr * dr.select(o_r[2] > 0.0, smith_g1(o_r[2], f.beta, f.microfacets), 0.0)
                 + (1.0 - fr) * dr.select(ok & (o_t[2] < 0.0), smith_g1(-o_t[2], f.beta, f.microfacets), 0.0))
        out = np.asarray(dr.block_sum(e, k * k), dtype=np.float64) / (k * k)
        return self.Float(np.maximum(out, 1e-3).astype(np.float32 if self.dtype == "float32" else np.float64))

    def _compensation(self, cos_in, inside: bool):
        """1 / E(|i.n_s|) of the event, or 1 without energy compensation."""
        if self._E is None:
            return 1.0
        table = self._E[1 if inside else 0]
        x = dr.clip(cos_in, 0.0, 1.0) * (_E_TABLE_SIZE - 1)
        i0 = dr.minimum(self.mod.UInt32(dr.floor(x)), _E_TABLE_SIZE - 2)
        t = x - self.Float(i0)
        e = dr.lerp(dr.gather(self.Float, table, i0), dr.gather(self.Float, table, i0 + 1), t)
        return 1.0 / e

    # -- geometry of one node ---------------------------------------------------------------------------
    def _visible_half_arc(self, st_i, ct_i, tan_a=None):
        """Half-width of the arc of entry points whose macro and shading normals face w_i:
        cos g > 0 and sin a sin t_i + cos a cos t_i cos g > 0 (``tan_a``: the model's, unless given,
        e.g. in float64)."""
        tan_a = self._p["tan_a"] if tan_a is None else tan_a
        c = -tan_a * st_i / dr.maximum(ct_i, TINY_DENOMINATOR)
        return dr.acos(dr.clip(dr.maximum(c, 0.0), 0.0, 1.0))

    def _section(self, cos_phi, sin_phi):
        """The cross-section in the frame turned by phi_i (module docstring): the circle's formulas
        for a round fiber, which has no orientation."""
        if self._aspect2 is None:
            return Circle
        return RotatedEllipse(cos_phi, sin_phi, *self._aspect2)

    def _orientation(self, phi_i):
        """The section of a fixed orientation phi_i (a number) for :meth:`lobes` and the images
        (opaque: every orientation runs the same kernels)."""
        if self._aspect2 is None:
            return Circle
        F = self.Float
        return self._section(dr.opaque(F, math.cos(phi_i)), dr.opaque(F, math.sin(phi_i)))

    def _shift(self, wi):
        """The lattice's rotation: None (the fixed lattice) or, with ``stochastic``, 1 + 2 max_order
        uniforms hashed from w_i's bits (the node offset, then one per facet dimension)."""
        if not self.stochastic:
            return None
        UInt32 = self.mod.UInt32
        F32 = self.mod.Float32
        key = UInt32(0x2545F491)
        for c, k in zip(wi, (0x9E3779B1, 0x85EBCA77, 0xC2B2AE3D)):
            key = mix32(key ^ (dr.reinterpret_array(UInt32, F32(c)) * k))
        return [self.Float(mix32(key + UInt32(0x27D4EB2F * (d + 1) & 0xFFFFFFFF)) >> 8) * (1.0 / (1 << 24))
                for d in range(1 + 2 * self.max_order)]

    def _node(self, j, gv, shift, section):
        """(weight, cos g, sin g) of node j of the TT+ rule, the midpoint rule in the normal angle g
        over the visible arc [-g_v, g_v] (rotated by the shift's first uniform), weight dh / 2W =
        (1 / 2W) rho cos g dg (the circle: (1/2) cos g dg)."""
        u = (self.Float(j) + 0.5) * self._p["inv_n"]
        if shift is not None:
            u = u + shift[0]
            u = u - dr.floor(u)
        sg, cg = dr.sincos(gv * (2.0 * u - 1.0))
        w = cg * gv * self._p["inv_n"]
        rho = section.radius(cg, sg)
        if rho is not None:
            w = w * rho / section.half_width
        return w, cg, sg

    def _lattice(self, j, d, shift):
        """Uniform d of node j's internal facets (the table's radical inverse, rotated by the shift)."""
        u = dr.gather(self.Float, self._lattice_table, j * (2 * self.max_order) + d)
        if shift is None:
            return u
        u = u + shift[1 + d]
        return dr.minimum(u - dr.floor(u), _ONE_MINUS)

    def _paths(self, j, st_i, ct_i, gv, shift, section):
        """(node weight, [_Path per order 0 ... max_order]) of node j for w_i = (st_i, ct_i, 0)."""
        beta, dist, eta = self._p["beta"], self.fiber.microfacets, self._p["eta"]
        sa, ca = self._p["sin_a"], self._p["cos_a"]
        w, cg, sg = self._node(j, gv, shift, section)
        zero = 0.0 * st_i
        wi = (st_i, ct_i, zero)
        frame = shading_frame(cg, sg, sa, ca, inside=False)
        cos_in = dot(wi, frame[0])
        one = dr.select(cos_in > 0.0, 1.0 + zero, 0.0)
        paths = [_Path(wi, frame, cg, sg, False, one, zero)]
        # entry refraction through a lattice facet
        m = sample_facet(frame, self._lattice(j, 0, shift), self._lattice(j, 1, shift), beta, dist)
        c = dot(wi, m)
        T = one * facet_weight(c, cos_in, dot(m, frame[0]), beta, dist) * self._compensation(cos_in, False)
        d, ok = refract(wi, m, 1.0 / eta)
        cos_on = dot(d, frame[0])
        T = surface_event(T, c, eta, cos_on, beta, dist, transmitted=True, ok=ok)
        T = dr.select(d[1] * cg + d[2] * sg < 0.0, T, 0.0)
        (py, pz), L = section.point(cg, sg), zero
        for p in range(1, self.max_order + 1):
            # chord to the next interface, and the outward normal there
            py, pz, t = section.chord(py, pz, d[1], d[2])
            L = L + t
            ny, nz = section.normal(py, pz)
            frame = shading_frame(ny, nz, sa, ca, inside=True)
            i = (-d[0], -d[1], -d[2])
            cos_in = dot(i, frame[0])
            T = dr.select(cos_in > 0.0, T, 0.0)
            g1 = smith_g1(cos_in, beta, dist)
            paths.append(_Path(i, frame, ny, nz, True, T, L, g1))
            if p == self.max_order:
                break
            # internal reflection through a lattice facet
            m = sample_facet(frame, self._lattice(j, 2 * p, shift), self._lattice(j, 2 * p + 1, shift), beta, dist)
            c = dot(i, m)
            T = T * facet_weight(c, cos_in, dot(m, frame[0]), beta, dist, g1) * self._compensation(cos_in, True)
            d = reflect(i, m)
            cos_on = dot(d, frame[0])
            T = surface_event(T, c, 1.0 / eta, cos_on, beta, dist)
            T = dr.select(d[1] * ny + d[2] * nz < 0.0, T, 0.0)
        return w, paths

    # -- the last event: density of w_o and of the sampler's draw ----------------------------------------
    def _exit(self, path: _Path, wo, want_pdf: bool):
        """(f, q) of an internal path (p >= 1) at its last interface: the photon's density per solid
        angle of refracting out into w_o (f) and the density of the sampler's draw of w_o there (q;
        None unless wanted). R's are in :meth:`_reflection`."""
        beta, dist, eta = self._p["beta"], self.fiber.microfacets, self._p["eta"]
        ns = path.frame[0]
        i = path.i
        cos_in = dot(i, ns)
        cos_on = dot(wo, ns)
        out = wo[1] * path.cg + wo[2] * path.sg > 0.0
        m = half_vector_refraction(i, wo, eta, 1.0)
        c = dot(i, m)
        cos_m = dot(m, ns)
        jac = jacobian_refraction(i, wo, m, eta, 1.0)
        ok = (c > 0.0) & (dot(wo, m) < 0.0) & (cos_m > 0.0)
        tr = 1.0 - fresnel_dielectric(c, 1.0 / eta)
        dens = scattered_density(cos_in, dr.maximum(-cos_on, 0.0), c, cos_m, beta, dist, tr, jac, path.g1)
        dens = dr.select(ok & (cos_on < 0.0) & out, dens, 0.0)
        q = None
        if want_pdf:
            # the draw refracts through its visible facet m, or reflects where m totally reflects
            h = half_vector_reflection(i, wo)
            c_h = dot(i, h)
            trapped = 1.0 + eta * eta * (c_h * c_h - 1.0) < 0.0
            q = (dr.select(ok, visible_density(cos_in, c, cos_m, beta, dist, path.g1) * jac, 0.0)
                 + dr.select(trapped, visible_density(cos_in, c_h, dot(h, ns), beta, dist, path.g1)
                             * jacobian_reflection(wo, h), 0.0))
        return dens * self._compensation(cos_in, True), q

    def _draw_last(self, path: _Path, u1, u2):
        """The sampler's direction at the path's last interface: a facet m visible from i
        (microfacets.sample_visible) reflects (R) or refracts the path out (reflecting where m
        totally reflects)."""
        m = sample_visible_facet(path.frame, path.i, u1, u2, self._p["beta"], self.fiber.microfacets)
        o_r = reflect(path.i, m)
        if not path.inside:
            return o_r
        o_t, ok = refract(path.i, m, self._p["eta"])
        return tuple(dr.select(ok, o_t[k], o_r[k]) for k in range(3))

    # -- the sums: R about its specular point, TT and above over the nodes ---------------------------------
    def _channels(self, T, L):
        """T exp(-mu_a L) per channel."""
        return [T if mu == 0.0 else T * dr.exp(-op * L) for mu, op in zip(self.fiber.mu_a, self._p["mu"])]

    def _visible_offsets(self, gv, section):
        """(middle, half-width) of the offsets h of the visible arc's points (the circle: 0, sin g_v):
        the range R's draw is uniform over."""
        sv, cv = dr.sincos(gv)
        lo, hi = section.point(cv, -sv)[1], section.point(cv, sv)[1]
        return 0.5 * (lo + hi), 0.5 * (hi - lo)

    def _r_integrand(self, wi, wo, h, c, fr, jac, cg, sg, sa, ca, beta):
        """R at the entry point (cos g, sin g): (f, facing, cos_in, cos_m, G1(w_i)) with f the
        density of leaving into w_o there (zero where the point, the facet or w_o is on the wrong
        side); h, c = w_i.h, fr and jac are R's half vector, Fresnel factor and Jacobian, which do
        not depend on g. The one formula of R's integrand, for the node map and its reference."""
        dist = self.fiber.microfacets
        ns = (sa + 0.0 * cg, ca * cg, ca * sg)
        cos_in, cos_on, cos_m = dot(wi, ns), dot(wo, ns), dot(h, ns)
        facing = (cos_in > 0.0) & (cg > 0.0)
        g1 = smith_g1(cos_in, beta, dist)
        dens = scattered_density(cos_in, dr.maximum(cos_on, 0.0), c, cos_m, beta, dist, fr, jac, g1)
        ok = facing & (c > 0.0) & (cos_m > 0.0) & (cos_on > 0.0) & (wo[1] * cg + wo[2] * sg > 0.0)
        return dr.select(ok, dens, 0.0), facing, cos_in, cos_m, g1

    def _reflection(self, st_i, ct_i, gv, wo, want_pdf: bool, section):
        """(R per channel, the R draw's density or None): S_R = int (1 / 2W) rho cos g f_R(w_o | g) dg
        over the visible arc (the circle: W = rho = 1), by r_nodes midpoints in t of g = g* + s tan t, with g* the point whose shading
        normal is nearest R's half vector and s the lobe's width in g, (2 / (k cos a rho))^(1/2) (k =
        d ln D / d cos at c0, the largest h.n_s; rho = |h_yz|): where D(h.n_s) falls by 1/e
        (Beckmann: ~ beta (c0^3 / (cos a rho))^(1/2); GGX widens where c0 is small). The nodes gather
        where the lobe is and the map's Cauchy tails cover GGX's; the half vector, Fresnel factor and
        Jacobian do not depend on g. The draw's density (h uniform over the visible points' offsets
        [h_mid - h_half, h_mid + h_half], a visible facet) is the same integral of
        (1 / (2 h_half)) rho cos g D_i(h) J."""
        F = self.Float
        beta, dist, eta = self._p["beta"], self.fiber.microfacets, self._p["eta"]
        sa, ca = self._p["sin_a"], self._p["cos_a"]
        zero = 0.0 * st_i
        wi = (st_i + zero, ct_i + zero, zero)
        h = half_vector_reflection(wi, wo)
        c = dot(wi, h)
        jac = jacobian_reflection(wo, h)
        fr = fresnel_dielectric(c, eta)
        rho = dr.sqrt(dr.maximum(h[1] * h[1] + h[2] * h[2], 0.0))
        g_star = dr.atan2(h[2], h[1])
        # D(h.n_s(g)) ~ D(c0) exp(-k (c0 - h.n_s)) with h.n_s ~ c0 - cos a rho (g - g*)^2 / 2 near g*:
        # it falls by 1/e at |g - g*| = (2 / (k cos a rho))^(1/2)
        c0 = dr.maximum(h[0] * sa + ca * rho, 1e-3)
        k = dr.maximum(ndf_log_derivative(c0, beta, dist), 1e-3)
        s = dr.clip(dr.sqrt(2.0 / (k * dr.maximum(ca * rho, 1e-3))), _R_SCALE_MIN, 2.0)
        t_lo = dr.atan((-gv - g_star) / s)
        dt = (dr.atan((gv - g_star) / s) - t_lo) * self._p["inv_r_n"]
        norm = 0.5 / dr.maximum(self._visible_offsets(gv, section)[1], TINY_DENOMINATOR)
        half = 0.5 / section.half_width
        n_mu = len(self.fiber.mu_a)
        n = max(dr.width(st_i), dr.width(wo[0]))

        def body(k, S, q):
            x = dr.tan(t_lo + (F(k) + 0.5) * dt)
            g = g_star + s * x
            sg, cg = dr.sincos(g)
            weight = dt * s * (1.0 + x * x) * cg
            rho = section.radius(cg, sg)
            if rho is not None:
                weight = weight * rho
            dens, facing, cos_in, cos_m, g1 = self._r_integrand(wi, wo, h, c, fr, jac, cg, sg, sa, ca, beta)
            S = S + half * weight * dens * self._compensation(cos_in, False)
            if want_pdf:
                q = q + dr.select(facing, weight * visible_density(cos_in, c, cos_m, beta, dist, g1), 0.0)
            return k + 1, S, q

        _, S, q = dr.while_loop((dr.zeros(self.mod.UInt32, n), dr.zeros(F, n), dr.zeros(F, n)),
                                lambda k, S, q: k < self._p["r_n"], body, label="fiberlab.huang2022.r")
        return [S] * n_mu, (q * norm * jac if want_pdf else None)

    def reflection_reference(self, theta_i: float, wo, nodes: int = 8192, phi_i: float = 0.0) -> np.ndarray:
        """S_R (first channel; R does not absorb) at w_i = (sin theta_i, cos theta_i, 0) and the
        directions ``wo`` (3, n), both in the frame turned by ``phi_i`` (an elliptical fiber's
        orientation), by the plain midpoint rule in g on ``nodes`` nodes over the visible arc,
        float64: the converged reference that R's node map is measured against (tests,
        scripts/huang2022_r_rule.py)."""
        F64, UInt32 = self.mod.Float64, self.mod.UInt32
        f = self.fiber
        st, ct = math.sin(theta_i), math.cos(theta_i)
        sa, ca = math.sin(f.alpha), math.cos(f.alpha)
        gv = self._visible_half_arc(F64(st), F64(ct), math.tan(f.alpha))
        wo = np.asarray(wo, dtype=np.float64)
        lane = dr.arange(UInt32, wo.shape[1] * nodes)
        g = gv * (-1.0 + (2.0 * F64(lane % nodes) + 1.0) / nodes)
        o = tuple(dr.gather(F64, F64(c), lane // nodes) for c in wo)
        sg, cg = dr.sincos(g)
        i = (st + 0.0 * g, ct + 0.0 * g, 0.0 * g)
        h = half_vector_reflection(i, o)
        c = dot(i, h)
        dens = self._r_integrand(i, o, h, c, fresnel_dielectric(c, f.eta), jacobian_reflection(o, h), cg, sg,
                                 sa, ca, f.beta)[0]
        vals = 0.5 * cg * dens * (2.0 * gv / nodes)
        if not f.is_round:
            a2 = f.aspect * f.aspect
            section = RotatedEllipse(math.cos(phi_i), math.sin(phi_i), a2, 1.0 / a2)
            vals = vals * section.radius(cg, sg) / section.half_width
        return np.asarray(dr.block_sum(vals, nodes), dtype=np.float64)

    def _transmission(self, st_i, ct_i, gv, wo, shift, want_pdf: bool, section):
        """({lobe: [S per channel]} of TT and above, the T draw's density or None): S_p = sum_j w_j
        T_jp f_jp(w_o) over the nodes; the draw's density sum_j (1/N) sum_p P(p|j) q_jp(w_o) with
        P(p|j) = T_jp / sum_q T_jq (channel means)."""
        F, UInt32 = self.Float, self.mod.UInt32
        n = max(dr.width(st_i), dr.width(wo[0]))
        lobes = [lobe for lobe in self.lobe_names if lobe != LOBES[0]]
        n_mu = len(self.fiber.mu_a)
        n_acc = len(lobes) * n_mu
        state = (dr.zeros(UInt32, n),) + tuple(dr.zeros(F, n) for _ in range(n_acc + 1))

        def body(j, *acc):
            acc = list(acc)
            w, paths = self._paths(j, st_i, ct_i, gv, shift, section)
            tbar, qs = [], []
            for p, path in enumerate(paths[1:], start=1):
                dens, q = self._exit(path, wo, want_pdf)
                b = lobes.index(_bucket(p))
                chans = self._channels(path.T, path.L)
                for c in range(n_mu):
                    acc[b * n_mu + c] = acc[b * n_mu + c] + w * chans[c] * dens
                if want_pdf:
                    tbar.append(sum(chans))
                    qs.append(q)
            if want_pdf:
                tot = sum(tbar)
                mix = sum(t * q for t, q in zip(tbar, qs))
                acc[n_acc] = acc[n_acc] + dr.select(tot > 0.0, mix / dr.maximum(tot, TINY_DENOMINATOR), 0.0)
            return (j + 1,) + tuple(acc)

        out = dr.while_loop(state, lambda j, *acc: j < self._p["n"], body, label="fiberlab.huang2022.t")
        acc = out[1:]
        S = {lobe: [acc[b * n_mu + c] for c in range(n_mu)] for b, lobe in enumerate(lobes)}
        return S, (acc[n_acc] * self._p["inv_n"] if want_pdf else None)

    def _accumulate(self, st_i, ct_i, wo, shift, want_pdf: bool, section):
        """({lobe: [S per channel]}, pdf or None) at w_i = (st_i, ct_i, 0) and w_o (both in the
        frame turned by phi_i, where ``section`` is the cross-section): pdf = c_R q_R + (1 - c_R) q_T,
        c_R the sampler's R share."""
        gv = self._visible_half_arc(st_i, ct_i)
        R, q_r = self._reflection(st_i, ct_i, gv, wo, want_pdf, section)
        S, q_t = self._transmission(st_i, ct_i, gv, wo, shift, want_pdf, section)
        S = {LOBES[0]: R, **S}
        pdf = None
        if want_pdf:
            c_r = self._r_share(st_i)
            pdf = c_r * q_r + (1.0 - c_r) * q_t
        return S, pdf

    # -- the suite's image: each node's last event integrated over the bins ---------------------------
    def image_bins(self, theta_i: float, resolution=(400, 100), supersample: int = 3, phi_i=0.0):
        """The bin averages of S on the simulator's grid (:meth:`FiberModel.image_bins`), with the last
        event integrated over each bin instead of evaluated at ``supersample``^2 points per bin;
        ``phi_i`` orients an elliptical fiber (a number, or "uniform": :meth:`orientations`, each
        with the whole facet budget: a sixteenth each left R's image noisier than a 10^7-ray
        simulation, docs/huang2022.md §1.1).

        S_p = sum_j w_j T_jp f_jp(w_o), and f_jp is the density of the direction in which the last
        facet sends the path's photon. So the bin average of S_p is sum_j w_j T_jp P_jp(bin) / Omega_bin,
        with P_jp(bin) the probability that the last event leaves into the bin: at every node, a
        stratified set of facets m ~ D(m)|m.n_s| (IMAGE_FACETS_PER_ORDER / N of them, more for wide
        lobes; a Cranley-Patterson shift per node) is scattered exactly as the simulator scatters
        (facet weight, the Fresnel factor of the event, G1 of the scattered ray, the side
        conditions) and tallied in the bin it leaves into. The nodes and the internal facets are the
        model's own, so this is the same model; the error is the facet set's (docs/huang2022.md
        §6.1: below a 1e7-ray simulation's noise). The cost does not grow with the image's
        sub-sampling (``supersample`` is not used)."""
        theta_i, g, _, _ = self.image_grid(theta_i, resolution, 1, phi_i)
        nodes = self.orientations(phi_i)
        S = sum(w * self._bins_at(theta_i, g, phi) for phi, w in nodes)
        return self._oriented(self.image_dataset(S, g, theta_i), phi_i)

    def _bins_at(self, theta_i: float, g, phi_i: float) -> np.ndarray:
        """:meth:`image_bins`' S (lobe, mu_a, theta_o, phi) at one orientation."""
        F, UInt32 = self.Float, self.mod.UInt32
        n_nodes = self.n_nodes
        section = self._orientation(phi_i)
        facets = min(IMAGE_FACETS_PER_ORDER * max(1.0, self.fiber.beta / IMAGE_FACETS_BETA), IMAGE_FACETS_MAX)
        side = max(1, int(math.ceil(math.sqrt(facets / n_nodes))))
        per_node = side * side
        # the paths up to their last interface, once per node
        st_i, ct_i = F(math.sin(theta_i)), F(math.cos(theta_i))
        gv = self._visible_half_arc(st_i, ct_i)
        w, paths = self._paths(dr.arange(UInt32, n_nodes), st_i, ct_i, gv, self._shift((st_i, ct_i, F(0.0))), section)
        # every lane one (node, facet cell): stratified facet uniforms, shifted per node by the R2
        # sequence so that the nodes' facet sets do not repeat one another
        lane = dr.arange(UInt32, n_nodes * per_node)
        j = lane // per_node
        cell = lane % per_node
        jf = F(j)
        v1 = (F(cell // side) + jf * _R2[0]) * (1.0 / side)
        v2 = (F(cell % side) + jf * _R2[1]) * (1.0 / side)
        u1 = dr.minimum(v1 - dr.floor(v1), _ONE_MINUS)
        u2 = dr.minimum(v2 - dr.floor(v2), _ONE_MINUS)
        n_mu = len(self.fiber.mu_a)
        n_bins = g.n_theta * g.n_phi
        S = np.zeros((len(LOBES), n_mu, g.n_theta, g.n_phi))
        inv_omega = 1.0 / (g.solid_angle[:, None] * per_node)
        node = np.arange(n_nodes * per_node) // per_node
        for p, path in enumerate(paths):
            node_T = dr.zeros(F, n_nodes) + w * path.T
            node_L = dr.zeros(F, n_nodes) + path.L
            state = [node_T, node_L, path.cg + 0.0 * node_T, path.sg + 0.0 * node_T,
                     *(c + 0.0 * node_T for c in path.i), *(c + 0.0 * node_T for v in path.frame for c in v)]
            dr.eval(state)
            at = [dr.gather(F, x, j) for x in state]
            lane_path = _Path(tuple(at[4:7]), (tuple(at[7:10]), tuple(at[10:13]), tuple(at[13:16])),
                              at[2], at[3], path.inside, at[0], at[1])
            o, weight = self._scatter_last(lane_path, u1, u2)
            weight = weight * lane_path.T
            binned = bin_index(o, g, UInt32)
            dr.eval(binned, weight)
            base = np.asarray(weight, dtype=np.float64)
            keep = base > 0.0
            # H[j, bin]: node j's photons leaving into the bin; the channels differ by exp(-mu_a L_j)
            # (lanes are node-major, so the rows need no sorting; duplicate bins add up in products)
            indptr = np.concatenate(([0], np.cumsum(np.bincount(node[keep], minlength=n_nodes))))
            H = sparse.csr_matrix((base[keep], np.asarray(binned, dtype=np.int32)[keep], indptr),
                                  shape=(n_nodes, n_bins))
            li = LOBES.index(_bucket(p))
            if path.inside:
                A = np.exp(-np.outer(self.fiber.mu_a, np.asarray(node_L, dtype=np.float64)))
                hist = (H.T @ A.T).T                             # (channel, bin)
            else:
                hist = np.broadcast_to(np.ones(n_nodes) @ H, (n_mu, n_bins))
            S[li] += hist.reshape(n_mu, g.n_theta, g.n_phi) * inv_omega
        return S

    def _scatter_last(self, path: _Path, u1, u2):
        """(w_o, weight): the path's photon scattered at its last interface through the facet drawn
        from (u1, u2), with the simulator's weight of leaving there (facet weight x Fresnel factor of
        the event x G1 of the scattered ray; 0 where it does not leave the fiber)."""
        beta, dist, eta = self._p["beta"], self.fiber.microfacets, self._p["eta"]
        ns = path.frame[0]
        i = path.i
        cos_in = dot(i, ns)
        m = sample_facet(path.frame, u1, u2, beta, dist)
        c = dot(i, m)
        weight = facet_weight(c, cos_in, dot(m, ns), beta, dist) * self._compensation(cos_in, path.inside)
        if not path.inside:
            o = reflect(i, m)
            cos_on = dot(o, ns)
            weight = surface_event(weight, c, eta, cos_on, beta, dist)
        else:
            o, ok = refract(i, m, eta)
            cos_on = dot(o, ns)
            weight = surface_event(weight, c, 1.0 / eta, cos_on, beta, dist, transmitted=True, ok=ok)
        out = o[1] * path.cg + o[2] * path.sg > 0.0
        weight = dr.select(out & (cos_in > 0.0), weight, 0.0)
        return o, weight

    # -- the FiberModel interface ------------------------------------------------------------------------
    def orientations(self, phi_i) -> list[tuple[float, float]]:
        """(phi_i, weight) of the orientations an image at ``phi_i`` averages: the one given (the
        circle: 0, it has none), or for "uniform" the twisting fiber's ORIENTATION_NODES midpoints
        over [0, pi) weighted by the width W(phi_i) each intercepts (weights summing to 1)."""
        phi_i = check_phi_i(phi_i)
        if self.fiber.is_round:
            return [(0.0, 1.0)]
        if phi_i != UNIFORM_ORIENTATION:
            return [(phi_i, 1.0)]
        phis = (np.arange(ORIENTATION_NODES) + 0.5) * (math.pi / ORIENTATION_NODES)
        F64 = self.mod.Float64
        w = np.asarray(projected_width(F64(np.sin(phis)), F64(np.cos(phis)), self.fiber.aspect ** 2), dtype=np.float64)
        return list(zip(phis.tolist(), (w / w.sum()).tolist()))

    def _oriented(self, ds, phi_i):
        """The image with its orientation recorded (an elliptical fiber's)."""
        if not self.fiber.is_round:
            phi_i = check_phi_i(phi_i)
            ds.attrs["phi_i"] = phi_i if isinstance(phi_i, str) else float(phi_i)
        return ds

    def lobes(self, theta_i, theta_o, phi, phi_i=0.0):
        """:meth:`FiberModel.lobes`; ``phi_i`` orients an elliptical fiber (a number, or "uniform")."""
        st_i, ct_i = dr.sincos(theta_i)
        wo = direction(theta_o, phi)
        shift = self._shift((st_i, ct_i, 0.0 * st_i))
        out = None
        for phi_k, w in self.orientations(phi_i):
            S, _ = self._accumulate(st_i, ct_i, wo, shift, False, self._orientation(phi_k))
            if out is None and w == 1.0:
                return S
            # one orientation per kernel, its weight opaque: the twisting fiber's 16 orientations run
            # one compiled kernel 16 times instead of compiling one with 16 copies of the node loops
            w = dr.opaque(self.Float, w)
            out = {lobe: [w * c for c in chans] if out is None else [a + w * c for a, c in zip(out[lobe], chans)]
                   for lobe, chans in S.items()}
            dr.eval(out)
        return out

    def image(self, theta_i: float, resolution=(400, 100), supersample: int = 3, phi_i=0.0):
        """:meth:`FiberModel.image` at the orientation ``phi_i`` of an elliptical fiber."""
        theta_i, g, th, ph = self.image_grid(theta_i, resolution, supersample, phi_i)
        TH, PH = sub_sample_points(self.Float, th, ph)
        vals = self.lobes(dr.opaque(self.Float, theta_i, dr.width(TH)), TH, PH, phi_i=phi_i)
        return self._oriented(self.image_from_values(vals, g, th.shape[1], theta_i), phi_i)

    def _rotated(self, wi, wo):
        """(st_i, ct_i, w_o rotated by -phi_i about the axis, cos phi_i, sin phi_i)."""
        F = self.Float
        wi = tuple(F(c) for c in wi)
        ct_i = dr.sqrt(dr.maximum(wi[1] * wi[1] + wi[2] * wi[2], 0.0))
        inv = 1.0 / dr.maximum(ct_i, TINY_DENOMINATOR)
        cp = dr.select(ct_i > 0.0, wi[1] * inv, 1.0)
        sp = dr.select(ct_i > 0.0, wi[2] * inv, 0.0)
        if wo is None:
            return wi[0], ct_i, None, cp, sp
        wo = tuple(F(c) for c in wo)
        return wi[0], ct_i, (wo[0], cp * wo[1] + sp * wo[2], -sp * wo[1] + cp * wo[2]), cp, sp

    @public_call
    def eval(self, wi, wo):
        st_i, ct_i, wo_r, cp, sp = self._rotated(wi, wo)
        S, _ = self._accumulate(st_i, ct_i, wo_r, self._shift(wi), False, self._section(cp, sp))
        return _sum(S)

    @public_call
    def eval_and_pdf(self, wi, wo):
        st_i, ct_i, wo_r, cp, sp = self._rotated(wi, wo)
        S, pdf = self._accumulate(st_i, ct_i, wo_r, self._shift(wi), True, self._section(cp, sp))
        return _sum(S), pdf

    @public_call
    def pdf(self, wi, wo):
        return self.eval_and_pdf(wi, wo)[1]

    @public_call
    def sample(self, wi, u):
        """O(1) in the node count: u0 picks R (probability c_R) or the rest and, rescaled, R's offset
        h uniform over the visible arc, or a node j uniformly and then an order p >= 1 with
        probability T_jp / sum_q T_jq; u1, u2 draw the last facet visible from the path's direction
        (module docstring, "Sampling")."""
        F, UInt32 = self.Float, self.mod.UInt32
        if len(u) != self.sample_dimensions:
            raise FiberlabError(f"huang2022 samples with {self.sample_dimensions} uniforms, got {len(u)}")
        u = [F(x) for x in u]
        st_i, ct_i, _, cp, sp = self._rotated(wi, None)
        n = max(dr.width(u[0]), dr.width(st_i))
        st_i, ct_i = st_i + dr.zeros(F, n), ct_i + dr.zeros(F, n)
        section = self._section(cp, sp)
        gv = self._visible_half_arc(st_i, ct_i)
        sv = dr.sin(gv)
        c_r = self._r_share(st_i)
        pick_r = u[0] < c_r
        v = dr.minimum(dr.select(pick_r, u[0] / c_r, (u[0] - c_r) / (1.0 - c_r)), _ONE_MINUS)
        # R: the entry point's offset h uniform over the visible points', a visible facet there
        h_mid, h_half = self._visible_offsets(gv, section)
        cg, sg = section.normal(*section.front_point(h_mid + (2.0 * v - 1.0) * h_half))
        wi_r = (st_i, ct_i, 0.0 * st_i)
        frame = shading_frame(cg, sg, self._p["sin_a"], self._p["cos_a"], inside=False)
        o_r = self._draw_last(_Path(wi_r, frame, cg, sg, False, None, None), u[1], u[2])
        # the rest: node j, then the order by its throughput
        x = v * self.n_nodes
        j = dr.minimum(UInt32(x), self.n_nodes - 1)
        target = dr.clip(x - F(j), 0.0, 1.0)
        _, paths = self._paths(j, st_i, ct_i, gv, self._shift(wi), section)
        tbar = [sum(self._channels(path.T, path.L)) for path in paths[1:]]
        tot = sum(tbar)
        target = target * tot
        o = list(o_r)
        cum, found = 0.0 * tot, pick_r
        for path, t in zip(paths[1:], tbar):
            cum = cum + t
            hit = ~found & ((cum > target) | (cum >= tot)) & (t > 0.0)
            op = self._draw_last(path, u[1], u[2])
            o = [dr.select(hit, op[k], o[k]) for k in range(3)]
            found = found | hit
        valid = found & (sv > 0.0)
        # back to the caller's frame (rotation by +phi_i about the axis)
        wo = (o[0], cp * o[1] - sp * o[2], sp * o[1] + cp * o[2])
        S, pdf = self.eval_and_pdf(wi, wo)
        ok = valid & (pdf > 0.0)
        nan = dr.nan
        wo = tuple(dr.select(valid, c, nan) for c in wo)
        weight = [dr.select(ok, s / dr.maximum(pdf, TINY_DENOMINATOR), 0.0) for s in S]
        return wo, weight, dr.select(ok, pdf, 0.0)


def _sum(S: dict) -> list:
    total = None
    for chans in S.values():
        total = list(chans) if total is None else [a + b for a, b in zip(total, chans)]
    return total
