"""The ground-truth tracer: geometric optics in a rough dielectric cylinder (paper §2.1).

One Dr.Jit kernel per pass traces a batch of paths:

* unit-radius infinite cylinder along +x; a collimated beam from w_i = (sin θ_i, cos θ_i, 0),
  impact offset h stratified over [-1, 1] (entry point (y, z) = (cos γ, -h), docs/theory.md §5.2);
* at every interface: the shading normal is the macro normal rotated by α toward +x,
  n_s = (sin α, cos α n_y, cos α n_z); a microfacet normal m (Beckmann or GGX, width β) is
  sampled around n_s; reflection vs refraction is chosen with probability F(i·m) (Walter et al. 2007);
* Walter's weight |i·m| G1(i,m) G1(o,m) / (|i·n_s| |m·n_s|) is split in two. The first part,
  |i·m| G1(i,m) / (|i·n_s| |m·n_s|), has expectation exactly 1 under m ~ D(m)|m·n_s| (the Smith
  normalisation), so it is a pure importance weight. The second, G1(o,m), is the shadowing of the
  scattered ray: it is applied as a survival probability, and the rays it removes are tallied as
  *loss*. So energy + loss = 1 in expectation at μ_a = 0, and loss is physical (paper: "some energy
  loss is ... expected from the shadowing terms");
* a ray that meets a scale from its back side (i·n_s <= 0), or whose scattered direction lies on
  the wrong side of the macro surface, is lost too (paper: "rare occurrences ... result in energy
  loss");
* internal segments use the exact chord; the total internal length L is carried so that every
  absorption coefficient μ_a is tallied from the same path with weight exp(-μ_a L);
* no Russian roulette: with F-proportional event selection the weight does not decay, and paths
  trapped by total internal reflection escape with only ~1 % probability per interface, so a
  fixed-survival roulette has infinite variance there. Paths run until they escape or reach
  MAX_INTERACTIONS (then tallied as truncation loss: documented and measured in docs/simulator.md);
  compaction makes the long tail cheap.

Passes: the first pass runs every path for at most FIRST_PASS interactions (R and TT finish); the
survivors are compacted inside the same kernel (dr.scatter_inc) and continue in further passes, so
rare long paths do not hold whole SIMD groups back.

Outputs per path (in ray order): its tally slot (histogram bin or loss cause), weight and L.

A batch may hold several incidences (one θi and seed per incidence, equal path counts): only the
entry direction and the random state of a path depend on its incidence, so every path is traced
exactly as in a batch of its incidence alone, and all of them share each pass's kernel launch.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import drjit as dr
import numpy as np

from ..ellipse import mean_projected_width, projected_width
from ..fiber import UNIFORM_ORIENTATION
from ..grid import LatLong, bin_index
from ..microfacets import sample_slope, smith_g1
from ..optics import fresnel_dielectric
from ..special import TINY_DENOMINATOR

FIRST_PASS = 2           # interactions in pass 1: R and TT finish
SECOND_PASS = 1          # pass 2: most paths that enter it leave at its first interaction (TRT)
LATER_PASS = 4           # interactions per later pass
TAIL_PATHS = 4096        # fewer paths alive than this: one last pass runs them to the end
BOUNDS_IN_TRACER = True  # reduce the tally's per-group bounds in the pass kernels (Paths.bounds)
MAX_INTERACTIONS = 4096  # hard cap; what survives it is tallied as truncation loss
#: floor on the squared cross-section component of an internal direction (a chord along the
#: axis would be infinitely long): the next-interface distance stays finite
_MIN_CROSS_SECTION2 = 1e-12

# loss causes, tallied in slots after the histogram bins
LOSS_CAUSES = ("shadowing", "backfacing", "truncation")


@dataclass(frozen=True)
class Layout:
    """Tally layout: lobe-major histogram bins, then one slot per loss cause."""

    n_lobes: int
    n_theta: int
    n_phi: int

    @property
    def n_bins(self) -> int:
        return self.n_lobes * self.n_theta * self.n_phi

    @property
    def n_slots(self) -> int:
        return self.n_bins + len(LOSS_CAUSES)


class _Params:
    """Trace parameters as opaque JIT variables: changing them does not recompile the kernel."""

    def __init__(self, mod, theta_i, eta, beta, alpha, aspect: float = 1.0):
        F = mod.Float
        #: None for the circle (its kernel is today's, bit for bit); else 1 / aspect and aspect^2,
        #: opaque (every aspect runs the same kernels)
        self.inv_aspect = None if aspect == 1.0 else dr.opaque(F, float(1.0 / aspect))
        self.aspect2 = None if aspect == 1.0 else dr.opaque(F, float(aspect * aspect))
        self.sin_ti = dr.opaque(F, float(math.sin(theta_i)))
        self.cos_ti = dr.opaque(F, float(math.cos(theta_i)))
        self.eta = dr.opaque(F, float(eta))
        self.beta = dr.opaque(F, float(beta))
        self.sin_a = dr.opaque(F, float(math.sin(alpha)))
        self.cos_a = dr.opaque(F, float(math.cos(alpha)))
        # per-side uniforms of the interaction, rounded in float32 exactly as the per-path
        # expressions they replace would be (IEEE float32 operations, so the paths do not change):
        # the ratio eta_i / eta_o (inside: eta, outside: 1 / eta), its square and its reciprocal
        e = np.float32(eta)
        inv_e = np.float32(1.0) / e
        self.inv_eta = dr.opaque(F, float(inv_e))
        self.eta2 = dr.opaque(F, float(e * e))
        self.inv_eta2 = dr.opaque(F, float(inv_e * inv_e))
        self.inv_inv_eta = dr.opaque(F, float(np.float32(1.0) / inv_e))
        s, c = np.float32(math.sin(alpha)), np.float32(math.cos(alpha))
        self.neg_sin_a, self.neg_cos_a = dr.opaque(F, float(-s)), dr.opaque(F, float(-c))


def _dot(ax, ay, az, bx, by, bz):
    return ax * bx + ay * by + az * bz


def macro_normal(py, pz, inv_aspect=None):
    """The outward unit normal (ny, nz) of the cross-section at the point (py, pz) of the unit
    circle: the circle's own (py, pz) for ``inv_aspect`` None; on the ellipse y^2 + z^2 / a^2 = 1,
    whose point (y, z) = (py, a pz) has the normal along the gradient (y, z / a^2) = (py, pz / a)."""
    if inv_aspect is None:
        return py, pz
    gz = pz * inv_aspect
    inv = dr.rsqrt(py * py + gz * gz)
    return py * inv, gz * inv


@dr.syntax
def _interact_loop(mod, prm: _Params, lay: Layout, microfacets: str, max_iter: int, analog_mu,
                   py, pz, dx, dy, dz, w, L, seg, rng, outcome, active):
    """Advance each active path by up to ``max_iter`` interface interactions.

    State: position (py, pz) on the unit circle, propagation direction d, weight w, internal
    length L, internal segment count seg, RNG. A path that escapes or is
    lost records its ``outcome`` (lobe index, or n_lobes + loss cause) and becomes inactive.

    On an ellipse (``prm.inv_aspect`` set) (py, pz) is the position in the scaled coordinates
    (y, z / aspect), which put the ellipse y^2 + z^2 / aspect^2 = 1 on the unit circle: the
    macro normal is the ellipse's, (py, pz / aspect) normalised, and the chord is the circle's in
    the scaled coordinates, whose parameter is still the real length (docs/elliptical.md §1).
    """
    Float, UInt32 = mod.Float, mod.UInt32
    it = UInt32(0)
    # opaque: the pass lengths differ from pass to pass and run to run (the last pass runs what is left
    # of MAX_INTERACTIONS), and a literal bound would compile one loop kernel per length
    n_iter = dr.opaque(UInt32, max_iter)
    last_lobe = lay.n_lobes - 1
    code_shadow = lay.n_lobes + LOSS_CAUSES.index("shadowing")
    code_back = lay.n_lobes + LOSS_CAUSES.index("backfacing")
    sin_a, cos_a, eta, beta = prm.sin_a, prm.cos_a, prm.eta, prm.beta
    neg_sin_a, neg_cos_a = prm.neg_sin_a, prm.neg_cos_a
    inv_eta, inv_inv_eta, eta2, inv_eta2 = prm.inv_eta, prm.inv_inv_eta, prm.eta2, prm.inv_eta2
    while active & (it < n_iter):
        u1 = rng.next_float32()
        u2 = rng.next_float32()
        u3 = rng.next_float32()
        u4 = rng.next_float32()

        inside = seg > 0
        # macro normal n = (0, ny, nz); shading normal tilted toward +x, oriented to the incident side
        # (sgn = -1 inside, +1 outside; sgn * cos_a etc. are selected from the signed uniforms)
        ny, nz = macro_normal(py, pz, prm.inv_aspect)
        sgn_cos_a = dr.select(inside, neg_cos_a, cos_a)
        sgn_sin_a = dr.select(inside, neg_sin_a, sin_a)
        nsx = sgn_sin_a
        nsy = sgn_cos_a * ny
        nsz = sgn_cos_a * nz
        ix, iy, iz = -dx, -dy, -dz                         # toward where the ray came from
        cos_in = _dot(ix, iy, iz, nsx, nsy, nsz)
        backfacing = cos_in <= 0.0

        # microfacet normal around n_s: m ∝ n_s + s_x t1 + s_y t2
        sx, sy = sample_slope(u1, u2, beta, microfacets)
        neg_sgn_sin_a = dr.select(inside, sin_a, neg_sin_a)
        t1x, t1y, t1z = sgn_cos_a, neg_sgn_sin_a * ny, neg_sgn_sin_a * nz   # along the axis
        t2x, t2y, t2z = Float(0.0), -nz, ny                                            # around the fiber
        mx = nsx + sx * t1x + sy * t2x
        my = nsy + sx * t1y + sy * t2y
        mz = nsz + sx * t1z + sy * t2z
        inv = dr.rsqrt(mx * mx + my * my + mz * mz)
        mx, my, mz = mx * inv, my * inv, mz * inv
        cos_m = _dot(mx, my, mz, nsx, nsy, nsz)
        c = _dot(ix, iy, iz, mx, my, mz)
        eta_io = dr.select(inside, eta, inv_eta)  # eta_i / eta_o
        fr = fresnel_dielectric(c, dr.select(inside, inv_eta, inv_inv_eta))   # 1 / eta_io
        reflect = u3 < fr

        # scattered direction (Walter eqs. 39-40 with the errata of docs/theory.md §4.3)
        ox_r, oy_r, oz_r = 2.0 * c * mx - ix, 2.0 * c * my - iy, 2.0 * c * mz - iz
        k = eta_io * c - dr.sqrt(dr.maximum(1.0 + dr.select(inside, eta2, inv_eta2) * (c * c - 1.0), 0.0))
        ox_t, oy_t, oz_t = k * mx - eta_io * ix, k * my - eta_io * iy, k * mz - eta_io * iz
        ox = dr.select(reflect, ox_r, ox_t)
        oy = dr.select(reflect, oy_r, oy_t)
        oz = dr.select(reflect, oz_r, oz_t)
        inv = dr.rsqrt(dr.maximum(ox * ox + oy * oy + oz * oz, TINY_DENOMINATOR))
        ox, oy, oz = ox * inv, oy * inv, oz * inv

        # importance weight of m (expectation 1) and shadowing of the scattered ray (survival)
        cos_on = _dot(ox, oy, oz, nsx, nsy, nsz)
        w_m = dr.maximum(c, 0.0) * smith_g1(cos_in, beta, microfacets) / dr.maximum(cos_in * cos_m, TINY_DENOMINATOR)
        right_side = dr.select(reflect, cos_on > 0.0, cos_on < 0.0)
        g1_o = dr.select(right_side, smith_g1(dr.abs(cos_on), beta, microfacets), 0.0)
        w_new = w * w_m
        # the scattered ray must also leave the macro surface on the chosen side
        o_out = oy * ny + oz * nz                       # > 0: leaving the fiber outward
        goes_out = (~inside & reflect) | (inside & ~reflect)
        macro_ok = dr.select(goes_out, o_out > 0.0, o_out < 0.0)
        shadowed = (u4 >= g1_o) & (c > 0.0)
        w_m_zero = c <= 0.0                              # zero-valued sample of the estimator, not loss

        lost_back = active & (backfacing | (~macro_ok & ~shadowed & ~w_m_zero))
        lost_shadow = active & ~backfacing & shadowed
        dead_zero = active & ~backfacing & w_m_zero
        escaped = active & ~backfacing & ~shadowed & ~w_m_zero & macro_ok & goes_out
        stays = active & ~backfacing & ~shadowed & ~w_m_zero & macro_ok & ~goes_out

        # paths that end here record their outcome; escaped ones keep their exit direction
        lobe = dr.minimum(seg, last_lobe)
        outcome = dr.select(escaped, lobe, outcome)
        outcome = dr.select(lost_shadow | dead_zero, code_shadow, outcome)
        outcome = dr.select(lost_back, code_back, outcome)
        w = dr.select(lost_back & backfacing, w, dr.select(lost_back | lost_shadow | escaped, w_new, w))
        w = dr.select(dead_zero, 0.0, w)      # a zero-valued sample of the estimator, not a loss

        # continue inside: move to the next interface along the exact chord (on an ellipse in the
        # scaled coordinates, where the direction's z is oz / aspect and t is still the real length)
        soz = oz if prm.inv_aspect is None else oz * prm.inv_aspect
        a = dr.maximum(oy * oy + soz * soz, _MIN_CROSS_SECTION2)
        b = 2.0 * (py * oy + pz * soz)
        t = dr.maximum(-b / a, 0.0)
        npy = py + t * oy
        npz = pz + t * soz
        rn = dr.rsqrt(dr.maximum(npy * npy + npz * npz, TINY_DENOMINATOR))
        new_seg = seg + 1
        absorbed = dr.zeros(mod.Bool, dr.width(stays))
        if analog_mu is not None:
            # analog absorption (for validating the exp(-mu L) reweighting): the photon is absorbed
            # on this segment with probability 1 - exp(-mu t)
            absorbed = stays & (rng.next_float32() >= dr.exp(-analog_mu * t))

        py = dr.select(stays, npy * rn, py)
        pz = dr.select(stays, npz * rn, pz)
        dx = dr.select(stays | escaped, ox, dx)
        dy = dr.select(stays | escaped, oy, dy)
        dz = dr.select(stays | escaped, oz, dz)
        L = dr.select(stays, L + t, L)
        seg = dr.select(stays, new_seg, seg)
        w = dr.select(stays, w_new, w)
        w = dr.select(absorbed, 0.0, w)
        active = stays & ~absorbed
        it += 1
    return py, pz, dx, dy, dz, w, L, seg, rng, outcome, active


#: the name of the per-path random streams (:func:`path_rng`), recorded in every result: results of
#: other streams are statistically equivalent but not the same numbers, and a suite store is
#: resumed only with its own
RANDOM_STREAMS = "pcg32, state and increment hashed from (seed, path) by mix64"
_GOLDEN = 0x9E3779B97F4A7C15       # 2^64 / golden ratio: the Weyl step of splitmix64


def mix64(z):
    """splitmix64's finaliser (Stafford's mix 13): a bijection of 64-bit words whose every output
    bit depends on every input bit (avalanche), for UInt64 Dr.Jit arrays or Python ints."""
    if isinstance(z, int):
        m = 0xFFFFFFFFFFFFFFFF
        z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & m
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & m
        return z ^ (z >> 31)
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9
    z = (z ^ (z >> 27)) * 0x94D049BB133111EB
    return z ^ (z >> 31)


def path_rng(mod, seed, path):
    """The PCG32 stream of path number ``path`` (UInt64) of the run with 64-bit seed state ``seed``.

    Its state and its increment are hashed from (seed, path) by :func:`mix64`, as PCG's author and
    Dr.Jit's documentation advise for parallel streams: streams whose increments differ only in the
    low bits (PCG32(n, initstate, initseq=path), what the tracer did before) are correlated, and
    the tracer stratifies h by path number, so neighbouring paths' correlated draws fell into the
    same bins (2-3x the binomial variance of a bin count; docs/simulator.md "Random streams").
    A path's numbers depend on (seed, path) alone: any batch size, thread count or wavefront gives
    them bit for bit."""
    key = mix64(seed + path * _GOLDEN)
    rng = mod.PCG32()
    rng.seed(key, mix64(key ^ 0xD1B54A32D192ED03))
    return rng


def trace_batch(mod, first_ray: int, count: int, seed_state, theta_i, eta: float, beta: float,
                alpha: float, lay: Layout, analog_mu: float | None = None,
                microfacets: str = "beckmann", aspect: float = 1.0, phi_i=0.0) -> "Paths":
    """Trace ``count`` paths numbered first_ray ... first_ray + count - 1 (one batch).

    Returns the per-path :class:`Paths` in ray order. A path's random numbers depend only on the
    seed and its number; h is stratified over the batch. ``analog_mu`` switches on analog
    absorption (paths are killed inside with probability 1 - exp(-mu t) per segment); it exists to
    test the exp(-mu_a L) reweighting against an independent estimator. ``microfacets`` names the
    distribution (microfacets.DISTRIBUTIONS); each compiles to its own kernel.

    Many incidences in one wavefront: ``theta_i`` and ``seed_state`` may be equal-length sequences
    (one entry per incidence). The batch then holds ``count`` paths per incidence, incidence-major
    (path j of incidence k at position k count + j), and each is traced exactly as path j of a
    batch of that incidence alone: the same random state, stratum of h and direction, so the same
    result bit for bit. Only the entry direction and the random state differ between incidences.

    An elliptical fiber (``aspect`` < 1: the cross-section y^2 + z^2 / aspect^2 = 1) is lit from
    w_i = (sin theta_i, cos theta_i cos phi_i, cos theta_i sin phi_i); the beam covers its projected
    width for that direction, and exit directions are binned at phi = phi_o - phi_i.
    ``phi_i = UNIFORM_ORIENTATION`` draws each path's phi_i uniformly and weights it by the width
    its orientation intercepts, W(phi_i) / mean W: the average of a twisting fiber, normalised by
    the power it intercepts. The circle (aspect 1) has no orientation: phi_i is not used, and its
    kernel is the same as before ellipses existed.
    """
    Float, UInt32, UInt64 = mod.Float, mod.UInt32, mod.UInt64
    thetas = [float(t) for t in (theta_i if isinstance(theta_i, (list, tuple, np.ndarray)) else [theta_i])]
    states = [int(s) for s in (seed_state if isinstance(seed_state, (list, tuple, np.ndarray)) else [seed_state])]
    if len(states) != len(thetas):
        raise ValueError("trace_batch: one seed state per incidence")
    prm = _Params(mod, thetas[0], eta, beta, alpha, aspect)
    mu_analog = None if analog_mu is None else dr.opaque(Float, float(analog_mu))
    total = count * len(thetas)
    idx = dr.arange(UInt32, total)
    if len(thetas) == 1:
        local = idx
        seed = dr.opaque(UInt64, states[0])
        sin_ti, cos_ti = prm.sin_ti, prm.cos_ti
    else:
        node = idx // count                          # the incidence of each lane
        local = idx - node * count                   # its path number within that incidence
        seed = dr.gather(UInt64, UInt64(states), node)
        sin_ti = dr.gather(Float, Float([math.sin(t) for t in thetas]), node)
        cos_ti = dr.gather(Float, Float([math.cos(t) for t in thetas]), node)
    rng = path_rng(mod, seed, UInt64(local) + dr.opaque(UInt64, first_ray))
    u = rng.next_float32()
    h = -1.0 + 2.0 * (Float(local) + u) / dr.opaque(Float, float(count))
    w = dr.full(Float, 1.0, total)
    orientation = None                              # (cos phi_i, sin phi_i): of all rays, or per ray
    per_ray = phi_i == UNIFORM_ORIENTATION          # ... then indexed by ray number (compaction reorders)
    if prm.inv_aspect is None:
        py = dr.sqrt(dr.maximum(1.0 - h * h, 0.0))  # entry point (cos γ, -h): docs/theory.md §5.2
        pz = -h
        dx = dr.full(Float, -1.0, total) * sin_ti   # propagation direction -w_i
        dy = dr.full(Float, -1.0, total) * cos_ti
        dz = dr.zeros(Float, total)
    else:
        if per_ray:
            sp, cp = dr.sincos(dr.two_pi * rng.next_float32())
            w = projected_width(sp, cp, prm.aspect2) * dr.opaque(Float, 1.0 / mean_projected_width(aspect))
            cp, sp = Float(cp), Float(sp)
            dr.eval(cp, sp)
        else:
            cp, sp = (dr.opaque(Float, float(v)) for v in (math.cos(phi_i), math.sin(phi_i)))
        orientation = (cp, sp)
        py, pz = ellipse_entry(h, cp, sp, prm.aspect2, prm.inv_aspect)
        dx = dr.full(Float, -1.0, total) * sin_ti
        dy = -cos_ti * cp
        dz = -cos_ti * sp
    L = dr.zeros(Float, total)
    seg = dr.zeros(UInt32, total)
    code_trunc = lay.n_lobes + LOSS_CAUSES.index("truncation")
    outcome = dr.full(UInt32, code_trunc, total)
    active = dr.full(mod.Bool, True, total)

    # every ray is written exactly once (in the pass where it ends, or at the cap): no initialisation.
    # The bounds the tracer reduces are per group of one incidence: a wavefront of several leaves
    # them to the tally (per node)
    n_groups = lay.n_lobes + len(LOSS_CAUSES)
    bounds = dr.full(Float, -1e30, 2 * n_groups) if BOUNDS_IN_TRACER and len(thetas) == 1 else None
    out = Paths(dr.empty(UInt32, total), dr.empty(Float, total), dr.empty(Float, total), bounds)
    ray = idx
    max_iter = pass_length(0, total, 0)
    n_pass = 0
    done = 0
    while True:
        n = dr.width(ray)
        py, pz, dx, dy, dz, w, L, seg, rng, outcome, active = _interact_loop(
            mod, prm, lay, microfacets, max_iter, mu_analog, py, pz, dx, dy, dz, w, L, seg, rng, outcome, active)
        done += max_iter
        truncate = done >= MAX_INTERACTIONS
        # a path still alive at the cap is tallied as truncation loss with its current weight
        finished = dr.full(mod.Bool, True, n) if truncate else ~active
        if orientation is None:
            slot = tally_slot(mod, lay, outcome, dx, dy, dz)
        else:                                       # bin at phi = phi_o - phi_i
            cp, sp = (dr.gather(Float, c, ray) for c in orientation) if per_ray else orientation
            slot = tally_slot(mod, lay, outcome, dx, cp * dy + sp * dz, cp * dz - sp * dy)
        for dst, src in zip(out, (slot, w, L)):
            dr.scatter(dst, src, ray, finished)
        # the tally's per-group bounds (max w, max -L) of the paths that end here; a maximum does
        # not depend on the order of the updates, and per-thread copies (Expand) need no atomics
        if bounds is not None:
            dr.scatter_reduce(dr.ReduceOp.Max, bounds, mod.ArrayXf([w, -L]), tally_group(lay, slot), finished,
                              mode=dr.ReduceMode.Expand)
        if truncate:
            dr.eval(*out)
            break
        # stream compaction inside the same kernel: each surviving path takes the next free index.
        # The survivors' order depends on thread timing, but every path carries its own ray number
        # and random state, and the tally is order-independent, so results stay deterministic.
        counter = dr.zeros(UInt32, 1)
        keep = dr.scatter_inc(counter, UInt32(0), active)
        state = [py, pz, dx, dy, dz, w, L]
        ustate = [seg, ray, rng.state, rng.inc]
        dst_f = [dr.empty(Float, n) for _ in state]
        dst_u = [dr.empty(UInt32, n), dr.empty(UInt32, n), dr.empty(UInt64, n), dr.empty(UInt64, n)]
        for dst, src in zip(dst_f + dst_u, state + ustate):
            dr.scatter(dst, src, keep, active)
        dr.eval(*out, *dst_f, *dst_u, counter)
        n_alive = int(counter[0])
        if n_alive == 0:
            break
        first = dr.arange(UInt32, n_alive)
        py, pz, dx, dy, dz, w, L = (dr.gather(Float, v, first) for v in dst_f)
        seg, ray = (dr.gather(UInt32, v, first) for v in dst_u[:2])
        rng = mod.PCG32()
        rng.state, rng.inc = (dr.gather(UInt64, v, first) for v in dst_u[2:])
        outcome = dr.full(UInt32, code_trunc, n_alive)
        active = dr.full(mod.Bool, True, n_alive)
        n_pass += 1
        max_iter = pass_length(n_pass, n_alive, done)
    return out


def ellipse_entry(h, cos_phi, sin_phi, aspect2, inv_aspect):
    """The entry point, in the scaled coordinates (y, z / aspect) of the unit circle, of the ray of
    impact offset h in [-1, 1] (a fraction of the projected half-width, h's sign as the circle's:
    at phi = 0 the ray at h enters at z = -h W) coming from the cross-section direction
    (cos phi, sin phi): the near root of |s v + tau u|_scaled = 1, with u = (cos phi, sin phi),
    v = (-sin phi, cos phi) and s = -h W(phi)."""
    s = -h * projected_width(sin_phi, cos_phi, aspect2)
    vy, vz = -sin_phi, cos_phi
    uq, vq = sin_phi * inv_aspect, vz * inv_aspect             # z components, scaled
    A = cos_phi * cos_phi + uq * uq
    B = 2.0 * s * (vy * cos_phi + vq * uq)
    C = s * s * (vy * vy + vq * vq) - 1.0
    tau = (-B + dr.sqrt(dr.maximum(B * B - 4.0 * A * C, 0.0))) / (2.0 * A)
    py, pz = s * vy + tau * cos_phi, s * vq + tau * uq
    inv = dr.rsqrt(dr.maximum(py * py + pz * pz, TINY_DENOMINATOR))
    return py * inv, pz * inv


def pass_length(n_pass: int, n_alive: int, done: int) -> int:
    """Interactions in pass ``n_pass`` (0 first) for ``n_alive`` paths that have had ``done``.

    A pass costs every path in it the pass's length (a SIMD group runs while one of its paths is
    alive) plus one compaction; the schedule follows how the paths end (paper's 14-μa benchmark,
    2^23 paths: 8.8 % are alive after pass 1, 43 % of those after one more interaction, then
    ~10 % end per interaction). The pass lengths do not change any path's result, only the work.
    """
    if n_pass == 0:
        length = FIRST_PASS
    elif n_pass == 1:
        length = SECOND_PASS
    elif n_alive < TAIL_PATHS:
        length = MAX_INTERACTIONS
    else:
        length = LATER_PASS
    return min(length, MAX_INTERACTIONS - done)


class Paths(tuple):
    """Per-path results of a batch in ray order: the tally slot (histogram bin, or loss slot),
    the weight w and the internal length L; optionally the per-group ``bounds`` of the batch
    (group-major pairs (max w, max -L) over the group's paths, -1e30 for an empty group, groups
    as :func:`tally_group`), which the tally otherwise reduces itself."""

    __slots__ = ()

    def __new__(cls, slot, w, L, bounds=None):
        return super().__new__(cls, (slot, w, L) if bounds is None else (slot, w, L, bounds))

    slot = property(lambda s: s[0])
    w = property(lambda s: s[1])
    L = property(lambda s: s[2])
    bounds = property(lambda s: s[3] if len(s) > 3 else None)


def tally_slot(mod, lay: Layout, outcome, dx, dy, dz):
    """Histogram bin (lobe-major, then theta_o, then phi) of escaped paths; loss slot otherwise."""
    UInt32 = mod.UInt32
    bin_ = bin_index((dx, dy, dz), LatLong(lay.n_phi, lay.n_theta), UInt32)
    escaped = outcome < lay.n_lobes
    return dr.select(escaped, outcome * (lay.n_theta * lay.n_phi) + bin_,
                     UInt32(lay.n_bins) + (outcome - lay.n_lobes))


def tally_group(lay: Layout, slot):
    """The tally group of a slot: its lobe for a histogram bin, n_lobes + cause for a loss slot."""
    UInt32 = dr.uint32_array_t(type(slot))
    per_lobe = lay.n_theta * lay.n_phi
    nb = lay.n_bins
    return dr.select(slot < nb, slot // per_lobe, UInt32(lay.n_lobes) + (slot - nb))
