"""Nusselt-disk maps and the non-separable lobe geometry (fiberlab.lobes.nusselt; docs/nusselt.md).

The reference throughout is an independent 3-D vector calculation: exact mirror and Snell laws at
the tilted shading normal n_s = (sin a, cos a n_y, cos a n_z) of the project's simulator, and exact
ray-circle intersections inside the fiber.  Nothing here reuses the Nusselt formalism.
"""
from __future__ import annotations

import math

import fiberlab  # noqa: F401  (selects libLLVM before Dr.Jit loads)
import drjit as dr
import numpy as np
import pytest
from drjit.llvm import Float, Float64
from drjit.llvm.ad import Float64 as ADFloat64

from fiberlab.errors import FiberlabError
from fiberlab.frame import wrap_pi
from fiberlab.lobes import nusselt as nu

ETAS = (1.55, 1.55 / 1.33)


def np_(a):
    return np.asarray(a, dtype=np.float64)


# --------------------------------------------------------------------------------------------
# Independent 3-D reference (numpy, vectorised over rows)
# --------------------------------------------------------------------------------------------

def _dot(a, b):
    return np.sum(a * b, axis=-1)


def _tilted(n, a):
    """Shading normal tilted toward +x: (sin a, cos a n_y, cos a n_z)."""
    return np.stack([np.sin(a), np.cos(a) * n[:, 1], np.cos(a) * n[:, 2]], axis=-1)


def _reflect(d, m):
    """Mirror a travel direction d at a plane of normal m."""
    return d - 2.0 * _dot(d, m)[:, None] * m


def _refract(d, m, eta):
    """Snell refraction of travel direction d at normal m (on the incoming side, d.m < 0) into a
    medium of relative index eta; returns (direction, tir)."""
    ci = -_dot(d, m)
    s2 = (1.0 - ci * ci) / (eta * eta)
    tir = s2 > 1.0
    ct = np.sqrt(np.maximum(1.0 - s2, 0.0))
    t = d / eta[:, None] + (ci / eta - ct)[:, None] * m
    return t, tir


def trace3d(p, theta_i, h, alphas, eta):
    """Exit direction of path p through a unit circle, entry macro normal (0, 1, 0), incident
    direction (pointing to the light) (sin t, cos t cos g, cos t sin g) with sin g = h.
    Returns (exit travel direction, any TIR)."""
    n = np.zeros((theta_i.size, 3))
    n[:, 1] = 1.0
    pt = n.copy()
    g = np.arcsin(h)
    wi = np.stack([np.sin(theta_i), np.cos(theta_i) * np.cos(g), np.cos(theta_i) * np.sin(g)], axis=-1)
    d = -wi
    if p == 0:
        return _reflect(d, _tilted(n, alphas[0])), np.zeros(theta_i.size, bool)
    d, tir = _refract(d, _tilted(n, alphas[0]), eta)
    for k in range(1, p + 1):
        t = -2.0 * (pt[:, 1] * d[:, 1] + pt[:, 2] * d[:, 2]) / (d[:, 1] ** 2 + d[:, 2] ** 2)
        pt = pt + t[:, None] * d
        n = np.zeros_like(pt)
        n[:, 1:] = pt[:, 1:] / np.hypot(pt[:, 1], pt[:, 2])[:, None]
        m = -_tilted(n, alphas[k])                       # inside: the normal facing the ray
        if k < p:
            d = _reflect(d, m)
        else:
            d, t2 = _refract(d, m, 1.0 / eta)
            tir = tir | t2
    return d, tir


def _random_inputs(rng, n, p, theta_max=1.5, h_max=0.99, alpha_max=math.radians(10)):
    theta = rng.uniform(-theta_max, theta_max, n)
    h = rng.uniform(-h_max, h_max, n)
    alphas = tuple(rng.uniform(-alpha_max, alpha_max, n) for _ in range(p + 1))
    eta = rng.uniform(1.1, 2.0, n)
    return theta, h, alphas, eta


# --------------------------------------------------------------------------------------------
# Maps vs 3-D truth
# --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("p", [0, 1, 2, 3])
def test_composed_maps_equal_3d_truth(p):
    rng = np.random.default_rng(10 + p)
    theta, h, alphas, eta = _random_inputs(rng, 20000, p)
    e = nu.exit_x(p, Float64(theta), Float64(h), tuple(Float64(a) for a in alphas), Float64(eta))
    d, tir = trace3d(p, theta, h, alphas, eta)
    valid = np.asarray(e.valid)
    assert valid.mean() > 0.6
    np.testing.assert_array_equal(np.asarray(e.tir), tir)            # same TIR decisions
    err = np.abs(np_(e.x) - d[:, 0])[valid]
    assert err.max() < 1e-12
    # eta |y| is conserved and the exit has y = -y_i (paper §2.2: (x_p, -y) = F_p)
    yi = h * np.cos(theta)
    assert np.abs(np_(e.y) + yi)[valid].max() < 1e-12
    assert np.abs(np.hypot(d[:, 1], d[:, 2]) ** 2 - (1 - d[:, 0] ** 2))[valid].max() < 1e-12


def test_single_maps_equal_3d_truth():
    """R, R', T, T' one interface at a time, on a flat interface with macro normal +z: the inside
    frame is (e_x, e_y, -e_z); inputs point back along the ray, outputs along it."""
    rng = np.random.default_rng(3)
    n = 5000
    r = np.sqrt(rng.uniform(0, 0.98, n))
    ang = rng.uniform(0, 2 * np.pi, n)
    x, y = r * np.cos(ang), r * np.sin(ang)
    z = np.sqrt(1 - x * x - y * y)
    a = rng.uniform(-0.17, 0.17, n)
    eta = rng.uniform(1.1, 2.0, n)
    ns = np.stack([np.sin(a), 0 * a, np.cos(a)], axis=-1)
    up = np.stack([x, y, z], axis=-1)          # outside, pointing away from the surface
    down = np.stack([x, y, -z], axis=-1)       # inside, pointing away from the surface
    X, Y, A, E = Float64(x), Float64(y), Float64(a), Float64(eta)

    cases = {
        "R": (nu.reflect_outside(A, X, Y), _reflect(-up, ns), 1.0, _dot(up, ns) > 0),
        "T": (nu.refract_in(A, X, Y, E), _refract(-up, ns, eta)[0], -1.0, _dot(up, ns) > 0),
        "R'": (nu.reflect_inside(A, X, Y), _reflect(-down, -ns), -1.0, _dot(down, -ns) > 0),
        "T'": (nu.refract_out(A, X, Y, E), *_refract(-down, -ns, 1.0 / eta)[:1], 1.0, _dot(down, -ns) > 0),
    }
    for name, ((mx, my), d, side, front) in cases.items():
        ok = front & (side * d[:, 2] > 0)
        if name == "T'":
            ok &= ~_refract(-down, -ns, 1.0 / eta)[1]
        assert ok.mean() > (0.3 if name == "T'" else 0.7), name     # T': TIR is common
        assert np.abs(np_(mx) - d[:, 0])[ok].max() < 1e-13, name
        assert np.abs(np_(my) - d[:, 1])[ok].max() < 1e-13, name
    px, py = nu.propagate(X, Y)
    assert np.array_equal(np_(px), -x) and np.array_equal(np_(py), -y)


def test_rotate_is_a_3d_rotation():
    rng = np.random.default_rng(4)
    x, y = rng.uniform(-0.6, 0.6, 1000), rng.uniform(-0.6, 0.6, 1000)
    a = rng.uniform(-0.3, 0.3, 1000)
    z = np.sqrt(1 - x * x - y * y)
    qx, qy = nu.rotate(Float64(a), Float64(x), Float64(y))
    np.testing.assert_allclose(np_(qx), x * np.cos(a) - z * np.sin(a), atol=1e-15)
    np.testing.assert_array_equal(np_(qy), y)
    # the (x, z) pair rotates rigidly: recomputed z' equals x sin a + z cos a where positive
    zp = x * np.sin(a) + z * np.cos(a)
    np.testing.assert_allclose(np.sqrt(1 - np_(qx) ** 2 - y * y), zp, atol=1e-12)


# --------------------------------------------------------------------------------------------
# Derivatives
# --------------------------------------------------------------------------------------------

def _fd_inputs(p, n=4000, seed=20):
    rng = np.random.default_rng(seed + p)
    return _random_inputs(rng, n, p, theta_max=1.2, h_max=0.95)


@pytest.mark.parametrize("p", [0, 1, 2, 3])
def test_gradient_matches_central_differences(p):
    """Fourth-order central differences (step 1e-5).  x_p has a square-root singularity at the TIR
    edge, so samples within 0.01 rad (in any alpha_k) of an invalid path are left out: there the
    Taylor series of x_p converges too slowly for any fixed step (the AD test covers them)."""
    theta, h, alphas, eta = _fd_inputs(p)
    T, H, E = Float64(theta), Float64(h), Float64(eta)
    g = nu.exit_x_and_gradient(p, T, H, tuple(Float64(a) for a in alphas), E)
    step = 1e-5

    def shifted(k, d):
        a = [Float64(v + (d if j == k else 0.0)) for j, v in enumerate(alphas)]
        return nu.exit_x(p, T, H, tuple(a), E)

    for k in range(p + 1):
        e = {m: shifted(k, m * step) for m in (-2, -1, 1, 2)}
        fd = (-np_(e[2].x) + 8 * np_(e[1].x) - 8 * np_(e[-1].x) + np_(e[-2].x)) / (12 * step)
        sel = np.asarray(g.valid)
        for j in range(p + 1):
            for d in (-0.01, 0.01):
                sel = sel & np.asarray(shifted(j, d).valid)
        assert sel.mean() > 0.6
        rel = np.abs(np_(g.dx[k]) - fd) / np.maximum(np.abs(fd), 1e-2)
        assert rel[sel].max() < 1e-6, (p, k, rel[sel].max())


@pytest.mark.parametrize("p", [0, 1, 2])
def test_gradient_matches_drjit_autodiff(p):
    theta, h, alphas, eta = _fd_inputs(p, n=2000, seed=40)
    A = [ADFloat64(a) for a in alphas]
    for a in A:
        dr.enable_grad(a)
    e = nu.exit_x(p, ADFloat64(theta), ADFloat64(h), tuple(A), ADFloat64(eta))
    dr.backward(e.x)
    ad = [np_(dr.grad(a)) for a in A]
    g = nu.exit_x_and_gradient(p, Float64(theta), Float64(h), tuple(Float64(a) for a in alphas), Float64(eta))
    ok = np.asarray(dr.detach(e.valid))
    for k in range(p + 1):
        assert np.abs(np_(g.dx[k]) - ad[k])[ok].max() < 1e-10


def _first_order(theta, h, eta):
    """z and z' of paper §2.2 at the incident direction (x_i, y_i) = (sin t, h cos t)."""
    x, y = np.sin(theta), h * np.cos(theta)
    z = np.sqrt(1 - x * x - y * y)
    zp = np.sqrt(1 - (x * x + y * y) / eta ** 2)
    return z, zp


def test_first_order_derivatives_at_zero_tilt():
    """At alpha = 0 the exact gradient reduces to the paper's printed vectors with the OPPOSITE sign
    under the +x tilt convention, and to the printed signs exactly when the paper's printed maps
    (the same maps with alpha -> -alpha) are composed.  docs/nusselt.md §2."""
    rng = np.random.default_rng(5)
    theta, h = rng.uniform(-1.5, 1.5, 3000), rng.uniform(-1, 1, 3000)
    for eta in ETAS:
        z, zp = _first_order(theta, h, eta)
        printed = {
            0: [-2 * z],
            1: [eta * zp - z, eta * zp - z],
            2: [eta * zp - z, 2 * eta * zp, eta * zp - z],
        }
        for p, vec in printed.items():
            zero = tuple(Float64(np.zeros_like(theta)) for _ in range(p + 1))
            g = nu.exit_x_and_gradient(p, Float64(theta), Float64(h), zero, eta)
            np.testing.assert_allclose(np_(g.x), -np.sin(theta), atol=1e-15)
            for k, v in enumerate(vec):
                np.testing.assert_allclose(np_(g.dx[k]), -v, atol=1e-12)
                # d x / d(-alpha) = the printed maps' derivative
                np.testing.assert_allclose(-np_(g.dx[k]), v, atol=1e-12)


def test_tilt_shifts_at_normal_incidence():
    """theta_i + theta_cone: +2a (R), -2(eta-1)a (TT), -(4 eta - 2)a (TRT) to first order."""
    a = 1e-5
    for p, slope in ((0, 2.0), (1, -2 * 0.55), (2, -(4 * 1.55 - 2))):
        c = nu.cone_angle(p, 0.0, 0.0, a, 1.55)
        assert abs(c / a - slope) < 1e-4


# --------------------------------------------------------------------------------------------
# Cone angles
# --------------------------------------------------------------------------------------------

def test_cone_is_minus_theta_i_without_tilt():
    th = np.concatenate([np.linspace(-math.pi / 2, math.pi / 2, 41), [1e-9, -1e-9]])
    hh = np.linspace(-1, 1, 41)
    T, H = np.meshgrid(th, hh)
    T, H = T.ravel(), H.ravel()
    for p in (0, 1, 2):
        for eta in ETAS:
            x = np_(nu.exit_x(p, Float64(T), Float64(H), 0.0, eta).x)
            np.testing.assert_allclose(x, -np.sin(T), atol=1e-14)
            c = np_(nu.cone_angle(p, Float64(T), Float64(H), 0.0, eta))
            np.testing.assert_allclose(c, -T, atol=2e-7)      # asin near |x| = 1 amplifies 1e-16


def test_r_cone_equals_printed_formula():
    """Paper §2.3: theta_cone,R = -asin(sin t - 2 sin a (cos(phi/2) cos a cos t + sin a sin t))."""
    rng = np.random.default_rng(6)
    t = rng.uniform(-1.55, 1.55, 5000)
    phi = rng.uniform(-math.pi, math.pi, 5000)
    a = rng.uniform(-math.radians(10), math.radians(10), 5000)
    printed = -np.arcsin(np.sin(t) - 2 * np.sin(a) * (np.cos(phi / 2) * np.cos(a) * np.cos(t) + np.sin(a) * np.sin(t)))
    h = nu.h_from_phi_r(Float64(phi))
    ours = np_(nu.cone_angle(0, Float64(t), h, Float64(a), 1.55))
    valid = np.asarray(nu.exit_x(0, Float64(t), h, Float64(a), 1.55).valid)
    assert valid.mean() > 0.8
    assert np.abs(ours - printed)[valid].max() < 1e-12
    # The other paths meet the tilted scale from behind (z' = z cos a + sin t sin a < 0, with
    # z = cos t cos(phi/2)) -- the Nusselt maps fold z' to |z'| there, the closed form continues it
    # linearly; the simulator counts such rays as back-facing loss -- or leave below the macro
    # tangent plane (z cos 2a + sin t sin 2a < 0), where x is still exact (docs/nusselt.md §3).
    z = np.cos(t) * np.cos(phi / 2)
    back = z * np.cos(a) + np.sin(t) * np.sin(a) < 0
    below = z * np.cos(2 * a) + np.sin(t) * np.sin(2 * a) < 0
    np.testing.assert_array_equal(~valid, back | below)
    assert np.abs(ours - printed)[~back].max() < 1e-6


def test_tt_cone_under_tir():
    """Paper §2.4: where the exit refraction is TIR, theta_cone = -sign(theta_i) pi/2.  With
    alpha = -2 deg (the paper's Fig. 3) no smooth-fiber TT escapes below theta_i ~ -1.19."""
    hs = Float64(np.linspace(-1, 1, 2001))
    e = nu.exit_x(1, -1.25, hs, math.radians(-2), 1.55)
    assert np.asarray(e.tir).all()
    c = np_(nu.cone_angle(1, -1.25, hs, math.radians(-2), 1.55))
    np.testing.assert_array_equal(c, math.pi / 2)
    assert not np.asarray(nu.exit_x(1, -1.25, hs, math.radians(2), 1.55).tir).any()
    assert not np.asarray(nu.exit_x(1, -1.18, Float64([0.0]), math.radians(-2), 1.55).tir).any()


# --------------------------------------------------------------------------------------------
# Azimuth -> h
# --------------------------------------------------------------------------------------------

def test_h_from_phi_r_inverts_phi0():
    phi = np.linspace(-math.pi, math.pi, 1001)
    h = np_(nu.h_from_phi_r(Float64(phi)))
    np.testing.assert_allclose(-2 * np.arcsin(h), phi, atol=1e-12)


@pytest.mark.parametrize("eta", ETAS)
def test_h_from_phi_tt_inverts_phi1(eta):
    edge = 1 - np.logspace(-12, -2, 11)
    hs = np.concatenate([np.linspace(-1, 1, 401), edge, -edge])
    tds = np.concatenate([np.linspace(-1.5, 1.5, 31), [-1.5707, 1.5707]])
    H, TD = np.meshgrid(hs, tds)
    H, TD = H.ravel(), TD.ravel()
    phi = np_(wrap_pi(nu.phi_tt(Float64(H), Float64(TD), eta)))
    hh = np_(nu.h_from_phi_tt(Float64(phi), Float64(TD), eta))
    back = np_(nu.phi_tt(Float64(hh), Float64(TD), eta))
    assert np.abs(np_(wrap_pi(Float64(back - phi)))).max() < 1e-6
    assert np.abs(hh - H).max() < 1e-6
    # a phi grid, including the azimuths TT cannot reach (h clamps to the nearer end)
    P, TD2 = np.meshgrid(np.linspace(-math.pi, math.pi, 721), np.linspace(-1.5, 1.5, 31))
    P, TD2 = P.ravel(), TD2.ravel()
    hh = np_(nu.h_from_phi_tt(Float64(P), Float64(TD2), eta))
    assert np.all(np.abs(hh) <= 1)
    back = np_(nu.phi_tt(Float64(hh), Float64(TD2), eta))
    miss = np.abs(np_(wrap_pi(Float64(back - P))))
    reach = np.abs(hh) < 1
    assert miss[reach].max() < 1e-6
    # unreachable azimuths lie strictly between the two edges: around phi = 0
    edge_phi = 2 * np.arcsin(1 / np_(fiberlab.frame.eta_perp(eta, Float64(TD2))))
    assert np.all(np.abs(P[~reach]) <= edge_phi[~reach] + 1e-9)


def test_h_from_phi_tt_float32():
    hs = np.linspace(-0.999, 0.999, 301)
    td = np.full_like(hs, 0.3)
    phi = np_(wrap_pi(nu.phi_tt(Float64(hs), Float64(td), 1.55)))
    hh = np_(nu.h_from_phi_tt(Float(phi), Float(td), 1.55))
    assert np.abs(hh - hs).max() < 2e-5


@pytest.mark.parametrize("eta", ETAS)
def test_tt_inverse_is_the_safeguarded_solve(eta, monkeypatch):
    """TTInverse (a tabulated guess, one or two Newton steps, sin of the result by its Taylor
    series in the last step) gives h_from_phi_tt's h to 3e-6 in float32 and 1e-9 in float64, on
    every azimuth (the unreachable ones included) and up to grazing theta_d; the guess alone, without
    its Newton steps, misses by more (negative control)."""
    P, TD = np.meshgrid(np.linspace(-math.pi, math.pi, 2001),
                        np.concatenate([np.linspace(-1.5, 1.5, 61), [-1.5707, 1.5707]]))
    P, TD = P.ravel(), TD.ravel()
    ref = np_(nu.h_from_phi_tt(Float64(P), Float64(TD), eta))
    inv = nu.TTInverse(eta)
    assert np.abs(np_(inv.h(Float(P), Float(TD))) - ref).max() <= 3e-6
    assert np.abs(np_(inv.h(Float64(P), Float64(TD))) - ref).max() <= 1e-9
    monkeypatch.setattr(nu, "TT_NEWTON_STEPS", (0, 0))
    assert np.abs(np_(inv.h(Float(P), Float(TD))) - ref).max() > 1e-5


# --------------------------------------------------------------------------------------------
# Widths
# --------------------------------------------------------------------------------------------

def test_width_numbers_at_normal_incidence():
    """h = 0, theta = 0, eta = 1.55 (docs/nusselt.md §5)."""
    b, eta = 0.04, 1.55
    std = {p: (math.sqrt(nu.variance_printed(p, 0.0, 0.0, eta, b)) / b,
               math.sqrt(nu.variance_derived(p, 0.0, 0.0, 0.0, eta, b)) / b) for p in (0, 1, 2)}
    assert std[0] == pytest.approx((math.sqrt(2), math.sqrt(2)), rel=1e-12)
    assert std[1][0] == pytest.approx((2 + eta) / math.sqrt(2), rel=1e-12)        # 2.51
    assert std[1][1] == pytest.approx(eta - 1, rel=1e-12)                          # 0.55
    assert std[2][0] == pytest.approx(2 * eta - 1, rel=1e-12)                      # 2.10
    assert std[2][1] == pytest.approx(math.sqrt(2 * (eta - 1) ** 2 + 4 * eta ** 2) / math.sqrt(2), rel=1e-12)


def test_derived_width_reduces_to_printed_r_and_first_order():
    rng = np.random.default_rng(7)
    t, h = rng.uniform(-1.3, 1.3, 3000), rng.uniform(-0.97, 0.97, 3000)
    b = 0.02
    T, H = Float64(t), Float64(h)
    # R at alpha = 0: derived == printed (eq. 6), for any theta_i, h
    np.testing.assert_allclose(np_(nu.variance_derived(0, T, H, 0.0, 1.55, b)),
                               np_(nu.variance_printed(0, T, H, 1.55, b)), rtol=1e-10)
    # TT at alpha = 0: sqrt(v) = beta |eta z' - z| / cos theta_i
    z, zp = _first_order(t, h, 1.55)
    np.testing.assert_allclose(np.sqrt(np_(nu.variance_derived(1, T, H, 0.0, 1.55, b))),
                               b * (1.55 * zp - z) / np.cos(t), rtol=1e-10)
    # TRT printed = (beta / 2) * (sum of the derivative components) / cos theta_d at h = 0
    z, zp = _first_order(t, 0.0 * t, 1.55)
    np.testing.assert_allclose(np.sqrt(np_(nu.variance_printed(2, T, 0.0 * T, 1.55, b))),
                               0.5 * b * (4 * 1.55 * zp - 2 * z) / np.cos(t), rtol=1e-10)


def test_derived_width_is_gradient_norm_with_tilt():
    t, h, a, b = 0.4, 0.3, math.radians(-3), 0.03
    for p in (0, 1, 2):
        g = nu.exit_x_and_gradient(p, t, h, a, 1.55)
        want = (b / math.sqrt(2)) * math.sqrt(sum(d * d for d in g.dx)) / math.sqrt(1 - g.x ** 2)
        assert math.sqrt(nu.variance_derived(p, t, h, a, 1.55, b)) == pytest.approx(want, rel=1e-12)


# --------------------------------------------------------------------------------------------
# lobe_geometry
# --------------------------------------------------------------------------------------------

def test_lobe_geometry_consistency():
    rng = np.random.default_rng(8)
    n = 2000
    ti, to = rng.uniform(-1.4, 1.4, n), rng.uniform(-1.4, 1.4, n)
    phi = rng.uniform(-math.pi, math.pi, n)
    TI, TO, PH = Float64(ti), Float64(to), Float64(phi)
    kw = dict(eta=1.55, alpha=math.radians(2), beta=0.04)
    td = 0.5 * (to - ti)
    # R: h = -sin(phi/2)
    c, v = nu.lobe_geometry(0, TI, TO, PH, **kw)
    np.testing.assert_array_equal(np_(c), np_(nu.cone_angle(0, TI, -dr.sin(0.5 * PH), kw["alpha"], 1.55)))
    # TT: the h used satisfies Phi(1, h; eta'(theta_d)) = phi where TT reaches phi
    c, v = nu.lobe_geometry(1, TI, TO, PH, **kw)
    h = nu.h_from_phi_tt(PH, Float64(td), 1.55)
    np.testing.assert_array_equal(np_(c), np_(nu.cone_angle(1, TI, h, kw["alpha"], 1.55)))
    # derived widths at theta_i do not depend on theta_o for R and TRT
    _, v1 = nu.lobe_geometry(2, TI, TO, PH, **kw)
    _, v2 = nu.lobe_geometry(2, TI, -TO, PH, **kw)
    np.testing.assert_array_equal(np_(v1), np_(v2))
    # TRT is separable: nothing depends on phi
    c1, v1 = nu.lobe_geometry(2, TI, TO, PH, **kw, widths="printed")
    c2, v2 = nu.lobe_geometry(2, TI, TO, PH + 1.0, **kw, widths="printed")
    np.testing.assert_array_equal(np_(c1), np_(c2))
    np.testing.assert_array_equal(np_(v1), np_(v2))
    # printed widths use theta_d (the paper's reciprocity substitution)
    np.testing.assert_allclose(np_(v1), np_(nu.variance_printed(2, Float64(td), 0.0, 1.55, 0.04)), rtol=1e-14)


def test_bad_arguments():
    with pytest.raises(FiberlabError):
        nu.exit_x(-1, 0.0, 0.0, 0.0, 1.55)
    with pytest.raises(FiberlabError):
        nu.exit_x(1.0, 0.0, 0.0, 0.0, 1.55)
    with pytest.raises(FiberlabError):
        nu.exit_x(2, 0.0, 0.0, (0.0, 0.0), 1.55)
    with pytest.raises(FiberlabError):
        nu.lobe_geometry(0, 0.0, 0.0, 0.0, eta=1.55, alpha=0.0, beta=0.1, widths="other")
    with pytest.raises(FiberlabError):
        nu.lobe_geometry(3, 0.0, 0.0, 0.0, eta=1.55, alpha=0.0, beta=0.1)
    with pytest.raises(FiberlabError):
        nu.variance_printed(3, 0.0, 0.0, 1.55, 0.1)


# --------------------------------------------------------------------------------------------
# Robustness: no NaN / Inf anywhere, float32 and float64, Python scalars
# --------------------------------------------------------------------------------------------

def _edge_values(rng, n, lo, hi, specials):
    v = rng.uniform(lo, hi, n)
    v[: len(specials)] = specials
    rng.shuffle(v)
    return v


@pytest.mark.parametrize("F", [Float, Float64])
def test_no_nan_or_inf(F):
    rng = np.random.default_rng(9)
    n = 20000
    half = math.pi / 2
    ti = _edge_values(rng, n, -half, half, [half, -half, 0.0] * 300)
    to = _edge_values(rng, n, -half, half, [half, -half, 0.0] * 300)
    h = _edge_values(rng, n, -1, 1, [1.0, -1.0, 0.0] * 300)
    a = _edge_values(rng, n, -math.radians(10), math.radians(10), [0.0] * 100)
    b = np.exp(rng.uniform(np.log(1e-3), 0.0, n))
    phi = _edge_values(rng, n, -math.pi, math.pi, [math.pi, -math.pi, 0.0] * 300)
    TI, TO, H, A, B, PH = (F(v) for v in (ti, to, h, a, b, phi))
    for eta in ETAS:
        outs = []
        for p in (0, 1, 2):
            e = nu.exit_x_and_gradient(p, TI, H, (A,) * (p + 1), eta)
            outs += [e.x, e.y, *e.dx, nu.cone_angle(p, TI, H, A, eta),
                     nu.variance_derived(p, TI, H, A, eta, B), nu.variance_printed(p, TI, H, eta, B)]
            for widths in ("derived", "printed"):
                for wa in ("theta_i", "theta_d"):
                    outs += list(nu.lobe_geometry(p, TI, TO, PH, eta=eta, alpha=A, beta=B, widths=widths, width_angle=wa))
        outs.append(nu.h_from_phi_tt(PH, 0.5 * (TO - TI), eta))
        for o in outs:
            arr = np_(o)
            assert np.isfinite(arr).all()
        for o in outs[-1:]:
            assert np.all(np.abs(np_(o)) <= 1)


def test_variances_are_bounded_and_nonnegative():
    rng = np.random.default_rng(11)
    n = 5000
    T, H, A = (Float64(rng.uniform(lo, hi, n)) for lo, hi in ((-1.57, 1.57), (-1, 1), (-0.17, 0.17)))
    for p in (0, 1, 2):
        for v in (nu.variance_derived(p, T, H, A, 1.55, 1.0), nu.variance_printed(p, T, H, 1.55, 1.0)):
            v = np_(v)
            assert np.all(v >= 0) and np.all(v <= nu.MAX_VARIANCE)


def test_scalars_and_float32_agree_with_float64():
    rng = np.random.default_rng(12)
    t, h, a = rng.uniform(-1.2, 1.2, 500), rng.uniform(-0.9, 0.9, 500), rng.uniform(-0.15, 0.15, 500)
    for p in (0, 1, 2):
        c64 = np_(nu.cone_angle(p, Float64(t), Float64(h), Float64(a), 1.55))
        c32 = np_(nu.cone_angle(p, Float(t), Float(h), Float(a), 1.55))
        ok = np.abs(c64) < 1.4
        assert np.abs(c64 - c32)[ok].max() < 1e-5
        s = nu.cone_angle(p, float(t[0]), float(h[0]), float(a[0]), 1.55)
        assert isinstance(s, float) and s == pytest.approx(c64[0], abs=1e-14)
        v = nu.variance_derived(p, float(t[0]), float(h[0]), float(a[0]), 1.55, 0.05)
        assert isinstance(v, float)
    e = nu.exit_x(1, 0.3, 0.2, (0.01, -0.02), 1.55)
    assert isinstance(e.x, float) and e.valid is True and e.tir is False
