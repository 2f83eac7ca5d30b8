"""Hair rendering in Mitsuba 3 (fiberlab.render.scenes, ``fiberlab render``): the white furnace, finite
images, determinism per seed, the Fig. 8 layout, the CLI's errors.

Images are tiny (24-48 px) and use few strands: the whole file runs in ~1 min on two shared cores.
"""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

import fiberlab  # noqa: F401  (libLLVM selection before Dr.Jit loads)
from fiberlab.errors import FiberlabError
from fiberlab.render import hair_patch, write_hair_strands
from fiberlab.render import scenes as S

mi = pytest.importorskip("mitsuba")

PLUGIN_MODELS = ("nonsep", "deon2011")


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("FIBERLAB_CACHE", str(tmp_path_factory.getbasetemp() / "render-cache"))


# ---- the white furnace ------------------------------------------------------------------------
FURNACE = dict(scene="straight", light="constant", strands=600, res=(32, 32))


def coverage(**options) -> np.ndarray:
    """Fraction of each pixel covered by hair: with max_depth = 1 the path tracer returns only the
    emission seen directly, so a pixel of radiance 1 - c under the unit environment is c covered."""
    img = S.render(S.load_scene(model="chiang2016", max_depth=1, **{**FURNACE, **options}), 16, seed=11)
    return 1.0 - img[..., 0]


@pytest.fixture(scope="module")
def hair_pixels():
    mask = coverage() > 0.9
    assert mask.sum() >= 150, f"the furnace hair covers only {mask.sum()} pixels fully: nothing is tested"
    return mask


@pytest.mark.parametrize("model", ["chiang2016", *PLUGIN_MODELS])
def test_white_furnace_conserves_energy(model, hair_pixels):
    """Non-absorbing hair (sigma_a = 0) inside a uniform white environment (radiance 1), no other
    light: every pixel, hair or not, must render to 1 (energy conservation through all the multiple
    scattering between fibers; max_depth 256 so truncation loses < 0.1 %, see the control test).
    Noise: the mean over the >= 150 fully covered pixels at 128 spp has a standard error of ~0.003
    (measured below and asserted < 0.005), so 2 % is > 4 sigma."""
    mat = S.HairMaterial(sigma_a=(0.0, 0.0, 0.0))
    img = S.render(S.load_scene(model=model, material=mat, max_depth=256, **FURNACE), 128, seed=5)
    assert np.all(np.isfinite(img))
    px = img[hair_pixels]                                  # (n, 3)
    mean = px.mean(axis=0)
    stderr = px.std(axis=0) / np.sqrt(len(px))
    assert np.all(stderr < 0.005), f"furnace too noisy to test 2 %: stderr {stderr}"
    assert np.all(np.abs(mean - 1.0) < 0.02), f"{model}: hair pixels average {mean} (stderr {stderr}), not 1"
    assert abs(img.mean() - 1.0) < 0.02


def test_furnace_controls_can_fail(hair_pixels):
    """The furnace's hair is dense enough that light scattered between fibers matters (single
    scattering alone, max_depth 2, falls short of 1 by more than the tolerance) and the measurement
    sees absorption (sigma_a = 0.5 per radius darkens it far below 1)."""
    lossless = S.HairMaterial(sigma_a=(0.0, 0.0, 0.0))
    single = S.render(S.load_scene(model="chiang2016", material=lossless, max_depth=2, **FURNACE), 64, seed=5)
    short = 1.0 - single[hair_pixels].mean()
    assert short > 0.03, f"single scattering already gives {1 - short:.4f}: multiple scattering is not tested"
    absorbing = S.render(S.load_scene(model="chiang2016", material=S.HairMaterial(sigma_a=(0.5, 0.5, 0.5)),
                                      max_depth=64, **FURNACE), 32, seed=5)
    assert absorbing[hair_pixels].mean() < 0.85


# ---- images: finite, deterministic ---------------------------------------------------------------
@pytest.mark.parametrize("scene", S.SCENES)
def test_every_scene_and_light_renders_finite_visible_hair(scene):
    for light in ("env", "area", "point"):
        img = S.render(S.load_scene(scene, "chiang2016", light, strands=300, res=(24, 24)), 4, seed=1)
        assert img.shape == (24, 24, 3)
        assert np.all(np.isfinite(img)) and img.min() >= 0, (scene, light)
        if light != "env":      # only the hair (and the ball) reflect the key light: it must be lit
            assert (img.max(axis=2) > 0.02).mean() > 0.05, f"{scene}/{light}: hair not visible"


@pytest.mark.parametrize("model", ["chiang2016", *PLUGIN_MODELS])
def test_linear_curves_and_every_model_render_finite(model):
    img = S.render(S.load_scene("wavy", model, "env+area", strands=200, res=(24, 24), curve="linear"), 4, seed=2)
    assert np.all(np.isfinite(img)) and img.min() >= 0 and img.max() > 0


def test_same_seed_same_image_different_seed_different(monkeypatch):
    monkeypatch.setattr(S, "_PASS_SAMPLES", 24 * 24 * 3)          # 8 spp -> passes of 3, 3, 2
    assert S.pass_plan(8, (24, 24)) == [3, 3, 2]
    scene = S.load_scene("curly", "chiang2016", "env+area", strands=300, res=(24, 24))
    a, b = S.render(scene, 8, seed=3), S.render(scene, 8, seed=3)
    c = S.render(scene, 8, seed=4)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)
    assert np.abs(a - c).mean() > 1e-4
    # passes use distinct seeds: 8 spp in passes is not 3 copies of the first pass
    assert not np.array_equal(a, S.render(scene, 3, seed=3))


def test_progress_reports_every_pass(monkeypatch):
    monkeypatch.setattr(S, "_PASS_SAMPLES", 16 * 16 * 2)
    calls = []
    S.render(S.load_scene("straight", "chiang2016", "point", strands=100, res=(16, 16)), 5, seed=0,
             progress=lambda d, t: calls.append((d, t)))
    assert calls == [(2, 5), (4, 5), (5, 5)]


# ---- materials and models --------------------------------------------------------------------------
def test_bsdf_dict_maps_the_material_to_mitsubas_hair_with_the_librarys_roughness():
    """beta is the Beckmann RMS slope here too: hair's pbrt roughnesses are the library chiang2016's
    (derived from beta), not beta itself (negative control: beta passed raw differs)."""
    from fiberlab import Fiber, deg, models

    m = S.HairMaterial(eta=1.6, beta=0.25, alpha_deg=3.0, eumelanin=1.1, pheomelanin=0.2)
    d = S.bsdf_dict("chiang2016", m)
    lib = models.get("chiang2016", Fiber(eta=1.6, beta=0.25, alpha=deg(3.0)))
    assert d == {"type": "hair", "longitudinal_roughness": lib.beta_m, "azimuthal_roughness": lib.beta_n,
                 "scale_tilt": 3.0, "int_ior": 1.6, "ext_ior": 1.0, "eumelanin": 1.1, "pheomelanin": 0.2}
    assert abs(d["longitudinal_roughness"] - 0.25) > 0.01 and abs(d["azimuthal_roughness"] - 0.25) > 0.01
    given = S.bsdf_dict("chiang2016", m, {"beta_m": 0.3, "beta_n": 0.4})
    assert (given["longitudinal_roughness"], given["azimuthal_roughness"]) == (0.3, 0.4)
    d = S.bsdf_dict("chiang2016", S.HairMaterial(sigma_a=(0.1, 0.2, 0.3)))
    assert d["sigma_a"] == {"type": "rgb", "value": [0.1, 0.2, 0.3]} and "eumelanin" not in d
    mi.load_dict(d)                                                    # Mitsuba accepts it


@pytest.mark.parametrize("model", PLUGIN_MODELS)
def test_plugin_dicts(model):
    opts = {"iterations": 3, **({"widths": "printed"} if model == "nonsep" else {})}
    d = S.bsdf_dict(model, S.HairMaterial(), opts)
    assert d["type"] == "fiberlab_" + model and d["alpha"] == 2.0 and d["iterations"] == 3
    assert d.get("widths") == ("printed" if model == "nonsep" else None)
    mi.load_dict(d)
    with pytest.raises(FiberlabError, match="has no option 'spacing'"):
        S.bsdf_dict(model, S.HairMaterial(), {"spacing": 0.5})


def test_ggx_fibers_render_with_huang2022_and_are_refused_elsewhere():
    ggx = S.HairMaterial(microfacets="ggx")
    for model in ("huang2022", "fiberlab2026"):                    # the models that declare a distribution
        d = S.bsdf_dict(model, ggx)
        assert d["microfacets"] == "ggx"
        assert "microfacets" not in S.bsdf_dict(model, S.HairMaterial())      # Beckmann: the default
    mi.load_dict(S.bsdf_dict("huang2022", ggx))                    # the plugin takes it
    for model in ("chiang2016", "nonsep", "deon2011"):
        with pytest.raises(FiberlabError, match="renders Beckmann fibers"):
            S.bsdf_dict(model, ggx)


@pytest.mark.parametrize("bad", [dict(eta=0.0), dict(beta=-0.1), dict(beta=float("nan")), dict(alpha_deg=60),
                                 dict(eumelanin=-1), dict(sigma_a=(1, 2)), dict(sigma_a=(0, -1, 0)),
                                 dict(microfacets="phong"), dict(eta="x")])
def test_bad_materials_are_refused(bad):
    with pytest.raises(FiberlabError):
        S.HairMaterial(**bad)


@pytest.mark.parametrize("model, material, options", [
    ("nonsep", dict(eta=1.0), {}), ("nonsep", dict(beta=0.0), {}), ("chiang2016", dict(beta=0.0), {}),
    ("nonsep", {}, {"widths": "wide"}), ("nonsep", {}, {"iterations": 0}), ("deon2011", {}, {"widths": "printed"}),
    ("chiang2016", {}, {"bessel": "pbrt"})])
def test_a_material_or_option_the_model_cannot_take_is_refused_before_rendering(model, material, options):
    """The material is the Fiber's rules (eta 1 and beta 0 are fibers); the model's own bounds and its
    declared options are the model's: refused when the scene is built (loading builds the model)."""
    with pytest.raises(FiberlabError):
        S.load_scene("straight", model, "point", strands=20, res=(8, 8), material=S.HairMaterial(**material),
                     model_options=options)


def test_bad_scene_options_are_refused(tmp_path):
    for kwargs in (dict(scene="afro"), dict(model="marschner"), dict(light="sun"), dict(light="env+constant"),
                   dict(res=(0, 0)), dict(max_depth=0), dict(curve="nurbs"), dict(strands=0)):
        with pytest.raises(FiberlabError):
            S.scene_dict(**{"model": "chiang2016", **kwargs})
    with pytest.raises(FiberlabError):
        S.pass_plan(0, (8, 8))


def test_deon2011_plugin_agrees_with_the_library_on_eval():
    """fiberlab_deon2011's eval equals the library's deon2011 S at random directions (Mitsuba's
    ``hair`` also returns S itself: pbrt's f |cos theta|, tests/test_chiang2016.py); fiberlab's frame
    (x, y, z) is Mitsuba's local (y, x, z), the fiber tangent being Mitsuba's local y."""
    pytest.importorskip("fiberlab.mitsuba")
    import drjit as dr

    from fiberlab import Fiber, deg, models

    S.ensure_plugins()
    sig = (0.3, 0.6, 1.2)
    bsdf = mi.load_dict(S.bsdf_dict("deon2011", S.HairMaterial(beta=0.2, alpha_deg=2.0, sigma_a=sig)))
    lib = models.get("deon2011", Fiber(eta=1.55, beta=0.2, alpha=deg(2.0), mu_a=sig))
    rng = np.random.default_rng(8)
    w = rng.normal(size=(2, 3, 4096))
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    w[0, 2] = np.abs(w[0, 2])
    wi, wo = w[0].astype(np.float32), w[1].astype(np.float32)
    si = mi.SurfaceInteraction3f()
    si.wi = mi.Vector3f(wi[1], wi[0], wi[2])
    got = np.array(bsdf.eval(mi.BSDFContext(), si, mi.Vector3f(wo[1], wo[0], wo[2])))
    want = np.array([np.array(c) for c in lib.eval(dr.llvm.Array3f(wi), dr.llvm.Array3f(wo))])
    assert np.all(np.isfinite(got))
    np.testing.assert_allclose(got, want, rtol=2e-3, atol=1e-5 * float(want.max()))


# ---- the Fig. 8 layout ------------------------------------------------------------------------------
def run_cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "fiberlab.cli", *args], capture_output=True, text=True,
                          timeout=300, cwd=cwd)


def test_compare_layout_has_two_models_by_two_lights(tmp_path):
    out = tmp_path / "fig8.png"
    r = run_cli("render", "--compare", "--scene", "wavy", "--spp", "4", "--res", "40x32", "--strands", "200",
                "-o", str(out))
    assert r.returncode == 0, r.stderr
    img = np.array(mi.Bitmap(str(out)))
    lh = img.shape[0] // 2 - 32                       # the title strips, as tall as the wrapped labels
    assert lh >= S.COMPARE_LABEL_HEIGHT and img.shape == (2 * (32 + lh), 2 * 40, 3)
    cols = S.COMPARE_MODELS
    # each panel is the render of its (light, model) alone, same seed and spp
    for row, light in enumerate(("env", "area")):
        for col, model in enumerate(cols):
            alone = S.render(S.load_scene("wavy", model, light, strands=200, res=(40, 32)), 4, seed=0)
            panel = img[row * (32 + lh) + lh:(row + 1) * (32 + lh), col * 40:(col + 1) * 40]
            assert np.array_equal(panel, S.to_srgb8(alone)), (light, model)
    top, bottom = img[lh:lh + 32, :40].astype(float), img[-32:, :40].astype(float)
    assert np.abs(top - bottom).mean() > 5           # two lighting conditions, not one twice


@pytest.mark.parametrize("width", [128, 64, 256])
def test_compare_labels_stay_inside_their_panels_at_small_sizes(width):
    """Fig. 8 at 128 px: every panel's two-line label (model | light, material and spp) is wrapped
    inside its own column, with a margin of background before the next panel. Negative control:
    the same text drawn unwrapped runs past the column."""
    from PIL import Image, ImageDraw

    models, lights = ("deon2011", "nonsep"), ("env", "area")
    panels = {(l, m): np.zeros((width, width, 3), np.float32) for l in lights for m in models}
    labels = {(l, m): S.compare_label(m, l, S.HairMaterial(), 64) for l in lights for m in models}
    img = S.compare_image(panels, models, lights, labels)
    lh = img.shape[0] // 2 - width
    for r in range(2):
        strip = img[r * (width + lh):r * (width + lh) + lh]
        for c in range(2):
            cols = np.flatnonzero(strip[:, c * width:(c + 1) * width].max(axis=(0, 2)) > 0)
            assert cols.size and cols.max() < width - 1, (width, r, c, cols.max())
    assert lh >= S.COMPARE_LABEL_HEIGHT
    unwrapped = ImageDraw.Draw(Image.new("RGB", (1, 1))).textlength(labels[("env", "nonsep")].splitlines()[1])
    assert width != 128 or unwrapped > width            # the control: at 128 px the text needs wrapping


# ---- the CLI ----------------------------------------------------------------------------------------
def test_cli_renders_png_and_exr_of_a_hair_file(tmp_path):
    hair = hair_patch("wavy", strands=150, seed=2)
    write_hair_strands(tmp_path / "user.hair", hair)
    png, exr = tmp_path / "h.png", tmp_path / "h.exr"
    common = ["render", "--model", "chiang2016", "--light", "area", "--spp", "4", "--res", "32x24",
              "--hair", str(tmp_path / "user.hair"), "--hair-up", "y"]
    r = run_cli(*common, "-o", str(png))
    assert r.returncode == 0, r.stderr
    r = run_cli(*common, "-o", str(exr))
    assert r.returncode == 0, r.stderr
    a8 = np.array(mi.Bitmap(str(png)))
    lin = np.array(mi.Bitmap(str(exr)))
    assert a8.shape == (24, 32, 3) and a8.dtype == np.uint8 and lin.shape[:2] == (24, 32)
    assert np.all(np.isfinite(lin)) and lin.max() > 0.02          # the user's hair is there, lit
    assert np.array_equal(a8, S.to_srgb8(lin[..., :3]))           # PNG = sRGB of the linear EXR


@pytest.mark.parametrize("args, needle", [
    (["--scene", "afro"], "unknown scene"),
    (["--model", "marschner"], "unknown model"),
    (["--light", "sun"], "unknown light"),
    (["--res", "0x0"], "--res"),
    (["--res", "big"], "--res"),
    (["--spp", "0"], "--spp"),
    (["-o", "/nonexistent-dir/x.png"], "does not exist"),
    (["-o", "out.jpg"], "must end in"),
    (["--hair", "missing.hair"], "no such HAIR file"),
    (["--hair", "garbage.hair"], "garbage.hair:"),
    (["--sigma-a", "1,x,2"], "--sigma-a"),
    (["--beta", "0"], "beta"),
])
def test_cli_bad_input_is_a_one_line_error(args, needle, tmp_path):
    (tmp_path / "garbage.hair").write_bytes(b"HAIR" + bytes(range(200)))
    base = {"--model": "chiang2016", "--spp": "1", "--res": "8x8", "--strands": "20", "-o": "out.png"}
    opts = dict(zip(args[::2], args[1::2]))
    full = [x for k, v in {**base, **opts}.items() for x in (k, v)]
    r = run_cli("render", *full, cwd=tmp_path)
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr and needle in r.stderr.replace("\n", " "), r.stderr
    assert not (tmp_path / "out.png").exists()


def test_ball_head_sphere_sits_just_inside_the_roots():
    d = S.scene_dict("ball", "chiang2016", "point", strands=400, res=(8, 8))
    hair = S.scene_strands("ball", 400, seed=0)
    c, r = np.array(d["head"]["center"]), d["head"]["radius"]
    dist = np.linalg.norm(hair.roots - c, axis=1)
    np.testing.assert_allclose(dist, r / 0.985, rtol=1e-4)


def test_bsplinecurve_partials_crash_is_guarded():
    """Mitsuba 3.9.1's bsplinecurve read past its control points (segfault) for this exact render
    without the guard strand scene_dict appends (see scenes._with_guard_strand); in a child process
    so a regression fails this test instead of killing the run."""
    code = ("import fiberlab, numpy as np, mitsuba as mi; from fiberlab.render import scenes as S; "
            "sc = S.load_scene('wavy', 'chiang2016', 'point', res=(160, 160), max_depth=2); "
            "print(float(np.asarray(mi.render(sc, spp=20, seed=573439135)).mean()))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, f"rc {r.returncode}: {r.stderr[-500:]}"
    assert 0 < float(r.stdout.strip()) < 1
