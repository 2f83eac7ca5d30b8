"""The huang2022 model (Huang, Hullin & Hanika 2022 on the simulator's physics; docs/huang2022.md).

* options are validated (FiberlabError);
* eval is deterministic, depends on phi_o - phi_i only, and eval_and_pdf / pdf / sample agree;
  with ``stochastic`` it is an unbiased estimate of the fixed lattice's converged value;
* analytic limits: at small roughness and no tilt, R and TT energies are the smooth fiber's
  (1/2) int F dh and (1/2) int (1 - F)^2 dh; absorption leaves R alone and scales TT down;
* the quadrature: R on its 24 nodes about the specular point equals a 4096-node midpoint rule in
  gamma at every roughness;
* the suite's binned image (the last event integrated over the bins) is the point image's model;
* white furnace: the lobe energies at mu_a = 0 sum to <= 1 + 1e-3 without energy compensation,
  and the compensation raises them (the facets' single-scattering loss put back);
* sampling: chi-square of sample against pdf (both distributions, fixed and rotated lattice; slow:
  beta {0.04, 0.1, 0.3} x theta_i {0.3, 1} x alpha {0, +-2 deg}), E[weight] = int S d omega;
  negative controls: a pdf without the trapped-facet reflection term, or without the R share, is
  rejected;
* slow: agreement with the simulator (R relative L1, lobe energies) on rough and tilted settings.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

import fiberlab as fl
from fiberlab.errors import FiberlabError
from fiberlab.models.huang2022 import Huang2022
from fiberlab.optics import fresnel_dielectric

from sampling_harness import chi2_check, incident, quadrature_integral, weight_moments


def _model(beta=0.3, alpha_deg=2.0, mu_a=(0.0,), microfacets="beckmann", fast=True, **kw):
    """The model; ``fast``: 64 nodes (the claims of the test hold for any node count: exactness of
    the pdf, determinism, symmetry) unless the test sets the nodes."""
    if fast and "n_min" not in kw:
        kw.update(n_min=64, n_max=64)
    return fl.models.get("huang2022", fl.Fiber(eta=1.55, beta=beta, alpha=fl.deg(alpha_deg), mu_a=list(mu_a),
                                                microfacets=microfacets), **kw)


@pytest.mark.parametrize("fiber,options,message", [
    (dict(eta=1.0), {}, "eta > 1"),
    (dict(beta=0.0), {}, "beta > 0"),
    ({}, dict(max_order=0), "max_order"),
    ({}, dict(max_order=2.5), "max_order"),
    ({}, dict(spacing=0.0), "spacing"),
    ({}, dict(spacing="fine"), "spacing"),
    ({}, dict(n_min=2), "n_min"),
    ({}, dict(n_min=64, n_max=32), "n_max"),
    ({}, dict(r_nodes=2), "r_nodes"),
    ({}, dict(r_nodes=16.5), "r_nodes"),
    ({}, dict(stochastic="yes"), "stochastic"),
    ({}, dict(stochastic=True, stochastic_nodes=0), "stochastic_nodes"),
    ({}, dict(energy_compensation="yes"), "energy_compensation"),
    ({}, dict(bessel="pbrt"), "bessel"),
])
def test_bad_options_are_clear_errors(fiber, options, message):
    with pytest.raises((FiberlabError, TypeError), match=message):
        fl.models.get("huang2022", fl.Fiber(**fiber), **options)


def test_registered_and_described():
    assert "huang2022" in fl.models.names()
    m = _model(beta=0.02, fast=False)
    d = m.describe()
    assert d["n_nodes"] == math.ceil(math.pi / (0.5 * 0.02)) and d["microfacets"] == "beckmann"
    assert d["energy_compensation"] == 0 and m.sample_dimensions == 3
    assert d["r_nodes"] == 24 and d["stochastic"] == 0
    assert _model(fast=False, stochastic=True).describe()["n_nodes"] == 16


def _random_dirs(n, rng):
    w = rng.normal(size=(3, n))
    return w / np.linalg.norm(w, axis=0)


def test_eval_is_deterministic_and_depends_on_the_azimuth_difference_only():
    m = _model(mu_a=(0.0, 0.5))
    F = m.Float
    rng = np.random.default_rng(2)
    n = 1000
    wi, wo = _random_dirs(n, rng), _random_dirs(n, rng)
    a = np.array([np.asarray(c) for c in m.eval(tuple(F(c) for c in wi), tuple(F(c) for c in wo))])
    b = np.array([np.asarray(c) for c in m.eval(tuple(F(c) for c in wi), tuple(F(c) for c in wo))])
    assert np.array_equal(a, b)
    assert np.isfinite(a).all() and (a >= 0).all() and (a[0] >= a[1]).all()
    rot = rng.uniform(-math.pi, math.pi, n)            # rotate both directions about the fiber axis
    c, s = np.cos(rot), np.sin(rot)
    R = lambda w: (w[0], c * w[1] - s * w[2], s * w[1] + c * w[2])   # noqa: E731
    r = np.array([np.asarray(x) for x in m.eval(tuple(F(x) for x in R(wi)), tuple(F(x) for x in R(wo)))])
    np.testing.assert_allclose(r, a, rtol=2e-3, atol=1e-5 * a.max())
    S, pdf = m.eval_and_pdf(tuple(F(x) for x in wi), tuple(F(x) for x in wo))
    np.testing.assert_allclose(np.array([np.asarray(x) for x in S]), a, rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(pdf), np.asarray(m.pdf(tuple(F(x) for x in wi), tuple(F(x) for x in wo))))


def test_sample_pdf_is_pdf_and_weight_is_eval_over_pdf():
    m = _model(mu_a=(0.0, 0.5), microfacets="ggx")
    F = m.Float
    rng = np.random.default_rng(3)
    n = 1000
    wi = tuple(F(np.full(n, float(np.asarray(c)[0]))) for c in incident(m, 0.7))
    wo, weight, pdf = m.sample(wi, [F(rng.random(n, dtype=np.float32)) for _ in range(3)])
    S, pdf2 = m.eval_and_pdf(wi, wo)
    pdf, pdf2 = np.asarray(pdf), np.asarray(pdf2)
    # a draw whose node transmits nothing gives no sample (NaN direction, weight and pdf 0)
    drawn = np.isfinite(np.array([np.asarray(c) for c in wo])).all(axis=0)
    assert 0.9 < drawn.mean() and (pdf[~drawn] == 0).all()
    for c in range(2):
        assert (np.asarray(weight[c])[~drawn] == 0).all()
    pdf, pdf2 = pdf[drawn], pdf2[drawn]
    np.testing.assert_allclose(pdf, pdf2, rtol=1e-6)
    assert (pdf > 0).all()
    for c in range(2):
        np.testing.assert_allclose(np.asarray(weight[c])[drawn], np.asarray(S[c])[drawn] / pdf, rtol=1e-5, atol=1e-9)


def _rotations(w, psi):
    """w (3, n) rotated by the angles psi (m,) about the fiber axis: (3, m, n)."""
    c, s = np.cos(psi)[:, None], np.sin(psi)[:, None]
    return np.stack([np.broadcast_to(w[0], (psi.size, w.shape[1])), c * w[1] - s * w[2], s * w[1] + c * w[2]])


def test_stochastic_eval_is_an_unbiased_estimate_of_the_converged_lattice():
    """With ``stochastic`` each w_i rotates the lattice by its own hash: over 4000 rotations of a
    pair about the axis (the same physics, different hashes) the mean of the 16-node estimate
    equals the fixed lattice at 32768 nodes within 4 standard errors + 0.5 % (the reference's own
    quadrature error: 8192 nodes differ from it by < 0.3 % there) on TT-dominated pairs; the negative
    control, the fixed lattice on 16 nodes, misses at some pair by more than that. (Where TRT and
    above dominate, even 32768 fixed nodes move by +-5 % between node counts: docs/huang2022.md §4.)"""
    fib = dict(beta=0.3, alpha_deg=2.0, mu_a=(0.25,), fast=False)
    rough, ref = _model(stochastic=True, **fib), _model(n_min=32768, n_max=32768, **fib)
    fixed16 = _model(n_min=16, n_max=16, **fib)
    F = ref.Float
    th_i = 0.5
    phis = np.linspace(1.7, math.pi, 12)
    wo = np.stack([np.full(12, -math.sin(0.45)), math.cos(0.45) * np.cos(phis), math.cos(0.45) * np.sin(phis)])
    wi = np.array([[math.sin(th_i)], [math.cos(th_i)], [0.0]]) * np.ones((1, 12))
    m = 4000
    psi = np.random.default_rng(9).uniform(-math.pi, math.pi, m)
    wi_r, wo_r = _rotations(wi, psi).reshape(3, -1), _rotations(wo, psi).reshape(3, -1)
    est = np.asarray(rough.eval(tuple(F(c) for c in wi_r), tuple(F(c) for c in wo_r))[0]).reshape(m, 12)
    mean, se = est.mean(axis=0), est.std(axis=0) / math.sqrt(m)
    want = np.asarray(ref.eval(tuple(F(c) for c in wi), tuple(F(c) for c in wo))[0])
    tol = 4 * se + 0.005 * want
    assert (np.abs(mean - want) < tol).all(), (mean, want, se)
    assert (est.std(axis=0) > 0).all()                       # the rotations do differ
    coarse = np.asarray(fixed16.eval(tuple(F(c) for c in wi), tuple(F(c) for c in wo))[0])
    assert (np.abs(coarse - want) > tol).any(), (coarse, want)


def _smooth_energies(theta_i, eta=1.55, n=20001):
    """(1/2) int F dh and (1/2) int (1 - F)^2 dh of a smooth untilted fiber (Bravais: cos of
    incidence = cos theta_i cos gamma; the exit sees the same angle inside)."""
    h = np.linspace(-1, 1, n)
    c = math.cos(theta_i) * np.sqrt(1 - h * h)
    from drjit.llvm import Float64

    F = np.asarray(fresnel_dielectric(Float64(c), eta))
    w = np.full(n, 2.0 / (n - 1))
    w[[0, -1]] *= 0.5
    return 0.5 * float((F * w).sum()), 0.5 * float(((1 - F) ** 2 * w).sum())


@pytest.mark.slow
@pytest.mark.parametrize("microfacets", ["beckmann", "ggx"])
def test_smooth_limit_energies(microfacets):
    """beta = 0.02, alpha = 0, theta_i = 0.3: R within 1.5 % and TT within 2 % of the smooth fiber's
    (the rough facets' shadowing at the grazing edges is the remaining difference)."""
    m = _model(beta=0.02, alpha_deg=0.0, microfacets=microfacets, fast=False)
    e = m.energies(0.3, resolution=(720, 360))
    r, tt = _smooth_energies(0.3)
    assert abs(e["R"][0] - r) < 0.015 * r, (e["R"], r)
    assert abs(e["TT"][0] - tt) < 0.02 * tt, (e["TT"], tt)


def test_absorption_scales_transmission_only():
    m = _model(mu_a=(0.0, 0.25, 1.0))
    e = m.energies(0.5, resolution=(160, 80))
    assert e["R"][0] == e["R"][1] == e["R"][2]
    assert e["TT"][0] > e["TT"][1] > e["TT"][2] > 0
    # TT's internal path is about one chord (2 cos gamma_t / cos theta_t ~ 1.6 units): exp(-0.25 L)
    ratio = e["TT"][1] / e["TT"][0]
    assert math.exp(-0.25 * 2.2) < ratio < math.exp(-0.25 * 1.0), ratio


@pytest.mark.parametrize("microfacets", ["beckmann", "ggx"])
@pytest.mark.parametrize("beta", [0.3, 0.04, 0.005])
def test_r_on_its_nodes_about_the_specular_point_is_the_converged_integral(microfacets, beta):
    """R on its 24 nodes (g = g* + s tan t) against the 4096-node midpoint rule in gamma
    (reflection_reference, the plain rule from rough_interface's parts), on 2000 random
    exit directions at theta_i 0.8, alpha -2 deg: relative L1 < 5e-3 at every roughness, where the
    midpoint rule on 16 nodes misses by > 0.05 at beta <= 0.04 (the negative control; docs/huang2022.md
    §4.1 measures both)."""
    m = _model(beta=beta, alpha_deg=-2.0, microfacets=microfacets, max_order=1)
    rng = np.random.default_rng(5)
    wo = _random_dirs(2000, rng)
    # half of the directions near the specular cone, where R is
    wo[0, :1000] = -math.sin(0.8) + 0.3 * (rng.random(1000) - 0.5)
    wo[1:, :1000] *= np.sqrt(np.maximum(1 - wo[0, :1000] ** 2, 0) / np.maximum((wo[1:, :1000] ** 2).sum(0), 1e-12))
    F = m.Float
    r = np.asarray(m.lobes(F(0.8), F(np.arcsin(np.clip(wo[0], -1, 1))), F(np.arctan2(wo[2], wo[1])))["R"][0])
    ref = m.reflection_reference(0.8, wo, nodes=4096)
    coarse = m.reflection_reference(0.8, wo, nodes=16)
    err = np.abs(r - ref).sum() / ref.sum()
    assert err < 5e-3, err
    if beta <= 0.04:
        assert np.abs(coarse - ref).sum() / ref.sum() > 0.05


def test_binned_image_is_the_point_image_with_the_last_event_integrated_over_the_bins():
    """image_bins (each node's last event scattered through a stratified facet set and tallied per
    bin) images the same model as the point path: on a wide lobe (beta 0.3, where 6 x 6 points per bin
    are converged) lobe energies agree to 1e-3 and the images of R, TT, TRT to relative L1 < 0.02
    (measured 0.001-0.003); negative control: the point image 0.05 rad away differs by > 0.1
    (measured 0.16-0.27); and the binned image is deterministic."""
    m = _model(beta=0.3, alpha_deg=2.0, mu_a=(0.0, 0.5))
    res = (60, 30)
    binned = m.image_bins(0.5, resolution=res)
    points = m.image(0.5, resolution=res, supersample=6)
    moved = m.image(0.55, resolution=res, supersample=6)
    solid = fl.grid.LatLong(*res).solid_angle[None, :, None]

    def rel_l1(a, b):
        return float((np.abs(a - b) * solid).sum() / (np.abs(b) * solid).sum())

    for lobe in ("R", "TT", "TRT"):
        b, p, q = (d["S"].sel(lobe=lobe).values for d in (binned, points, moved))
        np.testing.assert_allclose(binned["energy"].sel(lobe=lobe).values, points["energy"].sel(lobe=lobe).values,
                                   rtol=1e-3)
        assert rel_l1(b, p) < 0.02, lobe
        assert rel_l1(q, p) > 0.1, lobe
    again = m.image_bins(0.5, resolution=res)
    assert np.array_equal(again["S"].values, binned["S"].values)


@pytest.mark.parametrize("microfacets,theta_i", [("beckmann", 0.0), ("beckmann", 1.2), ("ggx", 0.6)])
def test_white_furnace_is_at_most_one(microfacets, theta_i):
    e = _model(microfacets=microfacets, fast=False).energies(theta_i, resolution=(160, 80))
    total = sum(v[0] for v in e.values())
    assert 0.3 < total <= 1 + 1e-3, total


def test_energy_compensation_puts_the_facet_loss_back():
    plain = _model(beta=0.3).energies(0.5, resolution=(160, 80))
    comp = _model(beta=0.3, energy_compensation=True).energies(0.5, resolution=(160, 80))
    for lobe in ("R", "TT"):
        assert comp[lobe][0] > plain[lobe][0]
    # a flat interface with the same facets: E <= 1, and ~1 at normal incidence
    E_out = np.asarray(_model(beta=0.3, energy_compensation=True)._E[0])
    assert (E_out <= 1 + 1e-3).all() and E_out[-1] > 0.99 and E_out[1] < E_out[-1]


@pytest.mark.parametrize("microfacets,beta,theta_i,ires", [
    ("beckmann", 0.3, 0.5, 6), pytest.param("ggx", 0.1, 1.0, 12, marks=pytest.mark.slow)])
def test_sample_density_is_pdf(microfacets, beta, theta_i, ires):
    """Chi-square of sample against pdf; the pdf's cell integrals sum to 1 (ires points per cell
    edge: 6 integrate GGX beta 0.1's narrow lobe to 0.9977 only, an integration error)."""
    ok, p, d = chi2_check(_model(beta=beta, microfacets=microfacets), theta_i, sample_count=200_000,
                          res=(32, 64), seed=7, ires=ires)
    assert ok, (p, d["messages"][-400:])
    assert abs(d["pdf_integral"] - (1 - d["nonfinite"])) < 3e-3, (d["pdf_integral"], d["nonfinite"])


CHI2_GRID = [(beta, theta_i, alpha) for beta in (0.04, 0.1, 0.3) for theta_i in (0.3, 1.0) for alpha in (0.0, 2.0, -2.0)]
CHI2_FAST = {(0.04, 1.0, -2.0), (0.3, 0.3, 2.0)}


@pytest.mark.parametrize("stochastic", [False, True], ids=["fixed", "stochastic"])
@pytest.mark.parametrize("microfacets,beta,theta_i,alpha", [
    pytest.param(d, *c, marks=() if c in CHI2_FAST and d == "beckmann" else pytest.mark.slow)
    for d in ("beckmann", "ggx") for c in CHI2_GRID])
def test_sample_density_is_pdf_over_the_grid(microfacets, beta, theta_i, alpha, stochastic):
    """Chi-square of the O(1) sampler against pdf at beta {0.04, 0.1, 0.3} x theta_i {0.3, 1} x
    alpha {0, +-2 deg}, both distributions (absorbing fiber; fast: two Beckmann settings), on the
    fixed lattice and the rotated one (16 nodes): 10^5 samples, 24 x 48 cells, Mitsuba's pooling, at a
    1 % significance for the family of the grid's 72 tests (Sidak: Mitsuba's test_count), so that an
    exact sampler fails one of them in 100 runs, not one in 100 tests."""
    m = _model(beta=beta, alpha_deg=alpha, mu_a=(0.3,), microfacets=microfacets, stochastic=stochastic)
    ok, p, d = chi2_check(m, theta_i, sample_count=100_000, res=(24, 48), seed=3, ires=24 if beta < 0.1 else 12,
                          test_count=4 * len(CHI2_GRID))
    assert ok, (p, d["messages"][-400:])
    assert abs(d["pdf_integral"] - (1 - d["nonfinite"])) < 5e-3, (d["pdf_integral"], d["nonfinite"])


class _WithoutTrappedTerm(Huang2022):
    """huang2022 whose pdf forgets the draws that reflect off a facet that lets no light out (a
    wrong density for the same sampler)."""

    def _exit(self, path, wo, want_pdf):
        dens, q = super()._exit(path, wo, want_pdf)
        if not want_pdf:
            return dens, q
        from fiberlab.lobes.rough_interface import dot, half_vector_refraction, jacobian_refraction
        from fiberlab.microfacets import visible_density
        import drjit as dr

        m = half_vector_refraction(path.i, wo, self.fiber.eta, 1.0)
        cos_m, c = dot(m, path.frame[0]), dot(path.i, m)
        ok = (c > 0.0) & (dot(wo, m) < 0.0) & (cos_m > 0.0)
        jac = jacobian_refraction(path.i, wo, m, self.fiber.eta, 1.0)
        cos_in = dot(path.i, path.frame[0])
        return dens, dr.select(ok, visible_density(cos_in, c, cos_m, self.fiber.beta, self.fiber.microfacets) * jac,
                               0.0)


class _WithoutRShare(Huang2022):
    """huang2022 whose pdf weighs R's and the rest's densities 1/2 each instead of the sampler's R
    share c_R (the draws are the real sampler's)."""

    def pdf(self, wi, wo):
        self._r_share = lambda st_i: 0.5 + 0.0 * st_i        # shadows the method for this call
        try:
            return super().pdf(wi, wo)
        finally:
            del self._r_share


def test_harness_rejects_a_pdf_without_the_trapped_draws():
    wrong = _WithoutTrappedTerm(fl.Fiber(eta=1.55, beta=0.3, alpha=fl.deg(2.0)), n_min=64, n_max=64)
    ok, p, d = chi2_check(wrong, 0.5, sample_count=200_000, res=(32, 64), seed=7)
    assert not ok and d["pdf_integral"] < 0.99, (p, d["pdf_integral"])


def test_harness_rejects_a_pdf_without_the_r_share():
    """The right draws against a pdf that weighs R and the rest 1/2 each (its integral is still 1:
    only the shape is wrong)."""
    fib = fl.Fiber(eta=1.55, beta=0.1, alpha=fl.deg(2.0), mu_a=[0.5])
    wrong = _WithoutRShare(fib, n_min=64, n_max=64)
    ok, p, d = chi2_check(wrong, 1.0, sample_count=200_000, res=(32, 64), seed=7)
    assert not ok and abs(d["pdf_integral"] - 1) < 0.01, (p, d["pdf_integral"])


def test_sampled_white_furnace_is_the_integral_of_S():
    m = _model(beta=0.3, microfacets="ggx")
    mean, se = weight_moments(m, 0.5, 50_000, lambda wo: np.ones_like(wo[0]), seed=11)
    ref = quadrature_integral(m, 0.5, None, res=(100, 100))
    assert abs(mean[0] - ref[0]) < 3 * se[0] + 1e-3 * ref[0], (mean, se, ref)


# ---- against the simulator ------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("microfacets", ["beckmann", "ggx"])
@pytest.mark.parametrize("beta,alpha_deg,theta_i", [(0.3, 2.0, 0.5), (0.1, -2.0, 1.0), (0.04, 2.0, 1.25)])
def test_agrees_with_the_simulator(microfacets, beta, alpha_deg, theta_i):
    """R within relative L1 0.05 + 2 noise (noise: one half simulation against the other); R, TT
    and TRT energies within 10 % + 2e-3 (docs/huang2022.md)."""
    from fiberlab.analysis.measures import relative_l1
    from fiberlab.grid import LatLong

    res = (120, 60)
    fib = fl.Fiber(eta=1.55, beta=beta, alpha=fl.deg(alpha_deg), mu_a=[0.0, 0.25], microfacets=microfacets)
    a = fl.simulate(fib, theta_i, rays=2_000_000, seed=0, resolution=res)
    b = fl.simulate(fib, theta_i, rays=2_000_000, seed=1, resolution=res)
    g = LatLong(*res)
    # points per bin that resolve a lobe of width ~beta (as scripts/huang2022_accuracy.py)
    img = fl.models.get("huang2022", fib).image(theta_i, resolution=res,
                                                supersample=max(2, math.ceil(2.5 * (math.pi / res[1]) / beta)))
    S = 0.5 * (a["S"] + b["S"])
    noise = relative_l1(a["S"].sel(lobe="R", mu_a=0.0).values, b["S"].sel(lobe="R", mu_a=0.0).values, g.solid_angle)
    rl1 = relative_l1(img["S"].sel(lobe="R", mu_a=0.0).values, S.sel(lobe="R", mu_a=0.0).values, g.solid_angle)
    assert rl1 <= 0.05 + 2 * noise, (rl1, noise)
    E = 0.5 * (a["energy"] + b["energy"])
    for mu in (0.0, 0.25):
        for lobe in ("R", "TT", "TRT"):
            se, me = float(E.sel(lobe=lobe, mu_a=mu)), float(img["energy"].sel(lobe=lobe, mu_a=mu))
            if se >= 1e-3:
                assert abs(me - se) <= 0.1 * se + 2e-3, (lobe, mu, me, se)
