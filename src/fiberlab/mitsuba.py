"""fiberlab's models in Mitsuba 3.

    import fiberlab.mitsuba
    mi.set_variant("llvm_ad_rgb")
    fiberlab.mitsuba.register()
    bsdf = mi.load_dict({"type": "fiberlab_nonsep", "beta": 0.3, "alpha": 2, "eumelanin": 1.3})
    scene = fiberlab.mitsuba.load_dict(scene_dict)     # a scene holding fiberlab BSDFs

registers ``fiberlab_<name>`` for every registered model with a plugin: ``fiberlab_deon2011``,
``fiberlab_nonsep``, ``fiberlab_huang2022``, ``fiberlab_fiberlab2026`` and any model added with
``fiberlab.models.register`` (:func:`plugin_names`; parameters: :mod:`fiberlab.render.plugins`,
docs/plugins.md). Chiang et al. 2016 (``chiang2016``) is Mitsuba's own ``hair``.

**Loading scenes.** Mitsuba's default loaders (``mi.load_dict``, ``mi.load_file``,
``mi.load_string``; parallel) are safe with fiberlab BSDFs. Mitsuba constructs the objects of a
scene as tasks of Dr.Jit's thread pool, and a plugin that built its model's tables (Dr.Jit kernels)
there nested one build inside another (about one process in 15 crashed, docs/rendering.md). The
constructor does no Dr.Jit work: fiberlab's one model-builder thread builds the model while the
constructor waits (:mod:`fiberlab.render.plugins`). :func:`prepare` (build the models of a scene
dict before loading) and :func:`load_dict` (prepare, then load) remain as an optimisation.
"""
from __future__ import annotations

from . import backend as _backend  # noqa: F401  (libLLVM selection before Dr.Jit loads)
from .errors import FiberlabError

__all__ = ["register", "prepare", "load_dict", "plugin_names"]


def plugin_names() -> tuple[str, ...]:
    """The plugin names :func:`register` registers (``fiberlab_<model>``)."""
    from .render.plugins import plugin_names as names

    return names()


def register(variant: str | None = None) -> tuple[str, ...]:
    """Register the plugins for Mitsuba's current variant (or set ``variant`` first). Plugins are
    registered per variant: call again after switching variants. Returns the plugin names."""
    from .render.plugins import register as _register

    return _register(variant)


def prepare(scene: dict) -> int:
    """Build the models of every fiberlab BSDF in a Mitsuba scene dict before loading it (the
    constructors then find them cached). Returns the number of fiberlab BSDFs found."""
    from .render.plugins import prepare as _prepare

    return _prepare(scene)


def load_dict(scene: dict, parallel: bool = True, **kwargs):
    """``mitsuba.load_dict`` for a scene that holds fiberlab BSDFs: :func:`prepare`, then load."""
    import mitsuba as mi

    prepare(scene)
    try:
        return mi.load_dict(scene, parallel=parallel, **kwargs)
    except RuntimeError as e:
        # Mitsuba wraps a plugin's exception in its parser's message and the Python traceback;
        # a fiberlab plugin's own message is the last line, and that line is the error
        last = str(e).strip().splitlines()[-1] if str(e).strip() else ""
        if ": fiberlab_" in last:
            raise FiberlabError(last.split(": ", 1)[1]) from None
        raise
