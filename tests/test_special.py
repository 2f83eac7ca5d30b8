"""Special functions: ln I0, csch, the wrapped Gaussian and Gauss-Legendre, against independent
references (scipy, mpmath, numpy, explicit sums)."""
import math

import fiberlab  # noqa: F401  (selects a usable libLLVM before drjit loads)
import mpmath
import numpy as np
import pytest
import scipy.special as sp
from drjit.llvm import Float, Float64

from fiberlab import special


def np64(a):
    return np.asarray(a, dtype=np.float64)


def ref_log_i0(x):
    """ln I0(x): scipy's scaled Bessel (ln I0 = x + ln i0e) above x = 1e-2; mpmath below, where
    x + ln i0e(x) cancels (ln I0 ~ x^2/4)."""
    x = np.asarray(x, dtype=np.float64)
    out = x + np.log(sp.i0e(x))
    small = x < 1e-2
    with mpmath.workdps(60):
        out[small] = [float(mpmath.log(mpmath.besseli(0, mpmath.mpf(float(v))))) for v in x[small]]
    return out


# --- ln I0 ----------------------------------------------------------------------------------------

def test_log_i0_matches_scipy_over_whole_range():
    # log-spaced over [1e-6, 1e5] plus 0 and dense points around the classic trouble spots: the
    # A&S branch point 3.75, pbrt's series/asymptotic switch at 12 and our own switch at 16.
    x = np.concatenate([[0.0], np.logspace(-6, 5, 400),
                        np.linspace(3.5, 4.0, 51), np.linspace(11.5, 12.5, 51), np.linspace(15.5, 16.5, 101)])
    got = np64(special.log_i0(Float64(x)))
    ref = ref_log_i0(x)
    rel = np.abs(got - ref) / np.maximum(np.abs(ref), 1e-300)
    rel[x == 0] = np.abs(got[x == 0])      # ln I0(0) = 0 exactly
    # brief: relative error <= 1e-6 in float64 (both references are good to ~1e-15)
    assert rel.max() <= 1e-6, (x[rel.argmax()], rel.max())
    # and the error in I0 itself (absolute error of ln I0) is as small
    assert np.abs(got - ref).max() <= 1e-6 * np.maximum(1.0, np.abs(ref)).max()


def test_log_i0_far_beyond_overflow():
    # I0 overflows float64 at x ~ 713; the log form must not. Leading asymptotics: ln I0 ~ x - ln(2 pi x)/2.
    x = np.array([1e3, 1e5, 1e6, 1e10, 1e30])
    got = np64(special.log_i0(Float64(x)))
    lead = x - 0.5 * np.log(2 * np.pi * x) + np.log1p(1 / (8 * x) + 9 / (128 * x * x))
    assert np.all(np.isfinite(got))
    # omitted terms are O(x^-3) ~ 1e-10 at x = 1e3
    assert np.allclose(got, lead, rtol=1e-13, atol=1e-9)


def test_log_i0e_is_log_i0_minus_x():
    x = np.logspace(-3, 4, 60)
    assert np.allclose(np64(special.log_i0e(Float64(x))), ref_log_i0(x) - x, rtol=0, atol=1e-12)


def test_log_i0_scalar_and_python_float():
    assert math.isclose(special.log_i0(3.0), math.log(sp.i0(3.0)), rel_tol=1e-13)
    assert math.isclose(special.log_i0(30.0), 30 + math.log(sp.i0e(30.0)), rel_tol=1e-13)


@pytest.mark.parametrize("Type", [Float, Float64])
def test_log_i0_finite_in_both_precisions(Type):
    x = np.array([0.0, 1e-30, 1e-8, 3.75, 12.0, 16.0, 1e4, 1e30, 3e38 if Type is Float else 1e300])
    got = np64(special.log_i0(Type(x)))
    assert np.all(np.isfinite(got)) and np.all(got >= 0)
    # float32: a few ulps of the value (not a mistake in the formula)
    rel = np.abs(got[:-1] - ref_log_i0(x[:-1])) / np.maximum(ref_log_i0(x[:-1]), 1e-30)
    assert rel.max() < (1e-5 if Type is Float else 1e-12)


# --- csch -------------------------------------------------------------------------------------------

def test_csch_and_log_csch_match_numpy():
    x = np.logspace(-6, 4, 300)
    with np.errstate(over="ignore"):
        ref = 1.0 / np.sinh(x)                                   # exact to ~1 ulp; 0 once sinh overflows
    got = np64(special.csch(Float64(x)))
    assert np.allclose(got, ref, rtol=1e-13, atol=1e-300)
    # ln csch: numpy log(1/sinh) where finite, the exact large-x form ln 2 - x - ln(1 - e^{-2x}) else
    ref_log = np.where(x < 300, -np.log(np.sinh(np.minimum(x, 300))), np.log(2) - x)
    assert np.allclose(np64(special.log_csch(Float64(x))), ref_log, rtol=1e-13, atol=1e-13)
    # odd symmetry
    assert np.allclose(np64(special.csch(Float64(-x[:50]))), -ref[:50], rtol=1e-13)


@pytest.mark.parametrize("Type", [Float, Float64])
def test_csch_finite_in_both_precisions(Type):
    x = np.array([0.0, 1e-30, 1e-6, 1.0, 88.0, 1e4, 1e30])
    for f in (special.csch, special.log_csch):
        assert np.all(np.isfinite(np64(f(Type(x)))))
    assert np.allclose(np64(special.csch(Type(x[2:4]))), 1 / np.sinh(x[2:4]), rtol=1e-6)


def test_expm1_log1p_log1mexp():
    y = np.concatenate([-np.logspace(-12, 1.5, 80), np.logspace(-12, 1.5, 80)])
    assert np.allclose(np64(special.expm1(Float64(y))), np.expm1(y), rtol=1e-14, atol=0)
    u = np.concatenate([-np.logspace(-12, -0.01, 80), np.logspace(-12, 3, 80)])
    assert np.allclose(np64(special.log1p(Float64(u))), np.log1p(u), rtol=1e-14, atol=0)
    z = np.logspace(-10, 2, 80)
    ref = np.where(z < np.log(2), np.log(-np.expm1(-z)), np.log1p(-np.exp(-z)))   # Maechler 2012
    assert np.allclose(np64(special.log1mexp(Float64(z))), ref, rtol=1e-14, atol=0)


# --- wrapped Gaussian --------------------------------------------------------------------------------

def image_sum(phi, v, k=60):
    ks = np.arange(-k, k + 1)
    d = phi[:, None] - 2 * np.pi * ks[None, :]
    return np.exp(-d * d / (2 * v)).sum(axis=1) / np.sqrt(2 * np.pi * v)


@pytest.mark.parametrize("v", [1e-4, 1e-2, 0.3, 1.0, 3.0, np.pi, 3.2, 10.0, 50.0])
def test_wrapped_gaussian_matches_image_sum(v):
    phi = np.linspace(-7.0, 7.0, 301)       # also outside [-pi, pi): the density is periodic
    got = np64(special.wrapped_gaussian(Float64(phi), v))
    assert np.allclose(got, image_sum(phi, v), rtol=1e-12, atol=1e-300)


@pytest.mark.parametrize("v", [1e-5, 1e-3, 0.1, 1.0, 3.0, 10.0, 1e3])
def test_wrapped_gaussian_integrates_to_one(v):
    # periodic trapezoid on [-pi, pi) is spectrally accurate once the step is well below sqrt(v)
    n = max(2000, int(20 * 2 * np.pi / np.sqrt(v)))
    phi = -np.pi + 2 * np.pi * np.arange(n) / n
    integral = np64(special.wrapped_gaussian(Float64(phi), v)).sum() * 2 * np.pi / n
    assert abs(integral - 1.0) < 1e-10


def test_wrapped_gaussian_large_variance_is_uniform_and_finite():
    phi = Float64(np.linspace(-np.pi, np.pi, 9))
    assert np.allclose(np64(special.wrapped_gaussian(phi, 1e4)), 1 / (2 * np.pi), rtol=1e-12)
    for Type in (Float, Float64):
        for v in (0.0, 1e-30, 1e-12, 1e6):
            got = np64(special.wrapped_gaussian(Type(np.linspace(-10, 10, 41)), v))
            assert np.all(np.isfinite(got)) and np.all(got >= 0)


def test_wrapped_gaussian_array_variance():
    v = np.array([1e-3, 0.5, 2.0, 5.0])
    phi = np.array([0.01, -2.0, 3.0, 1.0])
    got = np64(special.wrapped_gaussian(Float64(phi), Float64(v)))
    ref = [image_sum(np.array([p]), vv)[0] for p, vv in zip(phi, v)]
    assert np.allclose(got, ref, rtol=1e-12)


# --- Gauss-Legendre --------------------------------------------------------------------------------

@pytest.mark.parametrize("n", [1, 2, 5, 20, 70])
def test_gauss_legendre_exact_to_degree_2n_minus_1(n):
    x, w = special.gauss_legendre(n)
    assert x.shape == w.shape == (n,)
    assert abs(w.sum() - 2.0) < 1e-13
    for d in range(2 * n):
        exact = 0.0 if d % 2 else 2.0 / (d + 1)
        # Legendre-weighted monomials: exact in exact arithmetic; round-off grows slowly with d
        assert abs(np.dot(w, x ** d) - exact) < 1e-13 * (1 + d), d


def test_gauss_legendre_cached_and_read_only():
    a = special.gauss_legendre(70)
    assert special.gauss_legendre(70)[0] is a[0]
    with pytest.raises(ValueError):
        a[0][0] = 1.0


@pytest.mark.parametrize("bound", [0.3, 0.57, 1.12, 2.0, 4.0, 7.5])
def test_bounded_f32_i0_series_is_as_accurate_as_the_full_one(bound):
    """A known bound on the argument shortens the float32 I0 series (constant-width M) without
    losing accuracy: truncation <= 2^-30 relative (float64 sums), and the float32 values agree with
    the full 16-term series to 1 ulp and with the float64 I0 as closely as the full series does.
    Negative control: one term fewer misses the tolerance for the small bounds, where the count is
    the minimal one."""
    k = special._f32_series_terms(bound)
    x = np.linspace(0.0, bound, 4001)
    exact = np.i0(x)

    def truncated(n):
        return sum(special._F32_SERIES[j] * (x / 8.0) ** (2 * j) for j in range(n))

    assert np.max(np.abs(truncated(k) / exact - 1.0)) <= 2.0 ** -30
    if bound < 2.0:
        assert np.max(np.abs(truncated(k - 1) / exact - 1.0)) > 2.0 ** -30
    ax = Float(x.astype(np.float32))
    short, s_short = special.i0e_f32_factors(ax, bound)
    full, s_full = special.i0e_f32_factors(ax)
    short, full = np.asarray(short, dtype=np.float64), np.asarray(full, dtype=np.float64)
    np.testing.assert_array_equal(np.asarray(s_short), np.asarray(s_full))
    assert np.max(np.abs(short - full) / full) <= 2.0 ** -23
    x32 = np.asarray(ax, dtype=np.float64)
    err_short = np.max(np.abs(short / np.i0(x32) - 1.0))
    err_full = np.max(np.abs(full / np.i0(x32) - 1.0))
    assert err_short <= max(err_full, 2.0 ** -23)
