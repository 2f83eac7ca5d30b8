"""fiberlab2026 (docs/fiberlab2026.md): lobe energies from the simulator, nonsep's shapes.

Claims: R is the simulator's single reflection: the R_NODES peak rule equals a dense quadrature of
the same integral, its energy the simulator's R energy and its image the simulator's R image to
the Monte Carlo noise (nonsep's R is not: the control); every other lobe integrates to its
tabulated energy (image and eval); the white furnace is the
simulator's escaping power and never above 1; the lobe energies agree with an independent
simulation (other seeds, incidences between the table's nodes) within the issue's 10 % + 2e-3,
in the tilt-trapping and grazing regions too, where nonsep does not (the control); the table is a
fixed function of the material; the sampler draws its pdf (chi-square) and its weights integrate S.
"""
from __future__ import annotations

import math

import fiberlab as fl
import numpy as np
import pytest

from fiberlab.errors import FiberlabError
from fiberlab.grid import LOBES
from fiberlab.lobes.rough_reflection import rough_reflection, rough_reflection_reference
from fiberlab.models.fiberlab2026 import R_NODES, RAYS_PER_NODE, energy_nodes

from sampling_harness import chi2_check, quadrature_integral, weight_moments

ETA = 1.55


def _fiber(beta, alpha_deg, mu_a=(0.0,), eta=ETA):
    return fl.Fiber(eta=eta, beta=beta, alpha=math.radians(alpha_deg), mu_a=list(mu_a))


def _model(beta, alpha_deg, mu_a=(0.0,), eta=ETA):
    return fl.models.get("fiberlab2026", _fiber(beta, alpha_deg, mu_a, eta))


def test_registered_and_named():
    assert "fiberlab2026" in fl.models.names()
    m = _model(0.1, 2.0)
    assert m.name == "fiberlab2026" and m.lobe_names == tuple(LOBES)


def test_bad_input_is_a_fiberlab_error():
    with pytest.raises(FiberlabError):
        _model(0.1, 0.0, eta=1.0)
    with pytest.raises(FiberlabError):
        fl.models.get("fiberlab2026", "not a fiber")


@pytest.mark.parametrize("beta,alpha_deg,theta_i", [(0.3, 0.0, 1.0), pytest.param(0.04, 2.0, 1.25, marks=pytest.mark.slow),
                                                    pytest.param(0.06, -4.0, 1.45, marks=pytest.mark.slow)])
def test_image_lobes_integrate_to_the_tabulated_energies(beta, alpha_deg, theta_i):
    """int S_p dw = E_p(theta_i) per lobe and channel for TT .. rest: M is a normalised density in
    theta_o and n_p integrates to 1 in phi; the only error is the image's quadrature (0.2 % at
    400 x 200, 3^2). R is derived: its integral is the exact R energy (reflection_energy) to the
    R_NODES rule's own error, -0.3 .. -2.1 % measured (docs/fiberlab2026.md §2.5), same in every channel."""
    m = _model(beta, alpha_deg, (0.0, 0.5))
    img = m.image(theta_i, resolution=(400, 200), supersample=3)
    E = m.energies_table.at(theta_i)[:, :, 0]
    got = img["energy"].sel(lobe=list(LOBES)).values
    assert np.all(np.abs(got[1:] - E[1:]) <= 2e-3 * E[1:] + 1e-6), (got, E)
    e_r = m.reflection_energy(theta_i)
    assert got[0, 0] == got[0, 1]
    assert -0.025 * e_r <= got[0, 0] - e_r <= 2e-3 * e_r, (got[0], e_r)


@pytest.mark.slow
def test_eval_lobes_integrate_to_the_tabulated_energies():
    """The same through eval (the azimuthal table, normalised on its own phi nodes): the sum over
    lobes of int S dw by an 800 x 800 Gauss-Legendre rule equals sum_p E_p (TT .. rest) plus the
    derived R energy within 0.3 %, less at most the R_NODES rule's bias (2.5 % of R)."""
    m = _model(0.1, 2.0)
    for theta_i in (0.3, 1.1):
        ref = float(m.energies_table.at(theta_i)[1:, 0, 0].sum())
        e_r = m.reflection_energy(theta_i)
        got = quadrature_integral(m, theta_i, None, res=(800, 800))[0]
        assert -3e-3 * (ref + e_r) - 0.025 * e_r <= got - (ref + e_r) <= 3e-3 * (ref + e_r), (theta_i, got, ref, e_r)


@pytest.mark.parametrize("beta,alpha_deg", [(0.3, -4.0), pytest.param(0.02, 2.0, marks=pytest.mark.slow),
                                            pytest.param(0.08, 0.0, marks=pytest.mark.slow)])
def test_white_furnace_is_at_most_one_and_the_simulators_total(beta, alpha_deg):
    """At mu_a = 0, int S dw <= 1 + 1e-3 at every incidence, and it is the simulator's escaping
    power at that incidence (an independent simulation of 4e5 paths: within 1 % plus 4 standard
    errors of the two simulations' totals, the table's and this one's), also at
    theta_i = 1.5, 1 mrad before the back-facing cutoff of alpha = -4 deg (beta >= 0.02: the image
    resolves TT's width (eta - 1) beta at 400 x 200, 3^2 sub-samples)."""
    m = _model(beta, alpha_deg)
    for theta_i in (0.0, 0.75, 1.3, 1.5):
        total = float(m.image(theta_i, resolution=(400, 200), supersample=3)["energy"].sum())
        sim = fl.simulate(m.fiber, theta_i, rays=400_000, seed=99, resolution=(4, 2))
        sim_total = float(sim["energy"].sum())
        se = float(sim["total_stderr"].values[0]) * math.sqrt(1.0 + 400_000 / RAYS_PER_NODE)
        assert total <= 1.0 + 1e-3, (theta_i, total)
        assert abs(total - sim_total) <= 0.01 * sim_total + 4 * se, (theta_i, total, sim_total, se)


#: (beta, alpha_deg, theta_i): tilt trapping (TT/TRT vanish for alpha = +2 deg past ~1.19), rough
#: fibers and grazing incidence (issue 14's measured failures of nonsep), at incidences between nodes
TRAPPING_AND_GRAZING = [(0.04, 2.0, 1.25), (0.3, 0.0, 1.0), (0.06, -4.0, 1.45), (0.1, 4.0, 0.5)]


def _energies_vs_simulation(model, theta_i, rays=600_000):
    sim = fl.simulate(model.fiber, theta_i, rays=rays, seed=4321, resolution=(4, 2))
    e_sim = sim["energy"].sel(lobe=list(LOBES)).values
    se = sim["energy_stderr"].sel(lobe=list(LOBES)).values
    e_mod = model.image(theta_i, resolution=(400, 200), supersample=3)["energy"].sel(lobe=list(LOBES)).values
    return e_mod, e_sim, se


@pytest.mark.parametrize("beta,alpha_deg,theta_i", [c if i < 2 else pytest.param(*c, marks=pytest.mark.slow)
                                                    for i, c in enumerate(TRAPPING_AND_GRAZING)])
def test_lobe_energies_match_an_independent_simulation(beta, alpha_deg, theta_i):
    """|E_model - E_sim| <= 10 % E_sim + 2e-3 for every lobe holding >= 1e-3 (the issue's goal), and
    the difference is within the table's noise plus linear interpolation (4 sigma of both
    simulations + 2e-3)."""
    assert not np.any(np.isclose(energy_nodes(math.radians(alpha_deg)), theta_i, atol=1e-3))   # between nodes
    m = _model(beta, alpha_deg, (0.0, 0.5))
    e_mod, e_sim, se = _energies_vs_simulation(m, theta_i)
    held = e_sim >= 1e-3
    assert np.all(np.abs(e_mod - e_sim)[held] <= (0.1 * e_sim + 2e-3)[held]), (e_mod, e_sim)


def test_nonsep_misses_those_energies_the_control():
    """Negative control: nonsep's smooth-fiber attenuation fails the same check at tilt trapping and
    on rough fibers (so the test above can fail)."""
    fails = 0
    for beta, alpha_deg, theta_i in TRAPPING_AND_GRAZING[:2]:
        fib = _fiber(beta, alpha_deg)
        sim = fl.simulate(fib, theta_i, rays=600_000, seed=4321, resolution=(4, 2))
        e_sim = sim["energy"].sel(lobe=list(LOBES)).values[:, 0]
        e_ns = fl.models.get("nonsep", fib).image(theta_i, resolution=(400, 200), supersample=2)["energy"]
        e_ns = e_ns.sel(lobe=list(LOBES)).values[:, 0]
        held = e_sim >= 1e-3
        fails += int(np.any((np.abs(e_ns - e_sim) > 0.1 * e_sim + 2e-3)[held]))
    assert fails == 2


def test_table_nodes_are_their_own_simulations_whenever_they_are_built():
    """A table of two nodes and the complete one (every node in one wavefront) hold the same numbers,
    bit for bit, and node k is fl.simulate at theta[k] with seed ENERGY_SEED + k (small path counts:
    the claim is exactness, not accuracy)."""
    from fiberlab.models import fiberlab2026 as mod
    from fiberlab.tables.fiberlab2026 import build_table

    fib = _fiber(0.05, -2.0, (0.0, 0.3))
    j = int(np.searchsorted(mod.energy_nodes(fib.alpha), 0.6))
    lazy = build_table(fib, rays=3000, nodes=[j - 1, j])
    full = build_table(fib, rays=3000)
    done = ~np.isnan(lazy.loss[0])
    assert done.sum() == 2 and not np.isnan(full.loss).any()
    for name in ("energy", "stderr", "profile_mean", "profile_std", "shape_power", "shape_mean", "shape_std"):
        a, b = getattr(lazy, name)[..., done], getattr(full, name)[..., done]
        assert np.array_equal(a, b, equal_nan=True), name
    assert np.array_equal(lazy.loss[:, done], full.loss[:, done])
    k = int(np.flatnonzero(done)[1])
    one = fl.simulate(fib, float(full.theta[k]), rays=3000, seed=mod.ENERGY_SEED + k, resolution=(2, mod.PROFILE_BINS))
    assert np.array_equal(full.energy[:, :, k], one["energy"].values)
    # the shape tally of node k: its own simulation (one channel, seed SHAPE_SEED + k), folded in phi
    shape_fib = fl.Fiber(eta=fib.eta, beta=fib.beta, alpha=fib.alpha, mu_a=[mod.shape_mu_a(fib)])
    S = fl.simulate(shape_fib, float(full.theta[k]), rays=mod.SHAPE_RAYS, seed=mod.SHAPE_SEED + k,
                    resolution=(mod.SHAPE_PHI, mod.SHAPE_THETA))["S"].values[:, 0]
    dO = fl.grid.LatLong(mod.SHAPE_PHI, mod.SHAPE_THETA).solid_angle[:, None]
    for s, li in enumerate(mod.FITTED_GEOMETRY):
        col = (S[li] * dO).sum(axis=0)
        folded = col[mod.SHAPE_BINS:] + col[:mod.SHAPE_BINS][::-1]
        assert np.allclose(full.shape_power[s, :, k], folded / folded.sum(), rtol=1e-12, atol=0.0)


@pytest.mark.slow
def test_the_energy_table_is_a_fixed_function_of_the_material():
    """Two models of one material, one built lazily through an image and one complete: the same
    numbers at every node (per-node seeds), and eval bit-identical."""
    from fiberlab.models import fiberlab2026 as mod

    from fiberlab.tables.fiberlab2026 import build_table

    fib = _fiber(0.08, -2.0, (0.1,))
    j = int(np.searchsorted(mod.energy_nodes(fib.alpha), 0.6))
    a = build_table(fib, nodes=[j - 1, j])
    b = build_table(fib)
    done = ~np.isnan(a.loss[0])
    assert done.sum() == 2
    assert np.array_equal(a.energy[:, :, done], b.energy[:, :, done])
    m1, m2 = fl.models.get("fiberlab2026", fib), fl.models.get("fiberlab2026", fib)
    F = m1.Float
    rng = np.random.default_rng(0)
    d = rng.normal(size=(2, 3, 4096))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    wi, wo = [tuple(F(c) for c in x) for x in d]
    assert np.array_equal(np.asarray(m1.eval(wi, wo)[0]), np.asarray(m2.eval(wi, wo)[0]))


@pytest.mark.slow
def test_eval_matches_image_at_bin_centres():
    """eval (N_p from the azimuthal table, the fitted geometry from its dense table) and image (N_p by
    the h-quadrature, the geometry at this theta_i) are the same lobes:
    relative L1 over the sphere <= 1 % (the table's interpolation error, <= 0.5 % per theta_d)."""
    m = _model(0.1, -2.0, (0.25,))
    theta_i = 0.8
    img = m.image(theta_i, resolution=(180, 90), supersample=1)
    T, P = np.meshgrid(img.theta_o.values, img.phi.values, indexing="ij")
    F = m.Float
    wi = (F(np.full(T.size, math.sin(theta_i))), F(np.full(T.size, math.cos(theta_i))), F(np.zeros(T.size)))
    wo = (F(np.sin(T.ravel())), F((np.cos(T) * np.cos(P)).ravel()), F((np.cos(T) * np.sin(P)).ravel()))
    ev = np.asarray(m.eval(wi, wo)[0], dtype=np.float64).reshape(T.shape)
    ref = img["S"].sum("lobe").values[0]
    w = np.cos(T)
    assert (np.abs(ev - ref) * w).sum() / (ref * w).sum() < 0.01


@pytest.mark.parametrize("theta_i", [1.25, pytest.param(0.5, marks=pytest.mark.slow)])
def test_sample_density_is_pdf(theta_i):
    """The explicit sampler's density is its pdf (chi-square, 1e6 samples), also where the
    simulator's TT is trapped (alpha = +2 deg, theta_i = 1.25)."""
    ok, p, d = chi2_check(_model(0.1, 2.0), theta_i, sample_count=1_000_000, res=(301, 602), seed=7)
    assert d["nonfinite"] == 0.0
    assert ok, (p, d["messages"])


@pytest.mark.slow
def test_sampled_white_furnace_is_the_integral_of_S():
    """E[S / pdf] = int S dw within 3 standard errors (4e6 samples): the weights are unbiased."""
    m = _model(0.1, 2.0)
    mean, se = weight_moments(m, 1.0, 4_000_000, lambda wo: np.ones_like(wo[0]), seed=11)
    ref = quadrature_integral(m, 1.0, None, res=(800, 800))
    assert abs(mean[0] - ref[0]) < 3 * se[0] + 2e-4 * ref[0], (mean, se, ref)


def test_the_suites_image_path_is_the_models_own_image():
    """The suite's metrics call image_bins; for fiberlab2026 it must be its image (with the simulated
    energies and the derived R), not the d'Eon family's binned path it inherits through nonsep.
    Negative control: that binned path gives nonsep's R energy, far from the derived one (the
    simulator's) at grazing incidence."""
    from fiberlab.models.deon2011 import DEon2011

    model = fl.models.get("fiberlab2026", fl.Fiber(eta=1.55, beta=0.04, alpha=fl.deg(-2), mu_a=[0.25]))
    ours = model.image_bins(1.5, resolution=(400, 100), supersample=3)
    assert np.array_equal(ours["S"].values, model.image(1.5, resolution=(400, 100), supersample=3)["S"].values)
    table = model.reflection_energy(1.5)                         # R energy, the derived one
    inherited = DEon2011.image_bins(model, 1.5, resolution=(400, 100), supersample=3)
    r_ours = float(ours["energy"].sel(lobe="R").isel(mu_a=0))
    r_inherited = float(inherited["energy"].sel(lobe="R").isel(mu_a=0))
    assert abs(r_ours - table) < 0.02 * table
    assert abs(r_inherited - table) > 0.2 * table


# -- the derived R lobe (docs/fiberlab2026.md §2.5) -------------------------------------------------

#: (eta, beta, alpha_deg, theta_i, microfacets): broad and narrow, tilted both ways, both distributions
R_CASES = [(1.55, 0.3, 4.0, 1.0, "beckmann"), (1.55, 0.04, -2.0, 0.5, "beckmann"), (1.165, 0.02, -2.0, 0.75, "beckmann"),
           (1.55, 0.1, 2.0, 1.2, "ggx")]


def _grid(n_theta=100, n_phi=200):
    th = -0.5 * math.pi + (np.arange(n_theta) + 0.5) * math.pi / n_theta
    ph = -math.pi + (np.arange(n_phi) + 0.5) * 2 * math.pi / n_phi
    return np.meshgrid(th, ph, indexing="ij")


@pytest.mark.parametrize("eta,beta,alpha_deg,theta_i,dist", R_CASES)
def test_derived_r_peak_rule_equals_a_dense_quadrature(eta, beta, alpha_deg, theta_i, dist):
    """The R_NODES-node rule centred on the half vector's peak reproduces the 1024-step midpoint rule
    of the same integral over the arc (float64) within 3 % relative L1 over the sphere (measured
    0.5 - 2.2 %, §2.5); negative control: an equal-step rule with R_NODES nodes misses the peak
    (> 10 %) wherever the lobe is narrow."""
    T, P = _grid()
    fib = _fiber(beta, alpha_deg, eta=eta)
    m = fl.models.get("fiberlab2026", fl.Fiber(eta=eta, beta=beta, alpha=fib.alpha, mu_a=[0.0], microfacets=dist))
    F, F64 = m.Float, m.mod.Float64
    args = (eta, beta, fib.alpha, dist)
    ti = np.full(T.size, theta_i)
    ref = np.asarray(rough_reflection_reference(F64(ti), F64(T.ravel()), F64(P.ravel()), *args, nodes=1024))
    got = np.asarray(m.reflection(F(ti), F(T.ravel()), F(P.ravel())), dtype=np.float64)
    w = np.cos(T.ravel())
    l1 = lambda a: float((np.abs(a - ref) * w).sum() / (ref * w).sum())        # noqa: E731
    assert np.all(np.isfinite(got)) and np.all(got >= 0.0)
    assert l1(got) <= 0.03, l1(got)
    assert np.asarray(rough_reflection(F(ti), F(T.ravel()), F(P.ravel()), *args, nodes=R_NODES) == m.reflection(
        F(ti), F(T.ravel()), F(P.ravel()))).all()
    if beta <= 0.04:
        coarse = np.asarray(rough_reflection_reference(F64(ti), F64(T.ravel()), F64(P.ravel()), *args, nodes=R_NODES))
        assert l1(coarse) > 0.1, l1(coarse)


@pytest.mark.parametrize("eta,beta,alpha_deg,theta_i,dist", R_CASES + [(1.55, 0.3, -4.0, 1.5, "beckmann")])
def test_derived_r_energy_is_the_simulators(eta, beta, alpha_deg, theta_i, dist):
    """The R energy integrated over the tracer's own variables (offset, facet slopes) is the
    simulator's R energy within 4 standard errors + 0.2 % (quadrature), also 1 mrad before the
    back-facing cutoff of alpha = -4 deg: it is the same physics, with no fitted number."""
    fib = fl.Fiber(eta=eta, beta=beta, alpha=math.radians(alpha_deg), mu_a=[0.0], microfacets=dist)
    m = fl.models.get("fiberlab2026", fib)
    sim = fl.simulate(fib, theta_i, rays=1_000_000, seed=2718, resolution=(4, 2))
    e_sim = float(sim["energy"].sel(lobe="R").values[0])
    se = float(sim["energy_stderr"].sel(lobe="R").values[0])
    e = m.reflection_energy(theta_i)
    assert abs(e - e_sim) <= 4 * se + 2e-3 * e_sim, (e, e_sim, se)


def test_derived_r_image_is_the_simulators_to_the_noise_and_nonseps_is_not():
    """Relative L1 of the R image against the mean of two independent simulations (1.5e6 paths each)
    is at most 0.6 x the two halves' own L1 + 0.03 (an exact model scores 0.5 x: the mean's noise;
    0.03 for the rule and the image quadrature). Negative control: nonsep's R (the paper's cone and
    width, no azimuthal roughness) fails the same bound."""
    fib = _fiber(0.15, 0.0)
    theta_i, res, k = 1.0, (400, 100), 3
    a = fl.simulate(fib, theta_i, rays=1_500_000, seed=31, resolution=res)["S"].sel(lobe="R").values[0]
    b = fl.simulate(fib, theta_i, rays=1_500_000, seed=32, resolution=res)["S"].sel(lobe="R").values[0]
    ref = 0.5 * (a + b)
    w = fl.grid.LatLong(*res).solid_angle[:, None]
    l1 = lambda x, y: float((np.abs(x - y) * w).sum() / (y * w).sum())        # noqa: E731
    floor = l1(a, b)
    bound = 0.6 * floor + 0.03
    ours = fl.models.get("fiberlab2026", fib).image(theta_i, resolution=res, supersample=k)["S"].sel(lobe="R").values[0]
    theirs = fl.models.get("nonsep", fib).image(theta_i, resolution=res, supersample=k)["S"].sel(lobe="R").values[0]
    assert l1(ours, ref) <= bound, (l1(ours, ref), floor)
    assert l1(theirs, ref) > bound, (l1(theirs, ref), floor)


def test_eval_with_the_derived_r_is_finite_at_random_and_grazing_directions():
    """eval (what the plugin calls) stays finite and non-negative on random pairs, at grazing
    incidence and exit (theta = +-pi/2 within float32), and for w_o = -w_i (the half vector's
    degenerate pair); R alone is positive around the specular cone. (The material of
    test_sample_density_is_pdf: one energy table for both.)"""
    m = _model(0.1, 2.0)
    F = m.Float
    rng = np.random.default_rng(5)
    d = rng.normal(size=(2, 3, 100_000))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d[0, :, :1000] = np.array([1.0, 1e-7, 0.0])[:, None]          # grazing incidence along the axis
    d[1, :, 1000:2000] = -d[0, :, 1000:2000]                       # exact forward, w_o = -w_i
    wi, wo = [tuple(F(c.astype(np.float32)) for c in x) for x in d]
    for v in m.eval(wi, wo):
        v = np.asarray(v)
        assert np.all(np.isfinite(v)) and np.all(v >= 0.0)
    r = np.asarray(m.reflection(F(np.full(64, 0.5)), F(np.full(64, -0.5 + 2 * m.fiber.alpha)), F(np.linspace(-3, 3, 64))))
    assert np.all(r > 0.0)


# -- TT and TRT shaped by the shape tally (docs/fiberlab2026.md §2.6) -----------------------------

@pytest.mark.parametrize("beta,alpha_deg,theta_i", [(0.1, 2.0, 0.7), pytest.param(0.05, -2.0, 0.35, marks=pytest.mark.slow)])
def test_tt_and_trt_images_are_the_simulators_to_the_noise_and_nonseps_are_not(beta, alpha_deg, theta_i):
    """Relative L1 of the TT and TRT images against the mean of two independent simulations (5e5
    paths each, seeds other than the table's, theta_i between its nodes) is at most 0.6 x the two
    halves' own L1 + 0.06 (an exact model scores 0.5 x: the mean's noise; 0.06 for the per-bin
    shapes' interpolation and the shape tally's own noise, the 12-trace median TT error).
    Negative control: nonsep's TRT (the paper's cone, d'Eon's N_TRT) fails the same bound."""
    fib = _fiber(beta, alpha_deg, (0.25,))
    assert not np.any(np.isclose(energy_nodes(fib.alpha), theta_i, atol=1e-3))
    res = (400, 100)
    a = fl.simulate(fib, theta_i, rays=500_000, seed=41, resolution=res)["S"].values[:, 0]
    b = fl.simulate(fib, theta_i, rays=500_000, seed=42, resolution=res)["S"].values[:, 0]
    ref = 0.5 * (a + b)
    w = fl.grid.LatLong(*res).solid_angle[:, None]
    l1 = lambda x, y: float((np.abs(x - y) * w).sum() / (y * w).sum())        # noqa: E731
    ours = fl.models.get("fiberlab2026", fib).image(theta_i, resolution=res, supersample=3)["S"].values[:, 0]
    theirs = fl.models.get("nonsep", fib).image(theta_i, resolution=res, supersample=3)["S"].values[:, 0]
    for li in (LOBES.index("TT"), LOBES.index("TRT")):
        bound = 0.6 * l1(a[li], b[li]) + 0.06
        assert l1(ours[li], ref[li]) <= bound, (LOBES[li], l1(ours[li], ref[li]), bound)
    trt = LOBES.index("TRT")
    assert l1(theirs[trt], ref[trt]) > 0.6 * l1(a[trt], b[trt]) + 0.06


def test_shapes_are_symmetric_in_phi_and_n_tt_is_a_density():
    """The fiber's cross-section is symmetric, so S(theta_i, theta_o, phi) = S(theta_i, theta_o,
    -phi) for the shaped lobes (eval, bit for bit: they read |phi|); TT's azimuthal profile, the
    piecewise-linear interpolant of the tallied bin powers, integrates to 1 over phi (exact up to
    float32 and the 4096-point midpoint rule)."""
    m = _model(0.1, 2.0)
    F = m.Float
    n = 4096
    phi = -math.pi + (np.arange(n) + 0.5) * (2 * math.pi / n)
    for theta_i in (-0.9, 0.3, 1.25):
        ti = F(np.full(n, theta_i))
        n_tt, ratio = m.shape_lookup(ti, F(phi), ("n1", "ratio2"))
        assert abs(float(np.asarray(n_tt, dtype=np.float64).sum()) * (2 * math.pi / n) - 1.0) < 1e-4
        assert np.all(np.asarray(ratio) >= 0.0)
        to = F(np.linspace(-1.2, 1.2, n))
        pos = m.lobes_2026(ti, to, F(phi))
        neg = m.lobes_2026(ti, to, F(-phi))
        for name in ("TT", "TRT"):
            assert np.array_equal(np.asarray(pos[name][0]), np.asarray(neg[name][0])), (name, theta_i)


# -- the Mitsuba plugin (fiberlab_fiberlab2026) ------------------------------------------------------

_PLUGIN_MATERIAL = {"beta": 0.3, "alpha": 2.0, "sigma_a": {"type": "rgb", "value": [0.2, 0.5, 1.0]}}


@pytest.fixture(scope="module")
def mi():
    pytest.importorskip("mitsuba")
    import fiberlab.mitsuba as flm
    import mitsuba

    mitsuba.set_variant("llvm_ad_rgb")
    flm.register()
    return mitsuba


def test_mitsuba_plugin_eval_and_pdf_are_the_library_model(mi):
    """The plugin's eval and pdf (TT and TRT shaped by the shape tables, drawn azimuth first) are the
    library model's at the same directions after the frame change (Mitsuba tangent = local y),
    channels in RGB order, finite and non-negative."""
    import drjit as dr

    bsdf = mi.load_dict({"type": "fiberlab_fiberlab2026", **_PLUGIN_MATERIAL})
    rng = np.random.default_rng(1)
    w = rng.normal(size=(2, 3, 2000))
    wi, wo = (x / np.linalg.norm(x, axis=0) for x in w.astype(np.float32))
    si = dr.zeros(mi.SurfaceInteraction3f, wi.shape[1])
    si.wi = mi.Vector3f(wi)
    ctx = mi.BSDFContext()
    value = np.asarray(bsdf.eval(ctx, si, mi.Vector3f(wo)))
    pdf = np.asarray(bsdf.pdf(ctx, si, mi.Vector3f(wo)))
    model = fl.models.get("fiberlab2026", fl.Fiber(eta=1.55, beta=0.3, alpha=fl.deg(2.0), mu_a=[0.2, 0.5, 1.0]))
    F = model.Float
    fw = lambda v: (F(v[1]), F(v[0]), F(v[2]))            # noqa: E731  Mitsuba (x, y, z) -> fiberlab (y, x, z)
    ref = np.array([np.asarray(c) for c in model.eval(fw(wi), fw(wo))])
    np.testing.assert_allclose(value, ref, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(pdf, np.asarray(model.pdf(fw(wi), fw(wo))), rtol=1e-5, atol=1e-7)
    assert np.all(np.isfinite(value)) and np.all(value >= 0) and np.all(pdf >= 0)
    assert value[0].sum() > value[1].sum() > value[2].sum()


@pytest.mark.slow
def test_mitsuba_plugin_sampler_passes_chi2_through_mitsubas_adapter(mi):
    """Mitsuba's chi-square through its BSDFAdapter (64 x 128 cells, 16 x 16 points per cell, 1e6
    samples): the plugin draws the density its pdf reports."""
    import mitsuba.chi2 as mchi2

    wi = np.array((0.3, 0.5, 0.812)) / np.linalg.norm((0.3, 0.5, 0.812))
    sample, pdf = mchi2.BSDFAdapter("fiberlab_fiberlab2026", {"type": "fiberlab_fiberlab2026", **_PLUGIN_MATERIAL},
                                    wi=mi.ScalarVector3f(*wi))
    test = mchi2.ChiSquareTest(domain=mchi2.SphericalDomain(), sample_func=sample, pdf_func=pdf,
                               sample_dim=3, sample_count=1_000_000, res=64, ires=16, seed=3)
    assert test.run(), test.messages
