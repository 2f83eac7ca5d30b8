"""The geometry of the fiber's elliptical cross-section, shared by the simulator and the models
(docs/elliptical.md §2).

The cross-section is the ellipse y^2 + z^2 / a^2 = 1 of the fiber frame (major semi-axis 1 along
+y, minor semi-axis a = ``aspect`` along +z). Light whose direction projects onto the cross-section
plane along (cos phi, sin phi) sees it over the half-width W(phi) = (sin^2 phi + a^2 cos^2 phi)^(1/2).

:class:`RotatedEllipse` is the cross-section seen from a frame turned by phi_i about the fiber's
axis (the light's azimuth from the major axis), where the light comes from +y as it does on the
circle: a point there is parametrised by its outward normal n = (cos g, sin g), g the angle a round
fiber's models call the entry angle. Every formula is the quadratic form's: with Q the form of the
turned ellipse (P.Q P = 1), the point of normal n is Q^-1 n / (n.Q^-1 n)^(1/2), the normal of a
point P is Q P / |Q P|, the radius of curvature there a^2 / (n.Q^-1 n)^(3/2), and a chord from P
along d ends at P + t d with t = -2 P.Q d / d.Q d. :class:`Circle` is the same interface for the
round fiber, where Q is the identity and every method is the circle's formula.
"""
from __future__ import annotations

import math

import drjit as dr

from .special import TINY_DENOMINATOR

__all__ = ["projected_width", "mean_projected_width", "Circle", "RotatedEllipse"]

#: floor on the squared cross-section length of a direction d.Q d (a path along the axis has none)
MIN_CROSS_SECTION2 = 1e-12


def projected_width(sin_phi, cos_phi, aspect2):
    """The half-width W = (sin^2 phi + aspect^2 cos^2 phi)^(1/2) of the ellipse seen along the
    cross-section direction (cos phi, sin phi)."""
    return dr.sqrt(sin_phi * sin_phi + aspect2 * cos_phi * cos_phi)


def mean_projected_width(aspect: float) -> float:
    """The mean of W(phi) over orientations: (2 / pi) E(1 - aspect^2), E the complete elliptic
    integral of the second kind (1 for the circle)."""
    from scipy.special import ellipe

    return 2.0 / math.pi * float(ellipe(1.0 - aspect * aspect))


class Circle:
    """The unit circle: point and outward normal coincide, the curvature radius is 1."""

    half_width = 1.0

    @staticmethod
    def point(ny, nz):
        return ny, nz

    @staticmethod
    def normal(py, pz):
        return py, pz

    @staticmethod
    def radius(ny, nz):
        return None

    @staticmethod
    def chord(py, pz, dy, dz):
        """(end point, length): the chord from (py, pz) on the circle along d, projected to the circle."""
        a = dr.maximum(dy * dy + dz * dz, MIN_CROSS_SECTION2)
        t = dr.maximum(-2.0 * (py * dy + pz * dz) / a, 0.0)
        ny, nz = py + t * dy, pz + t * dz
        rn = dr.rsqrt(dr.maximum(ny * ny + nz * nz, TINY_DENOMINATOR))
        return ny * rn, nz * rn, t

    @staticmethod
    def front_point(h):
        """The point the light coming from +y meets at offset z = h (|h| <= 1)."""
        return dr.sqrt(dr.maximum(1.0 - h * h, 0.0)), h


class RotatedEllipse:
    """The ellipse y^2 + z^2 / a^2 = 1 in a frame turned by phi_i about the axis (module docstring):
    ``cos_phi``, ``sin_phi`` (arrays or numbers) of the turn, ``aspect2`` = a^2, ``inv_aspect2`` = 1 / a^2
    (opaque JIT variables, so that every aspect runs the same kernels)."""

    def __init__(self, cos_phi, sin_phi, aspect2, inv_aspect2):
        c2, s2, cs = cos_phi * cos_phi, sin_phi * sin_phi, cos_phi * sin_phi
        # Q = R^T diag(1, 1 / a^2) R and its inverse R^T diag(1, a^2) R, R the turn by phi_i
        self.q = (c2 + s2 * inv_aspect2, cs * (inv_aspect2 - 1.0), s2 + c2 * inv_aspect2)
        self.q_inv = (c2 + s2 * aspect2, cs * (aspect2 - 1.0), s2 + c2 * aspect2)
        self.aspect2 = aspect2
        #: W(phi_i): the half-width the light sees (the support of the ellipse along z)
        self.half_width = dr.sqrt(self.q_inv[2])

    @staticmethod
    def _apply(m, y, z):
        return m[0] * y + m[1] * z, m[1] * y + m[2] * z

    def _m(self, ny, nz):
        """n.Q^-1 n."""
        qy, qz = self._apply(self.q_inv, ny, nz)
        return dr.maximum(ny * qy + nz * qz, TINY_DENOMINATOR)

    def point(self, ny, nz):
        """The point of outward unit normal n."""
        qy, qz = self._apply(self.q_inv, ny, nz)
        r = dr.rsqrt(dr.maximum(ny * qy + nz * qz, TINY_DENOMINATOR))
        return qy * r, qz * r

    def normal(self, py, pz):
        """The outward unit normal at the point P."""
        gy, gz = self._apply(self.q, py, pz)
        r = dr.rsqrt(dr.maximum(gy * gy + gz * gz, TINY_DENOMINATOR))
        return gy * r, gz * r

    def radius(self, ny, nz):
        """The radius of curvature at the point of normal n, dh / dg of the point's offset."""
        m = self._m(ny, nz)
        return self.aspect2 / (m * dr.sqrt(m))

    def chord(self, py, pz, dy, dz):
        """(end point, length): the chord from P on the ellipse along d, the end projected onto the
        ellipse (P.Q P = 1) against rounding."""
        gy, gz = self._apply(self.q, dy, dz)
        a = dr.maximum(dy * gy + dz * gz, MIN_CROSS_SECTION2)
        t = dr.maximum(-2.0 * (py * gy + pz * gz) / a, 0.0)
        ey, ez = py + t * dy, pz + t * dz
        qy, qz = self._apply(self.q, ey, ez)
        r = dr.rsqrt(dr.maximum(ey * qy + ez * qz, TINY_DENOMINATOR))
        return ey * r, ez * r, t

    def front_point(self, h):
        """The point the light coming from +y meets at offset z = h (|h| <= W): the larger root y of
        P.Q P = 1."""
        qyy, qyz, qzz = self.q
        b = qyz * h
        disc = dr.maximum(b * b - qyy * (qzz * h * h - 1.0), 0.0)
        return (dr.sqrt(disc) - b) / qyy, h
