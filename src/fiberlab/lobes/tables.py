"""Reading the tabulated lobes: the cell of a uniform table a lookup falls in (one rule for every
table the kernels read linearly), and float32 pairs packed into 64-bit words (two values that are
always read together fetched by one gather: nonsep's TRT table keeps a node's cone angle and width
in one word). The tables themselves are cached by :mod:`fiberlab.cache`."""
from __future__ import annotations

import drjit as dr
import numpy as np

__all__ = ["cell", "uniform_cell", "pack_float32_pairs", "unpack_float32_pair"]


def cell(t, n: int):
    """(node j as UInt32, fraction f) of a position ``t`` in node units on a table of ``n`` nodes:
    j = clip(floor(t), 0, n - 2) and f = t - j, so that the read is (1 - f) v_j + f v_{j+1} (f
    leaves [0, 1] only where t does: callers that clamp do so in t)."""
    j = dr.clip(dr.floor(t), 0.0, n - 2.0)
    return dr.uint32_array_t(type(t))(j), t - j


def uniform_cell(x, lo: float, hi: float, n: int):
    """:func:`cell` of ``x`` clamped to [lo, hi] on ``n`` nodes spanning it uniformly."""
    return cell((dr.clip(x, lo, hi) - lo) * ((n - 1) / (hi - lo)), n)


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
