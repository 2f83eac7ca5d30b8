"""The tables a model reads that take measuring (fiberlab2026's, from the simulator): one per
material and process, and, opt-in, in a cache directory that later runs and the suite's workers share.

A model asks :func:`table` for its kind and fiber. The table comes from this process's cache
(:class:`fiberlab.cache.Cache`), else from the cache directory (``$FIBERLAB_TABLE_CACHE``, or
:func:`set_cache_dir`) where a file of this kind, layout version, fiber and backend was written,
else from the kind's builder, which a layer above the models registers (:func:`register`; the
package root connects ``fiberlab.tables``, so that the models never import the simulator). A table
built is written to the cache directory when there is one (a temporary file renamed into place:
workers racing to write the same table leave one whole file). Files are ``fl.save`` netCDF, their
checksums verified when read; a file that does not read as the table asked for is rebuilt over.
"""
from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from ..cache import Cache
from ..errors import FiberlabError

__all__ = ["register", "table", "set_cache_dir", "cache_dir", "ENVIRONMENT", "file_name"]

#: the environment variable naming the cache directory (unset: tables are kept in memory only)
ENVIRONMENT = "FIBERLAB_TABLE_CACHE"


@dataclass(frozen=True)
class _Kind:
    build: Callable          # (fiber, backend) -> table
    read: Callable           # (Dataset, where) -> table
    version: int             # the layout version: part of every key and file name


_KINDS: dict[str, _Kind] = {}
_MEMORY = Cache("model tables", 16)
_cache_dir: Path | None = None


def register(kind: str, build: Callable, read: Callable, version: int) -> None:
    """Name the builder and the reader of tables of ``kind`` (a layer that may simulate does)."""
    _KINDS[kind] = _Kind(build, read, int(version))


def set_cache_dir(path) -> None:
    """Keep tables in ``path`` (a directory that exists) as well as in memory; None: memory only
    (then ``$FIBERLAB_TABLE_CACHE`` decides)."""
    global _cache_dir
    if path is not None and not Path(path).is_dir():
        raise FiberlabError(f"table cache: {path} is not a directory")
    _cache_dir = None if path is None else Path(path)


def cache_dir() -> Path | None:
    """The cache directory in use, or None."""
    if _cache_dir is not None:
        return _cache_dir
    env = os.environ.get(ENVIRONMENT)
    if not env:
        return None
    if not Path(env).is_dir():
        raise FiberlabError(f"${ENVIRONMENT} = {env} is not a directory")
    return Path(env)


def file_name(kind: str, fiber, backend: str) -> str:
    """The cache file of a table: its kind, layout version and a digest of the exact fiber and backend."""
    k = _kind(kind)
    key = (kind, k.version, fiber.eta.hex(), fiber.beta.hex(), fiber.alpha.hex(),
           tuple(float(m).hex() for m in fiber.mu_a), fiber.microfacets, backend)
    # an elliptical fiber's aspect joins the key; a round fiber's file keeps the name it had before
    text = repr(key if fiber.is_round else key + (fiber.aspect.hex(),))
    return f"{kind}-v{k.version}-{hashlib.sha256(text.encode()).hexdigest()[:20]}.nc"


def _kind(kind: str) -> _Kind:
    if kind not in _KINDS:
        raise FiberlabError(f"no builder of {kind} tables is registered (import fiberlab to connect them)")
    return _KINDS[kind]


def table(kind: str, fiber, backend: str = "llvm"):
    """The table of ``kind`` for ``fiber`` (module docstring for where it comes from)."""
    k = _kind(kind)
    return _MEMORY.get((kind, k.version, fiber, backend), lambda: _load_or_build(kind, k, fiber, backend))


def _load_or_build(kind: str, k: _Kind, fiber, backend: str):
    from .. import io

    where = cache_dir()
    path = None if where is None else where / file_name(kind, fiber, backend)
    if path is not None and path.exists():
        try:
            tab = k.read(io.load(path), str(path))
            tab.check_fiber(fiber, str(path))
            return tab
        except FiberlabError:
            pass                              # damaged or stale: built again, written over below
    tab = k.build(fiber, backend)
    if path is not None:
        try:
            io.save(tab.to_dataset(), path, overwrite=True)
        except (FiberlabError, OSError):
            pass                              # a read-only or full cache directory costs the next run a build
    return tab
