"""nonsep's longitudinal geometry of R, TT and TRT (d'Eon, Marschner & Hanika 2014, §2.2-2.5) as lobe
parts (:class:`~fiberlab.models.lobe_parts.LongitudinalGeometry`).

The cone angle and width of R and TT depend on the azimuth phi through the offset h (R: h = -sin(phi/2);
TT: h from inverting Phi(1, h; eta'(theta_d)) = phi); TRT takes them at h = 0. They come from the
Nusselt-disk maps of :mod:`fiberlab.lobes.nusselt`. Two width variants: "derived" (the exact derivative
of the composed maps, the default) and "printed" (the formulas as read in the paper, which depend on
theta_d too); docs/nonseparable.md.

The derived geometry is taken at the specular theta_d = -theta_i, so that M_p(phi, .) stays a normalised
density in theta_o. In Dr.Jit kernels (``tables=True``) TT's h(phi) comes from a few Newton steps from a
tabulated guess (:class:`~fiberlab.lobes.nusselt.TTInverse`) and TRT's geometry from a table in theta_i
(:class:`TRTGeometry`); with ``cone_cosine=True`` R and TT also hand M their cone's cosine from the exit
map (float32; a cosine less). Each option changes the last bits only; the reference is the exact map.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import drjit as dr
import numpy as np

from ..cache import DeviceCopies, cached
from .. import backend as _backend
from ..jit_inputs import aligned
from ..lobes.longitudinal import longitudinal_scattering
from ..lobes.nusselt import TTInverse, cone_angle, cone_angle_and_cosine, h_from_phi_r, lobe_geometry, variance_derived
from ..lobes.tables import pack_float32_pairs, uniform_cell, unpack_float32_pair

__all__ = ["NusseltCone", "TRTGeometry", "trt_geometry", "V_MIN", "TRT_GEOMETRY_NODES"]

#: floor on a lobe variance: at h = +-1 both width variants give v = 0 exactly (a delta in theta_o);
#: the floor keeps M finite there, far below any width the simulator can resolve
V_MIN = 1e-8

#: the derived geometry of TRT (a function of theta_i alone: h = 0, theta_o = -theta_i), tabulated
#: per material for the table path on TRT_GEOMETRY_NODES nodes in theta_i
TRT_GEOMETRY_NODES = 4097


class TRTGeometry:
    """(theta_cone, sqrt v) of the derived-width TRT lobe (paper §2.5: h = 0) as a function of
    theta_i, from the exact maps (:func:`~fiberlab.lobes.nusselt.lobe_geometry`, float64), read
    linearly from a table of TRT_GEOMETRY_NODES nodes (32 kB, cache-resident; each node holds the
    float32 pair in one 64-bit word). It replaces ~240 operations per evaluation of the exact maps.
    Interpolation error (tests/test_nonseparable.py): cone <= 1e-4 rad and
    sqrt v <= 0.3 % relative except within ~0.01 rad of a theta_i where the TRT exit switches to
    total internal reflection (the maps jump there; ~0.1 % of theta_i for tilted scales)."""

    def __init__(self, eta: float, alpha: float, beta: float):
        t = np.linspace(-0.5 * math.pi, 0.5 * math.pi, TRT_GEOMETRY_NODES)
        F64 = _backend.arrays("llvm").Float64
        ti = aligned(F64, t)
        cone, v = lobe_geometry(2, ti, -ti, 0.0 * ti, eta=eta, alpha=alpha, beta=beta, widths="derived")
        cone = np.asarray(cone + 0.0 * ti, dtype=np.float64)
        std = np.sqrt(np.maximum(np.asarray(v + 0.0 * ti, dtype=np.float64), V_MIN))
        self.words = pack_float32_pairs(cone, std)
        self._device = DeviceCopies()

    def lookup(self, theta_i):
        """(theta_cone, v) at theta_i."""
        Float = type(theta_i)
        Store = dr.uint64_array_t(Float)

        def build():
            data = Store(self.words)
            dr.eval(data)
            return data
        data = self._device.get(Store, build)
        i, f = uniform_cell(theta_i, -0.5 * math.pi, 0.5 * math.pi, TRT_GEOMETRY_NODES)
        c0, s0 = unpack_float32_pair(Float, dr.gather(Store, data, i))
        c1, s1 = unpack_float32_pair(Float, dr.gather(Store, data, i + 1))
        std = dr.lerp(s0, s1, f)
        return dr.lerp(c0, c1, f), dr.maximum(std * std, V_MIN)


@cached("TRT geometry tables", 32)
def trt_geometry(eta: float, alpha: float, beta: float) -> TRTGeometry:
    """The :class:`TRTGeometry` of a material (built once, shared)."""
    return TRTGeometry(eta, alpha, beta)


def _is_f32_kernel(theta_i, phi) -> bool:
    return dr.is_jit_v(theta_i) and dr.is_jit_v(phi) and dr.type_v(theta_i) == dr.VarType.Float32


@dataclass(frozen=True)
class NusseltCone:
    """The geometry of R (order 0), TT (1) or TRT (2) from the Nusselt-disk maps (module docstring).

    ``tables``: TT's h(phi) by :class:`~fiberlab.lobes.nusselt.TTInverse` and TRT's geometry from
    :class:`TRTGeometry` in Dr.Jit kernels (the derived widths); ``cone_cosine``: R and TT pass
    their cone's cosine to M in float32 kernels (the derived widths)."""

    order: int
    eta: float
    beta: float
    alpha: float
    widths: str = "derived"
    tables: bool = True
    cone_cosine: bool = False
    tt_inverse: TTInverse | None = field(default=None, compare=False)

    @property
    def depends_on(self) -> frozenset:
        if self.widths == "derived":
            return frozenset() if self.order == 2 else frozenset({"phi"})
        return frozenset({"theta_o"}) if self.order == 2 else frozenset({"phi", "theta_o"})

    def cone_and_variance(self, theta_i, theta_o, phi):
        p = self.order
        # R's width is linearised at alpha = 0 (the paper's §2.3), TT's and TRT's at the actual tilt:
        # what the simulator favours (docs/nonseparable.md). The derived geometry (TT's h(phi), via
        # eta'(theta_d)) is taken at the specular theta_d = -theta_i; the printed keeps the paper's theta_d.
        if self.widths == "derived":
            theta_o = -theta_i
            if p == 1 and self.tables and dr.is_jit_v(theta_i) and dr.is_jit_v(phi):
                # h at the specular theta_d = -theta_i, passed as theta_i: eta'(theta_d) and
                # |cos theta_d| are even (Dr.Jit's sin is odd and its cos even to the bit), and theta_i's
                # sin and cos are shared with the cone's incident direction in the same kernel
                h = self.tt_inverse.h(phi, theta_i)
                cone = cone_angle(1, theta_i, h, self.alpha, self.eta)
                v = variance_derived(1, theta_i, h, self.alpha, self.eta, self.beta)
                return cone, dr.maximum(v, V_MIN)
            if p == 2 and self.tables and dr.is_jit_v(theta_i) and dr.type_v(theta_i) == dr.VarType.Float32:
                return trt_geometry(self.eta, self.alpha, self.beta).lookup(theta_i)
        cone, v = lobe_geometry(p, theta_i, theta_o, phi, eta=self.eta, alpha=self.alpha, beta=self.beta,
                                widths=self.widths, width_alpha=0.0 if p == 0 else None)
        return cone, dr.maximum(v, V_MIN)

    def longitudinal(self, theta_i, theta_o, phi):
        if self.order <= 1 and self.cone_cosine and self.widths == "derived" and _is_f32_kernel(theta_i, phi):
            cone, cos_cone, v = self._cone_with_cosine(theta_i, phi)
            return longitudinal_scattering(v, cone, theta_o, cos_cone=cos_cone)
        cone, v = self.cone_and_variance(theta_i, theta_o, phi)
        return longitudinal_scattering(v, cone, theta_o)

    def _cone_with_cosine(self, theta_i, phi):
        """(theta_cone, cos theta_cone, v) of R or TT at the derived widths: the same (theta_cone, v)
        as :meth:`cone_and_variance`, the cosine sqrt(1 - x_p^2) from the exit map."""
        if self.order == 0:
            h = h_from_phi_r(phi)
            cone, cos_cone = cone_angle_and_cosine(0, theta_i, h, self.alpha, self.eta)
            v = variance_derived(0, theta_i, h, 0.0, self.eta, self.beta)
        else:
            h = self.tt_inverse.h(phi, theta_i)       # (theta_i for -theta_i: see cone_and_variance)
            cone, cos_cone = cone_angle_and_cosine(1, theta_i, h, self.alpha, self.eta)
            v = variance_derived(1, theta_i, h, self.alpha, self.eta, self.beta)
        return cone, cos_cone, dr.maximum(v, V_MIN)
