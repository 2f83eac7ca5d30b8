"""One interaction of light with the rough, tilted surface of a fiber, as the simulator models it.

The building blocks of a microfacet fiber model (docs/huang2022.md): the shading frame at a point of
the unit circle (the macro normal rotated by the scale tilt alpha toward +x, as in
``simulator/tracer.py``), a microfacet normal from sampled slopes, the reflected and refracted
directions, the half vectors that invert them, their Jacobians, and the density per solid angle of
the scattered direction of one photon (Walter, Marschner, Li & Torrance 2007, eqs. 13-21, with
Smith's separable G = G1(i) G1(o)).

Vectors are tuples (x, y, z) of Dr.Jit arrays in the fiber frame (axis +x); points of the unit
cross-section are (cos g, sin g) in (y, z) and their outward macro normal is (0, cos g, sin g).
``inside`` (a Python bool, fixed when a kernel is traced) says on which side the light arrives:
inside the fiber the shading frame is flipped so that n_s faces the incident light.
"""
from __future__ import annotations

import drjit as dr

from ..microfacets import ndf, sample_slope, sample_visible, smith_g1
from ..optics import fresnel_dielectric
from ..special import TINY_DENOMINATOR

__all__ = ["dot", "normalize", "shading_frame", "facet_normal", "reflect", "refract",
           "half_vector_reflection", "half_vector_refraction", "jacobian_reflection", "jacobian_refraction",
           "facet_weight", "surface_event", "scattered_density", "sample_facet", "sample_visible_facet"]


def dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def normalize(v):
    inv = dr.rsqrt(dr.maximum(dot(v, v), TINY_DENOMINATOR))
    return (v[0] * inv, v[1] * inv, v[2] * inv)


def shading_frame(cos_g, sin_g, sin_a, cos_a, inside: bool):
    """(n_s, t_axis, t_around) at the point (cos g, sin g): n_s = (sin a, cos a cos g, cos a sin g)
    (negated inside), t_axis its tangent in the plane of the fiber axis, t_around the tangent around
    the fiber (the simulator's frame, so that slopes mean the same in both)."""
    s = -1.0 if inside else 1.0
    ns = (s * sin_a + 0.0 * cos_g, s * cos_a * cos_g, s * cos_a * sin_g)
    t1 = (s * cos_a + 0.0 * cos_g, -s * sin_a * cos_g, -s * sin_a * sin_g)
    t2 = (0.0 * cos_g, -sin_g, cos_g)
    return ns, t1, t2


def facet_normal(frame, sx, sy):
    """The unit microfacet normal with slopes (sx, sy) in the shading frame."""
    ns, t1, t2 = frame
    return normalize(tuple(ns[k] + sx * t1[k] + sy * t2[k] for k in range(3)))


def sample_facet(frame, u1, u2, beta, distribution):
    """A microfacet normal with density D(m) |m.n_s| (microfacets.sample_slope)."""
    sx, sy = sample_slope(u1, u2, beta, distribution)
    return facet_normal(frame, sx, sy)


def sample_visible_facet(frame, i, u1, u2, beta, distribution):
    """A microfacet normal visible from i (i.n_s > 0), with density
    microfacets.visible_density(i.n_s, i.m, m.n_s): i in the shading frame, microfacets.sample_visible,
    and back."""
    ns, t1, t2 = frame
    mx, my, mz = sample_visible((dot(i, t1), dot(i, t2), dot(i, ns)), u1, u2, beta, distribution)
    return tuple(mx * t1[k] + my * t2[k] + mz * ns[k] for k in range(3))


def reflect(i, m):
    """Mirror direction of i (pointing away from the surface) about m."""
    c2 = 2.0 * dot(i, m)
    return tuple(c2 * m[k] - i[k] for k in range(3))


def refract(i, m, eta_io):
    """(o, ok): the direction refracted through a facet m (i.m > 0) with eta_io = eta_i / eta_o;
    ok is False under total internal reflection (Walter eq. 40)."""
    c = dot(i, m)
    rad = 1.0 + eta_io * eta_io * (c * c - 1.0)
    k = eta_io * c - dr.sqrt(dr.maximum(rad, 0.0))
    o = normalize(tuple(k * m[j] - eta_io * i[j] for j in range(3)))
    return o, (rad >= 0.0) & (c > 0.0)


def half_vector_reflection(i, o):
    return normalize(tuple(i[k] + o[k] for k in range(3)))


def half_vector_refraction(i, o, eta_i: float, eta_o):
    """The facet normal that refracts i into o (Walter eq. 16), oriented toward i's side when the
    pair is a refraction at all: m = sign(eta_i - eta_o) (eta_i i + eta_o o) / |...|."""
    h = normalize(tuple(eta_i * i[k] + eta_o * o[k] for k in range(3)))
    s = dr.select(eta_i > eta_o, 1.0, -1.0)
    return tuple(s * h[k] for k in range(3))


def jacobian_reflection(o, m):
    """d omega_m / d omega_o of reflection: 1 / (4 |o.m|) (Walter eq. 14)."""
    return 1.0 / dr.maximum(4.0 * dr.abs(dot(o, m)), TINY_DENOMINATOR)


def jacobian_refraction(i, o, m, eta_i, eta_o):
    """d omega_m / d omega_o of refraction: eta_o^2 |o.m| / (eta_i i.m + eta_o o.m)^2 (Walter eq. 17)."""
    den = eta_i * dot(i, m) + eta_o * dot(o, m)
    return eta_o * eta_o * dr.abs(dot(o, m)) / dr.maximum(den * den, TINY_DENOMINATOR)


def facet_weight(i_dot_m, cos_in, cos_m, beta, distribution, g1_in=None):
    """|i.m| G1(i) / (|i.n_s| |m.n_s|) for m drawn with density D(m)|m.n_s|: expectation 1 over m
    (the Smith normalisation); the simulator's importance weight of a facet (0 where i.m <= 0).
    ``g1_in``: G1(i) where the caller has it already (a path's interface serves two events)."""
    g1 = smith_g1(cos_in, beta, distribution) if g1_in is None else g1_in
    return dr.maximum(i_dot_m, 0.0) * g1 / dr.maximum(cos_in * cos_m, TINY_DENOMINATOR)


def surface_event(weight, i_dot_m, eta_io, cos_on, beta, distribution, transmitted: bool = False, ok=True):
    """``weight`` (a facet's, :func:`facet_weight`, times what came before) carried through one
    event at that facet: reflection, weight F(i.m; eta_io) G1(o), or transmission, weight
    (1 - F) G1(-o), each G1 zero where o leaves on the wrong side of the shading normal
    (``cos_on`` = o.n_s; ``ok``: the refraction exists)."""
    if transmitted:
        return weight * (1.0 - fresnel_dielectric(i_dot_m, eta_io)) * dr.select(
            ok & (cos_on < 0.0), smith_g1(-cos_on, beta, distribution), 0.0)
    return weight * fresnel_dielectric(i_dot_m, eta_io) * dr.select(cos_on > 0.0, smith_g1(cos_on, beta, distribution), 0.0)


def scattered_density(cos_in, cos_on_abs, i_dot_m, cos_m, beta, distribution, event_probability, jacobian,
                      g1_in=None):
    """Density per solid angle of the direction a photon leaves a rough facet with: the Walter BSDF
    times |o.n_s|, D(m) |i.m| G1(i) G1(o) P(event) J / |i.n_s|, with J = d omega_m / d omega_o and
    P(event) the Fresnel factor of the chosen event (F or 1 - F); ``g1_in`` as in facet_weight."""
    g1 = smith_g1(cos_in, beta, distribution) if g1_in is None else g1_in
    g = g1 * smith_g1(cos_on_abs, beta, distribution)
    d = ndf(cos_m, beta, distribution)
    return d * dr.maximum(i_dot_m, 0.0) * g * event_probability * jacobian / dr.maximum(cos_in, TINY_DENOMINATOR)
