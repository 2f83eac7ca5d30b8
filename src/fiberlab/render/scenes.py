"""Hair scenes for Mitsuba 3: procedural hair (or a user's .hair model), a camera that frames it,
lights, the path tracer, and the fiber BSDF of a chosen model.

    from fiberlab.render.scenes import HairMaterial, load_scene, render, write_image
    scene = load_scene("wavy", model="chiang2016", light="env", res=(256, 256), strands=2000)
    rgb = render(scene, spp=64, seed=0)           # (H, W, 3) float32, linear radiance
    write_image("hair.png", rgb)                  # sRGB PNG; .exr stays linear

Scenes (y is up, the hair fitted into a 2 x 2 x 2 box around the origin):

==========  ==================================================================================
straight    a 1 x 0.3 patch of straight hair hanging down (``hair_patch`` rotated by pi about x)
wavy        the same patch with wavy hair
curly       the same patch with curly hair
ball        long wavy hair on a scalp-like cap of a ball (a dark diffuse sphere), falling down
==========  ==================================================================================

Lights (combine them with ``+``, e.g. ``"env+area"``):

==========  ==================================================================================
env         a smooth procedural sky (``sky_envmap``): blue zenith, bright horizon, dark ground and
            a broad warm sun glow in front of the hair, written once as an EXR lat-long map
area        a 1.2 x 1.2 rectangle emitter above, in front and to the left of the hair
point       a point light at the area light's centre
constant    a uniform white environment (radiance 1): the furnace test's light
==========  ==================================================================================

Models: every registered model (:func:`render_models`). ``chiang2016`` renders with Mitsuba's own
``hair`` BSDF (Chiang et al. 2016), its pbrt roughnesses derived from the material's Beckmann beta
as the library's ``chiang2016`` derives them; the others with fiberlab's plugin ``fiberlab_<name>``,
registered on first use. :func:`bsdf_dict` is the one place that maps a model, a
:class:`~fiberlab.render.material.HairMaterial` and the model's options to a Mitsuba BSDF dict.

Rendering uses Mitsuba's ``path`` integrator (next-event estimation with multiple importance
sampling). Hair needs many bounces (light diffuses through the volume of fibers: with eumelanin
0.8 a strand keeps ~70 % of red light per bounce), hence ``max_depth`` 64 by default; Russian
roulette from depth 5 keeps the cost of deep paths low without bias.
"""
from __future__ import annotations

import hashlib
import math
import os
import tempfile
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from .. import backend as _backend  # noqa: F401  (libLLVM selection before Dr.Jit loads)
from .. import models as _models
from ..errors import FiberlabError
from ..microfacets import DISTRIBUTIONS
from ..models.options import check_options
from .material import HairMaterial, check_cross_section
from .curves import curve_shape
from .hair_geometry import Strands, hair_ball, hair_patch, rotation_x
from .hairfile import read_hair

SCENES = ("straight", "wavy", "curly", "ball")
LIGHTS = ("env", "area", "point", "constant")
CURVES = ("bspline", "linear")
VARIANT = "llvm_ad_rgb"
DEFAULT_MAX_DEPTH = 64
DEFAULT_STRANDS = {"straight": 2000, "wavy": 2000, "curly": 2000, "ball": 3000}
#: the model Mitsuba renders with its own ``hair`` BSDF
HAIR_MODEL = "chiang2016"
#: options a render gives a model unless the caller sets them: huang2022 estimates TT and above on
#: its rotated 16-node lattice (unbiased, ~12x cheaper than the fixed 256-node one; docs/huang2022.md)
RENDER_OPTIONS = {"huang2022": {"stochastic": True}}
# Samples traced per mi.render call: bounds the wavefront (memory ~ a few hundred bytes per lane)
# and sets how often the progress bar moves.
_PASS_SAMPLES = 1 << 19
# Camera: looks along -z at the hair from this distance (in units of the 2-unit box), slightly from above.
_CAMERA_DISTANCE = 4.5
_CAMERA_ELEVATION = 0.12      # radians
_FRAME_MARGIN = 1.08          # the hair's projected extent fills 1 / margin of the frame
# Key light strength. A single fiber returns only a few per cent of the light (Fresnel ~5 % into a
# ~0.3 rad wide R lobe; TT and TRT are absorbed by melanin), so hair needs a bright key: both give an
# irradiance of ~30 at the hair (the 2 x 2 rectangle at 4 units subtends ~0.25 sr).
AREA_RADIANCE = 120.0
POINT_INTENSITY = 480.0


# ---- material and BSDF ---------------------------------------------------------------------
def render_models() -> tuple[str, ...]:
    """The models a scene can be rendered with: every registered model with a plugin, and
    ``chiang2016`` (Mitsuba's ``hair``)."""
    return tuple(n for n in _models.names() if n == HAIR_MODEL or _models.model_class(n).plugin)


def _check_model(model: str) -> str:
    if model not in render_models():
        raise FiberlabError(f"unknown model {model!r}; available: {', '.join(render_models())}")
    return model


_registered = False


def ensure_plugins() -> None:
    """Register fiberlab's BSDF plugins with Mitsuba once (in the scenes' variant)."""
    global _registered
    if _registered:
        return
    _set_variant()
    from .plugins import register

    register()
    _registered = True


def bsdf_dict(model: str, material: HairMaterial | None = None, options: dict | None = None) -> dict:
    """The Mitsuba BSDF dict of ``model`` with ``material`` and the model's ``options`` (its
    declared plugin options, checked; e.g. ``{"widths": "printed"}`` for nonsep; a render's
    defaults: :data:`RENDER_OPTIONS`).

    ``chiang2016`` -> Mitsuba's ``hair``: eta as ``int_ior``, alpha as ``scale_tilt``, and its
    ``longitudinal_roughness`` / ``azimuthal_roughness`` (pbrt's beta_m, beta_n) derived from the
    Beckmann beta as :class:`~fiberlab.models.chiang2016.Chiang2016` derives them (options:
    ``beta_m`` / ``beta_n`` given directly). Every other model -> ``fiberlab_<model>`` with the
    material's parameters and the options. Registers the fiberlab plugins on first use."""
    m = material if material is not None else HairMaterial()
    if not isinstance(m, HairMaterial):
        raise FiberlabError(f"material must be a HairMaterial, got {type(m).__name__}")
    _check_model(model)
    cls = _models.model_class(model)
    declared = [o for o in cls.options if o.plugin or model == HAIR_MODEL]
    opts = check_options(model, declared, {**RENDER_OPTIONS.get(model, {}), **dict(options or {})},
                         applies=("model", "sample"))
    if m.microfacets != DISTRIBUTIONS[0] and not any(o.applies == "fiber" and o.name == "microfacets" for o in declared):
        raise FiberlabError(f"microfacets {m.microfacets!r}: {model} renders Beckmann fibers (the models that "
                            "take a distribution: " + ", ".join(n for n in render_models() if any(
                                o.name == "microfacets" for o in _models.model_class(n).options)) + ")")
    check_cross_section(model, m)
    if model == HAIR_MODEL:
        from ..models.chiang2016 import beta_m_from_beckmann, beta_n_from_beckmann

        if not m.beta > 0.0 and (opts.get("beta_m") is None or opts.get("beta_n") is None):
            raise FiberlabError(f"{HAIR_MODEL} derives its roughnesses from beta > 0, got beta = {m.beta}")
        unknown = set(opts) - {"beta_m", "beta_n"}
        if unknown:
            raise FiberlabError(f"{HAIR_MODEL} renders with Mitsuba's hair, which takes beta_m and beta_n only "
                                f"(not {sorted(unknown)[0]})")
        beta_m = opts.get("beta_m") or beta_m_from_beckmann(m.beta)
        beta_n = opts.get("beta_n") or beta_n_from_beckmann(m.beta)
        return {"type": "hair", "longitudinal_roughness": float(beta_m), "azimuthal_roughness": float(beta_n),
                "scale_tilt": float(m.alpha_deg), "int_ior": float(m.eta), "ext_ior": 1.0,
                **m.absorption_props()}
    ensure_plugins()
    return {"type": f"fiberlab_{model}", **m.bsdf_props(), **opts}


# ---- geometry --------------------------------------------------------------------------------
def scene_strands(scene: str, strands: int | None = None, seed: int = 0) -> Strands:
    """The hair of a procedural scene, in scene coordinates (fitted into [-1, 1]^3, y up)."""
    if scene not in SCENES:
        raise FiberlabError(f"unknown scene {scene!r}; available: {', '.join(SCENES)}")
    n = DEFAULT_STRANDS[scene] if strands is None else strands
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise FiberlabError(f"strands must be a positive integer, got {strands!r}")
    if scene == "ball":
        # a scalp-like cap (0.7 pi around +y) of long wavy hair falling down over the ball
        hair = hair_ball("wavy", strands=int(n), radius=0.5, cap_angle=0.7 * math.pi, droop=2.0, seed=seed,
                         length=1.2, wave_amplitude=0.04)
    else:
        # curls take up length: a curly strand of arc length 1 hangs only ~0.3 deep, so grow it longer
        extra = {"length": 2.5, "points": 64} if scene == "curly" else {}
        hair = hair_patch(scene, strands=int(n), size=(1.0, 0.3), seed=seed, **extra).transform(rotation_x(math.pi))
    return hair.fit_to_box((-1, -1, -1), (1, 1, 1))


def hair_file_strands(path, up: str = "z", radius: float | None = None) -> Strands:
    """A user's Cem Yuksel .hair model, turned y-up (``up="z"``: the models on Yuksel's site are
    z-up) and fitted into [-1, 1]^3. Radius: ``radius`` (scene units after fitting) if given, else
    the file's per-point thickness / 2 if it has one, else 1/1500 of the model's size (the header's
    default thickness is usually 1, a placeholder, not a radius)."""
    hf = read_hair(path)
    if up not in ("y", "z"):
        raise FiberlabError(f"--hair-up must be 'y' or 'z', got {up!r}")
    strands = hf.to_strands()
    if up == "z":
        strands = strands.transform(rotation_x(-math.pi / 2))
    if radius is None and hf.thickness is None:
        lo, hi = strands.bbox(with_radius=False)
        strands = strands.with_radius(float(np.max(hi - lo)) / 1500.0)
    fitted = strands.fit_to_box((-1, -1, -1), (1, 1, 1))
    if radius is not None:
        if not (math.isfinite(radius) and radius > 0):
            raise FiberlabError(f"hair radius must be > 0, got {radius}")
        fitted = fitted.with_radius(radius)
    return fitted


# ---- lights ----------------------------------------------------------------------------------
def sky_envmap(width: int = 128, height: int = 64) -> np.ndarray:
    """A smooth procedural sky as a lat-long RGB image (height, width, 3), float32, in Mitsuba's
    ``envmap`` layout (row 0 is the zenith +y, u = 0.5 faces -z... see ``_envmap_direction``).

    Blue zenith blending into a bright warm horizon, a dark ground, and a broad sun glow (a
    Gaussian of 0.35 rad) 20 degrees up, in front of and left of the hair, where a viewer at +z
    sees the hair's primary highlight."""
    v = (np.arange(height) + 0.5) / height
    u = (np.arange(width) + 0.5) / width
    uu, vv = np.meshgrid(u, v)
    d = _envmap_direction(uu, vv)
    elev = np.arcsin(np.clip(d[..., 1], -1, 1))
    zenith = np.array([0.25, 0.42, 0.85])
    horizon = np.array([1.0, 0.92, 0.80])
    ground = np.array([0.12, 0.10, 0.08])
    t = np.clip(elev / (math.pi / 2), 0, 1)[..., None] ** 0.6
    sky = horizon * (1 - t) + zenith * t
    g = np.clip(-elev / 0.08, 0, 1)[..., None]            # a soft horizon line into the ground
    img = sky * (1 - g) + ground * g
    sun = np.array([-0.45, math.sin(math.radians(20)), 0.75])
    sun /= np.linalg.norm(sun)
    ang = np.arccos(np.clip(d @ sun, -1, 1))
    img = img + np.array([16.0, 14.0, 11.0]) * np.exp(-(ang / 0.35) ** 2)[..., None]
    return img.astype(np.float32)


def _envmap_direction(u, v):
    """World direction of lat-long coordinates (u, v) in Mitsuba's envmap (identity to_world):
    theta = pi v from +y, phi = 2 pi u, d = (sin theta sin phi, cos theta, -sin theta cos phi)."""
    theta, phi = math.pi * v, 2 * math.pi * u
    return np.stack([np.sin(theta) * np.sin(phi), np.cos(theta), -np.sin(theta) * np.cos(phi)], axis=-1)


def _light_dicts(light: str, cache: Path) -> dict:
    parts = [p.strip() for p in str(light).split("+") if p.strip()]
    if not parts:
        raise FiberlabError(f"no light given; available: {', '.join(LIGHTS)} (combine with +)")
    out = {}
    key_pos = [-2.2, 1.6, 3.0]      # above, in front of and left of the hair (4 units away)
    for p in parts:
        if p not in LIGHTS:
            raise FiberlabError(f"unknown light {p!r}; available: {', '.join(LIGHTS)} (combine with +)")
        if p in out:
            raise FiberlabError(f"light {p!r} given twice")
        if p == "env":
            out[p] = {"type": "envmap", "filename": str(_sky_file(cache)), "scale": 1.0}
        elif p == "constant":
            out[p] = {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}}
        elif p == "area":
            import mitsuba as mi

            out[p] = {"type": "rectangle",
                      "to_world": mi.ScalarTransform4f().look_at(origin=key_pos, target=[0, 0, 0], up=[0, 1, 0])
                      @ mi.ScalarTransform4f().scale([1.0, 1.0, 1.0]),
                      "emitter": {"type": "area", "radiance": {"type": "rgb", "value": AREA_RADIANCE}}}
        else:
            out[p] = {"type": "point", "position": key_pos, "intensity": {"type": "rgb", "value": POINT_INTENSITY}}
    if "env" in out and "constant" in out:
        raise FiberlabError("env and constant are both environments; pick one")
    return out


def _sky_file(cache: Path) -> Path:
    import mitsuba as mi

    sky = sky_envmap()
    path = cache / f"sky_{hashlib.sha1(sky.tobytes()).hexdigest()[:16]}.exr"     # named by its contents
    if not path.exists():
        tmp = path.with_suffix(f".{os.getpid()}.tmp.exr")
        mi.Bitmap(sky, mi.Bitmap.PixelFormat.RGB).write(str(tmp))
        os.replace(tmp, path)
    return path


# ---- the scene -------------------------------------------------------------------------------
def cache_dir(path=None) -> Path:
    """Where curve files and the sky map go: ``path``, $FIBERLAB_CACHE, or <tmp>/fiberlab-render."""
    p = Path(path or os.environ.get("FIBERLAB_CACHE") or Path(tempfile.gettempdir()) / "fiberlab-render")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise FiberlabError(f"cannot create the render cache directory {p}: {e.strerror}") from None
    return p


def _set_variant() -> None:
    import mitsuba as mi

    if mi.variant() != VARIANT:
        mi.set_variant(VARIANT)


def _camera(strands: Strands, res: tuple[int, int]) -> dict:
    """A perspective camera on +z, slightly above, whose frame holds the hair's bounding box
    (projected from the camera's distance) with a small margin."""
    import mitsuba as mi

    w, h = res
    lo, hi = (np.asarray(x, dtype=np.float64) for x in strands.bbox())
    centre = 0.5 * (lo + hi)
    half = 0.5 * (hi - lo)
    eye = centre + _CAMERA_DISTANCE * np.array([0.0, math.sin(_CAMERA_ELEVATION), math.cos(_CAMERA_ELEVATION)])
    near = _CAMERA_DISTANCE - float(np.linalg.norm(half * [0, math.sin(_CAMERA_ELEVATION), math.cos(_CAMERA_ELEVATION)]))
    # the box's half extents across and up the view, seen from the nearest depth (conservative)
    across = half[0]
    up = half[1] * math.cos(_CAMERA_ELEVATION) + half[2] * math.sin(_CAMERA_ELEVATION)
    tan_x = _FRAME_MARGIN * max(across, up * w / h) / max(near, 1e-3)
    fov = math.degrees(2 * math.atan(tan_x))
    return {"type": "perspective", "fov": fov, "fov_axis": "x",
            "to_world": mi.ScalarTransform4f().look_at(origin=eye.tolist(), target=centre.tolist(), up=[0, 1, 0]),
            "film": {"type": "hdrfilm", "width": int(w), "height": int(h), "pixel_format": "rgb",
                     "rfilter": {"type": "box"}},
            "sampler": {"type": "independent", "sample_count": 1}}


def check_resolution(res) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in res)
    except (TypeError, ValueError):
        raise FiberlabError(f"resolution must be two integers (width, height), got {res!r}") from None
    if not (1 <= w <= 16384 and 1 <= h <= 16384):
        raise FiberlabError(f"resolution must be between 1x1 and 16384x16384, got {w}x{h}")
    return w, h


def scene_dict(scene: str = "straight", model: str = HAIR_MODEL, light: str = "env", *,
               material: HairMaterial | None = None, model_options: dict | None = None,
               strands: int | None = None, res=(256, 256),
               max_depth: int = DEFAULT_MAX_DEPTH, curve: str = "bspline", hair_seed: int = 0,
               hair: Strands | None = None, cache: str | os.PathLike | None = None) -> dict:
    """The Mitsuba scene dict: hair of ``scene`` (or the given ``hair`` Strands, e.g. from
    :func:`hair_file_strands`) as a ``bsplinecurve`` (``curve="linear"``: ``linearcurve``) with the
    ``model``'s BSDF (with ``model_options``, :func:`bsdf_dict`), ``light`` (``+``-separated), the framing camera at ``res`` = (width, height),
    and the ``path`` integrator with ``max_depth``. ``hair_seed`` seeds the generated hair. The hair's curve file is written once per
    geometry into the cache directory (named by a hash of its contents)."""
    _set_variant()
    if curve not in CURVES:
        raise FiberlabError(f"unknown curve kind {curve!r}; available: {', '.join(CURVES)}")
    if isinstance(max_depth, bool) or not isinstance(max_depth, (int, np.integer)) or max_depth < 1:
        raise FiberlabError(f"max_depth must be a positive integer, got {max_depth!r}")
    res = check_resolution(res)
    bsdf = bsdf_dict(model, material, model_options)
    generated = hair is None
    if generated:
        hair = scene_strands(scene, strands, hair_seed)
    elif scene not in SCENES:
        raise FiberlabError(f"unknown scene {scene!r}; available: {', '.join(SCENES)}")
    cache = cache_dir(cache)
    geometry = hair
    if curve == "bspline":
        hair = _with_guard_strand(hair)
    digest = hashlib.sha1(hair.points.tobytes() + hair.radius.tobytes() + hair.counts.tobytes()).hexdigest()[:16]
    path = cache / f"hair_{digest}_{curve}.txt"
    if path.exists():
        shape = {"type": {"bspline": "bsplinecurve", "linear": "linearcurve"}[curve], "filename": str(path)}
    else:
        tmp = cache / f".hair_{digest}_{curve}.{os.getpid()}.txt"
        shape = curve_shape(hair, tmp, curve)
        os.replace(tmp, path)
        shape["filename"] = str(path)
    d = {"type": "scene",
         "integrator": {"type": "path", "max_depth": int(max_depth)},
         "sensor": _camera(geometry, res),
         "hair": {**shape, "bsdf": bsdf}}
    if scene == "ball" and generated:
        centre, radius = _ball_sphere(geometry)
        d["head"] = {"type": "sphere", "center": centre, "radius": radius,
                     "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.03, 0.02, 0.015]}}}
    d.update(_light_dicts(light, cache))
    return d


def _with_guard_strand(hair: Strands) -> Strands:
    """``hair`` plus one invisible strand (radius 0, 0.1 % of a fiber radius long) after the last.

    Mitsuba 3.9.1's ``bsplinecurve`` reads control points past the end of its buffer for some hits
    when the BSDF asks for the surface partials (``hair`` does; ``diffuse`` does not): a 160 x 160
    wavy-hair render with render seed 573439135 segfaulted every time, and the same file with 4 more
    control points did not (its image agreed in the mean). Upstream "Fixes for Bsplinecurve" (clamp
    the segment index in partials()) is not released yet. The guard strand keeps such reads inside
    the buffer; radius 0 cannot be hit."""
    tip = np.asarray(hair.tips[-1], dtype=np.float64)
    step = max(float(hair.radius.max()), 1e-6) * 1e-3
    guard = Strands(np.stack([tip, tip + [0.0, step, 0.0]]), 0.0, [2])
    return Strands.concatenate([hair, guard])


def _ball_sphere(hair: Strands) -> tuple[list[float], float]:
    """Centre and radius of the ball the roots grow from (fit_to_box moved and scaled it with the
    hair): the least-squares sphere through the roots, |p|^2 = 2 c.p + (r^2 - |c|^2), exact for
    roots on a sphere, also when they cover only a cap."""
    p = np.asarray(hair.roots, dtype=np.float64)
    a = np.column_stack([2 * p, np.ones(len(p))])
    sol = np.linalg.lstsq(a, (p * p).sum(axis=1), rcond=None)[0]
    c = sol[:3]
    r = math.sqrt(max(sol[3] + c @ c, 0.0))
    return c.tolist(), r * 0.985     # just inside the roots, so every strand leaves the surface


def load_scene(scene: str = "straight", model: str = HAIR_MODEL, light: str = "env", **options):
    """``mitsuba.load_dict(scene_dict(...))``; Mitsuba's loading errors become FiberlabErrors.

    A fiberlab plugin's model is built first, on this thread (:func:`~fiberlab.render.plugins.prepare`), and
    the scene is loaded serially (``parallel=False``: a handful of objects), so that no Dr.Jit work
    runs inside Mitsuba's loader tasks (see :mod:`fiberlab.mitsuba`)."""
    import mitsuba as mi

    d = scene_dict(scene, model, light, **options)
    try:
        if model != HAIR_MODEL:
            from .plugins import prepare

            prepare(d)
        return mi.load_dict(d, parallel=False)
    except RuntimeError as e:
        raise FiberlabError(f"Mitsuba could not load the {scene} scene: {str(e).splitlines()[-1]}") from None


# ---- rendering -------------------------------------------------------------------------------
def pass_plan(spp: int, res) -> list[int]:
    """Samples per pixel of each render pass: passes of at most ~2^19 samples (whole spp each),
    fixed by (spp, res) alone so the accumulated image depends only on the seed."""
    if isinstance(spp, bool) or not isinstance(spp, (int, np.integer)) or spp < 1:
        raise FiberlabError(f"spp must be a positive integer, got {spp!r}")
    w, h = check_resolution(res)
    per = max(1, min(int(spp), _PASS_SAMPLES // (w * h)))
    full, rest = divmod(int(spp), per)
    return [per] * full + ([rest] if rest else [])


def pass_seed(seed: int, index: int) -> int:
    """Mitsuba seed (uint32) of pass ``index`` of a render with ``seed``: distinct for every pass."""
    return (int(seed) * 0x9E3779B1 + int(index) * 0x85EBCA77 + 0x165667B1) % (1 << 32)


def render(scene, spp: int, seed: int = 0, progress: Callable[[int, int], None] | None = None) -> np.ndarray:
    """Render ``scene`` (a loaded Mitsuba scene) with ``spp`` samples per pixel in passes
    (:func:`pass_plan`), pass i seeded by :func:`pass_seed` (seed, i), and return their spp-weighted
    mean as an (H, W, 3) float32 array of linear radiance. ``progress(done_spp, spp)`` after each pass.
    Deterministic per seed (each pass is; the mean is taken in float64 in a fixed order)."""
    import drjit as dr
    import mitsuba as mi

    if not isinstance(scene, mi.Scene):
        raise FiberlabError(f"render needs a loaded Mitsuba scene, got {type(scene).__name__}")
    film = scene.sensors()[0].film()
    size = film.crop_size()
    plan = pass_plan(spp, (int(size[0]), int(size[1])))
    acc = np.zeros((int(size[1]), int(size[0]), 3), dtype=np.float64)
    done = 0
    for i, n in enumerate(plan):
        img = mi.render(scene, spp=n, seed=pass_seed(seed, i))
        acc += np.asarray(img, dtype=np.float64)[..., :3] * n
        done += n
        if progress is not None:
            progress(done, int(spp))
    dr.sync_thread()
    return (acc / done).astype(np.float32)


def check_output(path, kinds=(".png", ".exr")) -> Path:
    """The output path, checked *before* rendering: a known suffix in a writable directory."""
    p = Path(path)
    if p.suffix.lower() not in kinds:
        raise FiberlabError(f"output {p}: the file name must end in {' or '.join(kinds)}")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise FiberlabError(f"output {p}: directory {parent} does not exist")
    if not os.access(parent, os.W_OK) or (p.exists() and (p.is_dir() or not os.access(p, os.W_OK))):
        raise FiberlabError(f"output {p}: not writable")
    return p


def to_srgb8(rgb: np.ndarray, exposure: float = 0.0) -> np.ndarray:
    """Display image: linear radiance x 2^exposure, clamped to [0, 1], sRGB-encoded, uint8."""
    import mitsuba as mi

    _set_variant()
    lin = np.ascontiguousarray(np.asarray(rgb, dtype=np.float32)[..., :3] * np.float32(2.0 ** exposure))
    bmp = mi.Bitmap(lin, mi.Bitmap.PixelFormat.RGB)
    out = bmp.convert(mi.Bitmap.PixelFormat.RGB, mi.Struct.Type.UInt8, srgb_gamma=True)
    return np.array(out, copy=True)


def write_image(path, rgb: np.ndarray, exposure: float = 0.0) -> Path:
    """Write ``rgb`` (H, W, 3 linear): ``.exr`` as linear float32 (exposure ignored), ``.png`` as
    8-bit sRGB (:func:`to_srgb8`). Written to a temporary name and renamed (no half files)."""
    import mitsuba as mi

    p = check_output(path)
    _set_variant()
    rgb = np.asarray(rgb, dtype=np.float32)
    if p.suffix.lower() == ".exr":
        bmp = mi.Bitmap(np.ascontiguousarray(rgb[..., :3]), mi.Bitmap.PixelFormat.RGB)
    else:
        bmp = mi.Bitmap(to_srgb8(rgb, exposure), mi.Bitmap.PixelFormat.RGB)
    tmp = p.with_name(f".{p.stem}.{os.getpid()}.tmp{p.suffix}")
    try:
        bmp.write(str(tmp))
        os.replace(tmp, p)
    except (RuntimeError, OSError) as e:
        tmp.unlink(missing_ok=True)
        raise FiberlabError(f"cannot write {p}: {str(e).splitlines()[-1] if str(e) else e}") from None
    return p


# ---- the paper's Fig. 8 layout -----------------------------------------------------------------
COMPARE_LABEL_HEIGHT = 26     # pixels of the title strip above each panel, at least (two lines of text)


#: the two columns of the Fig. 8 layout: the paper's "previous" model (d'Eon et al. 2011) and its own
COMPARE_MODELS = ("deon2011", "nonsep")


def compare_column(column: str, material: HairMaterial | None = None) -> tuple[str, HairMaterial]:
    """(model, material) of a --compare column: a model name, or ``model@aspect`` for that model
    on elliptical fibers of the material (e.g. ``fiberlab2026@0.6``: round vs elliptical hair)."""
    from dataclasses import replace

    m = material if material is not None else HairMaterial()
    model, sep, aspect = str(column).partition("@")
    _check_model(model.strip())
    if not sep:
        return model.strip(), m
    try:
        value = float(aspect)
    except ValueError:
        raise FiberlabError(f"column {column!r}: expected model@aspect with a number, got {aspect!r}") from None
    return model.strip(), replace(m, aspect_ratio=value)


def compare_panels(scene: str = "wavy", models: Sequence[str] | None = None,
                   lights: Sequence[str] = ("env", "area"), *, spp: int = 64, seed: int = 0,
                   progress: Callable[[int, int], None] | None = None, column_options: dict | None = None,
                   **options) -> dict:
    """Renders of every (light, model) pair, keyed by (light, model): the same geometry, seed and
    spp for all. ``options`` go to :func:`scene_dict` (res, strands, material, max_depth, hair, ...),
    ``column_options`` {model: its options} to each model's BSDF."""
    if models is None:
        models = COMPARE_MODELS
    models, lights = list(models), list(lights)
    if not models or not lights:
        raise FiberlabError("compare needs at least one model and one light")
    columns = {c: compare_column(c, options.get("material")) for c in models}
    total = spp * len(set(models)) * len(set(lights))
    panels, base = {}, 0
    for light in lights:
        for column in models:
            if (light, column) in panels:
                continue
            model, material = columns[column]
            sc = load_scene(scene, model, light, model_options=(column_options or {}).get(column),
                            **{**options, "material": material})
            cb = None if progress is None else (lambda d, t, b=base: progress(b + d, total))
            panels[(light, column)] = render(sc, spp, seed, cb)
            base += spp
    return panels


def compare_image(panels: dict, models: Sequence[str], lights: Sequence[str], labels: dict | None = None,
                  exposure: float = 0.0) -> np.ndarray:
    """Compose the Fig. 8 layout as an sRGB uint8 image: one row per light, one column per model,
    each panel under a title strip naming its model and light (and, with the labels of
    :func:`compare_label`, the material and spp). A label is wrapped at spaces to its panel's width
    and drawn inside its own strip, so labels never run into the next panel at any resolution; the
    strips are as tall as the longest wrapped label (at least COMPARE_LABEL_HEIGHT pixels)."""
    from PIL import Image, ImageDraw

    first = next(iter(panels.values()))
    h, w = first.shape[:2]
    measure = ImageDraw.Draw(Image.new("RGB", (1, 1)))
    texts = {(light, model): _wrap_label(measure, (labels or {}).get((light, model), f"{model} | {light}"),
                                         w - 2 * LABEL_MARGIN)
             for light in lights for model in models}
    line = measure.textbbox((0, 0), "Ag")[3] + LABEL_SPACING
    lh = max(COMPARE_LABEL_HEIGHT, max(len(t) for t in texts.values()) * line + LABEL_MARGIN)
    canvas = np.zeros((len(lights) * (h + lh), len(models) * w, 3), dtype=np.uint8)
    for r, light in enumerate(lights):
        for c, model in enumerate(models):
            y0 = r * (h + lh)
            strip = Image.new("RGB", (w, lh))
            ImageDraw.Draw(strip).multiline_text((LABEL_MARGIN, 1), "\n".join(texts[(light, model)]),
                                                 fill=(230, 230, 230), spacing=LABEL_SPACING)
            canvas[y0:y0 + lh, c * w:(c + 1) * w] = np.asarray(strip)
            canvas[y0 + lh:y0 + lh + h, c * w:(c + 1) * w] = to_srgb8(panels[(light, model)], exposure)
    return canvas


#: pixels between a label and its strip's left edge (and the least room kept at the right)
LABEL_MARGIN = 3
#: pixels between two label lines
LABEL_SPACING = 2


def _wrap_label(draw, text: str, width: int) -> list[str]:
    """``text``'s lines, each broken so that it fits ``width`` pixels: after a comma where it can
    (a name and its value stay together), else at a space (a single word wider than the width
    stays whole, cut by its strip)."""
    out = []
    for para in text.split("\n"):
        cur = ""
        for group in para.split(", "):
            for i, word in enumerate(group.split(" ") if draw.textlength(group) > width else [group]):
                sep = ", " if i == 0 else " "
                cand = word if not cur else f"{cur}{sep}{word}"
                if cur and draw.textlength(cand) > width:
                    out.append(cur + ("," if sep == ", " else ""))
                    cur = word
                else:
                    cur = cand
        out.append(cur)
    return out


def compare_label(model: str, light: str, material: HairMaterial | None = None, spp: int | None = None) -> str:
    """The title strip of one Fig. 8 panel, two lines: model and light, then material and spp, e.g.
    ``nonsep | env`` / ``eta 1.55, b 0.3, a 2deg, eu 1.3 ph 0.2, 64 spp`` (a comma between the
    groups, where a narrow panel's label wraps)."""
    name, m = compare_column(model, material)
    if m.sigma_a is not None:
        absorption = "sigma_a " + ",".join(f"{x:.3g}" for x in m.sigma_a)
    else:
        absorption = f"eu {m.eumelanin:g} ph {m.pheomelanin:g}"
    if m.aspect_ratio != 1.0:
        name = f"{name}, aspect {m.aspect_ratio:g}"
    second = f"eta {m.eta:g}, b {m.beta:g}, a {m.alpha_deg:g}deg, {absorption}" + (f", {spp} spp" if spp else "")
    return f"{name} | {light}\n{second}"


def write_compare(path, panels: dict, models, lights, labels=None, exposure: float = 0.0) -> Path:
    """Write the Fig. 8 layout to a PNG."""
    import mitsuba as mi

    p = check_output(path, kinds=(".png",))
    img = compare_image(panels, models, lights, labels, exposure)
    tmp = p.with_name(f".{p.stem}.{os.getpid()}.tmp.png")
    try:
        mi.Bitmap(np.ascontiguousarray(img), mi.Bitmap.PixelFormat.RGB).write(str(tmp))
        os.replace(tmp, p)
    except (RuntimeError, OSError) as e:
        tmp.unlink(missing_ok=True)
        raise FiberlabError(f"cannot write {p}: {e}") from None
    return p


# ---- one call: scene -> file -------------------------------------------------------------------
def render_file(output, scene: str = "straight", model: str = HAIR_MODEL, light: str = "env", *, spp: int = 64,
                seed: int = 0, exposure: float = 0.0, progress: Callable[[int, int], None] | None = None,
                **options) -> tuple[Path, np.ndarray]:
    """Check ``output`` (.png / .exr, writable), build and render the scene (``options`` as for
    :func:`scene_dict`), write the image; returns (path, linear RGB image)."""
    check_output(output)
    pass_plan(spp, options.get("res", (256, 256)))          # bad spp fails before the scene is built
    sc = load_scene(scene, model, light, **options)
    rgb = render(sc, spp, seed, progress)
    return write_image(output, rgb, exposure), rgb
