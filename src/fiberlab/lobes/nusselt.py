"""Nusselt-disk geometry of the non-separable lobes of d'Eon, Marschner & Hanika 2014 (§2.2-2.5).

A direction relative to a (macro or micro) normal is written by its tangential components in the
Nusselt disk: ``x`` along the fiber axis (+x), ``y`` across it, ``z = sqrt(1 - x^2 - y^2)`` the
normal component.  An incident direction (pointing away from the fiber, toward the light) at offset
h has (x_i, y_i) = (sin theta_i, h cos theta_i) relative to the macro normal (paper §2.2).

**Tilt convention (the project simulator's, see docs/nusselt.md):** the scale tilt alpha rotates
the shading normal toward +x, n_s = sin(alpha) e_x + cos(alpha) n.  Coordinates relative to that
micro-normal are obtained from macro coordinates by the rotation ``Q(alpha)`` (outside) or
``Q(-alpha)`` (inside, where the normal that faces the ray is -n).  Under this convention the maps
are the paper's printed R, R', T, T' **with alpha replaced by -alpha**; the printed maps (and
therefore the printed first-order derivatives -2z, [eta z' - z, ...]) describe a normal tilted
toward -x, while the paper's printed R cone angle (§2.3) describes a normal tilted toward +x.  The
implementation follows an exact 3-D vector calculation (tests/test_nusselt.py), which it reproduces
to 1e-12 in float64.

Every function is written with Dr.Jit operations only, so it works on ``drjit.llvm.Float``,
``Float64``, CUDA arrays and plain Python floats alike.  Each map is defined once, as a short list
of primitive steps (rotation, scaling); the values and the exact derivatives d x / d alpha_k
(forward-mode chaining of the 2x2 Jacobians, "similar to automatic differentiation", §2.2) are both
computed from that single definition.
"""
from __future__ import annotations

import math
import operator
from typing import NamedTuple

import drjit as dr
import numpy as np

from .. import backend as _backend
from ..cache import DeviceCopies, cached
from ..errors import FiberlabError
from ..frame import eta_perp
from ..jit_inputs import aligned
from ..special import TINY_DENOMINATOR
from .azimuthal import azimuthal_shift
from .tables import cell

__all__ = [
    "rotate", "rotate_jacobian", "reflect_outside", "reflect_inside", "refract_in", "refract_out",
    "propagate", "NusseltExit", "exit_x", "exit_x_and_gradient", "cone_angle", "cone_angle_and_cosine", "phi_tt",
    "phi_tt_and_derivative", "h_from_phi_tt", "h_from_phi_r", "TTInverse", "TT_NEWTON_STEPS",
    "variance_derived", "variance_printed", "lobe_geometry", "WIDTHS", "MAX_VARIANCE",
]

#: floor on z in the Jacobian of Q (x/z, y/z terms): keeps d x / d alpha finite at grazing
#: incidence (h = +-1 or theta = +-pi/2), where the exact derivative is infinite.
_Z_EPS = 1e-6
#: floor on cos(theta_d) in the printed TT / TRT widths (they divide by cos theta_d).
_COS_EPS = 1e-6
#: cap on every longitudinal variance returned here.  For v >~ 1 the d'Eon M is already close to
#: uniform on the sphere; the cap only keeps a consumer's M finite at grazing angles / under TIR.
MAX_VARIANCE = 10.0
#: iterations of the safeguarded Newton solve in :func:`h_from_phi_tt`.
_NEWTON_ITERATIONS = 12

#: a dilation counts as TIR only beyond 1 + 16 epsilon: an incident direction at h = +-1 has
#: x^2 + y^2 = 1 up to rounding, and eta * (1/eta) need not round to 1.
_TIR_ULPS = 16.0

_ROT, _SCALE = 0, 1


def _epsilon(v):
    """Machine epsilon of v's floating-point type (Python floats are doubles)."""
    return dr.epsilon(type(v)) if dr.is_array_v(v) else 2.0 ** -52


# ------------------------------------------------------------------------------------------------
# The rotation Q and its Jacobian (paper §2.2)
# ------------------------------------------------------------------------------------------------

def _nusselt_z(x, y):
    """z = sqrt(1 - x^2 - y^2), the normal component; the argument is clamped at 0 (paper §2.4:
    "clamp the inputs to all square root evaluations ... to be non-negative")."""
    return dr.sqrt(dr.maximum(1.0 - x * x - y * y, 0.0))


def rotate(alpha, x, y):
    """Q(alpha, x, y) = (x cos alpha - z sin alpha, y), paper §2.2.

    As a 3-vector rotation about the y axis it maps coordinates relative to a normal n to
    coordinates relative to sin(alpha) e_x + cos(alpha) n; the normal component becomes
    z' = x sin alpha + z cos alpha (not returned; Nusselt coordinates recompute it from x, y).
    """
    s, c = dr.sincos(alpha)
    z = _nusselt_z(x, y)
    return x * c - z * s, y


def rotate_jacobian(alpha, x, y):
    """The x row of the derivative of Q (paper §2.2, the printed 2x3 matrix):
    (d x'/d alpha, d x'/d x, d x'/d y) = (-z cos a - x sin a, cos a + (x/z) sin a, (y/z) sin a).

    The y row is (0, 0, 1).  z is floored at 1e-6 so the result stays finite at grazing incidence.
    """
    s, c = dr.sincos(alpha)
    z = _nusselt_z(x, y)
    zs = dr.maximum(z, _Z_EPS)
    return -z * c - x * s, c + (x / zs) * s, (y / zs) * s


# ------------------------------------------------------------------------------------------------
# The interface maps as step lists.  A step is (_ROT, sign, k): rotate by sign * alpha_k, or
# (_SCALE, factor, refraction): multiply (x, y) by factor; a refraction is a dilation (-1/eta in,
# -eta out) and is checked for total internal reflection.
# Signs: 3-D truth with n_s tilted toward +x (module docstring; docs/nusselt.md §2).
# ------------------------------------------------------------------------------------------------

def _steps_reflect_outside(k):
    """R[a](v) = Q(-a, -Q(a, v)): to the micro frame (outside), mirror, back.  The paper prints
    Q(a, -Q(-a, v)), i.e. the same map for a normal tilted toward -x."""
    return ((_ROT, 1.0, k), (_SCALE, -1.0, False), (_ROT, -1.0, k))


def _steps_reflect_inside(k):
    """R'[a](v) = Q(a, -Q(-a, v)): inside, the normal facing the ray is -n_s, tilted by -a
    relative to -n.  The paper prints Q(-a, -Q(a, v))."""
    return ((_ROT, -1.0, k), (_SCALE, -1.0, False), (_ROT, 1.0, k))


def _steps_refract_in(k, eta):
    """T[a](v) = Q(a, -Q(a, v)/eta): outside micro frame, tangential components / eta, inside
    macro frame (whose micro rotation is Q(-a), so back is Q(+a)).  Paper: Q(-a, -Q(-a, v)/eta)."""
    return ((_ROT, 1.0, k), (_SCALE, -1.0 / eta, True), (_ROT, 1.0, k))


def _steps_refract_out(k, eta):
    """T'[a](v) = Q(-a, -Q(-a, v) eta): inside micro frame, tangential components * eta, outside
    macro frame.  Paper: Q(a, -Q(a, v) eta)."""
    return ((_ROT, -1.0, k), (_SCALE, -eta, True), (_ROT, -1.0, k))


def _steps_propagate():
    """P(v) = -v: the chord from one interface to the next (paper §2.2).  Exact for a circular
    cross-section: the chord makes equal angles with both normals, x flips because the input of the
    next map points back along the ray; the sign of y is bookkeeping (only y^2 enters z)."""
    return ((_SCALE, -1.0, False),)


def _path_steps(p: int, eta):
    """F_R = R[a1]; F_TT = T'[a2] P T[a1]; F_TRT = T'[a3] P R'[a2] P T[a1] (paper §2.2), and
    generally T'[a_{p+1}] (P R')^(p-1) P T[a1] for p >= 1."""
    if p == 0:
        return _steps_reflect_outside(0)
    steps = list(_steps_refract_in(0, eta))
    for k in range(1, p):
        steps += _steps_propagate() + _steps_reflect_inside(k)
    steps += _steps_propagate() + _steps_refract_out(p, eta)
    return tuple(steps)


class _State:
    """A direction (x, y) in Nusselt coordinates with its tangents d(x, y)/d alpha_k (forward mode),
    the TIR flag and the validity flag accumulated along the path."""

    __slots__ = ("x", "y", "dx", "dy", "tir", "valid")

    def __init__(self, x, y, n_grad):
        self.x, self.y = x, y
        self.dx = [0.0] * n_grad
        self.dy = [0.0] * n_grad
        self.tir = False
        self.valid = True


def _step_rotate(st: _State, angle, sign, k):
    """Apply Q(angle); chain its Jacobian (rotate_jacobian) into the tangents; d angle/d alpha_k =
    sign.  Flags the path invalid when the rotated normal component z' = x sin + z cos is negative
    (the ray meets the micro-surface from behind, or leaves below the macro tangent plane), because
    the next step would recompute z with the wrong sign."""
    s, c = dr.sincos(angle)
    z = _nusselt_z(st.x, st.y)
    st.valid = st.valid & (st.x * s + z * c >= 0.0)
    if st.dx:
        d_a, d_x, d_y = rotate_jacobian(angle, st.x, st.y)
        for j in range(len(st.dx)):
            dxj = d_x * st.dx[j] + d_y * st.dy[j]
            st.dx[j] = dxj + sign * d_a if j == k else dxj
    st.x = st.x * c - z * s


def _step_scale(st: _State, factor, refraction: bool):
    """Multiply (x, y) by factor: a mirror (-1) or a refraction (-1/eta, -eta), which in Nusselt
    coordinates is a dilation.  A dilation out of the unit disk is total internal reflection."""
    st.x, st.y = factor * st.x, factor * st.y
    if refraction:
        r2 = st.x * st.x + st.y * st.y
        bound = 1.0 + _TIR_ULPS * _epsilon(r2)
        st.tir = st.tir | (r2 > bound)
        st.valid = st.valid & (r2 <= bound)
    for j in range(len(st.dx)):
        st.dx[j] = factor * st.dx[j]
        st.dy[j] = factor * st.dy[j]


def _run(steps, x, y, alphas, n_grad):
    """Run a step list on (x, y); alphas[k] is the tilt of the k-th interface."""
    st = _State(x, y, n_grad)
    for step in steps:
        if step[0] == _ROT:
            _, sign, k = step
            _step_rotate(st, sign * alphas[k], sign, k)
        else:
            _step_scale(st, step[1], step[2])
    return st


# ------------------------------------------------------------------------------------------------
# Public maps (each returns the new (x, y))
# ------------------------------------------------------------------------------------------------

def reflect_outside(alpha, x, y):
    """R[alpha]: reflection from outside at a normal tilted by alpha toward +x (paper §2.2, sign
    per the 3-D truth)."""
    st = _run(_steps_reflect_outside(0), x, y, (alpha,), 0)
    return st.x, st.y


def reflect_inside(alpha, x, y):
    """R'[alpha]: reflection from inside (paper §2.2, sign per the 3-D truth)."""
    st = _run(_steps_reflect_inside(0), x, y, (alpha,), 0)
    return st.x, st.y


def refract_in(alpha, x, y, eta):
    """T[alpha]: refraction into the fiber (relative index eta), outside macro frame -> inside
    macro frame (paper §2.2, sign per the 3-D truth)."""
    st = _run(_steps_refract_in(0, eta), x, y, (alpha,), 0)
    return st.x, st.y


def refract_out(alpha, x, y, eta):
    """T'[alpha]: refraction out of the fiber, inside macro frame -> outside macro frame; TIR where
    eta^2 (x'^2 + y^2) > 1 in the micro frame (z is then clamped to 0)."""
    st = _run(_steps_refract_out(0, eta), x, y, (alpha,), 0)
    return st.x, st.y


def propagate(x, y):
    """P(x, y) = -(x, y): from one interface to the next inside the circle (paper §2.2)."""
    return -x, -y


# ------------------------------------------------------------------------------------------------
# Composed paths
# ------------------------------------------------------------------------------------------------

class NusseltExit(NamedTuple):
    """Exit direction of lobe p in Nusselt coordinates of the exit macro normal.

    x: sin(theta) of the exit direction (may leave [-1, 1] under TIR, where z was clamped);
    y: the across component (= -h cos theta_i: eta |y| is conserved);
    tir: a refraction left the unit disk (total internal reflection, paper §2.4);
    valid: no TIR, and every rotated normal component was >= 0 (no back-facing micro-normal,
    no direction below a macro tangent plane): exactly where the maps equal the 3-D ray path;
    dx: (d x / d alpha_1, ..., d x / d alpha_{p+1}) from exit_x_and_gradient, () from exit_x.
    """

    x: object
    y: object
    tir: object
    valid: object
    dx: tuple = ()


def _check_p(p) -> int:
    try:
        p = operator.index(p)
    except TypeError:
        p = -1
    if isinstance(p, bool) or p < 0:
        raise FiberlabError(f"lobe index p must be an integer >= 0 (0 = R, 1 = TT, 2 = TRT), got {p!r}")
    return int(p)


def _tilts(p: int, alphas):
    """Per-interface tilts: a sequence of p + 1 values, or one value shared by all interfaces."""
    if isinstance(alphas, (tuple, list)):
        if len(alphas) != p + 1:
            raise FiberlabError(f"lobe p = {p} needs {p + 1} interface tilts, got {len(alphas)}")
        return tuple(alphas)
    return (alphas,) * (p + 1)


def _incident(theta_i, h):
    """(x_i, y_i) = (sin theta_i, h cos theta_i), paper §2.2."""
    s, c = dr.sincos(theta_i)
    return s, h * c


def _exit(p, theta_i, h, alphas, eta, gradient: bool) -> NusseltExit:
    p = _check_p(p)
    a = _tilts(p, alphas)
    x, y = _incident(theta_i, h)
    st = _run(_path_steps(p, eta), x, y, a, p + 1 if gradient else 0)
    return NusseltExit(st.x, st.y, st.tir, st.valid, tuple(st.dx))


def exit_x(p, theta_i, h, alphas, eta) -> NusseltExit:
    """x_p(theta_i, h, alpha_1..alpha_{p+1}): the exit direction of lobe p (0 R, 1 TT, 2 TRT, ...)
    via F_R, F_TT, F_TRT (paper §2.2).  ``alphas``: p + 1 tilts (arrays or floats) or one shared."""
    return _exit(p, theta_i, h, alphas, eta, gradient=False)


def exit_x_and_gradient(p, theta_i, h, alphas, eta) -> NusseltExit:
    """As :func:`exit_x`, with the exact derivatives d x_p / d alpha_k (k = 1..p+1) in ``dx``,
    obtained by chaining the Jacobians of every Q along the path (paper §2.2)."""
    return _exit(p, theta_i, h, alphas, eta, gradient=True)


def cone_angle(p, theta_i, h, alpha, eta):
    """theta_cone,p = asin(x_p) with every alpha_k = alpha (paper §2.2, eqs. 7-8).

    Where the exit refraction is totally internally reflected, or |x_p| > 1 after clamping the
    square roots, return -sign(theta_i) pi/2 (paper §2.4, stated for TT; applied to every p here,
    with the exact TIR flag added to the paper's |x| > 1 test).  sign(0) = +1.
    """
    return cone_angle_and_cosine(p, theta_i, h, alpha, eta)[0]


def cone_angle_and_cosine(p, theta_i, h, alpha, eta):
    """(theta_cone,p, cos theta_cone,p) of :func:`cone_angle`; the cosine as sqrt(1 - x_p^2) (0 at
    the grazing cone), which a caller of the longitudinal function saves a cosine with."""
    e = exit_x(p, theta_i, h, alpha, eta)
    grazing = e.tir | (dr.abs(e.x) > 1.0)
    x = dr.clip(e.x, -1.0, 1.0)
    cone = dr.select(grazing, -dr.sign(theta_i) * (0.5 * math.pi), dr.asin(x))
    return cone, dr.select(grazing, 0.0, dr.sqrt(dr.maximum(1.0 - x * x, 0.0)))


# ------------------------------------------------------------------------------------------------
# Azimuth -> offset h
# ------------------------------------------------------------------------------------------------

def h_from_phi_r(phi):
    """h(phi) for R: Phi(0, h) = -2 asin h = phi  =>  h = -sin(phi / 2) (paper eq. 3, §2.3)."""
    return -dr.sin(0.5 * phi)


def phi_tt(h, theta_d, eta):
    """Phi(1, h) = 2 gamma_t - 2 gamma_i + pi with gamma_i = asin h, gamma_t = asin(h / eta'),
    eta' = eta_perp(eta, theta_d) (paper eq. 3).  Not wrapped: values lie in (0, 2 pi)."""
    return azimuthal_shift(1, h, eta_perp(eta, theta_d))


def phi_tt_and_derivative(gamma, ep):
    """Phi(1, sin gamma) and its derivative in gamma, for the Newton solve.

    In gamma_i (rather than h) Phi is smooth on [-pi/2, pi/2] with dPhi/dgamma =
    2 cos gamma / sqrt(eta'^2 - sin^2 gamma) - 2, between -2 and -2 (1 - 1/eta') < 0: strictly
    decreasing and well conditioned up to the edges h = +-1.
    """
    s, c = dr.sincos(gamma)
    f = 2.0 * dr.asin(dr.clip(s / ep, -1.0, 1.0)) - 2.0 * gamma + math.pi
    df = 2.0 * c / dr.sqrt(dr.maximum(ep * ep - s * s, TINY_DENOMINATOR)) - 2.0
    return f, df


def h_from_phi_tt(phi, theta_d, eta):
    """Invert Phi(1, h) = phi (mod 2 pi) for h in [-1, 1] (paper §2.4, "the solution of Equation 3
    for p = 1").

    Safeguarded Newton in gamma_i = asin h on the bracket [-pi/2, pi/2] (a step that leaves the
    bracket is replaced by bisection).  Phi(1, .) decreases from 2 pi - 2 asin(1/eta') at h = -1 to
    2 asin(1/eta') at h = 1; an azimuth outside that range (the region TT cannot reach without
    roughness) returns the nearer end, h = +1 or h = -1.
    """
    ep = eta_perp(eta, theta_d)
    target, edge = _tt_target_and_edge(phi, ep)
    lo = 0.0 * target - 0.5 * math.pi
    hi = 0.0 * target + 0.5 * math.pi
    # linear first guess from the slope at h = 0
    gamma = dr.clip((math.pi - target) / (2.0 - 2.0 / ep), -0.5 * math.pi, 0.5 * math.pi)
    for _ in range(_NEWTON_ITERATIONS):
        f, df = phi_tt_and_derivative(gamma, ep)
        f = f - target
        above = f > 0.0                       # Phi(gamma) > target: the root lies at larger gamma
        lo = dr.select(above, gamma, lo)
        hi = dr.select(above, hi, gamma)
        newton = gamma - f / df
        gamma = dr.select((newton >= lo) & (newton <= hi), newton, 0.5 * (lo + hi))
    return _tt_h_within_edges(gamma, target, edge)


def _tt_target_and_edge(phi, ep):
    """(phi wrapped to [0, 2 pi), Phi(1, 1) = 2 asin(1/eta')): TT reaches the azimuths between
    the edge and 2 pi - edge."""
    target = phi - (2.0 * math.pi) * dr.floor(phi * (0.5 / math.pi))
    edge = 2.0 * dr.asin(dr.clip(1.0 / ep, -1.0, 1.0))
    return target, edge


def _tt_h_within_edges(gamma, target, edge):
    """h = sin gamma_i, or the nearer end (h = +1, -1) for an azimuth TT cannot reach."""
    return _tt_edges(dr.sin(gamma), target, edge)


def _tt_edges(h, target, edge):
    """h, or the nearer end (h = +1, -1) for an azimuth TT cannot reach."""
    h = dr.select(target <= edge, 1.0, h)
    return dr.select(target >= 2.0 * math.pi - edge, -1.0, h)


#: Newton steps of :class:`TTInverse` (float32, float64), started from a tabulated guess (bilinear
#: error ~1e-4 in gamma_i; Newton squares it)
TT_NEWTON_STEPS = (1, 2)
#: the guess table: gamma_i = asin h of TT over (phi in [0, 2 pi], cos theta_d in [0, 1])
_TT_GUESS_SHAPE = (1025, 65)


@cached("TT inverse guesses", 16)
def _tt_guess_table(eta: float, backend: str):
    """gamma_i(target, cos theta_d) of h_from_phi_tt (float64, 12-step safeguarded Newton) on a
    (_TT_GUESS_SHAPE) grid, as a numpy array; the start of :class:`TTInverse`'s short Newton solve."""
    F64 = _backend.arrays(_backend.plain(backend)).Float64
    n_phi, n_cos = _TT_GUESS_SHAPE
    t = np.linspace(0.0, 2.0 * math.pi, n_phi)
    t[-1] = np.nextafter(2.0 * math.pi, 0.0)
    c = np.linspace(0.0, 1.0, n_cos)
    C, T = np.meshgrid(c, t, indexing="ij")
    h = np.asarray(h_from_phi_tt(aligned(F64, T.ravel()), aligned(F64, np.arccos(C.ravel())), eta), dtype=np.float64)
    return np.arcsin(np.clip(h, -1.0, 1.0))


class TTInverse:
    """:func:`h_from_phi_tt` for one eta, solved by TT_NEWTON_STEPS Newton steps in gamma_i from a
    bilinear guess in a table of the exact solve, which converges quadratically from there: the
    same h to |dh| <= 3e-6 in float32 (the 12-step solve's own rounding) and <= 1e-9 in float64, at
    a fraction of the cost. Same edge rule as h_from_phi_tt.

    h = sin(gamma + d) after the last step d is formed from that step's sin and cos of gamma, which
    its Phi and derivative already computed, by the Taylor series to d^3: a sine less (2 % of a
    nonsep evaluation). On a dense (phi, theta_d) grid the step stays below 7e-3 (eta 1.165 to 1.55),
    so the remainder d^4 / 24 is below 1e-10; the result differs from sin(gamma + d) by at most 1
    ulp in float32 (tests/test_nusselt.py holds TTInverse to the safeguarded solve)."""

    def __init__(self, eta: float, backend: str = "llvm"):
        self.eta = float(eta)
        self.backend = backend
        self._device = DeviceCopies()

    def _guess(self, Float):
        def build():
            g = Float(_tt_guess_table(self.eta, self.backend).ravel())
            dr.eval(g)
            return g
        return self._device.get(Float, build)

    def h(self, phi, theta_d):
        """h(phi) of TT at theta_d (Dr.Jit arrays)."""
        Float = type(phi)
        ep = eta_perp(self.eta, theta_d)
        target, edge = _tt_target_and_edge(phi, ep)
        n_phi, n_cos = _TT_GUESS_SHAPE
        j, fu = cell(target * ((n_phi - 1) / (2.0 * math.pi)), n_phi)
        k, fk = cell(dr.clip(dr.abs(dr.cos(theta_d)), 0.0, 1.0) * (n_cos - 1.0), n_cos)
        idx = k * n_phi + j
        table = self._guess(Float)
        g00, g01 = dr.gather(Float, table, idx), dr.gather(Float, table, idx + 1)
        g10, g11 = dr.gather(Float, table, idx + n_phi), dr.gather(Float, table, idx + (n_phi + 1))
        gamma = dr.lerp(dr.lerp(g00, g01, fu), dr.lerp(g10, g11, fu), fk)
        single = dr.type_v(Float) == dr.VarType.Float32
        start, step = gamma, 0.0
        for _ in range(TT_NEWTON_STEPS[0 if single else 1]):
            f, df = phi_tt_and_derivative(gamma, ep)
            new = dr.clip(gamma - (f - target) / df, -0.5 * math.pi, 0.5 * math.pi)
            start, step, gamma = gamma, new - gamma, new
        s, c = dr.sincos(start)                # phi_tt_and_derivative's (the same operations)
        h = dr.fma(step, dr.fma(step, dr.fma(step, c * (-1.0 / 6.0), s * -0.5), c), s)
        return _tt_edges(h, target, edge)


# ------------------------------------------------------------------------------------------------
# Longitudinal variances
# ------------------------------------------------------------------------------------------------

def _cap(v):
    return dr.minimum(dr.maximum(v, 0.0), MAX_VARIANCE)


def variance_derived(p, theta_i, h, alpha, eta, beta):
    """v_p from the exact composed maps (paper §2.2: "evaluate the derivatives dx/dalpha_k at
    alpha_k = alpha and compute beta times the norm"):

        sqrt(v_p) = (beta / sqrt 2) ||d x_p / d alpha|| / cos theta_cone,p

    beta is the Beckmann RMS slope, so each tilt alpha_k has std beta/sqrt 2 along the axis
    (docs/theory.md §4.4); the division by cos theta_cone turns the spread of x = sin theta into a spread
    of theta.  Guard: the linearisation of asin saturates near |x| = 1 (a spread sigma_x there moves
    theta by about sqrt(2 sigma_x)), so cos theta_cone is floored at sqrt(sigma_x / 2); this also
    covers TIR (cos theta_cone = 0).  The result is capped at MAX_VARIANCE.
    """
    e = exit_x_and_gradient(p, theta_i, h, alpha, eta)
    g2 = 0.0
    for d in e.dx:
        g2 = g2 + d * d
    sigma_x = (beta * (1.0 / math.sqrt(2.0))) * dr.sqrt(g2)
    cos_cone = dr.sqrt(dr.maximum(1.0 - e.x * e.x, 0.0))
    cos_cone = dr.select(e.tir, 0.0, cos_cone)
    cos_eff = dr.maximum(cos_cone, dr.maximum(dr.sqrt(0.5 * sigma_x), TINY_DENOMINATOR))
    s = sigma_x / cos_eff
    return _cap(s * s)


def variance_printed(p, theta_d, h, eta, beta):
    """v_p as printed in the paper (read from the extracted text; the TT one is garbled):

    R   (eq. 6):  sqrt(v) = beta sqrt(2 (1 - h^2));
    TT  (§2.4):   x = sin theta_d, y = h cos theta_d,
                  D = (-2 sqrt(1 - x^2 - y^2) - eta sqrt(-(-eta^2 + x^2 + y^2)/eta^2)) / cos theta_d,
                  v = (beta D)^2 / 2;   (= ((2 z + eta z') / cos theta_d)^2 beta^2 / 2)
    TRT (§2.5):   D = (-2 cos theta_d + 4 eta sqrt(1 - sin^2 theta_d / eta^2)) / cos theta_d,
                  v = beta^2 D^2 / 4.

    Square-root arguments are clamped at 0, cos theta_d is floored at 1e-6, v is capped at
    MAX_VARIANCE.  D enters squared, so its sign does not matter.
    """
    p = _check_p(p)
    if p == 0:
        return _cap(2.0 * beta * beta * (1.0 - h * h))
    s, c = dr.sincos(theta_d)
    cd = dr.maximum(c, _COS_EPS)
    if p == 1:
        x, y = s, h * c
        r2 = x * x + y * y
        d = (-2.0 * dr.sqrt(dr.maximum(1.0 - r2, 0.0))
             - eta * dr.sqrt(dr.maximum(-(-eta * eta + r2) / (eta * eta), 0.0))) / cd
        return _cap(0.5 * (beta * d) * (beta * d))
    if p == 2:
        d = (-2.0 * c + 4.0 * eta * dr.sqrt(dr.maximum(1.0 - s * s / (eta * eta), 0.0))) / cd
        return _cap(0.25 * beta * beta * d * d)
    raise FiberlabError(f"the paper prints widths for p = 0, 1, 2 only, got p = {p}")


# ------------------------------------------------------------------------------------------------
# Convenience: (theta_cone, v) of a lobe at (theta_i, theta_o, phi)
# ------------------------------------------------------------------------------------------------

#: the two width variants of :func:`lobe_geometry`
WIDTHS = ("derived", "printed")


def lobe_geometry(p, theta_i, theta_o, phi, *, eta, alpha, beta, widths="derived", width_angle=None,
                  width_alpha=None):
    """(theta_cone, v) of lobe p = 0 (R), 1 (TT), 2 (TRT) at incidence theta_i, exit theta_o and
    relative azimuth phi.

    h: R from h_from_phi_r(phi); TT from h_from_phi_tt(phi, theta_d, eta) with
    theta_d = (theta_o - theta_i)/2; TRT at h = 0 (separable, paper §2.5).  The cone angle uses
    the actual theta_i and alpha (eqs. 7-8).

    widths = "derived" (variance_derived) or "printed" (variance_printed).  width_angle selects the
    longitudinal angle the width is evaluated at: "theta_d" (the paper's choice "for
    reciprocity": printed formulas with x = sin theta_d, derived ones at incidence -theta_d, which
    equals theta_i at alpha = 0) or "theta_i" (the actual incidence; v then does not depend on
    theta_o, so M stays normalised in theta_o).  Default: "theta_d" for printed, "theta_i" for
    derived.

    width_alpha is the tilt at which the derived width is linearised (None: the actual alpha).
    The paper linearises every width at alpha = 0 (§2.3-2.5); the simulator prefers alpha = 0 for R
    and the actual tilt for TT and TRT (measurements in docs/nonseparable.md), which is what the
    nonsep model uses.
    """
    p = _check_p(p)
    if p > 2:
        raise FiberlabError(f"non-separable lobes exist for p = 0, 1, 2 only, got p = {p}")
    if widths not in WIDTHS:
        raise FiberlabError(f"widths must be one of {WIDTHS}, got {widths!r}")
    if width_angle is None:
        width_angle = "theta_d" if widths == "printed" else "theta_i"
    if width_angle not in ("theta_d", "theta_i"):
        raise FiberlabError(f"width_angle must be 'theta_d' or 'theta_i', got {width_angle!r}")
    theta_d = 0.5 * (theta_o - theta_i)
    if p == 0:
        h = h_from_phi_r(phi)
    elif p == 1:
        h = h_from_phi_tt(phi, theta_d, eta)
    else:
        h = 0.0 * phi
    cone = cone_angle(p, theta_i, h, alpha, eta)
    if widths == "printed":
        t = theta_d if width_angle == "theta_d" else -theta_i
        v = variance_printed(p, t, h, eta, beta)
    else:
        t = -theta_d if width_angle == "theta_d" else theta_i
        v = variance_derived(p, t, h, alpha if width_alpha is None else width_alpha, eta, beta)
    return cone, v
