"""Mitsuba 3 BSDF plugins backed by the library's fiber models (register with
:func:`fiberlab.mitsuba.register`).

.. rubric:: ``fiberlab_nonsep`` — d'Eon, Marschner & Hanika 2014 (non-separable lobes)
.. rubric:: ``fiberlab_deon2011`` — d'Eon et al. 2011 (the separable baseline)
.. rubric:: ``fiberlab_huang2022`` — Huang, Hullin & Hanika 2022 (microfacet-based, docs/huang2022.md)
.. rubric:: ``fiberlab_fiberlab2026`` — nonsep's lobe shapes with the simulator's lobe energies
   (docs/fiberlab2026.md; building a material simulates its energy table: 64-80 incidences in one
   wavefront, under a second of CPU for tilted or rough fibers, a few seconds for smooth untilted ones)

=================  ===========  ==============================================================
Parameter          Type         Description
=================  ===========  ==============================================================
``eta``            float        relative index of refraction of the fiber (default 1.55)
``beta``           float        Beckmann roughness (RMS slope) of the fiber surface (0.3)
``alpha``          float        scale tilt in degrees, as ``hair``'s ``scale_tilt`` (2)
``sigma_a``        rgb          absorption per unit fiber radius (as ``hair``)
``eumelanin``,     float        alternatively the pigment concentrations (as ``hair``: sigma_a =
``pheomelanin``                 eu (0.419, 0.697, 1.37) + pheo (0.187, 0.4, 1.05));
                                default eumelanin 1.3, pheomelanin 0.2
``widths``         string       nonsep only: "derived" (default) or "printed" lobe widths
``iterations``     integer      cap of the sampler's fixed-point iterations (6, paper Fig. 7)
``n_nodes``        integer      Gauss-Legendre nodes of the azimuthal integrals (70, the paper's)
``microfacets``    string       huang2022 only: "beckmann" (default) or "ggx"
``max_order``      integer      huang2022 only: highest internal order evaluated (4)
``energy_compensation`` boolean huang2022 only: Cycles-style compensation of the facets'
                                single-scattering loss (default false)
=================  ===========  ==============================================================

``fiberlab_huang2022`` takes neither ``n_nodes``, ``widths`` nor ``iterations`` (its node count
follows beta, its sampler does not iterate) and samples with the three uniforms Mitsuba passes,
as they are.

What the plugin computes is the library model, nothing else: ``eval`` is ``model.eval``
(S(ω_i, ω_o), which, as Mitsuba's ``hair``, already contains the foreshortening), ``sample`` is
``model.sample`` (the paper's fixed-point sampler with the eval/pdf weight) and ``pdf`` its
density. The models are far-field: the offset h across the fiber that a curve intersection gives
is *not* used (the lobes are integrated over h, as in the paper); two rays that hit the same
fiber at different offsets see the same BCSDF.

Frames: Mitsuba's fiber shading frame has the tangent along local y and the surface normal along
local z (as its ``hair`` plugin); fiberlab's fiber frame has the axis along x, so (x, y, z)_fiberlab
= (y, x, z)_Mitsuba and θ, φ carry over unchanged. ``si.wi`` (the path's camera side) is
fiberlab's ω_i.

Random numbers: the sampler uses six; Mitsuba passes three (``sample1``, ``sample2``). Each is
split into two by de-interleaving the bits of its 24-bit fixed-point value (pbrt's DemuxFloat):
six uniforms with 12 bits each, ample for a direction (the bins of a chi-square test are 2⁶ times
coarser).

Parameters are exposed by ``traverse`` and editable (``parameters_changed`` rebuilds the model
and its tables); they are marked non-differentiable: the azimuthal terms are tabulated per
material in float64 outside the AD graph.
"""
from __future__ import annotations

import math
import threading
from dataclasses import dataclass, replace

import drjit as dr
import mitsuba as mi

from ..errors import FiberlabError
from ..fiber import Fiber

__all__ = ["FiberBSDF", "PluginMaterial", "PLUGINS", "model_for", "prepare", "EUMELANIN_SIGMA_A", "PHEOMELANIN_SIGMA_A", "sigma_a_from_melanin"]

#: absorption per unit radius per unit concentration (d'Eon et al. 2011 / pbrt-v4 / Mitsuba ``hair``)
EUMELANIN_SIGMA_A = (0.419, 0.697, 1.37)
PHEOMELANIN_SIGMA_A = (0.187, 0.4, 1.05)

#: Mitsuba plugin name -> fiberlab model name
PLUGINS = {"fiberlab_nonsep": "nonsep", "fiberlab_deon2011": "deon2011", "fiberlab_huang2022": "huang2022",
           "fiberlab_fiberlab2026": "fiberlab2026"}

#: the options only fiberlab_huang2022 takes, and the ones it does not
_HUANG_ONLY = ("microfacets", "max_order", "energy_compensation")
_NOT_HUANG = ("n_nodes", "iterations", "widths")


def sigma_a_from_melanin(eumelanin: float, pheomelanin: float) -> tuple[float, float, float]:
    """sigma_a (RGB, per unit radius) of a fiber with these pigment concentrations."""
    if eumelanin < 0 or pheomelanin < 0 or not (math.isfinite(eumelanin) and math.isfinite(pheomelanin)):
        raise FiberlabError(f"melanin concentrations must be finite and >= 0, got {eumelanin}, {pheomelanin}")
    return tuple(eumelanin * e + pheomelanin * p for e, p in zip(EUMELANIN_SIGMA_A, PHEOMELANIN_SIGMA_A))


def _demux(u, UInt32, Float):
    """Two uniforms from one: the even and odd bits of u's 24-bit fixed-point value."""
    x = UInt32(dr.clip(u, 0.0, 1.0 - 2.0 ** -24) * float(1 << 24))
    a = dr.zeros(UInt32, dr.width(x))
    b = dr.zeros(UInt32, dr.width(x))
    for k in range(12):
        a |= ((x >> (2 * k)) & 1) << k
        b |= ((x >> (2 * k + 1)) & 1) << k
    scale = 1.0 / 4096.0
    return (Float(a) + 0.5) * scale, (Float(b) + 0.5) * scale


# ---- building the model --------------------------------------------------------------------------
# A plugin's model needs tables (azimuthal N_p, pdf proxies, TRT geometry) computed with Dr.Jit:
# tens of kernels and host reads. Where that work runs matters. Mitsuba 3.9 instantiates every
# object of a scene as a task of Dr.Jit's thread pool (``load_dict(parallel=True)``, its default),
# and a thread waiting for a Dr.Jit kernel executes other queued tasks of that pool meanwhile
# (nanothread's ``task_wait``). Built in the constructor during a parallel load, the tables were
# computed next to, and nested inside, other objects' construction (a fault-handler trace shows
# FiberBSDF.__init__ inside FiberBSDF.__init__ inside a table read), and ~1 process in 15 crashed.
# Building them lazily during mi.render (on a private thread while the renderer records its
# kernels) crashed even more often. The one safe place is the caller's thread, before loading:
# :func:`prepare` builds the models of every fiberlab material of a scene dict there, and the
# constructor then only looks its model up. fiberlab's own scenes, ``fiberlab.mitsuba.load_dict``
# and a serial ``mi.load_dict(..., parallel=False)`` (the constructor runs on the loading thread,
# with no loader tasks to interleave) are safe; docs/rendering.md has the measurements.
_MODELS: dict = {}
_MODELS_LOCK = threading.Lock()
_MODELS_SIZE = 32


@dataclass(frozen=True)
class PluginMaterial:
    """The parameters of one ``fiberlab_*`` BSDF (module docstring), validated: the key of its
    model. Built from Mitsuba ``Properties`` (the constructor) or from a scene dict (:func:`prepare`)."""

    model_name: str
    eta: float = 1.55
    beta: float = 0.3
    alpha_deg: float = 2.0
    sigma_a: tuple = ()
    n_nodes: int = 70
    widths: str | None = None
    iterations: int = 6
    microfacets: str = "beckmann"
    max_order: int = 4
    energy_compensation: bool = False

    @classmethod
    def from_mapping(cls, model_name: str, props, sigma_a_of=None) -> "PluginMaterial":
        """``props``: anything with ``in`` and ``get(name, default)`` (mi.Properties or a dict);
        ``sigma_a_of(value)``: the three floats of a given sigma_a value."""
        def number(name, default, kind=float):
            try:
                return kind(props.get(name, default))
            except (TypeError, ValueError):
                raise FiberlabError(f"{name} must be a number, got {props.get(name)!r}") from None

        if "sigma_a" in props:
            if "eumelanin" in props or "pheomelanin" in props:
                raise FiberlabError(f"{model_name}: give either sigma_a or eumelanin/pheomelanin, not both")
            sigma_a = tuple((sigma_a_of or _rgb_of)(props.get("sigma_a")))
        else:
            sigma_a = sigma_a_from_melanin(number("eumelanin", 1.3), number("pheomelanin", 0.2))
        if model_name == "huang2022":
            for name in _NOT_HUANG:
                if name in props:
                    raise FiberlabError(f"{name} is not an option of fiberlab_huang2022")
            comp = props.get("energy_compensation", False)
            if not isinstance(comp, bool):
                raise FiberlabError(f"energy_compensation must be true or false, got {comp!r}")
            m = cls(model_name, number("eta", 1.55), number("beta", 0.3), number("alpha", 2.0), sigma_a,
                    microfacets=str(props.get("microfacets", "beckmann")), max_order=number("max_order", 4, int),
                    energy_compensation=comp)
            m.check()
            return m
        for name in _HUANG_ONLY:
            if name in props:
                raise FiberlabError(f"{name} is an option of fiberlab_huang2022 only")
        if model_name == "nonsep":
            widths = str(props.get("widths", "derived"))
        elif "widths" in props:
            raise FiberlabError("widths is an option of fiberlab_nonsep only")
        else:
            widths = None
        m = cls(model_name, number("eta", 1.55), number("beta", 0.3), number("alpha", 2.0), sigma_a,
                number("n_nodes", 70, int), widths, number("iterations", 6, int))
        m.check()
        return m

    def check(self) -> None:
        """The plugin's own bound (the model's constructor checks the rest: eta, beta, widths,
        n_nodes, when :func:`model_for` builds it, still while the scene loads)."""
        if not 1 <= self.iterations <= 64:
            raise FiberlabError(f"iterations must be in [1, 64], got {self.iterations}")

    def fiber(self) -> Fiber:
        return Fiber(eta=self.eta, beta=self.beta, alpha=math.radians(self.alpha_deg), mu_a=list(self.sigma_a),
                     microfacets=self.microfacets)

    def options(self) -> dict:
        if self.model_name == "huang2022":
            return {"max_order": self.max_order, "energy_compensation": self.energy_compensation}
        return {"n_nodes": self.n_nodes, **({"widths": self.widths} if self.widths is not None else {})}

    def sample_options(self) -> dict:
        """Keyword arguments of the model's ``sample`` (the fixed-point samplers' iteration cap)."""
        return {} if self.model_name == "huang2022" else {"iterations": self.iterations}


def _rgb_of(value) -> tuple[float, float, float]:
    """sigma_a as three floats: a Mitsuba colour/texture value, a number, three numbers, or a
    scene-dict ``{"type": "rgb", "value": ...}``."""
    if isinstance(value, dict):
        if value.get("type") != "rgb" or "value" not in value:
            raise FiberlabError(f"sigma_a must be an rgb value, got {value!r}")
        value = value["value"]
    try:
        rgb = [float(value)] * 3 if isinstance(value, (int, float)) else [float(x) for x in value]
    except (TypeError, ValueError):
        raise FiberlabError(f"sigma_a must be three numbers, got {value!r}") from None
    if len(rgb) != 3:
        raise FiberlabError(f"sigma_a must be three numbers, got {value!r}")
    return tuple(rgb)


def _variant_backend() -> str:
    return ("cuda" if mi.variant().startswith("cuda") else "llvm") + ("_ad" if "_ad_" in mi.variant() else "")


def model_for(material: PluginMaterial):
    """The library model of ``material``, every table built and finished, from the cache or built
    now, on this thread (see the comment above :data:`_MODELS`)."""
    key = (material, _variant_backend())
    with _MODELS_LOCK:
        model = _MODELS.pop(key, None)
        if model is not None:
            _MODELS[key] = model                 # most recently used last
            return model
    from .. import models

    # built outside the lock: a wait below may run another plugin's construction on this thread
    model = models.get(material.model_name, material.fiber(), backend=key[1], **material.options())
    _warm_up(model, material.sample_options())
    dr.sync_thread()
    with _MODELS_LOCK:
        _MODELS[key] = model
        while len(_MODELS) > _MODELS_SIZE:
            _MODELS.pop(next(iter(_MODELS)))
    return model


def prepare(scene: dict) -> int:
    """Build the models of every fiberlab BSDF in a Mitsuba scene dict (nested at any depth) on
    this thread, so that loading the scene -- also with Mitsuba's parallel loader -- does no
    Dr.Jit work in the plugins. Returns how many fiberlab BSDFs were found."""
    found = 0

    def walk(d):
        nonlocal found
        if isinstance(d, dict):
            kind = d.get("type")
            if isinstance(kind, str) and kind in PLUGINS:
                props = {k: v for k, v in d.items() if k != "type"}
                model_for(PluginMaterial.from_mapping(PLUGINS[kind], props))
                found += 1
            for v in d.values():
                walk(v)

    walk(scene)
    return found


def _warm_up(model, sample_options: dict) -> None:
    """Build every table the model and its sampler read: one sample on two lanes touches them all
    (they are built on first use, which is not allowed inside recorded kernels)."""
    F = model.Float
    wi = (F(0.3, -0.2), F(0.5, 0.9), F(0.812404, 0.386005))
    u = [F(0.3, 0.7) for _ in range(model.sample_dimensions)]
    dr.eval(model.sample(wi, u, **sample_options))


class FiberBSDF(mi.BSDF):
    """A fiberlab model as a Mitsuba BSDF (module docstring for the parameters)."""

    def __init__(self, props, model_name: str):
        mi.BSDF.__init__(self, props)
        self.model_name = model_name
        self.material = PluginMaterial.from_mapping(model_name, props, sigma_a_of=lambda v: (float(x) for x in v))
        flags = (mi.BSDFFlags.GlossyReflection | mi.BSDFFlags.GlossyTransmission
                 | mi.BSDFFlags.FrontSide | mi.BSDFFlags.BackSide | mi.BSDFFlags.NonSymmetric)
        self.m_flags = flags
        self.m_components = [flags]
        self.model = model_for(self.material)

    # the parameters, as Mitsuba's hair names them
    eta = property(lambda self: self.material.eta)
    beta = property(lambda self: self.material.beta)
    alpha_deg = property(lambda self: self.material.alpha_deg)
    sigma_a = property(lambda self: self.material.sigma_a)
    iterations = property(lambda self: self.material.iterations)
    options = property(lambda self: self.material.options())

    # -- frames ---------------------------------------------------------------------------------------
    def _fiber(self, v):
        F = self.model.Float
        return (F(v.y), F(v.x), F(v.z))

    def _spectrum(self, channels, active):
        value = mi.Spectrum([mi.Float(c) for c in channels])
        return dr.select(active, value, 0.0)

    # -- BSDF interface -------------------------------------------------------------------------------
    def sample(self, ctx, si, sample1, sample2, active=True):
        m = self.model
        F, UInt32 = m.Float, m.mod.UInt32
        if m.sample_dimensions == 3:
            u = [F(sample1), F(sample2.x), F(sample2.y)]
        else:
            u_h, u_p = _demux(F(sample1), UInt32, F)
            u_g1, u_g2 = _demux(F(sample2.x), UInt32, F)
            u_m1, u_m2 = _demux(F(sample2.y), UInt32, F)
            u = [u_h, u_p, u_g1, u_g2, u_m1, u_m2]
        wo, weight, pdf = m.sample(self._fiber(si.wi), u, **self.material.sample_options())
        bs = dr.zeros(mi.BSDFSample3f)
        bs.wo = mi.Vector3f(mi.Float(wo[1]), mi.Float(wo[0]), mi.Float(wo[2]))
        pdf = mi.Float(pdf)
        ok = active & (pdf > 0.0) & dr.isfinite(pdf)
        bs.pdf = dr.select(ok, pdf, 0.0)
        bs.eta = 1.0
        bs.sampled_type = mi.UInt32(+mi.BSDFFlags.Glossy)
        bs.sampled_component = mi.UInt32(0)
        w = self._spectrum(weight, ok)
        return bs, dr.select(dr.isfinite(w), w, 0.0)

    def eval(self, ctx, si, wo, active=True):
        value = self._spectrum(self.model.eval(self._fiber(si.wi), self._fiber(wo)), active)
        return dr.select(dr.isfinite(value), value, 0.0)

    def pdf(self, ctx, si, wo, active=True):
        pdf = mi.Float(self.model.pdf(self._fiber(si.wi), self._fiber(wo)))
        return dr.select(active & dr.isfinite(pdf), pdf, 0.0)

    def eval_pdf(self, ctx, si, wo, active=True):
        S, pdf = self.model.eval_and_pdf(self._fiber(si.wi), self._fiber(wo))
        value = self._spectrum(S, active)
        pdf = mi.Float(pdf)
        return dr.select(dr.isfinite(value), value, 0.0), dr.select(active & dr.isfinite(pdf), pdf, 0.0)

    # -- parameters -----------------------------------------------------------------------------------
    def traverse(self, callback):
        # Dr.Jit arrays, so that SceneParameters.update() writes into them in place
        self._params = {"eta": mi.Float(self.eta), "beta": mi.Float(self.beta), "alpha": mi.Float(self.alpha_deg),
                        "sigma_a": mi.Color3f(*self.sigma_a)}
        for name, value in self._params.items():
            callback.put(name, value, mi.ParamFlags.NonDifferentiable)

    def parameters_changed(self, keys=[]):
        p = getattr(self, "_params", None)
        if p is None:
            return
        changed = set(keys) if keys else set(p)      # only those (float32 round trips otherwise)
        updates = {attr: float(p[key][0]) for key, attr in (("eta", "eta"), ("beta", "beta"), ("alpha", "alpha_deg"))
                   if key in changed}
        if "sigma_a" in changed:
            updates["sigma_a"] = tuple(float(c[0]) for c in p["sigma_a"])
        material = replace(self.material, **updates)
        material.check()
        # called by SceneParameters.update() on the caller's thread, outside loading and recording
        self.material, self.model = material, model_for(material)

    def to_string(self):
        return (f"{type(self).__name__}[model={self.model_name}, eta={self.eta}, beta={self.beta}, "
                f"alpha={self.alpha_deg} deg, sigma_a={self.sigma_a}, {self.options}, "
                f"{self.material.sample_options()}]")
