"""Isotropic microfacet distributions of a rough fiber surface: Beckmann and GGX.

One place for the microfacet formulas that the simulator, the models and the plugins share
(Walter, Marschner, Li & Torrance 2007, "Microfacet Models for Refraction through Rough Surfaces",
§5; docs/theory.md §4). ``beta`` is the width parameter alpha of Walter's paper for both
distributions: for Beckmann it is the RMS slope alpha_b (the paper's beta), for GGX the
Trowbridge-Reitz alpha (whose RMS slope is infinite, so "the same beta" means the same alpha, not
the same RMS slope).

Every function takes Dr.Jit arrays (any backend, float32 or float64) or Python floats and uses only
Dr.Jit operations. ``distribution`` is a Python string, chosen when a kernel is traced, so each
distribution compiles to its own branch-free kernel.
"""
from __future__ import annotations

import drjit as dr

from .errors import FiberlabError
from .special import TINY_DENOMINATOR, TINY_LOG_ARGUMENT

#: the microfacet distributions a fiber surface can have; the first is the default (the paper's)
DISTRIBUTIONS = ("beckmann", "ggx")

#: cap on Smith's a = 1 / (beta tan theta_v): G1 = 1 to double precision long before it
_G1_A_MAX = 1e12


def check_distribution(distribution) -> str:
    """``distribution`` as one of DISTRIBUTIONS (case-insensitive), or a one-line FiberlabError."""
    name = str(distribution).strip().lower() if isinstance(distribution, str) else None
    if name not in DISTRIBUTIONS:
        raise FiberlabError(f"microfacets must be one of {', '.join(DISTRIBUTIONS)}, got {distribution!r}")
    return name


def sample_slope(u1, u2, beta, distribution: str = "beckmann"):
    """Sample the slope (s_x, s_y) of a microfacet normal with density D(m) |m.n|.

    In slope space both distributions are isotropic; the slope's azimuth is 2 pi u2 and its length
    r = tan(theta_m) follows from inverting the CDF of D(m) |m.n| in theta_m (Walter eqs. 28 and 35):
    Beckmann r^2 = -beta^2 ln(1 - u1); GGX r^2 = beta^2 u1 / (1 - u1). beta = 0 gives the flat facet
    exactly. For u1 in [0, 1) (float32: 1 - u1 >= 2^-24) r stays finite.
    """
    one_minus = dr.maximum(1.0 - u1, TINY_LOG_ARGUMENT)
    if distribution == "ggx":
        r = beta * dr.sqrt(u1 / one_minus)
    else:
        r = beta * dr.sqrt(-dr.log(one_minus))
    s, c = dr.sincos(dr.two_pi * u2)
    return r * c, r * s


def _smith_a(cos_v, beta):
    """(c, a) with c = clipped cos_v and a = 1 / (beta tan theta_v), capped at _G1_A_MAX."""
    c = dr.clip(cos_v, 0.0, 1.0)
    sin_v = dr.sqrt(dr.maximum(1.0 - c * c, 0.0))
    denom = beta * sin_v
    a = dr.select(denom > (1.0 / _G1_A_MAX) * c, c / dr.maximum(denom, TINY_DENOMINATOR), _G1_A_MAX)
    return c, dr.minimum(a, _G1_A_MAX)


def smith_g1(cos_v, beta, distribution: str = "beckmann"):
    """Exact Smith masking G1(v) = 1 / (1 + Lambda(v)) of the distribution (Walter eqs. 27 and 34).

    ``cos_v`` is the cosine between the direction and the (shading) normal; the caller applies the
    side condition chi+((v.m)/(v.n)). With a = 1 / (beta tan theta_v):
    Beckmann G1 = 2 / (1 + erf(a) + exp(-a^2) / (a sqrt(pi)));
    GGX G1 = 2 / (1 + sqrt(1 + 1 / a^2)).
    beta = 0 or normal incidence give a = inf and G1 = 1.

    For Beckmann in single precision erf is evaluated as 1 - poly(t) exp(-a^2) (Abramowitz & Stegun
    7.1.26, absolute error 1.5e-7, i.e. float32 rounding), which shares its exponential with the
    second term; double precision uses dr.erf. Not the rational fit of Walter eq. 27b (0.35 % error),
    which would break the simulator's exact Smith normalisation.
    """
    c, a = _smith_a(cos_v, beta)
    if distribution == "ggx":
        inv_a = 1.0 / dr.maximum(a, TINY_DENOMINATOR)
        g = 2.0 / (1.0 + dr.sqrt(1.0 + inv_a * inv_a))
    else:
        inv_a_sqrt_pi = 0.5641895835477563 / dr.maximum(a, TINY_DENOMINATOR)
        if dr.type_v(a) == dr.VarType.Float64 or isinstance(a, float):
            g = 2.0 / (1.0 + dr.erf(a) + dr.exp(-a * a) * inv_a_sqrt_pi)
        else:
            t = 1.0 / (1.0 + 0.3275911 * a)
            poly = t * (0.254829592 + t * (-0.284496736 + t * (1.421413741 + t * (-1.453152027 + t * 1.061405429))))
            g = 2.0 / (2.0 + dr.exp(-a * a) * (inv_a_sqrt_pi - poly))
    return dr.select(c > 0.0, dr.minimum(g, 1.0), 0.0)


def ndf(cos_m, beta, distribution: str = "beckmann"):
    """The microfacet distribution D(m) as a function of cos(theta_m), normalised so that
    the integral of D(m) cos(theta_m) over the hemisphere is 1 (Walter eqs. 25 and 33).

    Beckmann D = exp(-tan^2 / beta^2) / (pi beta^2 cos^4); GGX D = beta^2 / (pi (cos^2 (beta^2 - 1) + 1)^2).
    Zero for cos_m <= 0. beta must be > 0 (a smooth surface has a delta distribution).
    """
    c = dr.maximum(cos_m, 0.0)
    c2 = c * c
    b2 = beta * beta
    if distribution == "ggx":
        q = c2 * (b2 - 1.0) + 1.0
        d = b2 / (dr.pi * dr.maximum(q * q, TINY_DENOMINATOR))
    else:
        tan2 = (1.0 - c2) / dr.maximum(c2, TINY_DENOMINATOR)
        d = dr.exp(-tan2 / b2) / (dr.pi * b2 * dr.maximum(c2 * c2, TINY_DENOMINATOR))
    return dr.select(c > 0.0, d, 0.0)


#: safeguarded Newton steps of the Beckmann visible-slope inversion: near grazing, where dC/db -> 0
#: at the bracket's top, the steps fall back to bisection, and 8 left the slopes' distribution
#: measurably off at theta_v 1.55 (a chi-square of 2^21 normals); 16 pass it
_VISIBLE_NEWTON_STEPS = 16
_SQRT_PI_INV = 0.5641895835477563
#: largest float32 below 1: the upper end of erf's range the inversion may reach
_ERF_MAX = 0.99999994


def sample_visible(v, u1, u2, beta, distribution: str = "beckmann"):
    """A microfacet normal m drawn from the distribution of normals visible from v (Heitz & d'Eon
    2014): density :func:`visible_density` = G1(v) max(0, v.m) D(m) / (v.n).

    ``v`` = (v_x, v_y, v_z) and the returned m are in the local frame of the macro normal (z); v_z
    must be > 0. Both distributions first stretch v by beta, so that the problem is the one of
    unit roughness, and map the unit-roughness facet back. GGX: Dupuy & Benyoub 2023's spherical
    cap (exact, closed form). Beckmann: the unit visible slopes; y is Gaussian, x inverts the CDF
    C(x) = (1 + erf x) / 2 + tan(t) exp(-x^2) / (2 sqrt pi) (t: the stretched v's polar angle) by
    safeguarded Newton steps in b = erf(x), where dC/db = (1 - x tan t) / 2 -- exact to rounding.
    """
    vx, vy, vz = v
    sx, sy, sz = beta * vx, beta * vy, vz
    inv = dr.rsqrt(dr.maximum(sx * sx + sy * sy + sz * sz, TINY_DENOMINATOR))
    sx, sy, sz = sx * inv, sy * inv, sz * inv
    if distribution == "ggx":
        sin_p, cos_p = dr.sincos(dr.two_pi * u1)
        z = (1.0 - u2) * (1.0 + sz) - sz
        r = dr.sqrt(dr.clip(1.0 - z * z, 0.0, 1.0))
        hx, hy, hz = r * cos_p + sx, r * sin_p + sy, z + sz
        mx, my, mz = beta * hx, beta * hy, dr.maximum(hz, 0.0)
    else:
        rho = dr.sqrt(dr.maximum(sx * sx + sy * sy, 0.0))
        tan_t = rho / dr.maximum(sz, TINY_DENOMINATOR)
        cot_t = sz / dr.maximum(rho, TINY_DENOMINATOR)
        b_hi = dr.minimum(dr.erf(dr.minimum(cot_t, 10.0)), _ERF_MAX)
        target = u1 * ((1.0 + b_hi) * 0.5 + tan_t * _SQRT_PI_INV * 0.5 * dr.exp(-cot_t * cot_t))
        lo, hi = -_ERF_MAX + 0.0 * u1, b_hi + 0.0 * u1
        b = 0.5 * (lo + hi)
        for _ in range(_VISIBLE_NEWTON_STEPS):
            x = dr.erfinv(b)
            value = (1.0 + b) * 0.5 + tan_t * _SQRT_PI_INV * 0.5 * dr.exp(-x * x) - target
            # C is increasing in b: keep the root bracketed, and bisect where Newton leaves the bracket
            lo = dr.select(value < 0.0, b, lo)
            hi = dr.select(value < 0.0, hi, b)
            slope = dr.maximum(0.5 * (1.0 - x * tan_t), 1e-7)
            b_new = b - value / slope
            b = dr.select((b_new >= lo) & (b_new <= hi), b_new, 0.5 * (lo + hi))
        x = dr.erfinv(b)
        y = dr.erfinv(dr.clip(2.0 * u2 - 1.0, -_ERF_MAX, _ERF_MAX))
        # rotate the slopes from the stretched v's azimuth, unstretch; m = (-slope_x, -slope_y, 1)
        cos_v = dr.select(rho > 0.0, sx / dr.maximum(rho, TINY_DENOMINATOR), 1.0)
        sin_v = dr.select(rho > 0.0, sy / dr.maximum(rho, TINY_DENOMINATOR), 0.0)
        mx = -beta * (cos_v * x - sin_v * y)
        my = -beta * (sin_v * x + cos_v * y)
        mz = 1.0 + 0.0 * x
    inv = dr.rsqrt(dr.maximum(mx * mx + my * my + mz * mz, TINY_DENOMINATOR))
    return mx * inv, my * inv, mz * inv


def visible_density(cos_v, v_dot_m, cos_m, beta, distribution: str = "beckmann", g1_v=None):
    """Density per solid angle of m under :func:`sample_visible` from v: G1(v) max(0, v.m) D(m) / (v.n)
    (``cos_v`` = v.n > 0, ``cos_m`` = m.n; ``g1_v``: G1(v) if the caller has it). It integrates to 1
    over m by Smith's normalisation."""
    g1 = smith_g1(cos_v, beta, distribution) if g1_v is None else g1_v
    return g1 * dr.maximum(v_dot_m, 0.0) * ndf(cos_m, beta, distribution) / dr.maximum(cos_v, TINY_DENOMINATOR)


def ndf_log_derivative(cos_m, beta, distribution: str = "beckmann"):
    """d ln D / d cos(theta_m) of :func:`ndf` (cos_m in (0, 1]): how fast D falls away from a normal,
    for placing quadrature nodes with a lobe's width. Beckmann 2 / (beta^2 c^3) - 4 / c;
    GGX 4 c (1 - beta^2) / (1 - c^2 (1 - beta^2)), which goes to 0 as c -> 0 (GGX's flat tail)."""
    c = dr.clip(cos_m, 1e-6, 1.0)
    b2 = beta * beta
    if distribution == "ggx":
        return 4.0 * c * (1.0 - b2) / dr.maximum(1.0 - c * c * (1.0 - b2), TINY_DENOMINATOR)
    return 2.0 / (b2 * c * c * c) - 4.0 / c
