"""The parts a lobe of order p is made of, each behind a declared interface.

A lobe of the d'Eon family is S_p = M_p(theta_o; theta_cone, v) N_p(phi): a *longitudinal
geometry* (the cone angle theta_cone and variance v of M_p, as functions of what they depend on)
and an *azimuthal profile* N_p (d'Eon 2011's smooth-fiber attenuation A(p, h) spread by a wrapped
Gaussian of variance v_N). A model states its lobes as a table of :class:`Lobe` entries, one per
order 0 .. P + 1 (P + 1: the closed-form tail of the orders above P); the evaluator
(:mod:`fiberlab.models.lobe_sum`), the image path and the sampler (:mod:`fiberlab.sampling.
fixed_point`) talk to the parts through these interfaces only:

* :class:`LongitudinalGeometry`: ``cone_and_variance(theta_i, theta_o, phi)``, ``longitudinal(...)``
  (M_p), and ``depends_on``, the subset of {"phi", "theta_o"} its geometry is a function of besides
  theta_i. The sampler reads the last to decide how each order is drawn: theta_o first where the
  geometry depends on neither, the azimuth first where it depends on phi alone, by the paper's
  fixed-point iteration where it depends on theta_o (docs/sampling.md).
* :class:`AzimuthalProfile`: ``variance``, the v_N of its wrapped Gaussian (the sampler draws the
  azimuthal offset with it and tabulates its pdf with it; no part recomputes it from beta).

This module holds d'Eon 2011's own parts (:class:`DEonCone`, :class:`DEonAzimuth`); nonsep's
non-separable cones are in :mod:`fiberlab.models.nusselt_parts`, fiberlab2026's tallied ones in
its own module. A new part is any object with these attributes (a ``typing.Protocol`` is checked
structurally; nothing tests which class a part is).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import drjit as dr

from ..lobes.azimuthal import azimuthal_variance
from ..lobes.longitudinal import longitudinal_scattering

__all__ = ["LongitudinalGeometry", "AzimuthalProfile", "Lobe", "DEonCone", "DEonAzimuth", "FlatLongitudinal",
           "longitudinal_std", "cone_shift", "deon_lobes", "DEPENDENCIES"]

#: what a longitudinal geometry may depend on besides theta_i
DEPENDENCIES = frozenset({"phi", "theta_o"})


@runtime_checkable
class LongitudinalGeometry(Protocol):
    """The longitudinal function M_p of one order and its geometry (theta_cone, v)."""

    #: the variables besides theta_i that (theta_cone, v) depend on: a subset of DEPENDENCIES
    depends_on: frozenset

    def cone_and_variance(self, theta_i, theta_o, phi) -> tuple:
        """(theta_cone, v) at these angles (arrays or numbers; v > 0)."""

    def longitudinal(self, theta_i, theta_o, phi):
        """M_p(theta_o; theta_cone, v), a density in theta_o (int M cos theta_o dtheta_o = 1)."""


@runtime_checkable
class AzimuthalProfile(Protocol):
    """d'Eon 2011's azimuthal function N_p of one order: the smooth fiber's attenuation A(p, h)
    at Phi(p, h), spread by a wrapped Gaussian of variance ``variance`` (paper eq. 4)."""

    #: v_N, the variance of the wrapped Gaussian (radians^2)
    variance: float


@dataclass(frozen=True)
class Lobe:
    """One order's parts: what the evaluator, the image path and the sampler read of it."""

    order: int
    geometry: LongitudinalGeometry
    azimuthal: AzimuthalProfile


def longitudinal_std(p: int, eta: float, beta: float) -> float:
    """sqrt(v_p), d'Eon 2011's std of theta_o of order p: the paper's widths at h = 0, alpha = 0,
    theta = 0 with a per-interface tilt std beta/sqrt(2) (the exit angle changes by 2 per external
    reflection, eta - 1 per transmission and 2 eta per internal reflection), combined in quadrature
    (docs/deon2011.md)."""
    if p == 0:
        return math.sqrt(2.0) * beta
    return beta / math.sqrt(2.0) * math.sqrt(2.0 * (eta - 1.0) ** 2 + (p - 1) * (2.0 * eta) ** 2)


def cone_shift(p: int) -> float:
    """s_p: the lobe of order p peaks at theta_i + theta_o ~ s_p alpha (+2 R, -1 TT, -4 p >= 2)."""
    return {0: 2.0, 1: -1.0}.get(p, -4.0)


@dataclass(frozen=True)
class DEonCone:
    """d'Eon 2011's constant geometry of order p: cone -(theta_i - s_p alpha), width v_p.

    ``cos_from_incidence``: in float32 kernels, hand M the cone's cosine computed from theta_i's
    sine and cosine (which a kernel evaluating exit maps has anyway: a cosine less). The value
    differs from M's own cosine in the last bits, so each model keeps the form it was measured
    with (nonsep's table path uses it, deon2011 and fiberlab2026 do not)."""

    order: int
    eta: float
    beta: float
    alpha: float
    cos_from_incidence: bool = False
    depends_on: frozenset = frozenset()

    @property
    def variance(self) -> float:
        return longitudinal_std(self.order, self.eta, self.beta) ** 2

    def cone_and_variance(self, theta_i, theta_o, phi):
        return -(theta_i - cone_shift(self.order) * self.alpha), self.variance

    def longitudinal(self, theta_i, theta_o, phi):
        cone, v = self.cone_and_variance(theta_i, theta_o, phi)
        if self.cos_from_incidence and dr.is_jit_v(theta_i) and dr.is_jit_v(phi) \
                and dr.type_v(theta_i) == dr.VarType.Float32:
            # |cos(s alpha - theta_i)|: M takes the cosine of the cone folded back over the pole
            st, ct = dr.sincos(theta_i)
            s = cone_shift(self.order) * self.alpha
            return longitudinal_scattering(v, cone, theta_o, cos_cone=dr.abs(dr.fma(ct, math.cos(s), st * math.sin(s))))
        return longitudinal_scattering(v, cone, theta_o)


@dataclass(frozen=True)
class FlatLongitudinal:
    """M_p = 1 (not a density): a lobe reduced to its azimuthal factor. The best fit images N_p
    alone with it (:class:`fiberlab.analysis.bestfit.AzimuthalOnly`)."""

    depends_on: frozenset = frozenset()

    def cone_and_variance(self, theta_i, theta_o, phi):
        return -theta_i, 1.0

    def longitudinal(self, theta_i, theta_o, phi):
        return dr.zeros(type(theta_o), dr.width(theta_o)) + 1.0


@dataclass(frozen=True)
class DEonAzimuth:
    """d'Eon 2011's N_p with azimuthal roughness v_N = beta^2 / 2 for TT, 2 beta^2 for TRT and
    above (the paper's v_1,N and v_2,N); R has none (its smooth azimuth, 1/4 cos(phi/2) F)."""

    order: int
    beta: float

    @property
    def variance(self) -> float:
        return azimuthal_variance(self.order, self.beta)


def deon_lobes(fiber, max_order: int, cos_from_incidence: bool = False) -> dict[int, Lobe]:
    """d'Eon 2011's lobes of orders 0 .. max_order + 1 for ``fiber``: constant cones and widths,
    d'Eon's N_p."""
    return {p: Lobe(p, DEonCone(p, fiber.eta, fiber.beta, fiber.alpha, cos_from_incidence),
                    DEonAzimuth(p, fiber.beta))
            for p in range(max_order + 2)}
