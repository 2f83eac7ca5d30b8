"""The microfacet distributions against their defining integrals (docs/theory.md §4).

Each distribution's D, Smith G1 and slope sampler are checked against the identities that define
them, by numerical quadrature in double precision, never against earlier output:
normalisation of the projected area, the Smith identity for G1, the sampler's density, and the
visible-normal sampler's density (with a negative control: the D|m.n| sampler under the same test).
"""
from __future__ import annotations

import math

import drjit as dr
import numpy as np
import pytest

from fiberlab.errors import FiberlabError
from fiberlab.microfacets import (DISTRIBUTIONS, check_distribution, ndf, ndf_log_derivative, sample_slope,
                                  sample_visible, smith_g1, visible_density)

F64 = dr.llvm.Float64
F32 = dr.llvm.Float


def np_of(f, *args):
    return np.asarray(f(*[F64(np.asarray(a, dtype=np.float64)) if isinstance(a, np.ndarray) else a for a in args]))


def _hemisphere(n=1200):
    """Gauss-Legendre nodes in cos(theta_m) on (0, 1] and uniform nodes in phi_m."""
    x, w = np.polynomial.legendre.leggauss(n)
    c = 0.5 * (x + 1)
    return c, 0.5 * w


@pytest.mark.parametrize("distribution", DISTRIBUTIONS)
@pytest.mark.parametrize("beta", [0.05, 0.3, 1.0])
def test_projected_microfacet_area_is_one(distribution, beta):
    """The integral of D(m) cos(theta_m) over the hemisphere is 1 (the facets tile the surface)."""
    c, w = _hemisphere()
    D = np_of(ndf, c, beta, distribution)
    total = 2 * math.pi * np.sum(w * D * c)
    # the GGX tail beyond the last node is O(beta^2 (1 - c_max)) ~ 1e-7 at n = 1200
    assert abs(total - 1) < 1e-5, total


@pytest.mark.parametrize("distribution", DISTRIBUTIONS)
@pytest.mark.parametrize("beta,theta_v", [(0.1, 1.2), (0.3, 0.6), (0.5, 1.45), (1.0, 1.0)])
def test_smith_g1_satisfies_the_projected_area_identity(distribution, beta, theta_v):
    """Smith: G1(v) * integral of max(0, v.m) D(m) dm = v.n (Walter eq. 16 with the Smith G1).

    This is what makes the simulator's importance weight |i.m| G1(i) / (|i.n| |m.n|) average to 1.
    """
    n_t, n_p = 1500, 720
    x, wt = np.polynomial.legendre.leggauss(n_t)
    ct = 0.5 * (x + 1)
    wt = 0.5 * wt
    phi = (np.arange(n_p) + 0.5) * 2 * math.pi / n_p
    st = np.sqrt(1 - ct ** 2)
    vx, vz = math.sin(theta_v), math.cos(theta_v)
    vm = np.maximum(vx * st[:, None] * np.cos(phi)[None, :] + vz * ct[:, None], 0)
    D = np_of(ndf, ct, beta, distribution)
    integral = np.sum(wt[:, None] * D[:, None] * vm) * 2 * math.pi / n_p
    g1 = float(np_of(smith_g1, np.array([vz]), beta, distribution)[0])
    assert abs(g1 * integral / vz - 1) < 1e-4, (g1, integral, vz)


@pytest.mark.parametrize("distribution", DISTRIBUTIONS)
def test_g1_is_one_at_normal_incidence_and_for_a_smooth_surface(distribution):
    assert float(np_of(smith_g1, np.array([1.0]), 0.5, distribution)[0]) == 1.0
    assert float(np_of(smith_g1, np.array([0.3]), 0.0, distribution)[0]) == 1.0
    assert float(np_of(smith_g1, np.array([0.0]), 0.3, distribution)[0]) == 0.0


@pytest.mark.parametrize("distribution", DISTRIBUTIONS)
@pytest.mark.parametrize("beta", [0.1, 0.5])
def test_sampled_slopes_have_density_D_cos(distribution, beta):
    """Histogram of cos(theta_m) of sampled normals against the CDF of D(m) cos(theta_m):
    a chi-square over 20 equal-probability bins, float32 as in the tracer."""
    n = 1 << 20
    rng = np.random.default_rng(5)
    u1, u2 = (F32(rng.random(n, dtype=np.float32)) for _ in range(2))
    sx, sy = sample_slope(u1, u2, beta, distribution)
    r2 = np.asarray(sx, dtype=np.float64) ** 2 + np.asarray(sy, dtype=np.float64) ** 2
    # the CDF of tan^2(theta_m) under D(m) cos(theta_m): Beckmann 1 - exp(-t/beta^2), GGX t / (t + beta^2)
    cdf = 1 - np.exp(-r2 / beta ** 2) if distribution == "beckmann" else r2 / (r2 + beta ** 2)
    counts = np.histogram(cdf, bins=20, range=(0, 1))[0]
    chi2 = ((counts - n / 20) ** 2 / (n / 20)).sum()
    assert chi2 < 45.3, chi2       # 99.9 % quantile of chi-square with 19 degrees of freedom
    az = np.arctan2(np.asarray(sy), np.asarray(sx))
    counts = np.histogram(az, bins=16, range=(-math.pi, math.pi))[0]
    assert ((counts - n / 16) ** 2 / (n / 16)).sum() < 37.7     # 99.9 %, 15 dof


def _visible_chi2(m, v, beta, distribution, bins=12):
    """Pearson chi-square of the normals m (3, n) against visible_density from v, on bins of
    (the CDF of tan^2 theta_m under D cos, phi_m), expected counts by the midpoint rule in those
    variables; cells expected below 20 pooled. Returns (chi2, its 99.9 % quantile)."""
    from scipy import stats

    def cell(c, phi):
        t2 = (1 - c * c) / np.maximum(c * c, 1e-300) / beta ** 2
        q = 1 - np.exp(-t2) if distribution == "beckmann" else t2 / (1 + t2)
        return np.minimum((q * bins).astype(int), bins - 1) * bins + np.minimum(
            ((phi + math.pi) / (2 * math.pi) * bins).astype(int), bins - 1)

    n = m.shape[1]
    counts = np.bincount(cell(m[2], np.arctan2(m[1], m[0])), minlength=bins * bins)
    # midpoints in (r, phi) (below), 60 in phi per cell; d omega = |dc/dq| dq dphi with
    # c = (1 + beta^2 t)^(-1/2), t = tan^2 theta_m / beta^2 (the inverse of the CDF above)
    # (q = 1 - (1 - r)^2, midpoints in r: GGX's grazing tail, dt/dq = 1 / (1 - q)^2, stays finite)
    r = (np.arange(400 * bins) + 0.5) / (400 * bins)
    q = 1 - (1 - r) ** 2
    t = -np.log1p(-q) if distribution == "beckmann" else q / (1 - q)
    dt_dq = 1 / (1 - q) if distribution == "beckmann" else 1 / (1 - q) ** 2
    c = 1 / np.sqrt(1 + beta ** 2 * t)
    w = 0.5 * beta ** 2 * c ** 3 * dt_dq * 2 * (1 - r) / r.size
    phi = -math.pi + (np.arange(60 * bins) + 0.5) * (2 * math.pi / (60 * bins))
    C, P = np.meshgrid(c, phi, indexing="ij")
    s = np.sqrt(1 - C * C)
    vm = v[0] * s * np.cos(P) + v[1] * s * np.sin(P) + v[2] * C
    d = np_of(visible_density, np.full(C.size, v[2]), vm.ravel(), C.ravel(), beta, distribution).reshape(C.shape)
    expected = np.bincount(cell(C, P).ravel(), weights=(d * w[:, None] * (2 * math.pi / phi.size)).ravel(),
                           minlength=bins * bins) * n
    assert abs(expected.sum() / n - 1) < 1e-3, expected.sum() / n        # the density integrates to 1
    keep = expected >= 20
    obs = np.append(counts[keep], counts[~keep].sum())
    exp = np.append(expected[keep], expected[~keep].sum())
    if exp[-1] < 20:
        obs, exp = obs[:-1], exp[:-1]
    chi2 = float(((obs - exp) ** 2 / exp).sum())
    return chi2, stats.chi2.ppf(0.999, len(obs) - 1)


@pytest.mark.parametrize("distribution", DISTRIBUTIONS)
@pytest.mark.parametrize("beta", [0.1, 0.5])
@pytest.mark.parametrize("theta_v", [0.0, 0.8, 1.4])
def test_visible_normals_have_the_visible_density(distribution, beta, theta_v):
    """sample_visible draws m with density G1(v) max(0, v.m) D(m) / (v.n) (2^20 normals, float32 as in
    the models; chi-square at 99.9 %), and that density integrates to 1; negative control at
    grazing incidence: normals drawn from D(m)|m.n| are rejected by the same test."""
    n = 1 << 20
    rng = np.random.default_rng(8)
    v = (math.sin(theta_v) * math.cos(0.4), math.sin(theta_v) * math.sin(0.4), math.cos(theta_v))
    u1, u2 = (F32(rng.random(n, dtype=np.float32)) for _ in range(2))
    m = np.array([np.asarray(x, dtype=np.float64) for x in sample_visible(tuple(F32(x) for x in v), u1, u2, beta,
                                                                            distribution)])
    assert np.isfinite(m).all() and (m[2] >= 0).all()
    chi2, limit = _visible_chi2(m, v, beta, distribution)
    assert chi2 < limit, (chi2, limit)
    if theta_v == 1.4:
        sx, sy = (np.asarray(x, dtype=np.float64) for x in sample_slope(u1, u2, beta, distribution))
        k = 1 / np.sqrt(1 + sx * sx + sy * sy)
        wrong = np.array([-sx * k, -sy * k, k])
        assert _visible_chi2(wrong, v, beta, distribution)[0] > 10 * limit


@pytest.mark.parametrize("distribution", DISTRIBUTIONS)
@pytest.mark.parametrize("beta", [0.02, 0.3, 0.9])
def test_ndf_log_derivative_is_the_derivative_of_ln_d(distribution, beta):
    """d ln D / d cos against a central difference of ln D (double precision) over cos in
    [0.05, 0.999] where D is representable: relative error < 1e-6 (the difference's own ~h^2)."""
    c = np.linspace(0.05, 0.999, 200)
    h = 1e-6
    lo, hi = np_of(ndf, c - h, beta, distribution), np_of(ndf, c + h, beta, distribution)
    keep = lo > 1e-250
    assert keep.sum() >= 20
    c, lo, hi = c[keep], lo[keep], hi[keep]
    num = (np.log(hi) - np.log(lo)) / (2 * h)
    exact = np_of(ndf_log_derivative, c, beta, distribution)
    np.testing.assert_allclose(exact, num, rtol=1e-6, atol=1e-6 * np.abs(num).max())


def test_the_two_distributions_differ():
    """Negative control: GGX has the heavier tail (at tan(theta_m) = 3 beta, D differs by orders)."""
    c = np.array([1 / math.sqrt(1 + (3 * 0.2) ** 2)])
    db, dg = (float(np_of(ndf, c, 0.2, d)[0]) for d in DISTRIBUTIONS)
    assert dg > 20 * db


@pytest.mark.parametrize("bad", ["phong", "", None, 3, "beckman"])
def test_an_unknown_distribution_is_a_one_line_error(bad):
    with pytest.raises(FiberlabError, match="microfacets must be one of beckmann, ggx"):
        check_distribution(bad)


def test_names_are_case_insensitive():
    assert check_distribution(" GGX ") == "ggx"
