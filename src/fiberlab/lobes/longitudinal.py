"""Longitudinal scattering function of d'Eon et al. 2011 and its exact sampler (d'Eon et al. 2013).

    M(v, theta_cone, theta_o) = csch(1/v) / (2v) * exp(sin theta_cone sin theta_o / v)
                                * I0(cos theta_cone cos theta_o / v)                 (paper eq. 5)

With theta_cone = -theta_i this is the usual exp(-sin theta_i sin theta_o / v) form (docs/theory.md §1.2);
M cos theta_o is a probability density in theta_o on [-pi/2, pi/2], close to a Gaussian of variance v
around theta_cone for small v. It is the theta-marginal of a von Mises-Fisher lobe (kappa = 1/v)
spread around the cone of directions at inclination theta_cone (docs/theory.md §2.1).

A cone angle beyond +-pi/2 (an incident angle near the pole shifted by the scale tilt) describes the
same cone as its reflection about the pole, pi sign(theta_cone) - theta_cone: only |cos theta_cone|
matters (I0 is even). Both functions below use that reflected angle.
"""
from __future__ import annotations

import math

import drjit as dr

from ..special import TINY_FLOAT32, expm1, i0e_f32_factors, is_f32_array, log1mexp, log_i0e

__all__ = ["longitudinal_scattering", "lobe_terms", "longitudinal_from_terms", "sample_longitudinal",
           "prepare_longitudinal_sample", "sample_longitudinal_prepared"]

_V_MIN = 1e-30  # v is clamped here only to keep 1/v finite (lobes reach v ~ 1e-7: TT in water)


def _fold_cone(theta_cone):
    """Reflect a cone angle beyond the pole back into [-pi/2, pi/2] (same cone, |cos| kept)."""
    beyond = dr.abs(theta_cone) > 0.5 * dr.pi
    return dr.select(beyond, dr.copysign(dr.pi, theta_cone) - theta_cone, theta_cone)


def lobe_terms(v, theta_cone, cos_cone=None):
    """The factors of M that depend on the lobe (v, theta_cone) alone, for evaluating one lobe at
    many theta_o (:func:`longitudinal_from_terms`): (1/v, the folded cone, its cosine, ln v +
    ln(1 - e^{-2/v})), float64. ``cos_cone``: cos theta_cone where the caller has it (a cone in
    [-pi/2, pi/2] from an asin)."""
    v = dr.maximum(v, _V_MIN)
    inv_v = 1.0 / v
    tc = _fold_cone(theta_cone)
    return inv_v, tc, dr.cos(tc) if cos_cone is None else cos_cone, _log_normaliser(v, inv_v)


def longitudinal_from_terms(terms, theta_o, cos_o=None):
    """M (float64) from :func:`lobe_terms` at theta_o, with ``cos_o`` = cos theta_o where the caller
    has it: the same numbers as :func:`longitudinal_scattering`, bit for bit.

    Using csch(1/v) = 2 e^{-1/v} / (1 - e^{-2/v}) and ln I0(a) = a + ln i0e(a), the three terms of
    size 1/v in ln M combine exactly into -(1 - cos(theta_o - theta_cone))/v (docs/theory.md §1.2
    "exact log form", rearranged), so ln M = e + ln i0e(a) without cancellation for any v > 0:

        e = -2 sin^2((theta_o - theta_cone)/2) / v - ln v - ln(1 - e^{-2/v}),
        a = cos theta_cone cos theta_o / v
    """
    inv_v, tc, cos_tc, log_norm = terms
    a = dr.maximum(cos_tc * (dr.cos(theta_o) if cos_o is None else cos_o), 0.0) * inv_v
    s = dr.sin(0.5 * (theta_o - tc))
    return dr.exp(-2.0 * s * s * inv_v - log_norm + log_i0e(a))


def _log_normaliser(v, inv_v):
    """ln v + ln(1 - e^{-2/v}), the normalisation of ln M (float64 and Python floats: the
    separate, cancellation-free terms)."""
    return dr.log(v) + log1mexp(2.0 * inv_v)


#: Taylor coefficients of sin(x)/x in x^2, to x^14: the truncation error for |x| <= 3 pi/4 is
#: (3 pi/4)^17 / 17! < 8e-9, below float32 rounding
_SIN_COEFFS = [(-1.0) ** k / math.factorial(2 * k + 1) for k in range(8)]


def _sin_half_difference(theta_o, theta_cone):
    """sin((theta_o - theta_cone)/2) for |theta_o|, |theta_cone| <= pi (|x| <= 3 pi/4) by its Taylor
    polynomial, without the range reduction of a general sine (the angles of the fiber frame lie in
    [-pi/2, pi/2]): relative error ~1 ulp, and theta_o - theta_cone is exact near the peak (Sterbenz)."""
    x = 0.5 * (theta_o - theta_cone)
    y = x * x
    acc = _SIN_COEFFS[-1]
    for c in reversed(_SIN_COEFFS[:-1]):
        acc = dr.fma(acc, y, c)
    return x * acc


def _longitudinal_f32(v, theta_cone, theta_o, cos_cone):
    """M of float32 arrays: the log form's terms with fewer transcendental functions,

        M = exp(-2 sin^2((theta_o - theta_cone)/2) / v + s) f / (v (1 - e^{-2/v})),

    i0e = f e^s (:func:`~fiberlab.special.i0e_f32_factors`, no log of the Bessel factor) and the
    normalisation csch(1/v)/(2v) e^{1/v} = 1/(v (1 - e^{-2/v})) as a factor (1 - e^{-2/v} by expm1,
    exact for every v) instead of its logarithm in the exponent: a division for a log. The exponent
    is <= 0 (no overflow for any v) and f <= 428; M below ~1e-30 may flush to 0 where the log form's
    exponent still held it (only for v ~ 1e-8). A constant width (a Python float) keeps its exact
    normalisation as a constant of the exponent."""
    constant = not dr.is_array_v(v)
    v = dr.maximum(v, _V_MIN)
    inv_v = 1.0 / v
    tc = _fold_cone(theta_cone)
    a = dr.maximum((dr.cos(tc) if cos_cone is None else cos_cone) * dr.cos(theta_o), 0.0) * inv_v
    s = _sin_half_difference(theta_o, tc)
    # a <= 1/v (up to the rounding of the cosines): a constant width bounds the Bessel argument
    f, sb = i0e_f32_factors(a, (1.0 + 1e-5) * inv_v if constant else None)
    if constant:
        return dr.exp(-2.0 * s * s * inv_v - _log_normaliser(v, inv_v) + sb) * f
    return dr.exp(-2.0 * s * s * inv_v + sb) * (f / (v * -expm1(-2.0 * inv_v)))


def longitudinal_scattering(v, theta_cone, theta_o, cos_cone=None):
    """M(v, theta_cone, theta_o) of paper eq. 5 / d'Eon 2011, per unit theta_o and solid-angle
    convention int M cos(theta_o) d theta_o = 1. Finite and >= 0 for all inputs (v clamped > 0).
    ``cos_cone`` (optional) is cos theta_cone for a cone within [-pi/2, pi/2], known to the caller.

    float64: the exact log form (:func:`longitudinal_from_terms`); float32 arrays: the same
    terms with fewer transcendental functions (:func:`_longitudinal_f32`)."""
    if is_f32_array(theta_o) or is_f32_array(theta_cone) or is_f32_array(v):
        return _longitudinal_f32(v, theta_cone, theta_o, cos_cone)
    return longitudinal_from_terms(lobe_terms(v, theta_cone, cos_cone), theta_o)


#: floor on the uniform of sampleM's radial step (half the smallest float32 cell of [0, 1))
U_FLOOR = 2.0 ** -25


def prepare_longitudinal_sample(u1, u2):
    """The parts of :func:`sample_longitudinal` that depend on the random numbers only (a sampler
    that redraws theta_o from the same (u1, u2) for changing (v, theta_cone) computes them once)."""
    # u1 = 0 stands for the first cell [0, 2^-24) of a float32 uniform: floored at half that cell,
    # so that its mass lands where M is still representable instead of ~87 v out (where M and so
    # the pdf underflow to 0 and a chi-square test sees samples in a cell of zero pdf)
    return (dr.log(dr.maximum(u1, U_FLOOR)), dr.log(dr.maximum(1.0 - u1, TINY_FLOAT32)), dr.cos(dr.two_pi * u2))


def sample_longitudinal_prepared(prepared, v, theta_cone):
    """:func:`sample_longitudinal` from :func:`prepare_longitudinal_sample`'s (ln u1, ln(1 - u1),
    cos 2 pi u2)."""
    la, l1, c2 = prepared
    v = dr.maximum(v, _V_MIN)
    lb = l1 - 2.0 / v
    hi = dr.maximum(la, lb)
    lo = dr.minimum(la, lb)
    log_sum = hi + dr.log(1.0 + dr.exp(lo - hi))            # ln(u1 + (1 - u1) e^{-2/v}) in [-2/v, 0]
    one_minus_u = dr.clip(-v * log_sum, 0.0, 2.0)           # 1 - u
    u = 1.0 - one_minus_u
    sin_perp = dr.sqrt(dr.maximum(one_minus_u * (2.0 - one_minus_u), 0.0))   # sqrt(1 - u^2)
    tc = _fold_cone(theta_cone)
    st, ct = dr.sincos(tc)
    sin_o = u * st + sin_perp * c2 * ct
    return dr.asin(dr.clip(sin_o, -1.0, 1.0))


def sample_longitudinal(u1, u2, v, theta_cone):
    """Sample theta_o with density M(v, theta_cone, theta_o) cos(theta_o) (d'Eon et al. 2013).

    Step 1 (vMF cosine, stable form of docs/theory.md §2.1):  u = 1 + v ln(u1 + (1 - u1) e^{-2/v}).
        The log is evaluated as a log-sum-exp of ln u1 and ln(1 - u1) - 2/v, so nothing underflows
        and u1 = 0 or 1 give finite results (u is clamped to [-1, 1]).
    Step 2 (rotate about the cone): sin theta_o = u sin theta_c + sqrt(1 - u^2) cos(2 pi u2) cos theta_c,
        with 1 - u^2 = (1 - u)(1 + u) formed from v ln(.) directly (no cancellation for small v).
    """
    return sample_longitudinal_prepared(prepare_longitudinal_sample(u1, u2), v, theta_cone)
