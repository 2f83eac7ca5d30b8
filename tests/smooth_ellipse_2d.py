"""An independent reference for the smooth elliptical fiber at alpha = 0: the cross-section problem
in 2-D, with Bravais' effective indices, traced deterministically in float64 NumPy.

A smooth fiber without tilted scales keeps the axial component of every direction (x), so a path
stays in the cone theta_o = -theta_i and its cross-section is a 2-D ray problem: the projected
direction refracts by Snell's law with Bravais' index eta' = sqrt(eta^2 - sin^2 theta_i) / cos theta_i,
the s-polarised reflectance is the 2-D Fresnel factor with eta' and the p-polarised one with
eta'' = eta^2 / eta' (both at the 2-D angles), and a 2-D chord l is a 3-D path of l / cos theta_t
(sin theta_t = sin theta_i / eta). Nothing here is the simulator's: no microfacets, no random
numbers, no Dr.Jit — each impact offset h of a midpoint rule is followed down its chain of internal
reflections with its exact Fresnel weights, in the ellipse's own coordinates (y, z), not the
tracer's scaled circle.
"""
from __future__ import annotations

import math

import numpy as np


def _fresnel_2d(cos_out, cos_in_side, eta_s, eta_p):
    """Unpolarised reflectance of a 2-D interface between the outside (angle with cosine
    ``cos_out``) and the inside (``cos_in_side``), with Bravais' indices; 1 where there is no
    transmitted angle (``cos_in_side`` NaN)."""
    rs = (cos_out - eta_s * cos_in_side) / (cos_out + eta_s * cos_in_side)
    rp = (eta_p * cos_out - cos_in_side) / (eta_p * cos_out + cos_in_side)
    return np.where(np.isnan(cos_in_side), 1.0, 0.5 * (rs * rs + rp * rp))


def _normal(y, z, aspect):
    n = np.stack([y, z / aspect ** 2])
    return n / np.linalg.norm(n, axis=0)


def _next_hit(y, z, dy, dz, aspect):
    """The far intersection of the chord from (y, z) on the ellipse along (dy, dz) (2-D, any length)."""
    A = dy * dy + dz * dz / aspect ** 2
    B = 2.0 * (y * dy + z * dz / aspect ** 2)
    t = -B / A
    return y + t * dy, z + t * dz, t * np.hypot(dy, dz)


def trace(eta: float, theta_i: float, aspect: float, phi_i: float, mu_a=(0.0,), n_h: int = 200_000,
          max_order: int = 60, n_phi: int = 36):
    """Energies {p: (len(mu_a),)} of orders p = 0 .. 3 and p >= 4 together (key 4), and their
    histograms {p: (len(mu_a), n_phi)} over phi = phi_o - phi_i in [-pi, pi), as fractions of the
    intercepted power, for the smooth elliptical fiber lit at (theta_i, phi_i)."""
    mu = np.asarray(mu_a, dtype=np.float64)
    eta_s = math.sqrt(eta * eta - math.sin(theta_i) ** 2) / math.cos(theta_i)
    eta_p = eta * eta / eta_s
    cos_tt = math.sqrt(1.0 - (math.sin(theta_i) / eta) ** 2)
    u = np.array([math.cos(phi_i), math.sin(phi_i)])              # toward the light
    v = np.array([-u[1], u[0]])
    half_width = math.sqrt(v[0] ** 2 + (aspect * v[1]) ** 2)
    s = (np.arange(n_h) + 0.5) / n_h * 2.0 * half_width - half_width
    # entry: the near root of (s v + tau u) on the ellipse
    A = u[0] ** 2 + u[1] ** 2 / aspect ** 2
    B = 2.0 * s * (v[0] * u[0] + v[1] * u[1] / aspect ** 2)
    C = s * s * (v[0] ** 2 + v[1] ** 2 / aspect ** 2) - 1.0
    tau = (-B + np.sqrt(np.maximum(B * B - 4 * A * C, 0.0))) / (2 * A)
    y, z = s * v[0] + tau * u[0], s * v[1] + tau * u[1]
    d = -np.repeat(u[:, None], n_h, axis=1)                      # 2-D propagation direction (unit)

    energy = {p: np.zeros(mu.size) for p in range(5)}
    hist = {p: np.zeros((mu.size, n_phi)) for p in range(5)}

    def tally(p, weight, ey, ez):
        phi = np.arctan2(ez, ey) - phi_i
        phi = (phi + math.pi) % (2.0 * math.pi) - math.pi
        k = np.clip(np.floor((phi / (2.0 * math.pi) + 0.5) * n_phi).astype(int), 0, n_phi - 1)
        q = min(p, 4)
        for c in range(mu.size):
            energy[q][c] += weight[c].sum() / n_h
            hist[q][c] += np.bincount(k, weights=weight[c], minlength=n_phi) / n_h

    # outside -> inside at the entry
    n = _normal(y, z, aspect)
    cos_o = -(d * n).sum(axis=0)                                 # > 0
    tangent = np.stack([-n[1], n[0]])
    sin_o = (d * tangent).sum(axis=0)                            # d = -cos_o n + sin_o tangent
    F = _fresnel_2d(cos_o, np.sqrt(1.0 - (sin_o / eta_s) ** 2), eta_s, eta_p)
    r = d + 2.0 * cos_o * n
    tally(0, np.broadcast_to(F, (mu.size, n_h)), r[0], r[1])
    sin_t = sin_o / eta_s
    cos_t = np.sqrt(1.0 - sin_t ** 2)
    d = -cos_t * n + sin_t * tangent
    w = np.broadcast_to(1.0 - F, (mu.size, n_h)).copy()
    for p in range(1, max_order + 1):
        y, z, length = _next_hit(y, z, d[0], d[1], aspect)
        w *= np.exp(-mu[:, None] * length / cos_tt)
        n = _normal(y, z, aspect)
        tangent = np.stack([-n[1], n[0]])
        cos_in = (d * n).sum(axis=0)                             # d = cos_in n + sin_in tangent
        sin_in = (d * tangent).sum(axis=0)
        sin_out = sin_in * eta_s
        tir = np.abs(sin_out) >= 1.0
        cos_out = np.sqrt(np.maximum(1.0 - sin_out ** 2, 0.0))
        F = np.where(tir, 1.0, _fresnel_2d(cos_out, np.where(tir, np.nan, cos_in), eta_s, eta_p))
        e = cos_out * n + np.clip(sin_out, -1, 1) * tangent      # refracted out
        tally(p, w * (1.0 - F), e[0], e[1])
        w *= F
        d = d - 2.0 * cos_in * n                                 # reflected in
    return energy, hist
