"""huang2022 on the elliptical cross-section of its paper (docs/elliptical.md, docs/huang2022.md):
the circle's numbers unchanged, the symmetries the ellipse has, the limit aspect -> 1, the
orientation read from w_i, an exact sampler, and agreement with the simulator's ellipse, each
claim with a control that fails."""
from __future__ import annotations

import hashlib
import math

import numpy as np
import pytest

import fiberlab as fl
from fiberlab.errors import FiberlabError

from sampling_harness import chi2_check, quadrature_integral, weight_moments

ETA = 1.55


def _fiber(aspect=0.7, beta=0.3, alpha_deg=2.0, mu_a=(0.0, 0.5), microfacets="beckmann"):
    return fl.Fiber(eta=ETA, beta=beta, alpha=fl.deg(alpha_deg), mu_a=list(mu_a), microfacets=microfacets,
                    aspect=aspect)


def _model(aspect=0.7, **kw):
    options = {k: kw.pop(k) for k in ("n_min", "n_max", "stochastic") if k in kw}
    return fl.models.get("huang2022", _fiber(aspect, **kw), **options)


def _directions(n, seed):
    v = np.random.default_rng(seed).normal(size=(3, n))
    return v / np.linalg.norm(v, axis=0)


def _eval(model, wi, wo):
    return np.array([np.asarray(c, dtype=np.float64) for c in model.eval(wi, wo)])


#: sha256 of huang2022's eval, pdf and sample on the round fiber before the ellipse (fiberlab 0.6.0,
#: :func:`_round_outputs`; float32 on the LLVM backend)
ROUND_0_6_0 = "acec58c916047bf486358ac835d48b2e77295a21bb31c6cbd7fa0115cb07aec5"


def _round_outputs():
    wi, wo = _directions(2000, 1), _directions(2000, 2)
    u = np.random.default_rng(3).random((3, 2000)).astype(np.float32)
    m = fl.models.get("huang2022", fl.Fiber(eta=ETA, beta=0.3, alpha=0.05, mu_a=[0.0, 0.5]))
    S, pdf = m.eval_and_pdf(wi, wo)
    o, w, p = m.sample(wi, list(u))
    parts = [np.asarray(c, dtype=np.float32) for c in (*S, pdf, *o, *w, p)]
    return hashlib.sha256(b"".join(x.tobytes() for x in parts)).hexdigest()


def test_round_fiber_is_bit_identical_to_before_the_ellipse():
    """The circle runs its own formulas: eval, pdf and sample equal 0.6.0's bit for bit."""
    assert _round_outputs() == ROUND_0_6_0


def test_elliptical_model_is_not_the_round_one():
    """Control of the test above's premise: the ellipse changes S (aspect 0.7 vs 1)."""
    wi, wo = _directions(500, 4), _directions(500, 5)
    a, b = _eval(_model(0.7), wi, wo), _eval(_model(1.0), wi, wo)
    assert np.abs(a - b).max() > 0.05 * np.abs(b).max()


def test_lobes_at_phi_i_are_eval_with_w_i_at_that_azimuth():
    """eval reads the orientation from w_i's azimuth (the y axis is the major axis): eval at
    w_i(theta_i, phi_i), w_o(theta_o, phi_i + phi) = the lobes at (theta_i, theta_o, phi; phi_i)."""
    import drjit as dr

    m = _model(0.6)
    rng = np.random.default_rng(6)
    n = 400
    ti, to, phi = rng.uniform(-1.2, 1.2, n), rng.uniform(-1.4, 1.4, n), rng.uniform(-math.pi, math.pi, n)
    phi_i = 0.9
    wi = (np.sin(ti), np.cos(ti) * math.cos(phi_i), np.cos(ti) * math.sin(phi_i))
    wo = (np.sin(to), np.cos(to) * np.cos(phi_i + phi), np.cos(to) * np.sin(phi_i + phi))
    S = _eval(m, wi, wo)
    F = m.Float
    lobes = m.lobes(F(ti), F(to), F(phi), phi_i=phi_i)
    L = sum(np.array([np.asarray(c, dtype=np.float64) for c in chans]) for chans in lobes.values())
    np.testing.assert_allclose(S, L, rtol=2e-4, atol=1e-6 * np.abs(S).max())
    # control: the same lobes at another orientation are not eval's
    other = m.lobes(F(ti), F(to), F(phi), phi_i=phi_i + 0.5)
    L2 = sum(np.array([np.asarray(c, dtype=np.float64) for c in chans]) for chans in other.values())
    assert np.abs(L2 - S).max() > 0.05 * np.abs(S).max()
    dr.eval()


def _r(model, ti, to, phi, phi_i):
    F = model.Float
    return np.asarray(model.lobes(F(ti), F(to), F(phi), phi_i=phi_i)["R"][0], dtype=np.float64)


def test_r_is_mirror_symmetric_and_half_turn_invariant():
    """z -> -z maps the ellipse onto itself (phi_i -> -phi_i, phi -> -phi), and so does the half
    turn about the axis (phi_i -> phi_i + pi): R (no lattice) is unchanged to float rounding.
    Control: a quarter turn is not a symmetry of the ellipse."""
    m = fl.models.get("huang2022", _fiber(0.55, mu_a=(0.0,)), max_order=1, n_min=4, n_max=4)
    rng = np.random.default_rng(7)
    ti, to, phi = rng.uniform(-1.3, 1.3, 3000), rng.uniform(-1.4, 1.4, 3000), rng.uniform(-math.pi, math.pi, 3000)
    base = _r(m, ti, to, phi, 0.6)
    scale = base.max()
    np.testing.assert_allclose(_r(m, ti, to, -phi, -0.6), base, rtol=1e-3, atol=1e-5 * scale)
    np.testing.assert_allclose(_r(m, ti, to, phi, 0.6 + math.pi), base, rtol=1e-3, atol=1e-5 * scale)
    assert np.abs(_r(m, ti, to, phi, 0.6 + math.pi / 2) - base).max() > 0.05 * scale


@pytest.mark.parametrize("beta", [0.3, 0.04])
def test_r_on_its_nodes_is_the_converged_integral_on_the_ellipse(beta):
    """R's 24 nodes about the specular normal against the 8192-node midpoint rule over the visible
    arc (``reflection_reference``, float64) on the ellipse: relative L1 < 5e-3, as on the circle."""
    m = fl.models.get("huang2022", _fiber(0.6, beta=beta, mu_a=(0.0,)), max_order=1, n_min=4, n_max=4)
    theta_i, phi_i = 0.5, 0.8
    rng = np.random.default_rng(8)
    to, phi = rng.uniform(-1.5, 1.5, 1500), rng.uniform(-math.pi, math.pi, 1500)
    ref = m.reflection_reference(theta_i, np.array([np.sin(to), np.cos(to) * np.cos(phi), np.cos(to) * np.sin(phi)]),
                                 nodes=8192, phi_i=phi_i)
    got = _r(m, np.full(to.size, theta_i), to, phi, phi_i)
    assert np.abs(got - ref).sum() < 5e-3 * np.abs(ref).sum(), np.abs(got - ref).sum() / np.abs(ref).sum()
    # control: the reference at the circle's weights (no rho / W) is not the ellipse's R
    circle = fl.models.get("huang2022", _fiber(1.0, beta=beta, mu_a=(0.0,)), max_order=1, n_min=4, n_max=4)
    other = circle.reflection_reference(theta_i, np.array([np.sin(to), np.cos(to) * np.cos(phi),
                                                           np.cos(to) * np.sin(phi)]), nodes=8192)
    assert np.abs(got - other).sum() > 5e-2 * np.abs(ref).sum()


def test_aspect_one_is_the_limit_of_the_ellipse():
    """aspect 1 - 1e-4 runs the ellipse's formulas and gives the circle's S to 1e-3; the control
    aspect 0.9 differs by more than 1 %."""
    wi, wo = _directions(2000, 9), _directions(2000, 10)
    ref = _eval(_model(1.0), wi, wo)
    near = _eval(_model(1.0 - 1e-4), wi, wo)
    far = _eval(_model(0.9), wi, wo)
    scale = np.abs(ref).max()
    assert np.abs(near - ref).max() < 1e-3 * scale
    assert np.abs(far - ref).max() > 1e-2 * scale


def test_uniform_orientation_is_the_width_weighted_mean():
    """The twisting fiber's weights are W(phi_k) / sum W (they sum to 1 and follow the width), and
    its image is their mean of the orientations' images."""
    m = _model(0.55, mu_a=(0.0,))
    nodes = m.orientations("uniform")
    phis, w = np.array([p for p, _ in nodes]), np.array([x for _, x in nodes])
    assert abs(w.sum() - 1.0) < 1e-12
    width = np.sqrt(np.sin(phis) ** 2 + 0.55 ** 2 * np.cos(phis) ** 2)
    np.testing.assert_allclose(w, width / width.sum(), rtol=1e-12)
    img = m.image(0.6, resolution=(24, 12), supersample=1, phi_i="uniform")
    parts = sum(x * m.image(0.6, resolution=(24, 12), supersample=1, phi_i=p)["S"].values for p, x in nodes)
    np.testing.assert_allclose(img["S"].values, parts, rtol=1e-5, atol=1e-7)
    assert img.attrs["phi_i"] == "uniform" and img.attrs["aspect"] == 0.55


@pytest.mark.parametrize("phi_i,theta_i", [(0.7, 0.5), pytest.param(2.0, 1.1, marks=pytest.mark.slow)])
def test_sample_density_is_pdf_on_the_ellipse(phi_i, theta_i):
    """Chi-square of the sampler against pdf on an elliptical fiber lit at phi_i (R's offset draw
    over the ellipse's visible offsets, the nodes on its points)."""
    m = _model(0.6, mu_a=(0.3,))
    ok, p, d = chi2_check(m, theta_i, sample_count=200_000, res=(32, 64), seed=7, ires=8, phi_i=phi_i)
    assert ok, (p, d["messages"][-400:])
    assert abs(d["pdf_integral"] - (1 - d["nonfinite"])) < 3e-3, (d["pdf_integral"], d["nonfinite"])


def test_harness_rejects_the_circles_r_draw_on_the_ellipse():
    """Control: the sampler's R entry drawn as the circle's (the offset taken as the normal's sine,
    uniform in sin g instead of in h) against the true pdf fails."""
    import drjit as dr

    from fiberlab.ellipse import RotatedEllipse
    from fiberlab.models.huang2022 import Huang2022

    class NormalAsOffset(RotatedEllipse):
        def front_point(self, h):
            x = h / self.half_width
            return self.point(dr.sqrt(dr.maximum(1.0 - x * x, 0.0)), x)

    class CircleOffsets(Huang2022):
        def sample(self, wi, u):
            self._section = lambda cp, sp: NormalAsOffset(cp, sp, *self._aspect2)
            try:
                return super().sample(wi, u)
            finally:
                del self._section

    m = CircleOffsets(_fiber(0.5, beta=0.1, mu_a=(3.0,)))
    ok, p, d = chi2_check(m, 0.5, sample_count=200_000, res=(32, 64), seed=7, ires=8, phi_i=0.6)
    assert not ok, p


@pytest.mark.slow
def test_sampled_furnace_is_the_integral_of_s_on_the_ellipse():
    m = _model(0.6, mu_a=(0.0,))
    mean, se = weight_moments(m, 0.5, 50_000, lambda wo: np.ones_like(wo[0]), seed=11, phi_i=1.0)
    ref = quadrature_integral(m, 0.5, None, res=(100, 100), phi_i=1.0)
    assert abs(mean[0] - ref[0]) < 3 * se[0] + 1e-3 * ref[0], (mean, se, ref)


def _against_simulator(aspect, phi_i, theta_i, rays, beta=0.3, alpha_deg=2.0):
    from fiberlab.analysis.measures import relative_l1
    from fiberlab.grid import LatLong

    res = (120, 60)
    fib = _fiber(aspect, beta=beta, alpha_deg=alpha_deg, mu_a=(0.0,))
    a = fl.simulate(fib, theta_i, rays=rays // 2, seed=0, resolution=res, phi_i=phi_i)
    b = fl.simulate(fib, theta_i, rays=rays // 2, seed=1, resolution=res, phi_i=phi_i)
    g = LatLong(*res)
    sim_R = 0.5 * (a["S"] + b["S"]).sel(lobe="R", mu_a=0.0).values
    noise = relative_l1(a["S"].sel(lobe="R", mu_a=0.0).values, b["S"].sel(lobe="R", mu_a=0.0).values, g.solid_angle)
    E = (0.5 * (a["energy"] + b["energy"])).sel(mu_a=0.0)
    out = {}
    for name, f in (("huang2022", fib), ("round", fib.with_(aspect=1.0))):
        img = fl.models.get("huang2022", f).image(theta_i, resolution=res, supersample=2, phi_i=phi_i)
        out[name] = (relative_l1(img["S"].sel(lobe="R", mu_a=0.0).values, sim_R, g.solid_angle),
                     {lobe: float(img["energy"].sel(lobe=lobe, mu_a=0.0)) for lobe in ("R", "TT")})
    return out, noise, {lobe: float(E.sel(lobe=lobe)) for lobe in ("R", "TT")}


def _energy_ok(model, sim):
    return all(abs(model[k] - sim[k]) <= 0.1 * sim[k] + 2e-3 for k in sim)


@pytest.mark.parametrize("aspect,phi_i,theta_i,rays", [
    (0.6, math.pi / 2, 0.5, 400_000),
    pytest.param(0.7, 0.0, 0.5, 2_000_000, marks=pytest.mark.slow),
    pytest.param(0.55, "uniform", 1.0, 2_000_000, marks=pytest.mark.slow)])
def test_agrees_with_the_simulators_ellipse(aspect, phi_i, theta_i, rays):
    """R within relative L1 0.05 + 2 noise of the simulated ellipse (huang2022's circular goal)
    and the R and TT energies within 10 % + 2e-3; control: the round model (the same fiber at
    aspect 1) misses the energies."""
    out, noise, sim_E = _against_simulator(aspect, phi_i, theta_i, rays)
    r_l1, energies = out["huang2022"]
    assert r_l1 <= 0.05 + 2 * noise, (r_l1, noise)
    assert _energy_ok(energies, sim_E), (energies, sim_E)
    assert not _energy_ok(out["round"][1], sim_E), (out["round"], sim_E)


def test_the_orientation_has_the_simulators_sign():
    """At phi_i = 0.7 the lobes are asymmetric in phi, and phi_i -> -phi_i mirrors them: the
    model's TT at the simulation's phi_i is far closer to the simulated ellipse than at -phi_i (the
    control, which an energy check cannot tell apart)."""
    from fiberlab.analysis.measures import relative_l1
    from fiberlab.grid import LatLong

    res = (120, 60)
    fib = _fiber(0.6, mu_a=(0.0,))
    sim = fl.simulate(fib, 0.5, rays=400_000, seed=3, resolution=res, phi_i=0.7)
    m = fl.models.get("huang2022", fib)
    g = LatLong(*res)
    tt = sim["S"].sel(lobe="TT", mu_a=0.0).values
    err = {p: relative_l1(m.image(0.5, resolution=res, supersample=1, phi_i=p)["S"].sel(lobe="TT", mu_a=0.0).values,
                          tt, g.solid_angle) for p in (0.7, -0.7)}
    assert err[0.7] < 0.15 and err[-0.7] > 2 * err[0.7], err


@pytest.mark.parametrize("phi_i", [float("nan"), float("inf"), "sideways", None])
def test_bad_orientations_are_clear_errors(phi_i):
    m = _model(0.7)
    with pytest.raises(FiberlabError, match="phi_i"):
        m.image(0.5, resolution=(8, 4), phi_i=phi_i)


_KERNEL_INPUTS = (_directions(300, 12).astype(np.float32), _directions(300, 13).astype(np.float32))


def _kernels(model, phi_i) -> set:
    """Hashes of the JIT kernels of eval and image_bins on ``model`` at the orientation phi_i."""
    import drjit as dr

    fl.cache.clear()
    dr.eval()
    wi, wo = _KERNEL_INPUTS                       # the same arrays: the same alignment of mapped memory
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    dr.kernel_history()
    try:
        dr.eval(model.eval(wi, wo))
        model.image_bins(0.5, resolution=(24, 12), phi_i=phi_i)
        history = dr.kernel_history()
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    return {k["hash"] for k in history if k.get("type") == dr.KernelType.JIT}


def test_another_aspect_and_orientation_compile_no_new_kernel():
    """a^2, 1 / a^2 and the orientation's cosine and sine are opaque: an elliptical model of another
    aspect, imaged at another phi_i, runs the same kernels. Control: the orientation as literals
    compiles new ones."""
    from fiberlab.models.huang2022 import Huang2022

    class LiteralOrientation(Huang2022):
        def _orientation(self, phi_i):
            return self._section(math.cos(phi_i), math.sin(phi_i))

    _kernels(_model(0.8), 0.2)                     # the process's one-time work out of the way
    assert _kernels(_model(0.7), 0.4) == _kernels(_model(0.6), 1.3)
    f = _fiber(0.7)
    assert _kernels(LiteralOrientation(f), 0.4) != _kernels(LiteralOrientation(f), 1.3)
