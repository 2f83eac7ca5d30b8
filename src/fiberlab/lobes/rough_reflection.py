"""The R lobe of a rough, tilted-scale dielectric cylinder: single reflection, integrated over the
offset h, as the simulator traces it (docs/fiberlab2026.md §1.2).

A ray entering the beam at offset h meets the surface at the point (cos g, sin g) of the unit
cross-section, g = -asin h (``simulator/tracer.py``); its shading normal n_s(g) is the macro normal
tilted by alpha toward +x, and one reflection off a microfacet of the distribution (Beckmann or GGX,
width beta) sends it to w_o with the density of :func:`~fiberlab.lobes.rough_interface.scattered_density`
(D |i.m| G1(i) G1(o) F J / |i.n_s|, the facet m the half vector of (w_i, w_o)). The beam's power is
uniform in h over [-1, 1], so

    S_R(w_i, w_o) = 1/2 int density(g) cos g dg,      g over the arc where the path counts,

that arc being where the simulator keeps the path: lit (|g| <= pi/2), the scale not back-facing
(i.n_s > 0), and w_o on the front of the scale (o.n_s > 0) and leaving the macro surface outward.
Both conditions are arcs: |g| <= a(theta_i) and |g - phi| <= a(theta_o) with
a(theta) = min(pi/2, acos(-tan alpha tan theta)), and their intersection is one interval.

The half vector m is fixed by (w_i, w_o); D(m.n_s(g)) peaks where n_s(g) comes closest to m, at
the half vector's azimuth g_m, with a width in g of about beta sqrt(cos^3 theta_m0 / (cos theta_h cos alpha))
(the curvature of tan^2 theta_m there). :func:`rough_reflection` integrates by Gauss-Legendre in
u = atan((g - g_m) / s) over the clipped interval: nodes dense at the peak, spaced in units of its
width s, and reaching the far, slowly varying tail with a few nodes (a Cauchy-shaped map: the
Beckmann and GGX peaks fall faster than it). F(i.m) is constant along the arc.
"""
from __future__ import annotations

import math

import drjit as dr

from ..optics import fresnel_dielectric
from ..special import TINY_DENOMINATOR, gauss_legendre
from .rough_interface import dot, half_vector_reflection, jacobian_reflection, scattered_density

__all__ = ["DEFAULT_NODES", "PEAK_WIDTH_SCALE", "reflection_arc", "rough_reflection"]

#: Gauss-Legendre nodes of the eval path (docs/fiberlab2026.md §2.5: node count vs error)
DEFAULT_NODES = 6
#: the map's width s in units of the peak's Gaussian width estimate (measured, §2.5)
PEAK_WIDTH_SCALE = 1.0


def _half_width(tan_alpha, theta):
    """a(theta) = min(pi/2, acos(-tan alpha tan theta)): the half-width of the arc of g where the
    tilted scale faces a direction of inclination theta (0 where it faces it nowhere)."""
    x = dr.clip(-tan_alpha * dr.tan(theta), -1.0, 1.0)
    return dr.minimum(dr.acos(x), 0.5 * math.pi)


def reflection_arc(theta_i, theta_o, phi, alpha: float):
    """(lo, hi) of the arc of g on which a reflection from w_i to w_o is counted (module
    docstring); hi <= lo where there is none. phi in [-pi, pi]."""
    t = math.tan(alpha)
    a = _half_width(t, theta_i)
    b = _half_width(t, theta_o)
    return dr.maximum(-a, phi - b), dr.minimum(a, phi + b)


def rough_reflection(theta_i, theta_o, phi, eta: float, beta: float, alpha: float,
                     distribution: str = "beckmann", nodes: int = DEFAULT_NODES,
                     width_scale: float = PEAK_WIDTH_SCALE):
    """S_R(theta_i, theta_o, phi) per steradian (the simulator's R lobe, module docstring) by an
    ``nodes``-point Gauss-Legendre rule in u = atan((g - g_m) / s) over the arc of
    :func:`reflection_arc`. Dr.Jit arrays (any precision); phi is wrapped to [-pi, pi)."""
    Float = type(theta_i) if dr.is_jit_v(theta_i) else type(phi)
    theta_i, theta_o, phi = Float(theta_i), Float(theta_o), Float(phi)
    phi = phi - dr.two_pi * dr.floor((phi + dr.pi) * dr.inv_two_pi)
    sin_a, cos_a = math.sin(alpha), math.cos(alpha)
    st_i, ct_i = dr.sincos(theta_i)
    st_o, ct_o = dr.sincos(theta_o)
    sp, cp = dr.sincos(phi)
    wi = (st_i, ct_i, 0.0 * st_i)
    wo = (st_o, ct_o * cp, ct_o * sp)
    m = half_vector_reflection(wi, wo)
    i_m = dot(wi, m)
    fresnel = fresnel_dielectric(i_m, eta)
    jac = jacobian_reflection(wo, m)
    # the peak: n_s(g).m = sin a m_x + cos a rho cos(g - g_m), rho = |m_yz|
    rho = dr.sqrt(dr.maximum(m[1] * m[1] + m[2] * m[2], 0.0))
    g_m = dr.atan2(m[2], m[1])
    lo, hi = reflection_arc(theta_i, theta_o, phi, alpha)
    valid = hi > lo
    mid = 0.5 * (lo + hi)
    d = g_m - mid
    g_m = mid + (d - dr.two_pi * dr.floor((d + dr.pi) * dr.inv_two_pi))     # the copy nearest the arc
    curv = rho * cos_a                                                          # -d^2 (n_s.m) / dg^2
    c0 = dr.clip(sin_a * m[0] + curv, 1e-6, 1.0)                                # cos theta_m at the peak
    s = width_scale * beta * dr.sqrt(c0 * c0 * c0 / dr.maximum(curv, TINY_DENOMINATOR))
    s = dr.clip(s, 1e-7, math.pi)
    u_lo = dr.atan((lo - g_m) / s)
    u_hi = dr.atan((hi - g_m) / s)
    half = 0.5 * dr.maximum(u_hi - u_lo, 0.0)
    centre = 0.5 * (u_hi + u_lo)
    xs, ws = gauss_legendre(int(nodes))
    total = dr.zeros(Float, dr.width(theta_i) if dr.width(theta_i) > 1 else dr.width(phi))
    for x, w in zip(xs, ws):
        u = centre + float(x) * half
        tu = dr.tan(u)
        g = g_m + s * tu
        sg, cg = dr.sincos(g)
        ns = (sin_a + 0.0 * cg, cos_a * cg, cos_a * sg)
        cos_in = dot(wi, ns)
        cos_on = dot(wo, ns)
        cos_m = dot(m, ns)
        dens = scattered_density(cos_in, cos_on, i_m, cos_m, beta, distribution, fresnel, jac)
        total += (float(w) * s) * (1.0 + tu * tu) * dr.maximum(cg, 0.0) * dens
    return dr.select(valid, 0.5 * half * total, 0.0)
