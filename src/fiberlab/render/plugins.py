"""Mitsuba 3 BSDF plugins backed by the library's fiber models (register with
:func:`fiberlab.mitsuba.register`).

One plugin ``fiberlab_<name>`` per registered model that declares ``plugin = True`` (every built-in
model but ``chiang2016``, which is Mitsuba's own ``hair``; :func:`plugin_names`). Its parameters are
the material's (:class:`~fiberlab.render.material.HairMaterial`: ``eta``, ``beta`` (Beckmann),
``alpha`` in degrees, ``sigma_a`` or ``eumelanin``/``pheomelanin``) and the options the model declares
with ``plugin=True`` (:mod:`fiberlab.models.options`); :func:`parameter_table` prints both, and
docs/plugins.md holds that table. A parameter the plugin does not take is an error naming the ones
it does.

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

Orientation: that frame turns with the hit point about the fiber (its z is the hit's normal), which
a round fiber does not see. An elliptical fiber's :attr:`~fiberlab.models.base.FiberModel.oriented`
model (huang2022) needs the major axis as the frame's y axis, so the plugin turns both directions
about the axis onto the strand's frame: the major axis lies at the angle ψ from a reference
perpendicular to the tangent (the world axis least aligned with the tangent, made perpendicular to
it), with ψ uniform in [0, π) per curve segment (a hash of ``si.prim_index``): each segment of a
strand at its own orientation, a hair that twists along its length (:func:`strand_major_axis`).
fiberlab2026 models the twisting fiber's average and needs no orientation.

Random numbers: the sampler uses six; Mitsuba passes three (``sample1``, ``sample2``). Each is
split into two by de-interleaving the bits of its 24-bit fixed-point value (pbrt's DemuxFloat):
six uniforms with 12 bits each, ample for a direction (the bins of a chi-square test are 2⁶ times
coarser).

Parameters are exposed by ``traverse`` and editable (``parameters_changed`` rebuilds the model
and its tables); they are marked non-differentiable: the azimuthal terms are tabulated per
material in float64 outside the AD graph.
"""
from __future__ import annotations

import copy
import math
import os
import threading
from dataclasses import dataclass, replace

import drjit as dr
import mitsuba as mi

from ..cache import Cache
from ..errors import FiberlabError
from ..fiber import Fiber
from ..models.options import option_table
from ..special import mix32
from .material import (EUMELANIN_SIGMA_A, MATERIAL_KEYS, PHEOMELANIN_SIGMA_A, HairMaterial, check_cross_section,
                       material_table, sigma_a_from_melanin)

__all__ = ["FiberBSDF", "PluginMaterial", "register", "plugin_names", "plugin_model", "model_for", "prepare", "parameter_table",
           "parameters_markdown",
           "EUMELANIN_SIGMA_A", "PHEOMELANIN_SIGMA_A", "sigma_a_from_melanin"]

PREFIX = "fiberlab_"


def plugin_names() -> tuple[str, ...]:
    """``fiberlab_<name>`` of every registered model that has a plugin."""
    from .. import models

    return tuple(PREFIX + n for n in models.names() if models.model_class(n).plugin)


def plugin_model(plugin: str) -> str | None:
    """The model name of a plugin type (``fiberlab_nonsep`` -> ``nonsep``), None if it is none of ours."""
    if not isinstance(plugin, str) or not plugin.startswith(PREFIX):
        return None
    return plugin[len(PREFIX):] if plugin in plugin_names() else None


def strand_major_axis(tangent, prim_index):
    """The major axis (world space, unit, perpendicular to ``tangent``) of the curve segment
    ``prim_index``: at the angle psi = pi * hash(prim_index) / 2^32 from the reference, the world axis
    least aligned with the tangent made perpendicular to it (module docstring, "Orientation")."""
    t = dr.normalize(tangent)
    ax, ay, az = dr.abs(t.x), dr.abs(t.y), dr.abs(t.z)
    e = dr.select((ax <= ay) & (ax <= az), mi.Vector3f(1, 0, 0),
                  dr.select(ay <= az, mi.Vector3f(0, 1, 0), mi.Vector3f(0, 0, 1)))
    r = dr.normalize(e - dr.dot(e, t) * t)
    b = dr.cross(t, r)
    psi = mi.Float(mix32(mi.UInt32(prim_index) * 0x9E3779B1 + 0x7F4A7C15) >> 8) * (math.pi / (1 << 24))
    s, c = dr.sincos(psi)
    return c * r + s * b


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
# A plugin's model needs tables (azimuthal N_p, pdf proxies, TRT geometry, fiberlab2026's simulated
# energies) computed with Dr.Jit: tens of kernels and host reads. Where that work runs matters.
# Mitsuba 3.9 instantiates every object of a scene as a task of Dr.Jit's thread pool
# (``load_dict``/``load_file``/``load_string`` with parallel=True, their default), and a thread
# waiting for a Dr.Jit kernel executes other queued tasks of that pool meanwhile (nanothread's
# ``task_wait``). Built in the constructor, on whichever thread took the loader task, the tables of
# one material were computed nested inside another material's half-finished build, on the same
# thread (depth 4 seen in a five-material scene), and ~1 process in 15 crashed (docs/rendering.md).
# Building lazily during mi.render (on a fresh private thread while the renderer records its
# kernels) crashed even more often.
#
# So every model is built by ONE dedicated builder thread (:class:`_Builder`), never by a pool
# thread: a constructor hands its material over and blocks in a plain threading wait (no Dr.Jit
# wait, so its thread runs no pool tasks meanwhile) until the builder is idle -- its own model and
# every build queued meanwhile are finished. fiberlab's Dr.Jit work is thus serial, on one thread
# that lives as long as the process, and ends with dr.sync_thread(). The builder's own waits may
# still run queued loader tasks; a fiberlab constructor run that way (on the builder thread, nested
# in a build) cannot wait for the builder: it queues its build and returns, and since the thread
# that requested the running build waits until the builder is idle, that queued build, too, is
# finished before the loader task that started it ends, i.e. before the scene load returns (the
# BSDF also resolves its model at first use, as a safety net). Models are cached per material and
# shared by equal BSDFs. fiberlab.mitsuba.prepare (builds them before loading) is an optimisation,
# no longer needed for safety. FIBERLAB_PLUGIN_BUILD=inline restores the old
# constructor (built on the constructing thread): the negative control of tests/test_loader_stress.py.
_MODELS = Cache("plugin models", 32)


@dataclass(frozen=True)
class PluginMaterial:
    """The parameters of one ``fiberlab_*`` BSDF, checked: the material, and the model's options
    that go to its constructor (``options``) and to its ``sample`` (``sample_options``), as sorted
    (name, value) pairs. The key of its model. Built from Mitsuba ``Properties`` (the constructor)
    or from a scene dict (:func:`prepare`)."""

    model_name: str
    material: HairMaterial = HairMaterial()
    options: tuple = ()
    sample_options: tuple = ()

    @classmethod
    def from_mapping(cls, model_name: str, props, sigma_a_of=None) -> "PluginMaterial":
        """``props``: anything with ``keys()``, ``in`` and ``get(name)`` (mi.Properties or a dict);
        ``sigma_a_of(value)``: the three floats of a given sigma_a value."""
        from .. import models

        declared = {o.name: o for o in models.model_class(model_name).options if o.plugin}
        known = set(MATERIAL_KEYS) | set(declared)
        for key in props.keys():
            if key not in known:
                raise FiberlabError(f"{key} is not a parameter of {PREFIX}{model_name} (its parameters: "
                                    f"{', '.join(list(MATERIAL_KEYS) + list(declared))})")
        material = (HairMaterial.from_mapping(props) if sigma_a_of is None
                    else HairMaterial.from_mapping(props, sigma_a_of))
        check_cross_section(model_name, material)
        options, sample_options = [], []
        for name, o in declared.items():
            if o.applies == "fiber" or name not in props:
                continue
            (sample_options if o.applies == "sample" else options).append((name, o.check(props.get(name))))
        return cls(model_name, material, tuple(sorted(options)), tuple(sorted(sample_options)))

    def fiber(self) -> Fiber:
        return self.material.fiber()

    def model_options(self) -> dict:
        return dict(self.options)

    def sample_kwargs(self) -> dict:
        """Keyword arguments of the model's ``sample`` (e.g. the fixed-point sampler's iteration cap)."""
        return dict(self.sample_options)


def register(variant: str | None = None) -> tuple[str, ...]:
    """Register ``fiberlab_<name>`` for every name of :func:`plugin_names` with Mitsuba's current
    variant (or set ``variant`` first); returns the plugin names (:func:`fiberlab.mitsuba.register`)."""
    if variant is not None:
        mi.set_variant(variant)
    if mi.variant() is None:
        raise FiberlabError("set a Mitsuba variant first (e.g. mi.set_variant('llvm_ad_rgb')) or pass variant=")
    if "spectral" in mi.variant() or "mono" in mi.variant():
        raise FiberlabError(f"the fiberlab plugins need an RGB variant, got {mi.variant()!r}")

    def factory(model):
        def make(props):
            try:
                return FiberBSDF(props, model)
            except FiberlabError as e:      # Mitsuba reports plugin errors with their message
                raise ValueError(f"{PREFIX}{model}: {e}") from None
        return make

    plugins = plugin_names()
    for plugin in plugins:
        mi.register_bsdf(plugin, factory(plugin[len(PREFIX):]))
    return plugins


def parameter_table(model_name: str) -> list[tuple[str, str, str, str]]:
    """(parameter, type, default, meaning) of ``fiberlab_<model_name>``: the material's, then the
    model's declared plugin options (docs/plugins.md)."""
    from .. import models

    return material_table() + option_table(models.model_class(model_name).options, plugin_only=True)


def parameters_markdown() -> str:
    """docs/plugins.md's parameter tables: the material's, then each plugin's options (what
    ``tests/test_mitsuba_plugins.py`` holds the page to)."""
    from .. import models

    def table(rows):
        return "\n".join(["| parameter | type | default | meaning |", "|---|---|---|---|"]
                          + [f"| `{n}` | {k} | {d} | {m} |" for n, k, d, m in rows])

    parts = ["Every plugin (the material, :class:`HairMaterial`):", "", table(material_table())]
    for plugin in plugin_names():
        name = plugin[len(PREFIX):]
        rows = option_table(models.model_class(name).options, plugin_only=True)
        parts += ["", f"`{plugin}` also takes:" if rows else f"`{plugin}` takes no other parameter.", ""]
        if rows:
            parts.append(table(rows))
    return "\n".join(parts).replace(":class:`HairMaterial`", "`fiberlab.render.material.HairMaterial`") + "\n"


def _variant_backend() -> str:
    return ("cuda" if mi.variant().startswith("cuda") else "llvm") + ("_ad" if "_ad_" in mi.variant() else "")


def model_for(material: PluginMaterial):
    """The library model of ``material``, every table built and finished: from the cache, or built
    now by the builder thread while this thread waits (see the comment above :data:`_MODELS`)."""
    return _request(material).result()


def _cached(key):
    return _MODELS.lookup(key)


def _build(key, material: PluginMaterial):
    """Build, finish and cache the model of ``material`` on this thread (the builder, or the
    constructing thread with FIBERLAB_PLUGIN_BUILD=inline)."""
    from .. import models

    model = models.get(material.model_name, material.fiber(), backend=key[1], **material.model_options())
    _warm_up(model, material.sample_kwargs())
    dr.sync_thread()
    _MODELS.put(key, model)
    return model


class _Job:
    """One model being built: :meth:`result` waits for it (a threading wait, no Dr.Jit wait)."""

    def __init__(self, key, material, model=None):
        self.key, self.material = key, material
        self.model, self.error = model, None
        self.done = threading.Event()
        if model is not None:
            self.done.set()

    def result(self):
        """The model (or the build's error, raised here). Off the builder thread: waits until the
        builder is idle, so that builds queued by nested constructors meanwhile are finished too."""
        if not self.done.is_set():
            if _BUILDER.is_current():
                # asked for on the builder thread before the builder got to it (not seen: the
                # requests of a load are finished before it returns): build it here
                _BUILDER.run(self)
            else:
                _BUILDER.wait_idle()
            self.done.wait()
        if self.error is not None:
            raise _fresh(self.error)
        return self.model


def _fresh(error: BaseException) -> BaseException:
    """A copy of a build's stored error to raise on a requesting thread: the stored one stays free
    of the requester's frames. (Raised as is, its traceback would reach the failed constructor's
    ``self`` from the job, and that half-built BSDF, already in Mitsuba's registry, would outlive
    the failed load and be traced into the next render.)"""
    try:
        fresh = copy.copy(error)
    except Exception:                            # an exception type that does not copy
        return error
    return fresh.with_traceback(error.__traceback__)


class _Builder:
    """The thread that builds every plugin model of this process, one at a time (comment above
    :data:`_MODELS`). Started on first use; restarted in a forked child."""

    def __init__(self):
        self._cond = threading.Condition()
        self._queue: list[_Job] = []
        self._jobs: dict = {}                    # key -> job, queued or being built
        self._busy = False
        self._thread: threading.Thread | None = None

    def is_current(self) -> bool:
        return self._thread is not None and threading.current_thread() is self._thread

    def submit(self, key, material) -> _Job:
        with self._cond:
            job = self._jobs.get(key)
            if job is None:
                job = self._jobs[key] = _Job(key, material)
                self._queue.append(job)
                if self._thread is None or not self._thread.is_alive():
                    self._thread = threading.Thread(target=self._loop, name="fiberlab-model-builder", daemon=True)
                    self._thread.start()
                self._cond.notify_all()
            return job

    def wait_idle(self) -> None:
        """Until nothing is queued or being built (builds queued by nested constructors included)."""
        with self._cond:
            while self._queue or self._busy:
                self._cond.wait()

    def run(self, job: _Job) -> None:
        """Build ``job`` on this thread (the builder), unless it is done or being built already."""
        with self._cond:
            if job.done.is_set():
                return
            if job not in self._queue:           # being built: by this thread, further out
                raise FiberlabError(f"the {job.material.model_name} model was asked for inside its own build")
            self._queue.remove(job)
        self._finish(job)

    def _finish(self, job: _Job) -> None:
        try:
            model = _cached(job.key)
            job.model = model if model is not None else _build(job.key, job.material)
        except BaseException as e:               # re-raised on the requesting thread
            job.error = e
        with self._cond:
            self._jobs.pop(job.key, None)
            job.done.set()
            self._cond.notify_all()

    def _loop(self) -> None:
        while True:
            with self._cond:
                while not self._queue:
                    self._busy = False
                    self._cond.notify_all()
                    self._cond.wait()
                job = self._queue.pop(0)
                self._busy = True
            self._finish(job)

    def _after_fork(self) -> None:
        self.__init__()


_BUILDER = _Builder()
if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_BUILDER._after_fork)


def _request(material: PluginMaterial) -> _Job:
    """The job of ``material``'s model: done at once from the cache, else queued on the builder
    (built on this thread with FIBERLAB_PLUGIN_BUILD=inline, the old constructor's behaviour)."""
    key = (material, _variant_backend())
    model = _cached(key)
    if model is not None:
        return _Job(key, material, model)
    if os.environ.get("FIBERLAB_PLUGIN_BUILD") == "inline":
        job = _Job(key, material)
        try:
            job.model = _build(key, material)
        except BaseException as e:
            job.error = e
        job.done.set()
        return job
    return _BUILDER.submit(key, material)


def prepare(scene: dict) -> int:
    """Build the models of every fiberlab BSDF in a Mitsuba scene dict (nested at any depth) before
    loading it (the constructors then find them cached; an optimisation: Mitsuba's loaders are safe
    without it). Returns how many fiberlab BSDFs were found."""
    found = 0

    def walk(d):
        nonlocal found
        if isinstance(d, dict):
            model = plugin_model(d.get("type"))
            if model is not None:
                props = {k: v for k, v in d.items() if k != "type"}
                model_for(PluginMaterial.from_mapping(model, props))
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
        self.material = PluginMaterial.from_mapping(model_name, props, sigma_a_of=lambda v: tuple(float(x) for x in v))
        flags = (mi.BSDFFlags.GlossyReflection | mi.BSDFFlags.GlossyTransmission
                 | mi.BSDFFlags.FrontSide | mi.BSDFFlags.BackSide | mi.BSDFFlags.NonSymmetric)
        self.m_flags = flags
        self.m_components = [flags]
        # no Dr.Jit work here (comment above _MODELS): the builder thread builds the model while
        # this thread waits, or, nested in one of the builder's own waits, after the build in hand
        job = _request(self.material)
        self._job = job if _BUILDER.is_current() else None
        self._model = None if self._job is not None else job.result()

    @property
    def model(self):
        """The library model (resolved at first use where the constructor could not wait for it)."""
        if self._model is None:
            self._model, self._job = self._job.result(), None
        return self._model

    @model.setter
    def model(self, model):
        self._model, self._job = model, None

    # the parameters, as Mitsuba's hair names them
    eta = property(lambda self: self.material.material.eta)
    beta = property(lambda self: self.material.material.beta)
    alpha_deg = property(lambda self: self.material.material.alpha_deg)
    sigma_a = property(lambda self: self.material.material.sigma_a_rgb())
    options = property(lambda self: {**self.material.model_options(), **self.material.sample_kwargs()})

    # -- frames ---------------------------------------------------------------------------------------
    def _fiber(self, v):
        F = self.model.Float
        return (F(v.y), F(v.x), F(v.z))

    def _turn(self, si):
        """(cos, sin) of the strand's major axis about the fiber axis in :meth:`_fiber`'s frame, or
        None where the model sees no orientation (module docstring, "Orientation")."""
        if not (self.model.oriented and self.material.material.aspect_ratio != 1.0):
            return None
        major = si.to_local(strand_major_axis(si.to_world(mi.Vector3f(0, 1, 0)), si.prim_index))
        F = self.model.Float
        y, z = F(major.x), F(major.z)          # fiberlab's (y, z) = Mitsuba's local (x, z)
        inv = dr.rsqrt(dr.maximum(y * y + z * z, 1e-12))
        return y * inv, z * inv

    @staticmethod
    def _to_strand(v, turn):
        """A fiber-frame direction in the strand's frame (its y axis the major axis)."""
        if turn is None:
            return v
        c, s = turn
        return (v[0], c * v[1] + s * v[2], c * v[2] - s * v[1])

    @staticmethod
    def _from_strand(v, turn):
        if turn is None:
            return v
        c, s = turn
        return (v[0], c * v[1] - s * v[2], s * v[1] + c * v[2])

    def _directions(self, si, wo):
        """(w_i, w_o) of the model: fiber frame, turned onto the strand's orientation."""
        turn = self._turn(si)
        return self._to_strand(self._fiber(si.wi), turn), self._to_strand(self._fiber(wo), turn)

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
        turn = self._turn(si)
        wo, weight, pdf = m.sample(self._to_strand(self._fiber(si.wi), turn), u, **self.material.sample_kwargs())
        wo = self._from_strand(wo, turn)
        bs = dr.zeros(mi.BSDFSample3f)
        pdf = mi.Float(pdf)
        ok = active & (pdf > 0.0) & dr.isfinite(pdf)
        # a draw without a sample (the model's NaN direction) leaves along the normal, weight and pdf 0:
        # the renderer gets a finite ray it drops for its zero weight
        bs.wo = dr.select(ok, mi.Vector3f(mi.Float(wo[1]), mi.Float(wo[0]), mi.Float(wo[2])), mi.Vector3f(0, 0, 1))
        bs.pdf = dr.select(ok, pdf, 0.0)
        bs.eta = 1.0
        bs.sampled_type = mi.UInt32(+mi.BSDFFlags.Glossy)
        bs.sampled_component = mi.UInt32(0)
        w = self._spectrum(weight, ok)
        return bs, dr.select(dr.isfinite(w), w, 0.0)

    def eval(self, ctx, si, wo, active=True):
        value = self._spectrum(self.model.eval(*self._directions(si, wo)), active)
        return dr.select(dr.isfinite(value), value, 0.0)

    def pdf(self, ctx, si, wo, active=True):
        pdf = mi.Float(self.model.pdf(*self._directions(si, wo)))
        return dr.select(active & dr.isfinite(pdf), pdf, 0.0)

    def eval_pdf(self, ctx, si, wo, active=True):
        S, pdf = self.model.eval_and_pdf(*self._directions(si, wo))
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
        material = replace(self.material, material=replace(self.material.material, **updates))
        # called by SceneParameters.update() on the caller's thread, outside loading and recording
        self.material, self.model = material, model_for(material)

    def to_string(self):
        shape = "" if self.material.material.aspect_ratio == 1.0 else \
            f", aspect_ratio={self.material.material.aspect_ratio:g}"
        return (f"{type(self).__name__}[model={self.model_name}, eta={self.eta}, beta={self.beta}, "
                f"alpha={self.alpha_deg} deg, sigma_a={self.sigma_a}{shape}, {self.options}]")
