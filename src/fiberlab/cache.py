"""The process-wide caches: what is built once per material and reused by the next model that needs
it (azimuthal tables, the sampler's tables, fiberlab2026's tables, the plugins' models, ...).

One mechanism. A :class:`Cache` (or a function wrapped by :func:`cached`) keeps its ``size`` most recently used values by key; a key is made
of frozen values — the frozen :class:`~fiberlab.Fiber` and the options that change what is built,
never floats split out of it by hand. :class:`DeviceCopies` keeps one table's arrays per Dr.Jit
type (a table built in NumPy is uploaded once per precision and backend). Both are thread-safe; a
value is built outside the lock, so a build that waits on Dr.Jit (and may run another task of its
thread pool meanwhile, docs/rendering.md) never holds it; when two threads build the same value the
second is kept and both are equal.

:func:`caches` lists every cache by name (``fiberlab.cache.clear()`` empties them all).
"""
from __future__ import annotations

import threading
from typing import Callable, Hashable

__all__ = ["Cache", "DeviceCopies", "cached", "caches", "clear"]

_ALL: dict[str, "Cache"] = {}
_ALL_LOCK = threading.Lock()


class Cache:
    """The ``size`` most recently used values by key, built on a miss by ``build()`` (module docstring)."""

    def __init__(self, name: str, size: int):
        self.name = str(name)
        self.size = int(size)
        self._values: dict = {}
        self._lock = threading.Lock()
        with _ALL_LOCK:
            _ALL[self.name] = self

    def get(self, key: Hashable, build: Callable[[], object]):
        with self._lock:
            value = self._values.pop(key, None)
            if value is not None:
                self._values[key] = value                 # most recently used last
                return value
        value = build()
        with self._lock:
            self._values[key] = value
            while len(self._values) > self.size:
                self._values.pop(next(iter(self._values)))
        return value

    def lookup(self, key: Hashable):
        """The value of ``key`` (now the most recently used), or None: a look without a build."""
        with self._lock:
            value = self._values.pop(key, None)
            if value is not None:
                self._values[key] = value
            return value

    def put(self, key: Hashable, value) -> None:
        """Keep ``value`` under ``key`` (most recently used)."""
        with self._lock:
            self._values.pop(key, None)
            self._values[key] = value
            while len(self._values) > self.size:
                self._values.pop(next(iter(self._values)))

    def clear(self) -> None:
        with self._lock:
            self._values.clear()

    def __len__(self) -> int:
        return len(self._values)

    def __repr__(self) -> str:
        return f"Cache({self.name!r}, {len(self)} of {self.size})"


class DeviceCopies:
    """One object's arrays on the device, per key (a Dr.Jit type, or a type and a layout), built
    on first use by the ``build`` given with the key and kept with the object."""

    def __init__(self):
        self._arrays: dict = {}
        self._lock = threading.Lock()

    def get(self, key: Hashable, build: Callable[[], object]):
        with self._lock:
            if key in self._arrays:
                return self._arrays[key]
        value = build()
        with self._lock:
            return self._arrays.setdefault(key, value)


def cached(name: str, size: int):
    """A function's results in a :class:`Cache` named ``name``, keyed on its (hashable, positional)
    arguments: for the builders whose arguments are exactly what they depend on."""
    def wrap(fn):
        store = Cache(name, size)

        def call(*args):
            return store.get(args, lambda: fn(*args))
        call.__name__, call.__qualname__, call.__doc__ = fn.__name__, fn.__qualname__, fn.__doc__
        call.__wrapped__, call.cache = fn, store
        return call
    return wrap


def caches() -> dict[str, Cache]:
    """Every process-wide cache by name."""
    with _ALL_LOCK:
        return dict(_ALL)


def clear() -> None:
    """Empty every process-wide cache."""
    for c in caches().values():
        c.clear()
