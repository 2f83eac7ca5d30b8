"""The first two moments of theta_o under d'Eon's longitudinal function, and their inverse.

For M(v, theta_cone, theta_o) (:func:`~fiberlab.lobes.longitudinal.longitudinal_scattering`, with
int M cos theta_o dtheta_o = 1) the power-weighted mean and standard deviation of theta_o,

    mean = int theta_o M cos theta_o dtheta_o,   std^2 = int (theta_o - mean)^2 M cos theta_o dtheta_o,

are tabulated once on a grid of cones and widths (:func:`moment_table`), and
:func:`geometry_from_moments` returns the (theta_cone, v) whose moments are nearest to measured ones
(a lobe's profile tallied by the simulator: fiberlab2026's fitted TRT geometry). Below
NARROW_STD the moments are (theta_cone, sqrt v) to better than 1 % and are taken as such.
"""
from __future__ import annotations

import math

import numpy as np

from .. import backend as _backend
from ..cache import cached
from ..jit_inputs import aligned
from .longitudinal import longitudinal_scattering

__all__ = ["moment_table", "geometry_from_moments", "NARROW_STD"]

#: below this std (radians) the moments are the geometry itself (cone, sqrt v)
NARROW_STD = 0.05
_CONES = 241
_LOG_V = (math.log(NARROW_STD ** 2 * 0.5), math.log(4.0), 96)
#: theta_o points of the midpoint rule: against 2048 points the moments move by <= 4.5e-4 of the std
#: (far below the grid's cone step, 0.013 rad), and the table costs 1 s of CPU instead of 29 s
_THETA = 1024


@cached("longitudinal moment table", 1)
def moment_table():
    """(cone, v, mean, std): flat float64 arrays over the grid of cones in [-pi/2, pi/2] and v
    log-spaced from (NARROW_STD^2 / 2) to 4, by the midpoint rule on _THETA points of theta_o."""
    F64 = _backend.arrays("llvm").Float64
    cones = np.linspace(-0.5 * math.pi, 0.5 * math.pi, _CONES)
    vs = np.exp(np.linspace(*_LOG_V))
    C, V = np.meshgrid(cones, vs, indexing="ij")
    edges = np.linspace(-0.5 * math.pi, 0.5 * math.pi, _THETA + 1)
    t = 0.5 * (edges[1:] + edges[:-1])
    w = np.diff(np.sin(edges))                       # int cos theta dtheta over each cell
    n = C.size
    m = np.asarray(longitudinal_scattering(aligned(F64, np.repeat(V.ravel(), _THETA)),
                                           aligned(F64, np.repeat(C.ravel(), _THETA)),
                                           aligned(F64, np.tile(t, n))), dtype=np.float64).reshape(n, _THETA)
    p = m * w[None, :]
    p /= p.sum(axis=1, keepdims=True)
    mean = p @ t
    std = np.sqrt(np.maximum(p @ (t * t) - mean * mean, 0.0))
    return C.ravel(), V.ravel(), mean, std


def geometry_from_moments(mean, std):
    """(theta_cone, v) of d'Eon's M whose theta_o moments are nearest to (mean, std) (arrays of equal
    shape; nearest on :func:`moment_table` in both moments relative to the std asked for; narrow
    lobes: (mean, std^2))."""
    mean = np.asarray(mean, dtype=np.float64)
    std = np.maximum(np.asarray(std, dtype=np.float64), 1e-6)
    cone, v = mean.copy(), std * std
    wide = std >= NARROW_STD
    if np.any(wide):
        C, V, M, S = moment_table()
        q_m, q_s = mean[wide], std[wide]
        best = np.empty(q_m.size, dtype=np.int64)
        for i in range(q_m.size):
            best[i] = np.argmin((M - q_m[i]) ** 2 + (S - q_s[i]) ** 2)
        cone[wide], v[wide] = C[best], V[best]
    return cone, v
