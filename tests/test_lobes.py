"""Lobe building blocks: M and its sampler, Phi, A, the chord length, N_p.

References are independent: direct quadrature, a closed-form Fresnel in Bravais form, and small
numpy ray tracers (2-D in the normal plane with eta', 3-D with eta)."""
import math

import fiberlab  # noqa: F401  (selects a usable libLLVM before drjit loads)
import numpy as np
import pytest
import scipy.special as sp
from drjit.llvm import Float, Float64

from fiberlab.frame import eta_perp
from fiberlab.lobes.azimuthal import (attenuation, attenuation_residual, azimuthal_scattering,
                                      azimuthal_shift, gamma_t, internal_path_length,
                                      residual_energy, smooth_reflection_azimuth)
from fiberlab.lobes.longitudinal import longitudinal_scattering, sample_longitudinal
from fiberlab.special import gauss_legendre

ETAS = [1.55, 1.55 / 1.33]


def np64(a):
    return np.asarray(a, dtype=np.float64)


def M(v, tc, to, Type=Float64):
    to = np.atleast_1d(np.asarray(to, dtype=np.float64))
    return np64(longitudinal_scattering(Type(np.full(to.size, v)), Type(np.full(to.size, tc)), Type(to)))


def peak_panels(center, width, n_per=24, span=40):
    """Composite Gauss-Legendre nodes/weights on [-pi/2, pi/2] with panels of one `width` around
    `center` (out to +-span widths) so that a lobe of std `width` is resolved for any width."""
    edges = np.concatenate([[-np.pi / 2, np.pi / 2], center + width * np.arange(-span, span + 1)])
    edges = np.unique(np.clip(edges, -np.pi / 2, np.pi / 2))
    x, w = gauss_legendre(n_per)
    a, b = edges[:-1, None], edges[1:, None]
    return (0.5 * (b - a) * x + 0.5 * (a + b)).ravel(), (0.5 * (b - a) * w).ravel()


def h_quadrature(n=400):
    """Nodes/weights for int_{-1}^{1} f(h) dh through h = sin(gamma): A(p, h) has sqrt(1 - h^2)
    behaviour at the edges, which the substitution removes (spectral convergence)."""
    g, w = gauss_legendre(n)
    g = g * np.pi / 2
    return np.sin(g), w * np.pi / 2 * np.cos(g)


# --- longitudinal M -----------------------------------------------------------------------------

@pytest.mark.parametrize("v", np.logspace(-4, 1, 11))
def test_M_is_normalised(v):
    # int M cos(theta_o) d theta_o = 1 (docs/theory.md §1.1). Panels of width sqrt(v) around the cone make
    # the quadrature error < 1e-12, so the 1e-5 tolerance of the brief tests the formula, not it.
    for tc in np.linspace(-1.5, 1.5, 7).tolist() + [1.6, -1.65]:      # beyond the pole: folded cone
        t, w = peak_panels(tc if abs(tc) <= np.pi / 2 else np.sign(tc) * np.pi - tc, math.sqrt(v))
        total = np.sum(M(v, tc, t) * np.cos(t) * w)
        assert abs(total - 1.0) < 1e-5, (v, tc, total)


def test_M_matches_direct_formula_where_it_does_not_overflow():
    # paper eq. 5 literally: csch(1/v)/(2v) exp(sin tc sin to / v) I0(cos tc cos to / v), in float64
    rng = np.random.default_rng(1)
    for v in (0.02, 0.1, 0.5, 2.0, 10.0):
        tc, to = rng.uniform(-1.5, 1.5, 50), rng.uniform(-1.5, 1.5, 50)
        direct = (1 / np.sinh(1 / v) / (2 * v) * np.exp(np.sin(tc) * np.sin(to) / v)
                  * sp.i0(np.cos(tc) * np.cos(to) / v))
        got = np64(longitudinal_scattering(v, Float64(tc), Float64(to)))
        assert np.allclose(got, direct, rtol=1e-11, atol=0)


@pytest.mark.parametrize("Type", [Float, Float64])
def test_M_finite_nonnegative_at_poles(Type):
    half = np.pi / 2
    for v in [1e-8, 1e-6] + np.logspace(-4, 1, 6).tolist() + [100.0]:
        for tc in (-half, -1.0, 0.0, 1.5, half, 1.7):
            got = M(v, tc, [-half, -1.5707, 0.0, 1.5707, half], Type)
            assert np.all(np.isfinite(got)) and np.all(got >= 0), (v, tc, got)


def test_M_small_v_is_gaussian_of_variance_v():
    # docs/theory.md §1.2: for small v, M cos is ~ a Gaussian of std sqrt(v) about theta_cone
    v, tc = 1e-4, 0.4
    t, w = peak_panels(tc, 0.01)
    dens = M(v, tc, t) * np.cos(t)
    mean = np.sum(t * dens * w)
    std = math.sqrt(np.sum((t - mean) ** 2 * dens * w))
    assert abs(std / 0.01 - 1) < 0.01 and abs(mean - tc) < 0.01 * 0.01 * 10


# --- sampling M ------------------------------------------------------------------------------------

@pytest.mark.parametrize("v", [1e-3, 0.05, 0.5])
@pytest.mark.parametrize("tc", [0.3, -1.2])
def test_sample_longitudinal_matches_M_cos(v, tc):
    n = 200_000
    rng = np.random.default_rng(12345)
    u1, u2 = rng.random(n), rng.random(n)
    s = np.sort(np64(sample_longitudinal(Float64(u1), Float64(u2), v, tc)))
    # CDF of M cos by composite quadrature (error ~1e-12 per panel, far below the KS scale)
    t, w = peak_panels(tc, math.sqrt(v), n_per=16)
    order = np.argsort(t)
    t, dens = t[order], (M(v, tc, t) * np.cos(t) * w)[order]
    cdf = np.cumsum(dens) - 0.5 * dens
    model = np.interp(s, t, cdf)
    ks = np.max(np.abs(model - (np.arange(n) + 0.5) / n))
    # Kolmogorov: P(sqrt(n) D > 1.95) = 0.1 %; fixed seed, so this is deterministic
    assert ks < 1.95 / math.sqrt(n), ks


@pytest.mark.parametrize("Type", [Float, Float64])
def test_sample_longitudinal_never_nan(Type):
    eps = 2.0 ** -24 if Type is Float else 2.0 ** -53
    us = [0.0, 1e-300, 1e-12, 0.5, 1 - eps, 1.0]
    U1, U2, V, TC = np.meshgrid(us, [0.0, 0.25, 1 - eps], np.logspace(-4, 1, 11),
                                [-np.pi / 2, -1.2, 0.0, 1.5, np.pi / 2, 1.7])
    got = np64(sample_longitudinal(Type(U1.ravel()), Type(U2.ravel()), Type(V.ravel()), Type(TC.ravel())))
    assert np.all(np.isfinite(got)) and np.all(np.abs(got) <= np.pi / 2 + 1e-6)


# --- attenuation ------------------------------------------------------------------------------------

def fresnel_bravais(h, theta, eta):
    """Unpolarised Fresnel in Marschner's Bravais form (docs/theory.md §1.6): s with eta', p with eta'',
    both with gamma_t from eta' -- an independent formula from optics.fresnel_dielectric."""
    ep = np.sqrt(eta ** 2 - np.sin(theta) ** 2) / np.cos(theta)
    epp = eta ** 2 / ep
    ci = np.sqrt(1 - h * h)
    ct = np.sqrt(1 - (h / ep) ** 2)
    rs = (ci - ep * ct) / (ci + ep * ct)
    rp = (epp * ci - ct) / (epp * ci + ct)
    return 0.5 * (rs ** 2 + rp ** 2)


@pytest.mark.parametrize("eta", ETAS)
def test_attenuation_r_is_bravais_fresnel(eta):
    h, th = np.meshgrid(np.linspace(-0.999, 0.999, 41), np.linspace(0, 1.5, 11))
    got = np64(attenuation(0, Float64(h.ravel()), Float64(th.ravel()), eta))
    assert np.allclose(got, fresnel_bravais(h.ravel(), th.ravel(), eta), rtol=1e-10, atol=1e-14)


@pytest.mark.parametrize("eta", ETAS)
def test_attenuation_sums_to_one_without_absorption(eta):
    # sum_p 1/2 int A(p, h) dh = 1 at mu_a = 0 (docs/theory.md §1.6 "lossless check"): P explicit orders
    # plus the geometric tail (1 - F) F^P, computed here from A(0) = F independently of the code's
    # own residual.
    h, wh = h_quadrature()
    for theta in np.linspace(0.0, 1.55, 8):
        H, T = Float64(h), Float64(np.full(h.size, theta))
        P = 60
        orders = [np64(attenuation(p, H, T, eta, 0.0)) for p in range(P + 1)]
        F = orders[0]
        total = 0.5 * np.sum(wh * (sum(orders) + (1 - F) * F ** P))
        assert abs(total - 1.0) < 1e-12, (theta, total)
        assert np.allclose(np64(attenuation_residual(P + 1, H, T, eta, 0.0)), (1 - F) * F ** P, rtol=1e-10, atol=1e-300)


@pytest.mark.parametrize("eta", ETAS)
def test_attenuation_with_absorption_is_geometric(eta):
    h = np.linspace(-0.99, 0.99, 31)
    for theta, mu in ((0.0, 0.3), (0.9, 2.0), (1.4, 0.05)):
        H, T = Float64(h), Float64(np.full(h.size, theta))
        F = fresnel_bravais(h, theta, eta)
        # transmittance along the exact chord (3-D tracer below checks the chord itself)
        Tr = np.exp(-mu * np64(internal_path_length(H, T, eta)))
        closed = (1 - F) ** 2 * Tr / (1 - F * Tr)
        # orders 1..3 against the formula written out; orders 1..24 plus the code's closed-form
        # residual from 25 on against the geometric sum
        for p in (1, 2, 3):
            assert np.allclose(np64(attenuation(p, H, T, eta, mu)), (1 - F) ** 2 * F ** (p - 1) * Tr ** p, rtol=1e-10)
        explicit = sum(np64(attenuation(p, H, T, eta, mu)) for p in range(1, 25))
        explicit += np64(attenuation_residual(25, H, T, eta, mu))
        assert np.allclose(explicit, closed, rtol=1e-9)
        assert np.allclose(np64(attenuation_residual(1, H, T, eta, mu)), closed, rtol=1e-9)
        # channels as a list give one result per channel
        chans = attenuation(2, H, T, eta, [0.0, mu])
        assert np.allclose(np64(chans[1]), (1 - F) ** 2 * F * Tr ** 2, rtol=1e-9)


# --- geometry: tiny independent ray tracers -------------------------------------------------------

def refract(d, n, eta):
    """Refract unit d at unit normal n (n on the incident side, d.n < 0), relative index eta."""
    c = -np.dot(d, n)
    k = 1 - (1 - c * c) / eta ** 2
    assert k >= 0, "unexpected total internal reflection"
    return d / eta + (c / eta - math.sqrt(k)) * n


def reflect(d, n):
    return d - 2 * np.dot(d, n) * n


def trace(h, p, eta, theta=0.0):
    """Trace the specular path of order p through a unit cylinder along x (3-D, index eta).

    Arrival direction w_a = (sin theta, cos theta, 0) (phi_a = 0); entry point from docs/theory.md §5.2,
    p_perp = cos(gamma_i) u - h u_perp with u = (1, 0), u_perp = (0, 1). Returns the exit direction
    and the lengths of the internal segments."""
    w_a = np.array([math.sin(theta), math.cos(theta), 0.0])
    d = -w_a
    pos = np.array([0.0, math.sqrt(1 - h * h), -h])
    n = np.array([0.0, pos[1], pos[2]])
    if p == 0:
        return reflect(d, n), []
    d = refract(d, n, eta)
    lengths = []
    for k in range(p):
        dp = d[1:]
        t = -2 * np.dot(pos[1:], dp) / np.dot(dp, dp)       # chord to the far side
        pos = pos + t * d
        lengths.append(t)
        n = np.array([0.0, pos[1], pos[2]])
        if k < p - 1:
            d = reflect(d, n)                               # internal reflection
        else:
            d = refract(d, -n, 1 / eta)                     # exit (normal toward the inside side)
    return d, lengths


def trace_2d(h, p, eta_p):
    """The same in the normal plane only: a unit circle with Bravais' index eta'."""
    d = np.array([-1.0, 0.0])
    pos = np.array([math.sqrt(1 - h * h), -h])
    if p == 0:
        return reflect(d, pos)
    d = refract(d, pos, eta_p)
    for k in range(p):
        pos = pos + (-2 * np.dot(pos, d)) * d
        d = reflect(d, pos) if k < p - 1 else refract(d, -pos, 1 / eta_p)
    return d


def wrap(x):
    return (x + np.pi) % (2 * np.pi) - np.pi


@pytest.mark.parametrize("eta", ETAS)
@pytest.mark.parametrize("p", [0, 1, 2])
def test_phi_matches_2d_trace(eta, p):
    for theta in (0.0, 0.7, 1.3):
        ep = float(np64(eta_perp(Float64(eta), Float64(theta)))[0])
        for h in np.linspace(-0.98, 0.98, 25):
            d = trace_2d(h, p, ep)
            want = math.atan2(d[1], d[0])
            got = float(np64(azimuthal_shift(p, Float64(h), Float64(ep)))[0])
            assert abs(wrap(got - want)) < 1e-10, (theta, h, got, want)


@pytest.mark.parametrize("eta", ETAS)
def test_phi_and_chord_match_3d_trace(eta):
    # 3-D: the exit azimuth equals Phi(p, h) with eta'(theta) (Bravais), the exit inclination is
    # -theta, and every internal segment has the length internal_path_length(h, theta, eta).
    for theta in (0.0, 0.5, 1.2):
        ep = np64(eta_perp(Float64(eta), Float64(theta)))[0]
        for h in np.linspace(-0.95, 0.95, 13):
            chord = float(np64(internal_path_length(Float64(h), Float64(theta), eta))[0])
            for p in (0, 1, 2, 3):
                d, lengths = trace(h, p, eta, theta)
                phi_e = math.atan2(d[2], d[1])
                got = float(np64(azimuthal_shift(p, Float64(h), Float64(ep)))[0])
                assert abs(wrap(got - phi_e)) < 1e-10
                assert abs(math.asin(d[0]) + theta) < 1e-10
                assert np.allclose(lengths, chord, rtol=1e-10)


def test_gamma_t_clamped():
    got = np64(gamma_t(Float64([-2.0, -1.0, 0.0, 1.0, 2.0]), Float64(1.0)))
    assert np.allclose(got, [-np.pi / 2, -np.pi / 2, 0, np.pi / 2, np.pi / 2])


# --- azimuthal N_p ---------------------------------------------------------------------------------

@pytest.mark.parametrize("p", [1, 2, 3])
def test_N_integrates_to_attenuation(p):
    eta = 1.55
    xq, wq = gauss_legendre(70)
    hq, whq = h_quadrature()
    for theta_d, mu, v_n in ((0.0, 0.0, 0.005), (0.8, 0.3, 0.2), (-1.3, 0.0, 0.05)):
        # periodic trapezoid in phi with a step well below sqrt(v_n): spectrally accurate
        n = int(2 * np.pi / (math.sqrt(v_n) / 4))
        phi = -np.pi + 2 * np.pi * np.arange(n) / n
        N = np64(azimuthal_scattering(p, Float64(phi), Float64(np.full(n, theta_d)), eta, mu, v_n))
        assert np.all(N >= 0)
        integral = N.sum() * 2 * np.pi / n
        same_nodes = 0.5 * np.sum(wq * np64(attenuation(p, Float64(xq), Float64(np.full(70, theta_d)), eta, mu)))
        exact = 0.5 * np.sum(whq * np64(attenuation(p, Float64(hq), Float64(np.full(hq.size, theta_d)), eta, mu)))
        assert abs(integral - same_nodes) < 1e-10 * max(same_nodes, 1e-3)
        # 70-node Gauss-Legendre on the sqrt(1 - h^2) edge behaviour of A: error ~1e-5 here
        assert abs(same_nodes - exact) < 1e-3 * exact


def test_N_channels_and_residual_energy():
    eta, td = 1.55, Float64(np.linspace(-1.2, 1.2, 7))
    phi = Float64(np.linspace(-3, 3, 7))
    a = azimuthal_scattering(2, phi, td, eta, [0.0, 0.5], 0.1)
    assert np.allclose(np64(a[1]), np64(azimuthal_scattering(2, phi, td, eta, 0.5, 0.1)), rtol=1e-12)
    # the residual energy from p_min = 1 equals the sum of the first orders' energies plus the rest
    xq, wq = gauss_legendre(70)
    for t in (0.0, 0.9):
        T = Float64(np.full(70, t))
        e_orders = sum(0.5 * np.sum(wq * np64(attenuation(p, Float64(xq), T, eta, 0.2))) for p in range(1, 6))
        e = np64(residual_energy(1, Float64(t), eta, 0.2))[0] - np64(residual_energy(6, Float64(t), eta, 0.2))[0]
        assert abs(e - e_orders) < 1e-12


def test_smooth_reflection_azimuth():
    # int N_R dphi = 1/2 int F dh (h = -sin(phi/2)) ...
    hq, whq = h_quadrature()
    n = 20000
    phi = -np.pi + 2 * np.pi * (np.arange(n) + 0.5) / n
    for td in (0.0, 0.7, 1.4):
        NR = np64(smooth_reflection_azimuth(Float64(phi), Float64(np.full(n, td)), 1.55))
        exact = 0.5 * np.sum(whq * fresnel_bravais(hq, td, 1.55))
        # midpoint rule; N_R has a kink at phi = +-pi, error O(step^2)
        assert abs(NR.sum() * 2 * np.pi / n - exact) < 1e-6
    # ... and it is the v_n -> 0 limit of the rough R azimuth (dense nodes, narrow Gaussian):
    phi = np.linspace(-2.5, 2.5, 11)
    td = Float64(np.full(11, 0.3))
    rough = np64(azimuthal_scattering(0, Float64(phi), td, 1.55, 0.0, 1e-3, n_nodes=600))
    smooth = np64(smooth_reflection_azimuth(Float64(phi), td, 1.55))
    # smoothing bias ~ v |N''| / (2N) <~ 1e-3 here (it scales with v: 5e-5 at v = 1e-4); the ripple
    # of 600 nodes (Phi spacing ~0.01 < sqrt(v)/3) is far below that
    assert np.allclose(rough, smooth, rtol=2e-3)


def test_lobe_functions_accept_python_floats():
    assert math.isfinite(longitudinal_scattering(0.01, 0.3, -0.3))
    assert math.isfinite(sample_longitudinal(0.3, 0.7, 0.01, 0.3))
    assert math.isclose(float(attenuation(0, 0.0, 0.0, 1.55)), ((1.55 - 1) / (1.55 + 1)) ** 2, rel_tol=1e-12)
    assert math.isfinite(azimuthal_scattering(1, 0.5, 0.2, 1.55, 0.1, 0.02, n_nodes=8))


def test_float32_M_is_float64_M_to_float32_rounding():
    # the float32 path (normalisation as a factor, Taylor half-angle sine, no log of the Bessel
    # factor) against the float64 log form on float32-exact inputs: the error is the conditioning
    # of M times float32 rounding (|d ln M / d theta_o| ~ 2 |s| / v per unit of theta_o, ~1e-7)
    rng = np.random.default_rng(11)
    n = 1 << 16
    v = (10.0 ** rng.uniform(-3, 1, n)).astype(np.float32)
    tc = rng.uniform(-1.5, 1.5, n).astype(np.float32)
    to = np.clip(tc + np.sqrt(v) * rng.normal(size=n) * 2, -1.5707, 1.5707).astype(np.float32)
    m32 = np.asarray(longitudinal_scattering(Float(v), Float(tc), Float(to)), dtype=np.float64)
    m64 = np.asarray(longitudinal_scattering(Float64(v.astype(np.float64)), Float64(tc.astype(np.float64)),
                                             Float64(to.astype(np.float64))))
    ok = m64 > 1e-6
    s = np.abs(np.sin(0.5 * (to.astype(np.float64) - tc)))
    bound = 1e-6 + 4e-7 * (1.0 + 2.0 * s / v)                  # a few ulps times the conditioning
    rel = np.abs(m32 - m64) / m64
    assert np.all(rel[ok] <= bound[ok]), float(np.max(rel[ok] / bound[ok]))
    assert np.median(rel[ok]) < 3e-7
    # negative control: a theta_o off by one float32 ulp of 1 is visible at small v
    shifted = np.asarray(longitudinal_scattering(Float(v), Float(tc), Float(to + np.float32(6e-8))),
                         dtype=np.float64)
    assert np.max(np.abs(shifted - m32)[ok] / m64[ok]) > 1e-5


def test_float32_bessel_bound_skips_only_the_branch_no_lane_takes():
    from fiberlab.special import i0e_f32_factors
    ax = Float(np.linspace(0.0, 7.5, 4097, dtype=np.float32))
    f0, s0 = i0e_f32_factors(ax)
    f1, s1 = i0e_f32_factors(ax, 7.6)
    assert np.array_equal(np.asarray(f0), np.asarray(f1)) and np.array_equal(np.asarray(s0), np.asarray(s1))
