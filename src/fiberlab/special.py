"""Special functions for the fiber models, written once over Dr.Jit arrays.

Every function uses only Dr.Jit operations, so it works unchanged for ``drjit.llvm.Float``,
``Float64``, the CUDA types, ``drjit.scalar`` types and plain Python floats. None of them returns
NaN or Inf for finite input in its stated domain: arguments of logs and square roots are clamped.

=====================  ======================================================================
``log_i0(x)``           ln I0(x), x >= 0 (modified Bessel function of the first kind, order 0)
``log_i0e(x)``          ln(e^-x I0(x)), the scaled form that never overflows
``csch(x)``             1 / sinh(x)
``log_csch(x)``         ln csch(x), x > 0
``wrapped_gaussian``    density on the circle of a Gaussian of variance v wrapped over 2 pi
``gauss_legendre(n)``   numpy Gauss-Legendre nodes and weights on [-1, 1] (cached)
``expm1``, ``log1p``,   accurate e^y - 1, ln(1 + u) and ln(1 - e^-y) (Dr.Jit 1.5 has neither
``log1mexp``            expm1 nor log1p)
``mix32(x)``            Murmur3's 32-bit finaliser of a UInt32 array (a hash: every bit of x
                        stirred into every bit of the result)
=====================  ======================================================================

Accuracy of ``log_i0`` (docs/theory.md §1.2): the absolute error of ln I0 -- i.e. the relative error of
I0 itself -- and the relative error of ln I0 are both below ~1e-14 in float64 on [0, inf):
the power series (A&S 9.6.10) is summed up to x = 16 and the Hankel asymptotic expansion
(A&S 9.7.1) beyond, where 30 terms are accurate to 3e-15 at the switch and better above it.
This replaces pbrt's 10-term series, which is 2 % low at x = 12.
"""
from __future__ import annotations

import math

import drjit as dr
import numpy as np

from .cache import cached
from .frame import wrap_pi

__all__ = [
    "log_i0", "log_i0e", "csch", "log_csch", "wrapped_gaussian", "gauss_legendre",
    "expm1", "log1p", "log1mexp", "mix32",
    "TINY_DENOMINATOR", "TINY_LOG_ARGUMENT", "TINY_FLOAT32", "TINY_FLOAT64",
]

_LN2 = math.log(2.0)
_LN_2PI = math.log(2.0 * math.pi)
#: floor of a divisor that can reach 0: keeps quotients finite (a normal float32 too)
TINY_DENOMINATOR = 1e-30
#: floor of the argument of a logarithm that can reach 0: ln 1e-30 ~ -69, finite in float32
TINY_LOG_ARGUMENT = 1e-30
#: floor of a float32 quantity (a uniform, a path weight) whose log is taken: about float32's
#: smallest normal number (1.18e-38), so that every positive float32 keeps its exact log
TINY_FLOAT32 = 1e-38
#: floor of a float64 (numpy) divisor that can reach 0
TINY_FLOAT64 = 1e-300


def _horner(y, coeffs):
    """sum_k coeffs[k] y^k by Horner's rule (coeffs: Python floats, lowest order first)."""
    acc = coeffs[-1]
    for c in reversed(coeffs[:-1]):
        acc = dr.fma(acc, y, c)
    return acc


# --- elementary helpers -------------------------------------------------------------------------

# Taylor coefficients of (e^y - 1) / y = sum_k y^k / (k+1)!, k = 0..17: the truncation error for
# |y| <= ln 2 is (ln 2)^18 / 19! < 1e-19.
_EXPM1_COEFFS = [1.0 / math.factorial(k + 1) for k in range(18)]


#: terms of that series in float32: (ln 2)^10 / 11! < 7e-10, below float32 rounding
_EXPM1_TERMS_F32 = 10


def expm1(y):
    """e^y - 1, accurate also for |y| << 1 (Taylor series for |y| < ln 2, exp(y) - 1 otherwise)."""
    small = dr.abs(y) < _LN2
    ys = dr.select(small, y, 0.0)
    series = ys * _horner(ys, _EXPM1_COEFFS[:_EXPM1_TERMS_F32] if is_f32_array(ys) else _EXPM1_COEFFS)
    return dr.select(small, series, dr.exp(y) - 1.0)


# ln(1+u) = 2 atanh(s), s = u / (2 + u) = 2 sum_k s^(2k+1) / (2k+1). For |u| < 1/4, |s| < 1/7 and
# 12 terms leave (1/49)^12 / 25 < 1e-21.
_ATANH_COEFFS = [1.0 / (2 * k + 1) for k in range(12)]


def log1p(u):
    """ln(1 + u), accurate also for |u| << 1; u <= -1 is clamped to 1 + u = 1e-30 (no -inf)."""
    small = dr.abs(u) < 0.25
    us = dr.select(small, u, 0.0)
    s = us / (2.0 + us)
    series = 2.0 * s * _horner(s * s, _ATANH_COEFFS)
    return dr.select(small, series, dr.log(dr.maximum(1.0 + u, TINY_LOG_ARGUMENT)))


def log1mexp(y):
    """ln(1 - e^-y) for y > 0, without cancellation (Maechler's switch at y = ln 2).

    y <= 0 is clamped to y = 1e-30 (the result is then about -69, finite)."""
    y = dr.maximum(y, TINY_LOG_ARGUMENT)
    near0 = y < _LN2
    return dr.select(near0,
                     dr.log(dr.maximum(-expm1(-dr.select(near0, y, _LN2)), TINY_LOG_ARGUMENT)),
                     log1p(-dr.exp(-dr.select(near0, _LN2, y))))


# --- modified Bessel function I0 -----------------------------------------------------------------

_I0_SWITCH = 16.0
# Power series I0(x) = sum_k (x^2/4)^k / (k!)^2 (A&S 9.6.10), written in s = (x / 16)^2 so that no
# coefficient underflows in float32: b_k = 64^k / (k!)^2. 31 terms converge to < 1e-17 at x = 16.
_I0_SERIES = [(_I0_SWITCH ** 2 / 4.0) ** k / math.factorial(k) ** 2 for k in range(31)]
# Hankel expansion e^-x I0(x) sqrt(2 pi x) ~ sum_k a_k x^-k, a_k = ((2k-1)!!)^2 / (k! 8^k)
# (A&S 9.7.1; all terms positive). 31 terms: error 3e-15 at x = 16, falling fast above.
_I0_ASYMPTOTIC = [1.0]
for _k in range(1, 31):
    _I0_ASYMPTOTIC.append(_I0_ASYMPTOTIC[-1] * (2 * _k - 1) ** 2 / (8.0 * _k))
del _k


def _log_i0_series(x):
    """ln I0(x) from the power series; also accurate relative to ln I0 ~ x^2/4 as x -> 0."""
    s = (x * (1.0 / _I0_SWITCH)) ** 2
    return log1p(s * _horner(s, _I0_SERIES[1:]))


def _log_i0e_asymptotic(x):
    """ln(e^-x I0(x)) = -ln(2 pi x)/2 + ln(sum_k a_k x^-k) for large x (A&S 9.7.1)."""
    y = 1.0 / x
    return -0.5 * (_LN_2PI + dr.log(x)) + dr.log(_horner(y, _I0_ASYMPTOTIC))


# float32: the same two expansions truncated for single precision and switched at x = 8 give
# ln i0e to ~1e-8 absolute at about half the cost of the 31-term double-precision ones; in float32 this
# is most of the cost of the longitudinal function M.
_F32_SWITCH = 8.0
_F32_SERIES = [(_F32_SWITCH ** 2 / 4.0) ** k / math.factorial(k) ** 2 for k in range(16)]   # in (x/8)^2
_F32_HANKEL = [1.0]
for _k in range(1, 11):
    _F32_HANKEL.append(_F32_HANKEL[-1] * (2 * _k - 1) ** 2 / (8.0 * _k))
del _k


#: relative truncation error allowed in the float32 series of I0 (1/32 of float32's half ulp)
_F32_SERIES_TOLERANCE = 2.0 ** -30


def _f32_series_terms(ax_max: float) -> int:
    """Terms of the float32 I0 series that reach _F32_SERIES_TOLERANCE for every ax <= ax_max: the
    terms (ax^2/4)^k / (k!)^2 fall faster than geometrically once k^2 > ax^2/4, so the first k
    whose term is below the tolerance / 2 bounds the rest (I0 >= 1); at most the full 16 (ax <= 8)."""
    t, k, term = 0.25 * ax_max * ax_max, 0, 1.0
    while k < len(_F32_SERIES):
        k += 1
        term *= t / (k * k)
        if term < 0.5 * _F32_SERIES_TOLERANCE and t / ((k + 1) ** 2) <= 0.5:
            return k
    return len(_F32_SERIES)


def i0e_f32_factors(ax, ax_max=None):
    """(f, s) with i0e(ax) = f e^s for float32 arrays, ax >= 0: series below 8 (f = I0(ax), s = -ax;
    error < 2e-9 relative), Hankel above (f = e^-ax I0(ax), s = 0; < 2e-8). f is in [0.13, 428], so
    a caller that has an exponential anyway folds s into it and needs no log. ``ax_max``: a bound on
    ax known to the caller (a number); below the switch the Hankel branch, which no lane would take,
    is not computed, and the series stops at the terms ax_max needs (:func:`_f32_series_terms`)."""
    if ax_max is not None and ax_max < _F32_SWITCH:
        terms = _f32_series_terms(ax_max)
        return _horner(ax * ax * (1.0 / (_F32_SWITCH * _F32_SWITCH)), _F32_SERIES[:terms]), -ax
    big = ax >= _F32_SWITCH
    xs = dr.select(big, _F32_SWITCH, ax)
    xb = dr.select(big, ax, _F32_SWITCH)
    series = _horner(xs * xs * (1.0 / (_F32_SWITCH * _F32_SWITCH)), _F32_SERIES)   # I0(xs)
    # e^-xb I0(xb): 1/xb as the square of 1/sqrt(xb) (a division less; the expansion's sensitivity
    # to 1/xb <= 1/8 is < 0.02, so its few ulps stay below float32 rounding of the result)
    r = dr.rsqrt(xb)
    hankel = _horner(r * r, _F32_HANKEL) * (r * (1.0 / math.sqrt(2.0 * math.pi)))
    return dr.select(big, hankel, series), dr.select(big, 0.0, -xs)


def is_f32_array(x) -> bool:
    return bool(dr.is_jit_v(x) and dr.type_v(x) == dr.VarType.Float32)


def _log_i0e_f32(ax):
    """ln i0e for float32 arrays (:func:`i0e_f32_factors`), one log for both branches."""
    f, s = i0e_f32_factors(ax)
    return dr.log(f) + s


def log_i0e(x):
    """ln(e^-|x| I0(x)) = ln I0(x) - |x|: the scaled Bessel function in log form (never overflows).

    I0 is even, so negative x is allowed. Power series below |x| = 16, asymptotic expansion above
    (float32 arrays: shorter expansions switched at 8, accurate to float32 rounding).
    """
    ax = dr.abs(x)
    if is_f32_array(ax):
        return _log_i0e_f32(ax)
    big = ax >= _I0_SWITCH
    xs = dr.select(big, _I0_SWITCH, ax)   # keep each branch inside its own domain
    xb = dr.select(big, ax, _I0_SWITCH)
    return dr.select(big, _log_i0e_asymptotic(xb), _log_i0_series(xs) - xs)


def log_i0(x):
    """ln I0(x) (docs/theory.md §1.2), accurate to ~1e-14 relative (and absolute) in float64 for all x.

    Computed as |x| + ln i0e(x) above x = 16, so it does not overflow for any finite x.
    """
    ax = dr.abs(x)
    big = ax >= _I0_SWITCH
    xs = dr.select(big, _I0_SWITCH, ax)
    xb = dr.select(big, ax, _I0_SWITCH)
    return dr.select(big, xb + _log_i0e_asymptotic(xb), _log_i0_series(xs))


# --- hyperbolic cosecant -------------------------------------------------------------------------

def log_csch(x):
    """ln csch(x) = ln 2 - x - ln(1 - e^{-2x}) for x > 0 (x <= 0 clamped to 1e-30).

    Stable from x ~ 1e-30 (where it is -ln x) to any large x (where it is ln 2 - x)."""
    x = dr.maximum(x, TINY_LOG_ARGUMENT)
    return _LN2 - x - log1mexp(2.0 * x)


def csch(x):
    """csch(x) = 1 / sinh(x) = 2 e^{-|x|} / (1 - e^{-2|x|}) with the sign of x.

    Accurate for small |x| (through expm1); |x| < 1e-30 is clamped, so csch(0) = 1e30 (finite)."""
    ax = dr.maximum(dr.abs(x), TINY_DENOMINATOR)
    mag = 2.0 * dr.exp(-ax) / dr.maximum(-expm1(-2.0 * ax), TINY_DENOMINATOR)
    return dr.select(x < 0.0, -mag, mag)


# --- wrapped Gaussian --------------------------------------------------------------------------

_WG_SWITCH = math.pi  # variance at which the image sum hands over to the Fourier series


def _wg_images(x, v, k_max):
    """sum_{|k| <= k_max} exp(-(x - 2 pi k)^2 / (2 v)) / sqrt(2 pi v), x in [-pi, pi)."""
    inv2v = 0.5 / v
    acc = dr.exp(-x * x * inv2v)
    for k in range(1, k_max + 1):
        a = x - dr.two_pi * k
        b = x + dr.two_pi * k
        acc += dr.exp(-a * a * inv2v) + dr.exp(-b * b * inv2v)
    return acc * dr.rsqrt(dr.two_pi * v)


def _wg_fourier(x, v):
    """(1 + 2 sum_{n=1}^{6} exp(-n^2 v / 2) cos(n x)) / (2 pi)."""
    acc = 1.0
    for n in range(1, 7):
        acc += 2.0 * dr.exp(-0.5 * n * n * v) * dr.cos(n * x)
    return dr.maximum(acc * dr.inv_two_pi, 0.0)


def wrapped_gaussian(phi, v):
    """Density on the circle of a Gaussian of *variance* ``v`` wrapped over 2 pi (d'Eon 2011 D_p).

    D(phi; v) = sum_k exp(-(phi - 2 pi k)^2 / (2 v)) / sqrt(2 pi v)  (docs/theory.md §1.5)
              = (1 + 2 sum_n exp(-n^2 v / 2) cos(n phi)) / (2 pi)   (its Fourier series).

    phi is first wrapped to [-pi, pi). For v < pi the images k = -2..2 are summed (the first omitted
    one is >= 5 pi away: relative error < exp(-25 pi / 2) ~ 1e-17); for v >= pi the Fourier series
    with n <= 6 (omitted terms < exp(-49 pi / 2) ~ 1e-33). When v is a Python number the branch is
    chosen in Python, and for v < 1 three images suffice (first omitted >= 3 pi away: < e^-44).
    Integrates to 1 over any interval of length 2 pi; tends to 1/(2 pi) for large v. v is clamped
    to >= 1e-30.
    """
    x = wrap_pi(phi)
    if isinstance(v, (int, float)):
        v = max(float(v), TINY_DENOMINATOR)
        if v >= _WG_SWITCH:
            return _wg_fourier(x, v)
        return _wg_images(x, v, 1 if v < 1.0 else 2)
    v = dr.maximum(v, TINY_DENOMINATOR)
    narrow = v < _WG_SWITCH
    images = _wg_images(x, dr.select(narrow, v, _WG_SWITCH), 2)
    fourier = _wg_fourier(x, dr.select(narrow, _WG_SWITCH, v))
    return dr.select(narrow, images, fourier)


# --- Gauss-Legendre quadrature -------------------------------------------------------------------

@cached("Gauss-Legendre rules", 256)
def _gauss_legendre(n: int):
    x, w = np.polynomial.legendre.leggauss(n)
    x.setflags(write=False)
    w.setflags(write=False)
    return x, w


def gauss_legendre(n: int = 70):
    """(nodes, weights) of the n-point Gauss-Legendre rule on [-1, 1] as read-only float64 numpy
    arrays (cached). Exact for polynomials of degree <= 2n - 1."""
    n = int(n)
    if n < 1:
        raise ValueError(f"gauss_legendre needs n >= 1, got {n}")
    return _gauss_legendre(n)


def mix32(x):
    """Murmur3's 32-bit finaliser of the UInt32 array x: every bit of x stirred into every bit of the
    result (the seed of a pseudo-random number that depends on x alone)."""
    x = x ^ (x >> 16)
    x = x * 0x85EBCA6B
    x = x ^ (x >> 13)
    x = x * 0xC2B2AE35
    return x ^ (x >> 16)
