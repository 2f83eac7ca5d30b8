"""Storage shared by the tabulated lobes: a small LRU cache of built tables, and float32 pairs
packed into 64-bit words (two values that are always read together fetched by one gather: nonsep's
TRT table keeps a node's cone angle and width in one word)."""
from __future__ import annotations

import threading
from typing import Callable, Hashable

import drjit as dr
import numpy as np

__all__ = ["TableCache", "pack_float32_pairs", "unpack_float32_pair"]


class TableCache:
    """The ``size`` most recently used tables by key, built on a miss by ``build()``.

    Tables depend on a material and a few options only, so that models of the same material
    (nonsep and its d'Eon tail, repeated constructions, a plugin rebuilt on a parameter change)
    share them. Thread-safe; a table is built outside the lock (two threads may build the same
    one, the second is kept)."""

    def __init__(self, size: int):
        self.size = int(size)
        self._tables: dict = {}
        self._lock = threading.Lock()

    def get(self, key: Hashable, build: Callable[[], object]):
        with self._lock:
            table = self._tables.pop(key, None)
            if table is not None:
                self._tables[key] = table                 # most recently used last
                return table
        table = build()
        with self._lock:
            self._tables[key] = table
            while len(self._tables) > self.size:
                self._tables.pop(next(iter(self._tables)))
        return table


def pack_float32_pairs(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """uint64 words holding the float32 bits of ``lo`` (low half) and ``hi`` (high half): two table
    values fetched by one 64-bit gather (read back with :func:`unpack_float32_pair`)."""
    a = np.asarray(lo, dtype=np.float32).view(np.uint32).astype(np.uint64)
    b = np.asarray(hi, dtype=np.float32).view(np.uint32).astype(np.uint64)
    return a | (b << np.uint64(32))


def unpack_float32_pair(Float, word):
    """(lo, hi) as ``Float`` from gathered words of :func:`pack_float32_pairs`."""
    UInt = dr.uint32_array_t(Float)
    return dr.reinterpret_array(Float, UInt(word)), dr.reinterpret_array(Float, UInt(word >> 32))
