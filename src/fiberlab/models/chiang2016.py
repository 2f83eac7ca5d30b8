"""Chiang, Bitterli, Tappan, Burley 2016 as implemented by pbrt-v4 (``HairBxDF``) and Mitsuba 3 (``hair``).

The near-field model at a fixed offset h (docs/theory.md §3) is ::

    f(h) = sum_{p<3} M_p(theta_i', theta_o; v_p) A_p(h) N_p(phi - Phi(p, h))  +  M_3(theta_i, theta_o; v_3) A_3(h) / (2 pi)

and the far-field BCSDF that :meth:`Chiang2016.lobes` returns is its average over a uniform offset,
``S = 1/2 int_{-1}^{1} f(h) dh``.

Direction mapping (see docs/chiang2016.md). pbrt's ``HairBxDF::f(wo, wi)`` takes h, the modified index,
the attenuation and the tilt from ``wo`` (the camera ray) and sets ``phi = phi(wi) - phi(wo)``; the
specular exits satisfy ``phi(wi) = phi(wo) + Phi(p, h)``, i.e. pbrt traces the path *from* ``wo``.
fiberlab's ``S(omega_i, omega_o)`` follows the light, which arrives from omega_i with offset h and
leaves along omega_o, ``phi = phi_o - phi_i``. So

    fiberlab omega_i (light, arrival)  = pbrt wo  = Mitsuba si.wi
    fiberlab omega_o (exit)            = pbrt wi  = Mitsuba eval(..., wo)

With this reading the model conserves energy the way a BCSDF must: for every omega_i,
``int S(omega_i, omega_o) d omega_o = 1/2 int sum_p A_p(theta_i, h) dh``, which is exactly 1 at mu_a = 0
(M_p and the trimmed logistic are normalised, and A_0 + A_1 + A_2 + A_3 = 1 when T = 1).

Roughness. pbrt's user parameters are beta_m (longitudinal) and beta_n (azimuthal) in (0, 1]:
``v_0 = (0.726 b_m + 0.812 b_m^2 + 3.7 b_m^20)^2``, ``v_1 = v_0/4``, ``v_2 = v_3 = 4 v_0`` and
``s = sqrt(pi/8) (0.265 b_n + 1.194 b_n^2 + 5.372 b_n^22)``.
When they are not given they are derived from the fiber's Beckmann roughness beta (RMS slope) by
matching widths to the rough cylinder's R lobe at h = 0, whose exit directions spread by a standard
deviation of about sqrt(2) beta both in theta_o and in phi (docs/theory.md §6.12): beta_m solves
``sqrt(v_0(beta_m)) = sqrt(2) beta`` and beta_n solves ``s(beta_n) / sqrt(pi/8) = sqrt(2) beta`` (the
logistic whose peak equals that of a Gaussian of standard deviation sqrt(2) beta). Both are clamped
to pbrt's range [0.01, 1].

Tilt. alpha is the fiber's scale tilt (radians, shading normal rotated toward +x), identical to pbrt's
alpha (Mitsuba's ``scale_tilt`` in degrees): theta_i is rotated to theta_i - 2 alpha (R),
theta_i + alpha (TT), theta_i + 4 alpha (TRT), so the peaks sit at theta_i + theta_o = 2 alpha, -alpha,
-4 alpha. The residual p >= 3 lobe is not tilted.

Lobes. ``R``, ``TT``, ``TRT`` and ``rest`` = pbrt's single residual term for all p >= 3 (uniform in phi,
untilted). There is no separate ``TRRT``: it is part of ``rest`` and :meth:`image` fills it with zeros.

Bessel function. ``bessel="accurate"`` (default) evaluates M with the shared, accurate
:func:`fiberlab.lobes.longitudinal.longitudinal_scattering` (ln I0 from :mod:`fiberlab.special`).
``bessel="pbrt"`` and ``bessel="mitsuba"`` reproduce the renderers' numerics exactly: the truncated
series I0(x) = sum_i (x^2/4)^i / (i!)^2 (pbrt-v4: 10 terms, i < 10; Mitsuba 3: 11 terms, i <= 10),
``LogI0(x) = x + (-ln 2 pi + ln(1/x) + 1/(8x))/2`` for x > 12, and the branch
``exp(LogI0(a) - b - 1/v + 0.6931 + ln(1/(2v)))`` for v <= 0.1 (Mitsuba: 1/v > 10). They exist only so that a
cross-check against those renderers can be exact: the series is 2 % low near x = 12 and the
asymptotic branch carries 1/(16x) instead of 1/(8x), so M integrates to 0.997-0.9999 (docs/theory.md §1.2).

Sampling (pbrt-v4's sampler, h drawn uniformly for the far field; docs/theory.md §2.2, §3.6):

1. ``h = 2 u[0] - 1`` (density 1/2 on [-1, 1]).
2. Lobe ``p`` in {R, TT, TRT, rest} with probability ``P(p | h) = Abar_p / sum_q Abar_q``, Abar = the
   channel average of A_p(theta_i, h) (pbrt-v4's ``Average()``); A depends on omega_i only, so there
   is no proxy cycle. ``u[1]`` picks p and its rescaled remainder drives the azimuth (pbrt-v4's ``uc``).
3. theta_o exactly from ``M_p cos theta_o`` (d'Eon 2013, :func:`~fiberlab.lobes.longitudinal.sample_longitudinal`
   with ``u[2]``, ``u[3]``) around the cone at ``-(theta_i + k_p alpha)``, k = -2, 1, 4 (tilt first,
   then sample), untilted with ``v_3`` for the rest.
4. ``phi = Phi(p, h) + Delta``, Delta from the trimmed logistic of scale s on [-pi, pi] (p < 3), or
   ``phi = 2 pi u'`` (p = 3); ``phi_o = phi_i + phi`` wrapped to [-pi, pi).

The density of the exit direction given (h, p) is ``M_p N_p``, so the density actually drawn is the
marginal over h (docs/theory.md §2.2 item 6)::

    pdf(omega_o) = 1/2 int sum_p P(p | h) M_p(theta_i, theta_o) N_p(phi - Phi(p, h)) dh
                 = sum_{p<3} M_p  sum_k w_k P(p | h_k) N_p(phi - Phi(p, h_k))  +  M_3 / (2 pi) sum_k w_k P(3 | h_k)

evaluated with the model's own h-quadrature (:meth:`Chiang2016.quadrature`, the nodes that
:meth:`Chiang2016.lobes` uses). M here is always the exact M (:func:`longitudinal_scattering`),
because that is what step 3 draws, whatever ``bessel`` the model evaluates S with.

Weight = ``S(omega_i, omega_o) / pdf`` per channel (``model.eval``). At mu_a = 0, sum_q A_q = 1, so
``P(p | h) = A_p`` and pdf = S node by node: the weight is 1 up to rounding (bessel="accurate"),
or the ratio of the series M to the exact M (0.997-1) for bessel="pbrt"/"mitsuba".

Uniforms: ``u = [u_h, u_lobe_and_azimuth, u_theta1, u_theta2]`` (``sample_dimensions = 4``). The
near-field pieces (at a fixed h) are public: :func:`lobe_pdf`, :func:`sample_near`, :func:`pdf_near`.
"""
from __future__ import annotations

import math

import drjit as dr
import numpy as np

from ..errors import FiberlabError
from ..fiber import Fiber
from ..frame import angles, direction, eta_perp, wrap_pi
from ..grid import LOBES
from ..lobes.azimuthal import attenuation, attenuation_residual, azimuthal_shift
from ..lobes.logistic import logistic, logistic_azimuth, sample_trimmed_logistic, trimmed_logistic
from ..lobes.longitudinal import U_FLOOR, longitudinal_scattering, sample_longitudinal
from ..lobes.quadrature import (broadcast, node_blocks, node_chunk, padded_nodes, shares_one_value,
                                sum_over_tabulated_nodes)
from ..special import TINY_DENOMINATOR, gauss_legendre
from ..jit_inputs import aligned, public_call
from .base import BACKEND, DTYPE, FiberModel, sum_lobes
from .options import Option

__all__ = ["Chiang2016", "lobe_pdf", "sample_near", "pdf_near", "longitudinal_variance", "azimuthal_scale",
           "beta_m_from_beckmann", "beta_n_from_beckmann", "longitudinal_series", "tilt", "logistic",
           "trimmed_logistic", "sample_trimmed_logistic", "P_MAX", "BESSEL_MODES"]

P_MAX = 3
SQRT_PI_OVER_8 = math.sqrt(math.pi / 8.0)
BESSEL_MODES = ("accurate", "pbrt", "mitsuba")
#: pbrt-v4 clamps both roughnesses to this range (HairMaterial::GetBxDF); the Beckmann defaults are too
BETA_CLAMP = (0.01, 1.0)
#: Gauss-Legendre points per panel of the h-quadrature (in gamma = asin h)
PANEL_POINTS = 10
#: largest float32 below 1 (the sampler's rescaled uniform stays in [0, 1))
_ONE_MINUS_EPS = 1.0 - 2.0 ** -24


# --- roughness mappings ------------------------------------------------------------------------------

def _poly_m(b: float) -> float:
    return 0.726 * b + 0.812 * b * b + 3.7 * b ** 20


def _poly_n(b: float) -> float:
    return 0.265 * b + 1.194 * b * b + 5.372 * b ** 22


def longitudinal_variance(beta_m: float) -> float:
    """pbrt's v_0(beta_m) = (0.726 b + 0.812 b^2 + 3.7 b^20)^2 (R lobe; TT uses v_0/4, TRT and rest 4 v_0)."""
    return _poly_m(float(beta_m)) ** 2


def azimuthal_scale(beta_n: float) -> float:
    """pbrt's logistic scale s(beta_n) = sqrt(pi/8) (0.265 b + 1.194 b^2 + 5.372 b^22)."""
    return SQRT_PI_OVER_8 * _poly_n(float(beta_n))


def _invert(poly, target: float) -> float:
    """The b in [0, 1] with poly(b) = target (poly increasing, poly(0) = 0); 1 when target >= poly(1)."""
    if target <= 0.0:
        return 0.0
    if target >= poly(1.0):
        return 1.0
    lo, hi = 0.0, 1.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if poly(mid) < target:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def _clamp_beta(b: float) -> float:
    return min(max(b, BETA_CLAMP[0]), BETA_CLAMP[1])


def beta_m_from_beckmann(beta: float) -> float:
    """Default beta_m for a Beckmann roughness beta: sqrt(v_0(beta_m)) = sqrt(2) beta, clamped to [0.01, 1]."""
    return _clamp_beta(_invert(_poly_m, math.sqrt(2.0) * float(beta)))


def beta_n_from_beckmann(beta: float) -> float:
    """Default beta_n for a Beckmann roughness beta: s(beta_n)/sqrt(pi/8) = sqrt(2) beta, clamped to [0.01, 1]."""
    return _clamp_beta(_invert(_poly_n, math.sqrt(2.0) * float(beta)))


# --- tilt and pbrt's numerical longitudinal term ------------------------------------------------------

_TILT = {0: -2.0, 1: 1.0, 2: 4.0}   # theta' = theta + k alpha for the lobes p = 0, 1, 2


def tilt(sin_t, cos_t, p: int, alpha: float):
    """(sin theta', |cos theta'|) of theta' = theta - 2 alpha (p=0), theta + alpha (p=1), theta + 4 alpha (p=2),
    theta (p >= 3), as pbrt-v4 rotates its wo (docs/theory.md §3.5)."""
    if p not in _TILT:
        return sin_t, dr.abs(cos_t)
    ang = _TILT[p] * alpha
    sa, ca = math.sin(ang), math.cos(ang)
    return sin_t * ca + cos_t * sa, dr.abs(cos_t * ca - sin_t * sa)


def _i0_series(x, terms: int):
    """sum_{i<terms} (x^2/4)^i / (i!)^2, the truncated series pbrt (10 terms) and Mitsuba (11) use."""
    q = 0.25 * x * x
    term = dr.full(type(x), 1.0, dr.width(x)) if dr.is_array_v(x) else 1.0
    val = term
    for i in range(1, terms):
        term = term * q / float(i * i)
        val = val + term
    return val


def _log_i0_series(x, terms: int):
    big = x + 0.5 * (-math.log(2.0 * math.pi) + dr.log(1.0 / dr.maximum(x, TINY_DENOMINATOR))
                 + 1.0 / (8.0 * dr.maximum(x, TINY_DENOMINATOR)))
    return dr.select(x > 12.0, big, dr.log(_i0_series(dr.minimum(x, 12.0), terms)))


def longitudinal_series(sin_a, cos_a, sin_o, cos_o, v: float, flavor: str = "pbrt"):
    """M exactly as pbrt-v4 (``flavor='pbrt'``) or Mitsuba 3 (``'mitsuba'``) evaluate it, with
    a = cos_a cos_o / v and b = sin_a sin_o / v (both directions pointing away, cone at theta_o = -theta_a)."""
    terms = 10 if flavor == "pbrt" else 11
    small = (v <= 0.1) if flavor == "pbrt" else (1.0 / v > 10.0)
    a = cos_a * cos_o / v
    b = sin_a * sin_o / v
    if small:
        return dr.exp(_log_i0_series(a, terms) - b - 1.0 / v + 0.6931 + math.log(1.0 / (2.0 * v)))
    return dr.exp(-b) * _i0_series(a, terms) / (math.sinh(1.0 / v) * 2.0 * v)


# --- the model ---------------------------------------------------------------------------------------

BETA_M = Option("beta_m", float, None, "pbrt's longitudinal roughness; none: from the fiber's Beckmann beta",
                low=0.0, high=1.0, low_open=True, optional=True)
BETA_N = Option("beta_n", float, None, "pbrt's azimuthal roughness; none: from the fiber's Beckmann beta",
                low=0.0, high=1.0, low_open=True, optional=True)
BESSEL = Option("bessel", str, "accurate", "M's Bessel function: accurate, or pbrt's / Mitsuba's truncated series",
                choices=BESSEL_MODES)
N_NODES = Option("n_nodes", int, None, "h-quadrature points of the far field; none: from the azimuthal roughness",
                 low=1, high=1 << 16, optional=True)


class Chiang2016(FiberModel):
    """pbrt-v4 / Mitsuba 3 hair model (Chiang et al. 2016), near field at fixed h and far-field average.

    Options: ``beta_m``, ``beta_n`` in (0, 1] (default: from ``fiber.beta``, see module docstring),
    ``bessel`` in {'accurate', 'pbrt', 'mitsuba'}, ``n_nodes`` = number of h-quadrature points of the
    far field (default None = ``max(70, 10 ceil(1/s))``, and 200 when s > 0.3). Up to 70 nodes are one
    Gauss-Legendre rule in gamma = asin h, more are 10-point panels. The logistic of scale s is analytic
    within pi s of the real axis and |dPhi/dgamma| <= 2, so panels of width <= pi s keep the h-integral
    ~1e-6 accurate however small beta_n is; for broad lobes (s > 0.3) the wrap of phi - Phi to [-pi, pi)
    is a kink in h whose O(n^-2) error is ~1e-4 at 70 nodes and ~1e-5 at 200. ``eta`` must exceed 1.
    """

    name = "chiang2016"
    lobe_names = ("R", "TT", "TRT", "rest")
    options = (BETA_M, BETA_N, BESSEL, N_NODES, DTYPE, BACKEND)
    #: Mitsuba's own ``hair`` renders this model; fiberlab registers no plugin for it
    plugin = False

    def __init__(self, fiber: Fiber, *, beta_m: float | None = None, beta_n: float | None = None,
                 bessel: str = "accurate", n_nodes: int | None = None, dtype: str = "float32",
                 backend: str = "llvm"):
        super().__init__(fiber, dtype=dtype, backend=backend)
        if not fiber.eta > 1.0:
            raise FiberlabError(f"chiang2016 needs eta > 1 (pbrt's azimuthal index sqrt(eta^2 - sin^2)/cos and "
                                f"the residual term assume a denser fiber), got eta = {fiber.eta}")
        bessel = BESSEL.check(bessel)
        beta_m, beta_n, n_nodes = BETA_M.check(beta_m), BETA_N.check(beta_n), N_NODES.check(n_nodes)
        if not fiber.beta > 0.0 and (beta_m is None or beta_n is None):
            raise FiberlabError("chiang2016 derives beta_m and beta_n from beta > 0 (pbrt's model has no smooth "
                                f"limit; its widths stop at {BETA_CLAMP[0]}); got beta = {fiber.beta}: give beta > 0 "
                                "or both beta_m and beta_n")
        self.beta_m = beta_m_from_beckmann(fiber.beta) if beta_m is None else beta_m
        self.beta_n = beta_n_from_beckmann(fiber.beta) if beta_n is None else beta_n
        self.bessel = bessel
        v0 = longitudinal_variance(self.beta_m)
        self.v = (v0, 0.25 * v0, 4.0 * v0, 4.0 * v0)
        self.s = azimuthal_scale(self.beta_n)
        auto = max(70, PANEL_POINTS * math.ceil(1.0 / self.s), 200 if self.s > 0.3 else 0)
        self.n_nodes = auto if n_nodes is None else n_nodes
        self._nodes = None

    # -- helpers ---------------------------------------------------------------------------------------
    def _as(self, x):
        F = self.Float
        if isinstance(x, F):
            return x
        if dr.is_array_v(x):
            return F(x)
        a = np.atleast_1d(np.asarray(x, dtype=np.float64)).ravel()
        return aligned(F, self._cast(a))

    def _cast(self, a: np.ndarray) -> np.ndarray:
        """float64 numpy values in the model's precision."""
        return a.astype(np.float32) if self.dtype == "float32" else a

    def _M(self, p: int, theta_i, theta_o):
        """M_p(theta_i', theta_o; v_p) with pbrt's tilt of theta_i (none for the residual p = 3)."""
        v = self.v[p]
        if self.bessel == "accurate":
            # cone at -theta_i' with theta_i' = theta_i + k alpha; the shared M folds |theta_i'| > pi/2
            # back over the pole (same sin, |cos|), which is exactly pbrt's cos theta' := |cos theta'|
            return _M_exact(self, p, theta_i, theta_o)
        si, ci = dr.sincos(theta_i)
        so, co = dr.sincos(theta_o)
        ci, co = dr.maximum(ci, 0.0), dr.maximum(co, 0.0)
        sp, cp = tilt(si, ci, p, self.fiber.alpha)
        return longitudinal_series(sp, cp, so, co, v, self.bessel)

    def _terms(self, theta_i, h):
        """Attenuations A[p][channel] (p = 0..2, and p = 3 = the closed-form sum over p >= 3) and shifts
        Phi[p] (p = 0..2) at arrival angle theta_i and offset h (shared lobes.azimuthal functions)."""
        eta = self.fiber.eta
        mu = list(self.fiber.mu_a)
        h = dr.clip(h, -1.0, 1.0)
        A = [attenuation(p, h, theta_i, eta, mu) for p in range(P_MAX)]
        A.append(attenuation_residual(P_MAX, h, theta_i, eta, mu))
        eta_p = eta_perp(eta, theta_i)
        Phi = [azimuthal_shift(p, h, eta_p) for p in range(P_MAX)]
        return A, Phi

    def _N(self, phi, Phi_p):
        return logistic_azimuth(phi, Phi_p, self.s)

    # -- near field --------------------------------------------------------------------------------------
    def lobes_near(self, theta_i, theta_o, phi, h) -> dict[str, list]:
        """Per-lobe near-field values at offset h: {lobe: [Float per channel]} (see :meth:`eval_near`)."""
        ti, to, ph, hh = (self._as(x) for x in (theta_i, theta_o, phi, h))
        A, Phi = self._terms(ti, hh)
        out = {}
        for p, name in enumerate(("R", "TT", "TRT")):
            MN = self._M(p, ti, to) * self._N(ph, Phi[p])
            out[name] = [MN * a for a in A[p]]
        M3 = self._M(3, ti, to) * (1.0 / (2.0 * math.pi))
        out["rest"] = [M3 * a for a in A[3]]
        return out

    def eval_near(self, theta_i, theta_o, phi, h) -> list:
        """pbrt-v4's f |cos| = sum_{p<3} M_p A_p N_p + M_3 A_3 / (2 pi) at fixed offset h, per channel.

        theta_i, h belong to the arrival (light) direction, theta_o to the exit, phi = phi_o - phi_i
        (radians, fiber frame). Equals Mitsuba 3 ``hair``'s ``eval(ctx, si, wo)`` with si.wi = omega_i,
        wo = omega_o (which already includes the cosine) and pbrt's f(wo=omega_i, wi=omega_o) |cos|.
        Its integral over omega_o is sum_p A_p(theta_i, h).
        """
        return sum_lobes(self.lobes_near(theta_i, theta_o, phi, h))

    # -- far field ---------------------------------------------------------------------------------------
    def quadrature(self) -> tuple[np.ndarray, np.ndarray]:
        """(h_k, w_k) with sum_k w_k g(h_k) ~ 1/2 int_{-1}^{1} g(h) dh: Gauss-Legendre in gamma = asin h."""
        if self._nodes is None:
            n = self.n_nodes
            if n <= 70:
                x, w = (np.asarray(a, dtype=np.float64) for a in gauss_legendre(n))
                g = 0.5 * math.pi * x
                wg = 0.5 * math.pi * w
            else:
                panels = math.ceil(n / PANEL_POINTS)
                x, w = (np.asarray(a, dtype=np.float64) for a in gauss_legendre(PANEL_POINTS))
                edges = np.linspace(-0.5 * math.pi, 0.5 * math.pi, panels + 1)
                half = 0.5 * np.diff(edges)
                mid = 0.5 * (edges[1:] + edges[:-1])
                g = (mid[:, None] + half[:, None] * x[None, :]).ravel()
                wg = (half[:, None] * w[None, :]).ravel()
            self._nodes = (np.sin(g), 0.5 * wg * np.cos(g))      # dh = cos(gamma) d gamma; 1/2 = pdf of h
        return self._nodes

    def lobes(self, theta_i, theta_o, phi) -> dict[str, list]:
        """Far-field BCSDF per lobe, S = 1/2 int f(h) dh, per steradian: {lobe: [Float per channel]}.

        M_p does not depend on h and is factored out; the h-integral of A_p N_p runs over
        :meth:`quadrature` in batches (:mod:`fiberlab.lobes.quadrature`): when theta_i is one value
        (as in :meth:`image`), A_p and Phi are tabulated once over the nodes and memory stays at a
        few arrays of the input width; otherwise blocks of (points x nodes) are reduced with
        ``dr.block_sum``.
        """
        F = self.Float
        ti, to, ph = (self._as(x) for x in (theta_i, theta_o, phi))
        n = max(dr.width(ti), dr.width(to), dr.width(ph))
        if shares_one_value(ti):
            acc, rest = self._azimuthal_uniform(float(np.asarray(ti, dtype=np.float64).ravel()[0]), ph)
        else:
            acc, rest = self._azimuthal_general(ti, ph, n)
        out = {}
        for p, name in enumerate(("R", "TT", "TRT")):
            M = self._M(p, ti, to)
            out[name] = [M * a for a in acc[p]]
        M3 = self._M(3, ti, to) * (1.0 / (2.0 * math.pi))
        out["rest"] = [M3 * r for r in rest]
        if n > 1:
            out = {k: broadcast(F, n, *vals) for k, vals in out.items()}
        return out

    def _azimuthal_uniform(self, theta_i: float, phi):
        """The h-integrals 1/2 int A_p(h) N_p(phi - Phi(p, h)) dh (p = 0..2, per channel) and
        1/2 int A_3(h) dh at one arrival angle theta_i: A_p and Phi tabulated once over the nodes.
        Returns (acc[p][channel] of phi's width, rest[channel])."""
        F = self.Float
        hk, wk = self.quadrature()
        H, W = padded_nodes(F, hk, wk, node_chunk(len(hk), dr.width(phi), uniform=True), self._cast)
        A_tab, Phi_tab = self._terms(aligned(F, self._cast(np.full(dr.width(H), theta_i))), H)
        A_tab = [[a * W for a in row] for row in A_tab]
        dr.eval(A_tab, Phi_tab)
        rest = [dr.sum(a) for a in A_tab[3]]
        acc = sum_over_tabulated_nodes(F, A_tab[:P_MAX], Phi_tab, phi, self._N, also_eval=(rest,))
        return acc, rest

    def _azimuthal_general(self, ti, ph, n: int):
        """:meth:`_azimuthal_uniform` for n points of different theta_i (blocks of points x nodes)."""
        F = self.Float
        hk, wk = self.quadrature()
        chunk = node_chunk(len(hk), n, uniform=False)
        H, W = padded_nodes(F, hk, wk, chunk, self._cast)
        n_ch = len(self.fiber.mu_a)
        acc = [[dr.zeros(F, n) for _ in range(n_ch)] for _ in range(P_MAX)]
        rest = [dr.zeros(F, n) for _ in range(n_ch)]
        for t_l, p_l, h_l, w_l in node_blocks(F, H, W, ti, ph, n, chunk):
            A_all, Phi = self._terms(t_l, h_l)
            for p in range(P_MAX):
                N = self._N(p_l, Phi[p]) * w_l
                acc[p] = [s + dr.block_sum(a * N, chunk) for s, a in zip(acc[p], A_all[p])]
            rest = [r + dr.block_sum(a * w_l, chunk) for r, a in zip(rest, A_all[3])]
            dr.eval(acc, rest)
        return acc, rest

    def image(self, theta_i: float, resolution=(400, 100), supersample: int = 3, phi_i=0.0):
        """:meth:`FiberModel.image`, computed on the two axes separately. At one theta_i the far
        field factors exactly, S_p(theta_o, phi) = M_p(theta_i, theta_o) x 1/2 int A_p N_p dh (phi)
        (A_p and Phi depend on theta_i and h only), and on the tensor grid of sub-samples the bin
        average of a product of a theta factor and a phi factor is the product of their 1-D bin
        averages. Same numbers as the 2-D path (to float rounding) at ~n_theta times fewer
        h-integrals; the speed that makes chiang2016 affordable over the suite's whole grid."""
        theta_i, g, th, ph = self.image_grid(theta_i, resolution, supersample, phi_i)
        k = th.shape[1]
        F = self.Float
        acc, rest = self._azimuthal_uniform(theta_i, aligned(F, self._cast(ph.ravel())))
        to = aligned(F, self._cast(th.ravel()))
        ti = aligned(F, self._cast(np.full(th.size, theta_i)))
        row = lambda x: np.asarray(x, dtype=np.float64).reshape(-1, k).mean(axis=1)   # noqa: E731
        M = [row(self._M(p, ti, to)) for p in range(P_MAX + 1)]
        n_mu = len(self.fiber.mu_a)
        S = np.zeros((len(LOBES), n_mu, g.n_theta, g.n_phi))
        for p, name in enumerate(("R", "TT", "TRT")):
            for c in range(n_mu):
                S[LOBES.index(name), c] = M[p][:, None] * row(acc[p][c])[None, :]
        for c in range(n_mu):
            S[LOBES.index("rest"), c] = (M[3] * (float(rest[c][0]) / (2.0 * math.pi)))[:, None]
        return self.image_dataset(S, g, theta_i)

    # -- sampling (module docstring "Sampling") -------------------------------------------------------
    sample_dimensions = 4

    @public_call
    def sample(self, wi, u):
        """Draw omega_o for omega_i = ``wi``: h uniform, then :func:`sample_near`.

        ``u``: 4 Floats in [0, 1) (h, lobe + azimuth, two for theta_o). Returns ``(wo, weight, pdf)`` with
        wo = (x, y, z), weight = [S / pdf per channel] (0 where pdf = 0) and pdf = :meth:`pdf` (wo).
        """
        F = self.Float
        if len(u) < 4:
            raise ValueError(f"chiang2016 sampling needs 4 uniforms per sample, got {len(u)}")
        wi = _direction(self, wi)
        uh, uc, u1, u2 = (self._as(x) for x in u[:4])
        n = max(dr.width(uh), dr.width(uc), dr.width(u1), dr.width(u2), *(dr.width(c) for c in wi))
        ti, phi_i = angles(*wi)
        h = dr.clip(2.0 * uh - 1.0, -1.0, 1.0)
        theta_o, phi, _ = sample_near(self, ti, h, [uc, u1, u2])
        wo = direction(theta_o, wrap_pi(phi_i + phi))
        wo = tuple(broadcast(F, n, *wo))
        dr.eval(wo)
        pdf_val = self.pdf(wi, wo)
        S = self.eval(wi, wo)
        ok = pdf_val > 0.0
        weight = []
        for s in S:
            w = dr.select(ok, s / dr.select(ok, pdf_val, 1.0), 0.0)
            weight.append(dr.select(dr.isfinite(w), dr.maximum(w, 0.0), 0.0))
        pdf_val = broadcast(F, n, pdf_val)[0]
        weight = broadcast(F, n, *weight)
        return wo, weight, pdf_val

    @public_call
    def pdf(self, wi, wo):
        """Solid-angle density with which :meth:`sample` draws ``wo`` given ``wi`` (the h-marginal of
        the module docstring)."""
        wi, wo = _direction(self, wi), _direction(self, wo)
        ti, phi_i = angles(*wi)
        to, phi_o = angles(*wo)
        G, R = _azimuthal_marginal(self, ti, wrap_pi(phi_o - phi_i))
        out = _M_exact(self, 3, ti, to) * (R * dr.inv_two_pi)
        for p in range(P_MAX):
            out = out + _M_exact(self, p, ti, to) * G[p]
        return dr.select(dr.isfinite(out), dr.maximum(out, 0.0), 0.0)

    def describe(self) -> dict:
        return dict(beta_m=self.beta_m, beta_n=self.beta_n, bessel=self.bessel, n_nodes=int(self.n_nodes),
                    v0=self.v[0], s=self.s)

    def __repr__(self) -> str:
        f = self.fiber
        return (f"Chiang2016(eta={f.eta}, beta_m={self.beta_m:.4g}, beta_n={self.beta_n:.4g}, "
                f"alpha={f.alpha:.4g}, mu_a={f.mu_a}, bessel={self.bessel!r})")


# --- the sampler's pieces ------------------------------------------------------------------------------

def _direction(model, w):
    return tuple(model._as(c) for c in w)


def _M_exact(model, p: int, theta_i, theta_o):
    """Exact M_p(theta_i', theta_o; v_p), cone at -(theta_i + k_p alpha) (what sample_longitudinal draws)."""
    return longitudinal_scattering(model.v[p], -(theta_i + _TILT.get(p, 0.0) * model.fiber.alpha), theta_o)


def _proxy(model, theta_i, h):
    """(P[p] for p = 0..3, Phi[p] for p = 0..2) at (theta_i, h): lobe probabilities from the channel
    averages of A_p (pbrt-v4's ``apPdf``) and the specular azimuths."""
    A, Phi = model._terms(theta_i, h)
    n_ch = len(A[0])
    abar = [sum(a[1:], a[0]) * (1.0 / n_ch) if n_ch > 1 else a[0] for a in A]
    total = abar[0] + abar[1] + abar[2] + abar[3]
    inv = dr.select(total > 0.0, 1.0 / total, 0.0)
    return [a * inv for a in abar], Phi


def lobe_pdf(model: Chiang2016, theta_i, h) -> list:
    """P(p | h) for p = 0..3 (R, TT, TRT, rest) at arrival angle theta_i and offset h."""
    ti, hh = model._as(theta_i), model._as(h)
    return _proxy(model, ti, hh)[0]


def sample_near(model: Chiang2016, theta_i, h, u):
    """pbrt-v4's near-field sampler at a fixed offset h.

    ``u = [u_lobe_and_azimuth, u_theta1, u_theta2]`` (Floats in [0, 1)). Returns ``(theta_o, phi, p)``:
    exit inclination, exit azimuth relative to the arrival one (phi = phi_o - phi_i, wrapped to
    [-pi, pi)) and the chosen lobe (UInt32, 3 = rest). Density per solid angle: :func:`pdf_near`.
    """
    F = model.Float
    UInt = model.mod.UInt32
    ti, hh = model._as(theta_i), model._as(h)
    uc, u1, u2 = (model._as(x) for x in u)
    n = max(dr.width(ti), dr.width(hh), dr.width(uc), dr.width(u1), dr.width(u2))
    ti, hh, uc, u1, u2 = broadcast(F, n, ti, hh, uc, u1, u2)
    P, Phi = _proxy(model, ti, dr.clip(hh, -1.0, 1.0))

    # lobe choice from the cumulative P, with the rescaled remainder of uc kept for the azimuth
    c0 = P[0]
    c1 = c0 + P[1]
    c2 = c1 + P[2]
    p = dr.select(uc < c0, UInt(0), dr.select(uc < c1, UInt(1), dr.select(uc < c2, UInt(2), UInt(3))))
    lo = dr.select(p == 0, 0.0, dr.select(p == 1, c0, dr.select(p == 2, c1, c2)))
    hi = dr.select(p == 0, c0, dr.select(p == 1, c1, dr.select(p == 2, c2, 1.0)))
    width = hi - lo
    ur = dr.select(width > 0.0, (uc - lo) / width, 0.0)
    # floored at half a float32 cell (lobes.longitudinal.U_FLOOR): ur = 0 would put the azimuth at
    # -pi from the lobe, where a narrow logistic (and so the pdf) underflows to 0
    ur = dr.clip(ur, U_FLOOR, _ONE_MINUS_EPS)

    # longitudinal: exact M_p sampling around the tilted cone
    alpha = model.fiber.alpha
    k = dr.select(p == 0, _TILT[0], dr.select(p == 1, _TILT[1], dr.select(p == 2, _TILT[2], 0.0)))
    v = dr.select(p == 0, model.v[0], dr.select(p == 1, model.v[1], dr.select(p == 2, model.v[2], model.v[3])))
    theta_o = sample_longitudinal(u1, u2, v, -(ti + k * alpha))

    # azimuth: trimmed logistic around Phi(p, h) for p < 3, uniform for the rest
    shift = dr.select(p == 0, Phi[0], dr.select(p == 1, Phi[1], Phi[2]))
    delta = sample_trimmed_logistic(ur, model.s)
    phi = dr.select(p < P_MAX, shift + delta, dr.two_pi * ur)
    return theta_o, wrap_pi(phi), p


def pdf_near(model: Chiang2016, theta_i, theta_o, phi, h):
    """Near-field density per solid angle of :func:`sample_near` at offset h:
    ``sum_{p<3} P(p|h) M_p N_p(phi - Phi(p, h)) + P(3|h) M_3 / (2 pi)`` (M exact)."""
    ti, to, ph, hh = (model._as(x) for x in (theta_i, theta_o, phi, h))
    P, Phi = _proxy(model, ti, dr.clip(hh, -1.0, 1.0))
    out = _M_exact(model, 3, ti, to) * (P[3] * dr.inv_two_pi)
    for p in range(P_MAX):
        out = out + _M_exact(model, p, ti, to) * P[p] * model._N(ph, Phi[p])
    return out


def _azimuthal_marginal(model: Chiang2016, ti, ph):
    """(G[p] for p < 3, R): G_p(phi) = sum_k w_k P(p|h_k) N_p(phi - Phi(p, h_k)), R = sum_k w_k P(3|h_k),
    over the model's h-quadrature, at arrays theta_i, phi (widths 1 or n)."""
    F = model.Float
    n = max(dr.width(ti), dr.width(ph))
    hk, wk = model.quadrature()
    uniform = shares_one_value(ti)
    chunk = node_chunk(len(hk), n, uniform)
    H, W = padded_nodes(F, hk, wk, chunk, model._cast)
    if uniform:
        ph = broadcast(F, n, ph)[0]
        theta_i = float(np.asarray(ti, dtype=np.float64).ravel()[0])
        P_tab, Phi_tab = _proxy(model, F(model._cast(np.full(dr.width(H), theta_i))), H)
        P_tab = [a * W for a in P_tab]
        dr.eval(P_tab, Phi_tab)
        R = dr.zeros(F, n) + dr.sum(P_tab[3])
        G = [row[0] for row in sum_over_tabulated_nodes(F, [[a] for a in P_tab[:P_MAX]], Phi_tab, ph, model._N)]
        return G, R
    G = [dr.zeros(F, n) for _ in range(P_MAX)]
    R = dr.zeros(F, n)
    for t_l, p_l, h_l, w_l in node_blocks(F, H, W, ti, ph, n, chunk):
        P, Phi = _proxy(model, t_l, h_l)
        for p in range(P_MAX):
            G[p] = G[p] + dr.block_sum(P[p] * w_l * model._N(p_l, Phi[p]), chunk)
        R = R + dr.block_sum(P[3] * w_l, chunk)
        dr.eval(G, R)
    return G, R
