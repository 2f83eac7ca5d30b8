"""Huang, Hullin & Hanika 2022, "A Microfacet-based Hair Scattering Model" (CGF 41(4), EGSR),
as a deterministic far-field model on the simulator's physics (docs/huang2022.md).

The fiber is the simulator's: a unit circle cross-section whose surface carries microfacets
(Beckmann or GGX, width beta) around the shading normal tilted by alpha toward +x; at every
interface a photon meets a facet m drawn from D(m)|m.n_s|, reflects with probability F(i.m),
is masked and shadowed by Smith's separable G1(i) G1(o), and must leave the macro surface on the
chosen side; inside, it is absorbed with exp(-mu_a L) along the exact chords. The far-field S
averages the offset h over [-1, 1].

The model is a fixed quadrature of that process over the offset and the microfacets, with the
*last* interface evaluated analytically for the requested exit direction:

* **nodes**: N midpoints gamma_j of the visible arc of entry points (the macro and the shading
  normal both face w_i), with weight (1/2) cos gamma_j d gamma (dh = cos gamma d gamma);
* **internal events**: order p's path at node j draws its first p facets (the entry refraction
  and p - 1 internal reflections) from the uniforms u_d(j) = radical inverse of j in the d-th
  prime base (with gamma_j, a Hammersley point set), mapped by ``microfacets.sample_slope``,
  weighted exactly as the
  simulator weights them (:func:`~fiberlab.lobes.rough_interface.facet_weight`, Fresnel, G1 of
  the scattered ray, the side conditions): the throughput T_jp(mu_a) up to the last interface;
* **last event**: the facet that sends the path into w_o is fixed by the (generalised) half
  vector, and the photon's density per solid angle there is Walter's BSDF times |o.n_s|
  (:func:`~fiberlab.lobes.rough_interface.scattered_density`):

      S_p(w_i, w_o) = sum_j w_j T_jp f_jp(w_o).

R (p = 0) has no internal event: its nodes are a midpoint rule in gamma of the exact R integral.
N = clip(ceil(pi / (spacing beta)), n_min, n_max): the node spacing follows the width of the
microfacet lobe (Cycles uses 0.7-0.8 beta; docs/huang2022.md measures the error against a
converged reference). Orders above ``max_order`` are not evaluated (their energy is measured in
the doc); orders 4 ... max_order are the ``rest`` lobe.

**Sampling** draws a node and an order with probability P_jp proportional to w_j T_jp (channel
mean), then the last facet from D(m)|m.n_s| and reflects or refracts w_i's path through it. The
density of w_o is the mixture

      pdf(w_o) = sum_jp P_jp D(m_jp)(m_jp . n_s) |d omega_m / d omega_o|,

evaluated exactly by the same loop as S, so weight = S / pdf. Where the drawn facet lets no light
out (i.m <= 0, total internal reflection) the draw reflects about it (back into the fiber, where
S = 0), and the pdf has that term too, so it integrates to 1. Only an incidence that sees no
surface at all (the visible arc is empty) gives no sample: a NaN direction, weight and pdf 0.

**Energy compensation** (``energy_compensation=True``, off by default) divides every interface
event by the directional albedo E(|i.n_s|) of a flat interface with the same microfacets
(reflection plus transmission, single scattering), as Cycles does with its tabulated glass
albedo: the energy the single-scattering microfacet model loses to masking and shadowing is put
back, as a stand-in for multiple scattering between facets. The simulator is single-scattering,
so comparisons with it use the default.

The elliptical cross-section of the paper is not implemented (docs/huang2022.md says why).
"""
from __future__ import annotations

import math

import drjit as dr
import numpy as np
from scipy import sparse

from ..errors import FiberlabError
from ..frame import direction
from ..grid import LOBES, bin_index
from ..lobes.rough_interface import (dot, facet_weight, half_vector_reflection, half_vector_refraction,
                                     jacobian_reflection, jacobian_refraction, reflect, refract, sample_facet,
                                     scattered_density, shading_frame, surface_event)
from ..microfacets import DISTRIBUTIONS, ndf, smith_g1
from ..optics import fresnel_dielectric
from ..special import TINY_DENOMINATOR
from ..jit_inputs import public_call
from .base import BACKEND, DTYPE, FiberModel
from .options import Option

__all__ = ["Huang2022", "radical_inverse", "PRIMES"]

#: floor on the squared cross-section component of an internal direction (as the simulator's)
_MIN_CROSS_SECTION2 = 1e-12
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
    whether the point is inside, the geometric throughput and the internal length."""

    __slots__ = ("i", "frame", "cg", "sg", "inside", "T", "L")

    def __init__(self, i, frame, cg, sg, inside, T, L):
        self.i, self.frame, self.cg, self.sg, self.inside, self.T, self.L = i, frame, cg, sg, inside, T, L


MAX_ORDER = Option("max_order", int, 4, "highest internal order evaluated (TRRT and above fill the rest lobe)",
                   low=1, high=8)
SPACING = Option("spacing", float, 0.5, "node spacing in h in units of beta", low=0.0, high=4.0, low_open=True,
                 plugin=False)
N_MIN = Option("n_min", int, 256, "fewest quadrature nodes in h", low=4, high=1 << 16, plugin=False)
N_MAX = Option("n_max", int, 2048, "most quadrature nodes in h (>= n_min)", low=4, high=1 << 16, plugin=False)
ENERGY_COMPENSATION = Option("energy_compensation", bool, False, "Cycles-style compensation of the facets' "
                             "single-scattering loss")
MICROFACETS = Option("microfacets", str, DISTRIBUTIONS[0], "microfacet distribution of the fiber",
                     choices=DISTRIBUTIONS, applies="fiber")


class Huang2022(FiberModel):
    """The microfacet fiber model of Huang, Hullin & Hanika 2022 (module docstring).

    Options: ``max_order`` (highest internal order evaluated, default 4), ``spacing`` (node spacing
    in units of beta, default 0.5), ``n_min``/``n_max`` (bounds of the node count, 256 / 2048),
    ``energy_compensation`` (default False), ``dtype``, ``backend``.
    """

    name = "huang2022"
    sample_dimensions = 3
    options = (MAX_ORDER, SPACING, N_MIN, N_MAX, ENERGY_COMPENSATION, DTYPE, BACKEND, MICROFACETS)

    def __init__(self, fiber, *, max_order: int = 4, spacing: float = 0.5, n_min: int = 256, n_max: int = 2048,
                 energy_compensation: bool = False, dtype: str = "float32", backend: str = "llvm"):
        super().__init__(fiber, dtype=dtype, backend=backend)
        if not fiber.eta > 1.0:
            raise FiberlabError(f"huang2022 needs eta > 1 (a fiber denser than its medium), got {fiber.eta}")
        if not fiber.beta > 0.0:
            raise FiberlabError(f"huang2022 needs beta > 0 (a smooth fiber has no microfacet lobe), got {fiber.beta}")
        self.max_order = MAX_ORDER.check(max_order)
        self.spacing = spacing = SPACING.check(spacing)
        self.n_min = N_MIN.check(n_min)
        self.n_max = N_MAX.check(n_max)
        if self.n_max < self.n_min:
            raise FiberlabError(f"n_max must be >= n_min = {self.n_min}, got {n_max!r}")
        self.energy_compensation = ENERGY_COMPENSATION.check(energy_compensation)
        self.n_nodes = int(min(max(math.ceil(math.pi / (spacing * fiber.beta)), self.n_min), self.n_max))
        # digits of the radical inverses: enough for every node index
        self._digits = [max(1, math.ceil(math.log(self.n_max) / math.log(b)) + 1) for b in PRIMES]
        # the fiber's numbers as opaque JIT variables: models of other fibers reuse the same kernels
        F, UInt32 = self.Float, self.mod.UInt32
        self._p = dict(beta=dr.opaque(F, fiber.beta), eta=dr.opaque(F, fiber.eta),
                       sin_a=dr.opaque(F, math.sin(fiber.alpha)), cos_a=dr.opaque(F, math.cos(fiber.alpha)),
                       tan_a=dr.opaque(F, math.tan(fiber.alpha)), n=dr.opaque(UInt32, self.n_nodes),
                       inv_n=dr.opaque(F, 1.0 / self.n_nodes),
                       mu=[dr.opaque(F, mu) for mu in fiber.mu_a])
        self.lobe_names = tuple(dict.fromkeys(_bucket(p) for p in range(self.max_order + 1)))
        self._E = None
        if self.energy_compensation:
            self._E = (self._albedo_table(fiber.eta), self._albedo_table(1.0 / fiber.eta))

    def describe(self) -> dict:
        return {"max_order": self.max_order, "spacing": self.spacing, "n_nodes": self.n_nodes,
                "microfacets": self.fiber.microfacets, "energy_compensation": int(self.energy_compensation)}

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
    def _visible_half_arc(self, st_i, ct_i):
        """Half-width of the arc of entry points whose macro and shading normals face w_i:
        cos g > 0 and sin a sin t_i + cos a cos t_i cos g > 0."""
        c = -self._p["tan_a"] * st_i / dr.maximum(ct_i, TINY_DENOMINATOR)
        return dr.acos(dr.clip(dr.maximum(c, 0.0), 0.0, 1.0))

    def _node(self, j, gv):
        """(weight, cos g, sin g) of node j on the visible arc [-gv, gv]."""
        g = gv * (-1.0 + (2.0 * self.Float(j) + 1.0) * self._p["inv_n"])
        sg, cg = dr.sincos(g)
        return cg * gv * self._p["inv_n"], cg, sg

    def _lattice(self, j, d):
        """Uniform d of node j: the radical inverse of j in the d-th prime base (with gamma_j =
        (j + 1/2) / N these are the nodes of a Hammersley point set)."""
        return radical_inverse(j, PRIMES[d], self._digits[d], self.Float)

    def _paths(self, j, st_i, ct_i, gv):
        """(node weight, [_Path per order 0 ... max_order]) of node j for w_i = (st_i, ct_i, 0)."""
        beta, dist, eta = self._p["beta"], self.fiber.microfacets, self._p["eta"]
        sa, ca = self._p["sin_a"], self._p["cos_a"]
        w, cg, sg = self._node(j, gv)
        zero = 0.0 * st_i
        wi = (st_i, ct_i, zero)
        frame = shading_frame(cg, sg, sa, ca, inside=False)
        cos_in = dot(wi, frame[0])
        one = dr.select(cos_in > 0.0, 1.0 + zero, 0.0)
        paths = [_Path(wi, frame, cg, sg, False, one, zero)]
        # entry refraction through a lattice facet
        m = sample_facet(frame, self._lattice(j, 0), self._lattice(j, 1), beta, dist)
        c = dot(wi, m)
        T = one * facet_weight(c, cos_in, dot(m, frame[0]), beta, dist) * self._compensation(cos_in, False)
        d, ok = refract(wi, m, 1.0 / eta)
        cos_on = dot(d, frame[0])
        T = surface_event(T, c, eta, cos_on, beta, dist, transmitted=True, ok=ok)
        T = dr.select(d[1] * cg + d[2] * sg < 0.0, T, 0.0)
        py, pz, L = cg, sg, zero
        for p in range(1, self.max_order + 1):
            # chord to the next interface
            a = dr.maximum(d[1] * d[1] + d[2] * d[2], _MIN_CROSS_SECTION2)
            t = dr.maximum(-2.0 * (py * d[1] + pz * d[2]) / a, 0.0)
            ny, nz = py + t * d[1], pz + t * d[2]
            rn = dr.rsqrt(dr.maximum(ny * ny + nz * nz, TINY_DENOMINATOR))
            py, pz, L = ny * rn, nz * rn, L + t
            frame = shading_frame(py, pz, sa, ca, inside=True)
            i = (-d[0], -d[1], -d[2])
            cos_in = dot(i, frame[0])
            T = dr.select(cos_in > 0.0, T, 0.0)
            paths.append(_Path(i, frame, py, pz, True, T, L))
            if p == self.max_order:
                break
            # internal reflection through a lattice facet
            m = sample_facet(frame, self._lattice(j, 2 * p), self._lattice(j, 2 * p + 1), beta, dist)
            c = dot(i, m)
            T = T * facet_weight(c, cos_in, dot(m, frame[0]), beta, dist) * self._compensation(cos_in, True)
            d = reflect(i, m)
            cos_on = dot(d, frame[0])
            T = surface_event(T, c, 1.0 / eta, cos_on, beta, dist)
            T = dr.select(d[1] * py + d[2] * pz < 0.0, T, 0.0)
        return w, paths

    # -- the last event: density of w_o and of the sampler's draw ----------------------------------------
    def _last(self, path: _Path, wo):
        """(f, q): the photon's density per solid angle of leaving into w_o at the path's last
        interface (f) and the density of the sampler's draw of w_o there (q)."""
        beta, dist, eta = self._p["beta"], self.fiber.microfacets, self._p["eta"]
        ns = path.frame[0]
        i = path.i
        cos_in = dot(i, ns)
        cos_on = dot(wo, ns)
        out = wo[1] * path.cg + wo[2] * path.sg > 0.0
        if not path.inside:                      # R: reflection at the entry
            m = half_vector_reflection(i, wo)
            c = dot(i, m)
            cos_m = dot(m, ns)
            jac = jacobian_reflection(wo, m)
            ok = (c > 0.0) & (cos_m > 0.0)
            fr = fresnel_dielectric(c, eta)
            dens = scattered_density(cos_in, dr.maximum(cos_on, 0.0), c, cos_m, beta, dist, fr, jac)
            dens = dr.select(ok & (cos_on > 0.0) & out, dens, 0.0)
        else:                                    # exit refraction
            m = half_vector_refraction(i, wo, eta, 1.0)
            c = dot(i, m)
            cos_m = dot(m, ns)
            jac = jacobian_refraction(i, wo, m, eta, 1.0)
            ok = (c > 0.0) & (dot(wo, m) < 0.0) & (cos_m > 0.0)
            tr = 1.0 - fresnel_dielectric(c, 1.0 / eta)
            dens = scattered_density(cos_in, dr.maximum(-cos_on, 0.0), c, cos_m, beta, dist, tr, jac)
            dens = dr.select(ok & (cos_on < 0.0) & out, dens, 0.0)
        dens = dens * self._compensation(cos_in, path.inside)
        # the sampler's draw: m ~ D(m)|m.n_s|, then reflection (R), or refraction with reflection
        # where the facet lets no light out (i.m <= 0 or total internal reflection); reflection about
        # m or -m gives the same direction, so the reflection term counts the half vector either way
        h = half_vector_reflection(i, wo)
        cos_h = dot(h, ns)
        q = ndf(dr.abs(cos_h), beta, dist) * dr.abs(cos_h) * jacobian_reflection(wo, h)
        if path.inside:
            c_h = dot(i, h)
            trapped = (cos_h < 0.0) | (1.0 + eta * eta * (c_h * c_h - 1.0) < 0.0)
            q = dr.select(trapped, q, 0.0) + dr.select(ok, ndf(cos_m, beta, dist) * cos_m * jac, 0.0)
        return dens, q

    def _draw_last(self, path: _Path, u1, u2):
        """The sampler's direction at the path's last interface: the facet m ~ D(m)|m.n_s| reflects
        (R; inside where it lets no light out) or refracts the path out."""
        m = sample_facet(path.frame, u1, u2, self._p["beta"], self.fiber.microfacets)
        o_r = reflect(path.i, m)
        if not path.inside:
            return o_r
        o_t, ok = refract(path.i, m, self._p["eta"])
        return tuple(dr.select(ok, o_t[k], o_r[k]) for k in range(3))

    # -- loops over the nodes ------------------------------------------------------------------------------
    def _channels(self, T, L):
        """T exp(-mu_a L) per channel."""
        return [T if mu == 0.0 else T * dr.exp(-op * L) for mu, op in zip(self.fiber.mu_a, self._p["mu"])]

    def _accumulate(self, st_i, ct_i, wo, want_pdf: bool):
        """({lobe: [S per channel]}, pdf or None) at w_i = (st_i, ct_i, 0) and w_o (both rotated to phi_i = 0)."""
        F, UInt32 = self.Float, self.mod.UInt32
        n = dr.width(st_i) if dr.width(st_i) > 1 else dr.width(wo[0])
        gv = self._visible_half_arc(st_i, ct_i)
        lobes = self.lobe_names
        n_mu = len(self.fiber.mu_a)
        n_acc = len(lobes) * n_mu
        state = (dr.zeros(UInt32, n),) + tuple(dr.zeros(F, n) for _ in range(n_acc + 2))

        def cond(j, *acc):
            return j < self._p["n"]

        def body(j, *acc):
            acc = list(acc)
            w, paths = self._paths(j, st_i, ct_i, gv)
            for p, path in enumerate(paths):
                dens, q = self._last(path, wo)
                b = lobes.index(_bucket(p))
                chans = self._channels(path.T, path.L)
                for c in range(n_mu):
                    acc[b * n_mu + c] = acc[b * n_mu + c] + w * chans[c] * dens
                if want_pdf:
                    pw = w * sum(chans) * (1.0 / n_mu)
                    acc[n_acc] = acc[n_acc] + pw * q
                    acc[n_acc + 1] = acc[n_acc + 1] + pw
            return (j + 1,) + tuple(acc)

        out = dr.while_loop(state, cond, body, label="fiberlab.huang2022")
        acc = out[1:]
        S = {lobe: [acc[b * n_mu + c] for c in range(n_mu)] for b, lobe in enumerate(lobes)}
        pdf = None
        if want_pdf:
            tot = acc[n_acc + 1]
            pdf = dr.select(tot > 0.0, acc[n_acc] / dr.maximum(tot, TINY_DENOMINATOR), 0.0)
        return S, pdf

    def _select(self, st_i, ct_i, u):
        """(node index, order) drawn with probability P_jp = w_j T_jp / sum (channel mean), and the total."""
        F, UInt32, Bool = self.Float, self.mod.UInt32, self.mod.Bool
        n = dr.width(u)
        gv = self._visible_half_arc(st_i, ct_i)
        n_mu = len(self.fiber.mu_a)

        def weights(j):
            w, paths = self._paths(j, st_i, ct_i, gv)
            return [w * sum(self._channels(pa.T, pa.L)) * (1.0 / n_mu) for pa in paths]

        def body_total(j, tot):
            return j + 1, tot + sum(weights(j))

        _, total = dr.while_loop((dr.zeros(UInt32, n), dr.zeros(F, n)), lambda j, tot: j < self._p["n"],
                                 body_total, label="fiberlab.huang2022.total")
        target = u * total

        def body_find(j, cum, sel_j, sel_p, found, last_j, last_p):
            for p, pw in enumerate(weights(j)):
                new = cum + pw
                hit = ~found & (new > target) & (pw > 0.0)
                sel_j = dr.select(hit, j, sel_j)
                sel_p = dr.select(hit, UInt32(p), sel_p)
                found = found | hit
                pos = pw > 0.0
                last_j = dr.select(pos, j, last_j)
                last_p = dr.select(pos, UInt32(p), last_p)
                cum = new
            return j + 1, cum, sel_j, sel_p, found, last_j, last_p

        z = dr.zeros(UInt32, n)
        state = (dr.zeros(UInt32, n), dr.zeros(F, n), z, z, dr.zeros(Bool, n), z, z)
        _, _, sel_j, sel_p, found, last_j, last_p = dr.while_loop(
            state, lambda j, *s: j < self._p["n"], body_find, label="fiberlab.huang2022.find")
        return dr.select(found, sel_j, last_j), dr.select(found, sel_p, last_p), total

    # -- the suite's image: each node's last event integrated over the bins ---------------------------
    def image_bins(self, theta_i: float, resolution=(400, 100), supersample: int = 3):
        """The bin averages of S on the simulator's grid (:meth:`FiberModel.image_bins`), with the last
        event integrated over each bin instead of evaluated at ``supersample``^2 points per bin.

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
        theta_i, g, _, _ = self.image_grid(theta_i, resolution, 1)
        F, UInt32 = self.Float, self.mod.UInt32
        n_nodes = self.n_nodes
        facets = min(IMAGE_FACETS_PER_ORDER * max(1.0, self.fiber.beta / IMAGE_FACETS_BETA), IMAGE_FACETS_MAX)
        side = max(1, int(math.ceil(math.sqrt(facets / n_nodes))))
        per_node = side * side
        # the paths up to their last interface, once per node
        st_i, ct_i = F(math.sin(theta_i)), F(math.cos(theta_i))
        gv = self._visible_half_arc(st_i, ct_i)
        w, paths = self._paths(dr.arange(UInt32, n_nodes), st_i, ct_i, gv)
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
        return self.image_dataset(S, g, theta_i)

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
    def lobes(self, theta_i, theta_o, phi):
        st_i, ct_i = dr.sincos(theta_i)
        wo = direction(theta_o, phi)
        S, _ = self._accumulate(st_i, ct_i, wo, want_pdf=False)
        return S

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
        st_i, ct_i, wo_r, _, _ = self._rotated(wi, wo)
        S, _ = self._accumulate(st_i, ct_i, wo_r, want_pdf=False)
        return _sum(S)

    @public_call
    def eval_and_pdf(self, wi, wo):
        st_i, ct_i, wo_r, _, _ = self._rotated(wi, wo)
        S, pdf = self._accumulate(st_i, ct_i, wo_r, want_pdf=True)
        return _sum(S), pdf

    @public_call
    def pdf(self, wi, wo):
        return self.eval_and_pdf(wi, wo)[1]

    @public_call
    def sample(self, wi, u):
        F = self.Float
        if len(u) != self.sample_dimensions:
            raise FiberlabError(f"huang2022 samples with {self.sample_dimensions} uniforms, got {len(u)}")
        u = [F(x) for x in u]
        st_i, ct_i, _, cp, sp = self._rotated(wi, None)
        n = max(dr.width(u[0]), dr.width(st_i))
        st_i, ct_i = st_i + dr.zeros(F, n), ct_i + dr.zeros(F, n)
        j, p_sel, total = self._select(st_i, ct_i, u[0])
        gv = self._visible_half_arc(st_i, ct_i)
        _, paths = self._paths(j, st_i, ct_i, gv)
        o = [dr.zeros(F, n) for _ in range(3)]
        for p, path in enumerate(paths):
            op = self._draw_last(path, u[1], u[2])
            chosen = p_sel == p
            o = [dr.select(chosen, op[k], o[k]) for k in range(3)]
        valid = total > 0.0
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
