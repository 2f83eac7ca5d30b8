"""fiberlab's models in Mitsuba 3.

    import fiberlab.mitsuba
    mi.set_variant("llvm_ad_rgb")
    fiberlab.mitsuba.register()
    bsdf = mi.load_dict({"type": "fiberlab_nonsep", "beta": 0.3, "alpha": 2, "eumelanin": 1.3})

registers ``fiberlab_nonsep`` and ``fiberlab_deon2011`` (parameters: :mod:`fiberlab.render.plugins`).
Chiang et al. 2016 is Mitsuba's own ``hair``.
"""
from __future__ import annotations

from . import backend as _backend  # noqa: F401  (libLLVM selection before Dr.Jit loads)
from .errors import FiberlabError

__all__ = ["register", "PLUGIN_NAMES"]

PLUGIN_NAMES = ("fiberlab_nonsep", "fiberlab_deon2011")


def register(variant: str | None = None) -> tuple[str, ...]:
    """Register the plugins for Mitsuba's current variant (or set ``variant`` first). Plugins are
    registered per variant: call again after switching variants. Returns the plugin names."""
    import mitsuba as mi

    if variant is not None:
        mi.set_variant(variant)
    if mi.variant() is None:
        raise FiberlabError("set a Mitsuba variant first (e.g. mi.set_variant('llvm_ad_rgb')) or pass variant=")
    if "spectral" in mi.variant() or "mono" in mi.variant():
        raise FiberlabError(f"the fiberlab plugins need an RGB variant, got {mi.variant()!r}")
    from .render.plugins import PLUGINS, FiberBSDF

    def factory(model):
        def make(props):
            try:
                return FiberBSDF(props, model)
            except FiberlabError as e:      # Mitsuba reports plugin errors with their message
                raise ValueError(f"fiberlab_{model}: {e}") from None
        return make

    for plugin, model in PLUGINS.items():
        mi.register_bsdf(plugin, factory(model))
    return PLUGIN_NAMES
