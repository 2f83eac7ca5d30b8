"""The Mitsuba 3 plugins ``fiberlab_nonsep`` / ``fiberlab_deon2011`` / ``fiberlab_huang2022``
(fiberlab.render.plugins).

* wiring: the plugin's eval and pdf are the library model's at the same directions after the frame
  change (Mitsuba tangent = local y); channels in RGB order;
* sampling through Mitsuba's own BSDF adapter: chi-square of sample against pdf (mitsuba.chi2), the
  sample weight's mean equals the BSDF's albedo integrated independently by uniform sphere sampling;
* robustness: random and grazing incidences give finite, non-negative weights and pdfs;
* parameters: errors are clear; traverse/update rebuilds the model;
* a curve render in the default (recorded, symbolic) mode is finite and repeatable (to rounding).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

import fiberlab as fl
from fiberlab.errors import FiberlabError

MATERIAL = {"beta": 0.3, "alpha": 2.0, "sigma_a": {"type": "rgb", "value": [0.2, 0.5, 1.0]}}


@pytest.fixture(scope="module")
def mi():
    import fiberlab.mitsuba as flm
    import mitsuba

    mitsuba.set_variant("llvm_ad_rgb")
    flm.register()
    return mitsuba


def _directions(n, rng, grazing=False):
    w = rng.normal(size=(3, n))
    if grazing:                      # within 1e-3 rad of the fiber axis (Mitsuba local y)
        w[1] = np.sign(w[1]) * 1e3
    return (w / np.linalg.norm(w, axis=0)).astype(np.float32)


def _model(name, **extra):
    f = fl.Fiber(eta=1.55, beta=0.3, alpha=fl.deg(2.0), mu_a=[0.2, 0.5, 1.0])
    return fl.models.get(name, f, **extra)


@pytest.mark.parametrize("name", ["nonsep", "deon2011", "huang2022"])
def test_eval_and_pdf_are_the_library_model(mi, name):
    import drjit as dr

    bsdf = mi.load_dict({"type": f"fiberlab_{name}", **MATERIAL})
    rng = np.random.default_rng(1)
    n = 500 if name == "huang2022" else 2000          # huang2022 loops over 256 nodes per call
    wi, wo = _directions(n, rng), _directions(n, rng)
    si = dr.zeros(mi.SurfaceInteraction3f, wi.shape[1])
    si.wi = mi.Vector3f(wi)
    ctx = mi.BSDFContext()
    value = np.asarray(bsdf.eval(ctx, si, mi.Vector3f(wo)))
    pdf = np.asarray(bsdf.pdf(ctx, si, mi.Vector3f(wo)))
    v2, p2 = (np.asarray(a) for a in bsdf.eval_pdf(ctx, si, mi.Vector3f(wo)))
    model = _model(name)
    F = model.Float
    fw = lambda w: (F(w[1]), F(w[0]), F(w[2]))          # noqa: E731  Mitsuba (x, y, z) -> fiberlab (y, x, z)
    ref = np.array([np.asarray(c) for c in model.eval(fw(wi), fw(wo))])
    ref_pdf = np.asarray(model.pdf(fw(wi), fw(wo)))
    np.testing.assert_allclose(value, ref, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(pdf, ref_pdf, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(v2, ref, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(p2, ref_pdf, rtol=1e-5, atol=1e-7)
    # RGB = the mu_a channels in order: more absorption, less transmission
    assert value[0].sum() > value[1].sum() > value[2].sum()


def _adapter_test(mi, name, wi, material, samples=1_000_000):
    """Mitsuba's chi-square through its BSDFAdapter on 64 x 128 cells with 16 x 16 points per cell.
    Coarser cells or fewer points integrate the pdf of these lobes too poorly (PDF sum 1.015 at
    24 x 48 cells and 8 x 8 points: an exact sampler is rejected); much finer cells resolve the
    plugin's 12-bit uniforms (``_demux``): R's azimuth -2 asin h then takes 4096 values, which a
    301 x 602-cell test sees (p ~ 1e-3, docs/sampling.md)."""
    import mitsuba.chi2 as mchi2

    wi = np.array(wi) / np.linalg.norm(wi)
    sample, pdf = mchi2.BSDFAdapter(f"fiberlab_{name}", {"type": f"fiberlab_{name}", **material},
                                    wi=mi.ScalarVector3f(*wi))
    test = mchi2.ChiSquareTest(domain=mchi2.SphericalDomain(), sample_func=sample, pdf_func=pdf,
                               sample_dim=3, sample_count=samples, res=64, ires=16, seed=3)
    ok = test.run()
    h, p = np.asarray(test.histogram, dtype=np.float64), np.asarray(test.pdf, dtype=np.float64)
    h, p = h / h.sum(), p / p.sum()
    l1 = float(np.abs(h - p).sum())
    noise = float(math.sqrt(2 / math.pi) * np.sqrt(np.maximum(p, 0) / samples).sum())   # E|hist - p| per cell
    return ok, l1, noise, test.messages


@pytest.mark.parametrize("wi", [(0.3, 0.5, 0.812), (0.1, -0.9, 0.42)])
def test_deon2011_passes_chi2_through_mitsubas_bsdf_adapter(mi, wi, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)                 # Mitsuba writes chi2_data.py on failure
    ok, _, _, messages = _adapter_test(mi, "deon2011", wi, MATERIAL)
    assert ok, messages


@pytest.mark.parametrize("beta,wi", [(0.3, (0.3, 0.5, 0.812)), (0.1, (0.866, 0.5, 0.0))])
def test_nonsep_passes_chi2_through_mitsubas_bsdf_adapter(mi, beta, wi, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    material = {**MATERIAL, "beta": beta}
    ok, _, _, messages = _adapter_test(mi, "nonsep", wi, material)
    assert ok, messages


#: the incident direction of the sample-weight tests (Mitsuba frame: sin theta_i = 0.6)
SAMPLE_WI = np.array([0.2, 0.6, 0.77]) / np.linalg.norm([0.2, 0.6, 0.77])


def _sample_weights(mi, props: dict, n: int) -> np.ndarray:
    """(channel, n) weights of n samples of the plugin ``props`` at SAMPLE_WI (fixed uniforms),
    checked finite and non-negative."""
    import drjit as dr

    bsdf = mi.load_dict(props)
    rng = np.random.default_rng(5)
    si = dr.zeros(mi.SurfaceInteraction3f, n)
    si.wi = mi.Vector3f(*[np.full(n, c, np.float32) for c in SAMPLE_WI])
    _, w = bsdf.sample(mi.BSDFContext(), si, mi.Float(rng.random(n, dtype=np.float32)),
                       mi.Point2f(rng.random((2, n), dtype=np.float32)))
    w = np.asarray(w, dtype=np.float64)
    assert np.isfinite(w).all() and (w >= 0).all()
    return w


@pytest.mark.parametrize("name", ["deon2011", "nonsep"])
def test_sample_weights_integrate_the_bsdf(mi, name):
    """E[weight] of the plugin's samples = ∫ S dω_o (lat-long quadrature of the model), per channel,
    within 4σ plus the quadrature's own error (~1e-3): the pdf is the density drawn (docs/sampling.md)."""
    from sampling_harness import quadrature_integral

    n = 400_000
    w = _sample_weights(mi, {"type": f"fiberlab_{name}", **MATERIAL}, n)
    ref = quadrature_integral(_model(name), math.asin(SAMPLE_WI[1]))
    for c in range(3):
        mean, se = w[c].mean(), w[c].std() / math.sqrt(n)
        assert abs(mean - ref[c]) < 4 * se + 1e-3 * ref[c], (c, mean, ref[c], se)


# huang2022's eval is a quadrature ~10^3 times dearer per call: fewer directions
@pytest.mark.parametrize("name,n", [("nonsep", 200_000), ("deon2011", 200_000), ("huang2022", 4000)])
def test_random_and_grazing_incidence_is_finite(mi, name, n):
    import drjit as dr

    bsdf = mi.load_dict({"type": f"fiberlab_{name}", "beta": 0.05, "alpha": -3.0, "eumelanin": 0.5})
    ctx = mi.BSDFContext()
    rng = np.random.default_rng(9)
    for grazing in (False, True):
        wi = _directions(n, rng, grazing)
        si = dr.zeros(mi.SurfaceInteraction3f, n)
        si.wi = mi.Vector3f(wi)
        bs, w = bsdf.sample(ctx, si, mi.Float(rng.random(n, dtype=np.float32)),
                            mi.Point2f(rng.random((2, n), dtype=np.float32)))
        w, pdf = np.asarray(w), np.asarray(bs.pdf)
        assert np.isfinite(w).all() and (w >= 0).all() and np.isfinite(pdf).all() and (pdf >= 0).all()
        v = np.asarray(bsdf.eval(ctx, si, mi.Vector3f(_directions(n, rng))))
        assert np.isfinite(v).all() and (v >= 0).all()


@pytest.mark.parametrize("props,message", [
    ({"type": "fiberlab_nonsep", "eta": 1.0}, "eta"),
    ({"type": "fiberlab_nonsep", "beta": 0.0}, "beta"),
    ({"type": "fiberlab_deon2011", "widths": "printed"}, "widths"),
    ({"type": "fiberlab_nonsep", "widths": "exact"}, "widths"),
    ({"type": "fiberlab_nonsep", "eumelanin": 1.0, "sigma_a": {"type": "rgb", "value": 0.5}}, "either"),
    ({"type": "fiberlab_nonsep", "eumelanin": -1.0}, "melanin"),
    ({"type": "fiberlab_nonsep", "iterations": 0}, "iterations"),
    ({"type": "fiberlab_nonsep", "microfacets": "ggx"}, "microfacets is not a parameter of fiberlab_nonsep"),
    ({"type": "fiberlab_huang2022", "iterations": 6}, "not a parameter"),
    ({"type": "fiberlab_huang2022", "n_nodes": 70}, "not a parameter"),
    ({"type": "fiberlab_nonsep", "azimuthal": "quadrature"}, "not a parameter"),     # declared plugin=False
    ({"type": "fiberlab_deon2011", "colour": 1.0}, "its parameters: eta, beta"),
    ({"type": "fiberlab_nonsep", "n_nodes": 2.5}, "n_nodes"),
    ({"type": "fiberlab_huang2022", "microfacets": "phong"}, "microfacets"),
    ({"type": "fiberlab_huang2022", "max_order": 0}, "max_order"),
    ({"type": "fiberlab_huang2022", "energy_compensation": 1}, "energy_compensation"),
    ({"type": "fiberlab_huang2022", "beta": 0.0}, "beta"),
    ({"type": "fiberlab_nonsep", "aspect_ratio": 0.7}, "renders round fibers"),
    ({"type": "fiberlab_deon2011", "aspect_ratio": 0.7}, "renders round fibers"),
    ({"type": "fiberlab_huang2022", "aspect_ratio": -0.5}, "aspect_ratio"),
    ({"type": "fiberlab_fiberlab2026", "aspect_ratio": 0.0}, "aspect_ratio"),
    ({"type": "fiberlab_fiberlab2026", "aspect_ratio": 1.5}, "aspect_ratio"),
    ({"type": "fiberlab_fiberlab2026", "aspect_ratio": float("nan")}, "aspect_ratio"),
])
def test_bad_parameters_are_clear_errors(mi, props, message):
    with pytest.raises(Exception, match=message):
        mi.load_dict(props)


def test_an_elliptical_fiberlab2026_plugin_is_the_library_model_of_the_twisting_fiber(mi):
    import drjit as dr

    bsdf = mi.load_dict({"type": "fiberlab_fiberlab2026", **MATERIAL, "aspect_ratio": 0.7})
    rng = np.random.default_rng(2)
    wi, wo = _directions(1000, rng), _directions(1000, rng)
    si = dr.zeros(mi.SurfaceInteraction3f, wi.shape[1])
    si.wi = mi.Vector3f(wi)
    value = np.asarray(bsdf.eval(mi.BSDFContext(), si, mi.Vector3f(wo)))
    f = fl.Fiber(eta=1.55, beta=0.3, alpha=fl.deg(2.0), mu_a=[0.2, 0.5, 1.0])
    fw = lambda m, w: (m.Float(w[1]), m.Float(w[0]), m.Float(w[2]))      # noqa: E731
    for aspect, same in ((0.7, True), (1.0, False)):               # and the round model is another one
        model = fl.models.get("fiberlab2026", f.with_(aspect=aspect))
        ref = np.array([np.asarray(c) for c in model.eval(fw(model, wi), fw(model, wo))])
        assert np.allclose(value, ref, rtol=1e-5, atol=1e-7) == same


def test_strand_major_axis_is_a_unit_axis_across_the_tangent_fixed_per_segment(mi):
    from fiberlab.render.plugins import strand_major_axis

    rng = np.random.default_rng(4)
    t = _directions(4000, rng)
    t[:, :3] = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]]).T         # the reference's switch points
    prim = rng.integers(0, 1 << 20, 4000).astype(np.uint32)
    m = np.asarray(strand_major_axis(mi.Vector3f(t), mi.UInt32(prim)))
    np.testing.assert_allclose(np.linalg.norm(m, axis=0), 1.0, atol=1e-5)
    assert np.abs((m * t).sum(axis=0)).max() < 1e-5
    again = np.asarray(strand_major_axis(mi.Vector3f(t), mi.UInt32(prim)))
    np.testing.assert_array_equal(m, again)                                   # a function of the segment
    other = np.asarray(strand_major_axis(mi.Vector3f(t), mi.UInt32(prim + 1)))
    assert np.abs(other - m).max() > 0.5                                      # neighbours differ
    # psi uniform over [0, pi): the axis' angle from the reference, for one tangent
    tan = np.tile(np.array([[0.0], [1.0], [0.0]]), (1, 20000)).astype(np.float32)
    axis = np.asarray(strand_major_axis(mi.Vector3f(tan), mi.UInt32(np.arange(20000, dtype=np.uint32))))
    psi = np.arctan2(-axis[2], axis[0])                                       # reference x, b = t x r = -z
    assert psi.min() >= -1e-6 and psi.max() < math.pi + 1e-6
    hist = np.histogram(psi, bins=10, range=(0, math.pi))[0]
    assert abs(hist - 2000).max() < 5 * math.sqrt(2000), hist


def test_an_elliptical_huang2022_plugin_is_the_model_in_the_strands_frame(mi):
    """The plugin turns w_i and w_o about the axis so that the segment's major axis is the model's
    y axis: its eval is the model's at the turned directions (control: at the unturned ones)."""
    import drjit as dr

    from fiberlab.render.plugins import strand_major_axis

    bsdf = mi.load_dict({"type": "fiberlab_huang2022", **MATERIAL, "aspect_ratio": 0.6})
    rng = np.random.default_rng(3)
    n = 400
    wi, wo = _directions(n, rng), _directions(n, rng)
    prim = np.arange(n, dtype=np.uint32) * 7
    si = dr.zeros(mi.SurfaceInteraction3f, n)
    si.wi = mi.Vector3f(wi)
    si.sh_frame = mi.Frame3f(mi.Vector3f(1, 0, 0), mi.Vector3f(0, 1, 0), mi.Vector3f(0, 0, 1))
    si.prim_index = mi.UInt32(prim)
    value = np.asarray(bsdf.eval(mi.BSDFContext(), si, mi.Vector3f(wo)))
    # local = world here; the tangent is local y, so the major axis in fiberlab's (y, x, z) order
    axis = np.asarray(strand_major_axis(mi.Vector3f(0, 1, 0), mi.UInt32(prim)))
    c, s = axis[0], axis[2]                              # fiberlab (y, z) of the axis = Mitsuba (x, z)
    f = fl.Fiber(eta=1.55, beta=0.3, alpha=fl.deg(2.0), mu_a=[0.2, 0.5, 1.0], aspect=0.6)
    model = fl.models.get("huang2022", f)
    F = model.Float
    turned = lambda w: (F(w[1]), F(c * w[0] + s * w[2]), F(c * w[2] - s * w[0]))     # noqa: E731
    ref = np.array([np.asarray(x) for x in model.eval(turned(wi), turned(wo))])
    np.testing.assert_allclose(value, ref, rtol=2e-5, atol=1e-6)
    plain = np.array([np.asarray(x) for x in model.eval((F(wi[1]), F(wi[0]), F(wi[2])), (F(wo[1]), F(wo[0]), F(wo[2])))])
    assert np.abs(plain - value).max() > 0.05 * np.abs(value).max()


@pytest.mark.slow
def test_an_elliptical_huang2022_plugins_samples_come_back_in_the_local_frame(mi):
    """Sampled directions are turned back from the strand's frame: eval at the sample over its pdf
    is its weight, and pdf at the sample is the sample's pdf."""
    import drjit as dr

    bsdf = mi.load_dict({"type": "fiberlab_huang2022", **MATERIAL, "aspect_ratio": 0.6})
    rng = np.random.default_rng(3)
    n = 400
    si = dr.zeros(mi.SurfaceInteraction3f, n)
    si.wi = mi.Vector3f(_directions(n, rng))
    si.sh_frame = mi.Frame3f(mi.Vector3f(1, 0, 0), mi.Vector3f(0, 1, 0), mi.Vector3f(0, 0, 1))
    si.prim_index = mi.UInt32(np.arange(n, dtype=np.uint32) * 7)
    u1, u2 = mi.Float(rng.random(n, dtype=np.float32)), mi.Point2f(rng.random((2, n), dtype=np.float32))
    bs, w = bsdf.sample(mi.BSDFContext(), si, u1, u2)
    ok = np.asarray(bs.pdf) > 0
    v = np.asarray(bsdf.eval(mi.BSDFContext(), si, bs.wo))
    np.testing.assert_allclose((np.asarray(w) * np.asarray(bs.pdf))[:, ok], v[:, ok], rtol=2e-3, atol=1e-5)
    np.testing.assert_allclose(np.asarray(bsdf.pdf(mi.BSDFContext(), si, bs.wo))[ok], np.asarray(bs.pdf)[ok],
                               rtol=2e-3, atol=1e-6)


def test_traverse_and_update_rebuild_the_model(mi):
    import drjit as dr

    bsdf = mi.load_dict({"type": "fiberlab_deon2011", **MATERIAL})
    params = mi.traverse(bsdf)
    assert set(params.keys()) >= {"eta", "beta", "alpha", "sigma_a"}
    params["sigma_a"] = mi.Color3f(0.0, 0.0, 0.0)
    params.update()
    rng = np.random.default_rng(2)
    wi, wo = _directions(500, rng), _directions(500, rng)
    si = dr.zeros(mi.SurfaceInteraction3f, 500)
    si.wi = mi.Vector3f(wi)
    value = np.asarray(bsdf.eval(mi.BSDFContext(), si, mi.Vector3f(wo)))
    np.testing.assert_allclose(value[0], value[2], rtol=1e-6)        # no absorption: grey
    assert value[0].sum() > 0


def test_curve_render_is_finite_and_repeatable(mi, tmp_path):
    from fiberlab.render import curve_shape, hair_patch

    strands = hair_patch("wavy", strands=60, seed=2)
    scene = mi.load_dict({
        "type": "scene", "integrator": {"type": "path", "max_depth": 12},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0.5, 2.2], target=[0, 0.5, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 24, "height": 24}},
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}},
        "hair": curve_shape(strands, tmp_path / "h.txt", bsdf={"type": "fiberlab_nonsep", **MATERIAL}),
    })
    a = np.asarray(mi.render(scene, spp=4, seed=7))
    b = np.asarray(mi.render(scene, spp=4, seed=7))
    c = np.asarray(mi.render(scene, spp=4, seed=8))
    assert np.isfinite(a).all() and (a >= 0).all()
    # same paths; with the default Gaussian film filter a sample is also added into neighbouring
    # pixels that other threads write, so the order of the atomic adds (hence the last float32 bit)
    # depends on scheduling: equal to rounding. The render CLI's scenes use a box filter and are
    # bit-identical per seed (tests/test_render.py).
    np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-7)
    assert np.abs(a - c).max() > 1e-3       # another seed: other paths
    assert a.std() > 0                      # the hair is in the picture


def test_register_needs_an_rgb_variant():
    import fiberlab.mitsuba as flm
    import mitsuba

    previous = mitsuba.variant()
    try:
        with pytest.raises(FiberlabError, match="RGB"):
            flm.register("scalar_spectral")
    finally:
        mitsuba.set_variant(previous or "llvm_ad_rgb")


@pytest.mark.slow
@pytest.mark.parametrize("microfacets,wi", [("beckmann", (0.3, 0.5, 0.812)), ("ggx", (0.1, -0.9, 0.42))])
def test_huang2022_passes_chi2_through_mitsubas_bsdf_adapter(mi, microfacets, wi, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    ok, _, _, messages = _adapter_test(mi, "huang2022", wi, {**MATERIAL, "microfacets": microfacets},
                                       samples=200_000)
    assert ok, messages


@pytest.mark.slow
def test_huang2022_sample_weights_integrate_the_bsdf(mi):
    """As test_sample_weights_integrate_the_bsdf, for fiberlab_huang2022 (GGX), 5e4 samples."""
    from sampling_harness import quadrature_integral

    n = 50_000
    w = _sample_weights(mi, {"type": "fiberlab_huang2022", **MATERIAL, "microfacets": "ggx"}, n)
    f = fl.Fiber(eta=1.55, beta=0.3, alpha=fl.deg(2.0), mu_a=[0.2, 0.5, 1.0], microfacets="ggx")
    ref = quadrature_integral(fl.models.get("huang2022", f), math.asin(SAMPLE_WI[1]), res=(200, 200))
    for c in range(3):
        mean, se = w[c].mean(), w[c].std() / math.sqrt(n)
        assert abs(mean - ref[c]) < 4 * se + 1e-3 * ref[c], (c, mean, ref[c], se)



def test_a_plugin_error_reaches_the_user_as_one_line(mi, monkeypatch):
    """mi.load_dict shows a plugin's FiberlabError as a multi-line RuntimeError (Mitsuba's parser
    message, the traceback, the message last); fiberlab.mitsuba.load_dict gives the one line, both
    from its own model building and (prepare skipped here) from Mitsuba's loader."""
    import fiberlab.mitsuba as flm

    bad = {"type": "fiberlab_nonsep", "beta": -1.0}
    with pytest.raises(RuntimeError) as raw:
        mi.load_dict(dict(bad))
    assert len(str(raw.value).strip().splitlines()) > 1               # the control: Mitsuba's own form
    with pytest.raises(FiberlabError, match=r"^beta must be >= 0") as e:
        flm.load_dict(dict(bad))
    assert len(str(e.value).splitlines()) == 1
    monkeypatch.setattr(flm, "prepare", lambda scene: 0)
    with pytest.raises(FiberlabError) as e:
        flm.load_dict(dict(bad))
    assert len(str(e.value).splitlines()) == 1 and "beta must be >= 0" in str(e.value)


def test_the_docs_parameter_tables_are_the_declarations(mi):
    """docs/plugins.md's tables are what the plugins take: the material and each model's declared
    plugin options (regenerate with fiberlab.render.plugins.parameters_markdown())."""
    from pathlib import Path

    from fiberlab.render.plugins import parameters_markdown

    page = (Path(__file__).resolve().parents[1] / "docs" / "plugins.md").read_text()
    block = page.split("<!-- parameters: begin -->\n", 1)[1].split("<!-- parameters: end -->", 1)[0]
    assert block == parameters_markdown()

