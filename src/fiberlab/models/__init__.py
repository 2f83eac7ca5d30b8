"""Analytic fiber models, one module each (eval, sample, pdf side by side), and the registry that
names them.

Every model is a class with the :class:`FiberModel` interface, a ``name`` and its declared
``options`` (:class:`~fiberlab.models.options.Option`). The registry maps a name to the class:
:func:`get` builds a model by name (its options checked against the declaration), :func:`names`
lists them, :func:`register` adds a model of your own, after which it works everywhere a model name
is taken (``fl.models.get``, ``fiberlab compare``, the suite, the Mitsuba plugin
``fiberlab_<name>``; docs/interface.md "Adding a model"). The built-in models are imported on first
use, so that listing them costs no Dr.Jit start-up.

Models from outside the package are also found without a call (the command line and the suite's
worker processes see them): the entry points of the group ``fiberlab.models`` of installed
packages (``name = "module:Class"``) and the environment variable ``FIBERLAB_MODELS``
(comma-separated ``module:Class`` paths), read when the registry is first asked.
"""
from __future__ import annotations

import importlib
import os

from ..errors import FiberlabError
from .options import Option, check_options

__all__ = ["get", "names", "register", "unregister", "model_class", "locate", "Option", "FiberModel", "ComposedModel",
           "ProductModel", "Lobe", "LongitudinalGeometry", "AzimuthalProfile"]

#: name -> "module:Class" of every registered model (the built-in ones first)
_REGISTRY = {
    "deon2011": "fiberlab.models.deon2011:DEon2011",
    "chiang2016": "fiberlab.models.chiang2016:Chiang2016",
    "nonsep": "fiberlab.models.nonseparable:NonSeparable",
    "huang2022": "fiberlab.models.huang2022:Huang2022",
    "fiberlab2026": "fiberlab.models.fiberlab2026:FiberLab2026",
}
_BUILT_IN = frozenset(_REGISTRY)
#: the public bases and parts, imported on first use (they pull in Dr.Jit and xarray)
_PUBLIC = {
    "FiberModel": "fiberlab.models.base",
    "ComposedModel": "fiberlab.models.lobe_sum",
    "ProductModel": "fiberlab.models.lobe_sum",
    "Lobe": "fiberlab.models.lobe_parts",
    "LongitudinalGeometry": "fiberlab.models.lobe_parts",
    "AzimuthalProfile": "fiberlab.models.lobe_parts",
}


def __getattr__(name: str):
    if name in _PUBLIC:
        return getattr(importlib.import_module(_PUBLIC[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


#: the environment variable naming models to register ("module:Class", comma-separated)
ENVIRONMENT = "FIBERLAB_MODELS"
_discovered = False


def _discover() -> None:
    """Register the models of the ``fiberlab.models`` entry points and of FIBERLAB_MODELS, once."""
    global _discovered
    if _discovered:
        return
    _discovered = True
    from importlib.metadata import entry_points

    paths = [ep.value for ep in entry_points(group="fiberlab.models")]
    paths += [p.strip() for p in os.environ.get(ENVIRONMENT, "").split(",") if p.strip()]
    for path in paths:
        if path not in _REGISTRY.values():
            register(path, replace=True)


def names() -> list[str]:
    """The registered model names, built-in ones first."""
    _discover()
    return list(_REGISTRY)


def _unknown(name) -> FiberlabError:
    return FiberlabError(f"unknown model {name!r}; available: {', '.join(_REGISTRY)}")


def locate(name: str) -> str:
    """"module:Class" of the registered model ``name`` (what a worker process imports)."""
    _discover()
    if not isinstance(name, str) or name not in _REGISTRY:
        raise _unknown(name)
    return _REGISTRY[name]


#: classes registered as objects (found without importing their path again)
_CLASSES: dict = {}


def model_class(name: str):
    """The class of the registered model ``name``."""
    path = locate(name)
    if name in _CLASSES:
        return _CLASSES[name]
    module, _, cls = path.partition(":")
    return getattr(importlib.import_module(module), cls)


def get(name: str, fiber, **options) -> "FiberModel":
    """The registered model ``name`` for ``fiber``, with ``options`` (checked against the model's
    declared options: an unknown name or a value out of range is a one-line FiberlabError)."""
    cls = model_class(name)
    return cls(fiber, **check_options(name, cls.options, options))


def register(model, *, replace: bool = False) -> str:
    """Register a model class (a subclass of :class:`FiberModel` with a ``name`` and ``options``)
    or a "module:Class" path, under its ``name``; returns the name. A class must be importable by
    its module and name (defined in a module file, not in ``__main__``) for the suite's worker
    processes to find it. ``replace``: allow a name that is already registered."""
    from .base import FiberModel

    if isinstance(model, str):
        module, sep, cls_name = model.partition(":")
        if not sep or not module or not cls_name:
            raise FiberlabError(f"register: a path must read 'module:Class', got {model!r}")
        try:
            cls = getattr(importlib.import_module(module), cls_name)
        except (ImportError, AttributeError) as e:
            raise FiberlabError(f"register: cannot import {model!r} ({e})") from None
        path = model
    else:
        cls = model
        path = f"{getattr(cls, '__module__', '')}:{getattr(cls, '__qualname__', '')}"
    if not isinstance(cls, type) or not issubclass(cls, FiberModel):
        raise FiberlabError(f"register: expected a subclass of fiberlab.models.FiberModel, got {cls!r}")
    name = cls.__dict__.get("name")
    if not isinstance(name, str) or not name.isidentifier():
        raise FiberlabError(f"register: {cls.__name__} must set name = '<identifier>' in its class body")
    if name in _REGISTRY and _REGISTRY[name] != path and not replace:
        raise FiberlabError(f"register: a model named {name!r} is registered already ({_REGISTRY[name]}); "
                            "pass replace=True to replace it")
    opts = getattr(cls, "options", None)
    if not isinstance(opts, tuple) or not all(isinstance(o, Option) for o in opts):
        raise FiberlabError(f"register: {cls.__name__}.options must be a tuple of fiberlab.models.Option")
    _REGISTRY[name] = path
    _CLASSES[name] = cls
    return name


def unregister(name: str) -> None:
    """Forget the model registered as ``name`` in this process (a built-in model stays)."""
    if name in _BUILT_IN:
        raise FiberlabError(f"unregister: {name!r} is a built-in model")
    if name not in _REGISTRY:
        raise _unknown(name)
    del _REGISTRY[name]
    _CLASSES.pop(name, None)
