"""Chiang, Bitterli, Tappan, Burley 2016 as implemented by pbrt-v4 (``HairBxDF``) and Mitsuba 3 (``hair``).

The near-field model at a fixed offset h (MATH.md §3) is ::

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
deviation of about sqrt(2) beta both in theta_o and in phi (MATH.md §6.12): beta_m solves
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
asymptotic branch carries 1/(16x) instead of 1/(8x), so M integrates to 0.997-0.9999 (MATH.md §1.2).
"""
from __future__ import annotations

import math

import drjit as dr
import numpy as np

from ..errors import FiberlabError
from ..fiber import Fiber
from ..frame import eta_perp, wrap_pi
from ..grid import LOBES
from ..lobes.azimuthal import attenuation, attenuation_residual, azimuthal_shift
from ..lobes.longitudinal import longitudinal_scattering
from ..special import gauss_legendre
from .base import FiberModel

P_MAX = 3
SQRT_PI_OVER_8 = math.sqrt(math.pi / 8.0)
BESSEL_MODES = ("accurate", "pbrt", "mitsuba")
#: pbrt-v4 clamps both roughnesses to this range (HairMaterial::GetBxDF); the Beckmann defaults are too
BETA_CLAMP = (0.01, 1.0)
#: Gauss-Legendre points per panel of the h-quadrature (in gamma = asin h)
PANEL_POINTS = 10
#: lanes (points x h-nodes) per kernel in the far field when theta_i varies
_LANES = 1 << 20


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


# --- the trimmed logistic (pbrt's azimuthal distribution) -------------------------------------------

def logistic(x, s):
    """Logistic density l(x, s) = e^{-|x|/s} / (s (1 + e^{-|x|/s})^2)."""
    e = dr.exp(-dr.abs(x) / s)
    return e / (s * dr.square(1.0 + e))


def logistic_cdf(x, s):
    """Logistic CDF L(x, s) = 1 / (1 + e^{-x/s})."""
    return 1.0 / (1.0 + dr.exp(-x / s))


def _cdf_scalar(x: float, s: float) -> float:
    return 1.0 / (1.0 + math.exp(min(-x / s, 700.0)))


def trimmed_logistic(x, s, a: float = -math.pi, b: float = math.pi):
    """The logistic restricted to [a, b] and renormalised: l(x, s) / (L(b, s) - L(a, s)) (0 outside)."""
    norm = _cdf_scalar(b, s) - _cdf_scalar(a, s)
    return dr.select((x >= a) & (x <= b), logistic(x, s) / norm, 0.0)


def sample_trimmed_logistic(u, s, a: float = -math.pi, b: float = math.pi):
    """Invert the CDF of :func:`trimmed_logistic`: x = -s ln(1/u' - 1), u' = L(a) + u (L(b) - L(a)), clamped to [a, b]."""
    la, lb = _cdf_scalar(a, s), _cdf_scalar(b, s)
    up = la + u * (lb - la)
    x = -s * dr.log(1.0 / up - 1.0)
    return dr.clip(x, a, b)


# --- tilt and pbrt's numerical longitudinal term ------------------------------------------------------

_TILT = {0: -2.0, 1: 1.0, 2: 4.0}   # theta' = theta + k alpha for the lobes p = 0, 1, 2


def tilt(sin_t, cos_t, p: int, alpha: float):
    """(sin theta', |cos theta'|) of theta' = theta - 2 alpha (p=0), theta + alpha (p=1), theta + 4 alpha (p=2),
    theta (p >= 3), as pbrt-v4 rotates its wo (MATH.md §3.5)."""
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
    big = x + 0.5 * (-math.log(2.0 * math.pi) + dr.log(1.0 / dr.maximum(x, 1e-30)) + 1.0 / (8.0 * dr.maximum(x, 1e-30)))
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

def _check_beta(name: str, value) -> float:
    try:
        b = float(value)
    except (TypeError, ValueError):
        raise FiberlabError(f"{name} must be a number in (0, 1], got {value!r}") from None
    if not math.isfinite(b) or not (0.0 < b <= 1.0):
        raise FiberlabError(f"{name} (pbrt's {'longitudinal' if name == 'beta_m' else 'azimuthal'} roughness) "
                            f"must lie in (0, 1], got {value!r}")
    return b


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

    def __init__(self, fiber: Fiber, *, beta_m: float | None = None, beta_n: float | None = None,
                 bessel: str = "accurate", n_nodes: int | None = None, dtype: str = "float32",
                 backend: str = "llvm"):
        super().__init__(fiber, dtype=dtype, backend=backend)
        if not fiber.eta > 1.0:
            raise FiberlabError(f"chiang2016 needs eta > 1 (pbrt's azimuthal index sqrt(eta^2 - sin^2)/cos and "
                                f"the residual term assume a denser fiber), got eta = {fiber.eta}")
        if bessel not in BESSEL_MODES:
            raise FiberlabError(f"bessel must be one of {', '.join(BESSEL_MODES)}, got {bessel!r}")
        self.beta_m = beta_m_from_beckmann(fiber.beta) if beta_m is None else _check_beta("beta_m", beta_m)
        self.beta_n = beta_n_from_beckmann(fiber.beta) if beta_n is None else _check_beta("beta_n", beta_n)
        self.bessel = bessel
        v0 = longitudinal_variance(self.beta_m)
        self.v = (v0, 0.25 * v0, 4.0 * v0, 4.0 * v0)
        self.s = azimuthal_scale(self.beta_n)
        auto = max(70, PANEL_POINTS * math.ceil(1.0 / self.s), 200 if self.s > 0.3 else 0)
        if n_nodes is None:
            self.n_nodes = auto
        else:
            try:
                n = int(n_nodes)
            except (TypeError, ValueError):
                raise FiberlabError(f"n_nodes must be a positive integer, got {n_nodes!r}") from None
            if n < 1 or n != n_nodes:
                raise FiberlabError(f"n_nodes must be a positive integer, got {n_nodes!r}")
            self.n_nodes = n
        self._nodes = None

    # -- helpers ---------------------------------------------------------------------------------------
    def _as(self, x):
        F = self.Float
        if isinstance(x, F):
            return x
        if dr.is_array_v(x):
            return F(x)
        a = np.atleast_1d(np.asarray(x, dtype=np.float64)).ravel()
        return F(a.astype(np.float32) if self.dtype == "float32" else a)

    def _M(self, p: int, theta_i, theta_o):
        """M_p(theta_i', theta_o; v_p) with pbrt's tilt of theta_i (none for the residual p = 3)."""
        v = self.v[p]
        if self.bessel == "accurate":
            # cone at -theta_i' with theta_i' = theta_i + k alpha; the shared M folds |theta_i'| > pi/2
            # back over the pole (same sin, |cos|), which is exactly pbrt's cos theta' := |cos theta'|
            return longitudinal_scattering(v, -(theta_i + _TILT.get(p, 0.0) * self.fiber.alpha), theta_o)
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
        return trimmed_logistic(wrap_pi(phi - Phi_p), self.s)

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
        per = self.lobes_near(theta_i, theta_o, phi, h)
        total = None
        for chans in per.values():
            total = list(chans) if total is None else [a + b for a, b in zip(total, chans)]
        return total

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
        :meth:`quadrature` in batches (one cached kernel per batch). When theta_i is one value (as in
        :meth:`image`), A_p and Phi are tabulated once over the nodes and memory stays at a few arrays
        of the input width; otherwise blocks of (points x nodes) of at most 2^20 lanes are reduced with
        ``dr.block_sum``.
        """
        F = self.Float
        ti, to, ph = (self._as(x) for x in (theta_i, theta_o, phi))
        n = max(dr.width(ti), dr.width(to), dr.width(ph))
        ti_np = np.asarray(ti, dtype=np.float64)
        uniform = ti_np.size >= 1 and bool(np.all(ti_np == ti_np[0]))
        hk, wk = self.quadrature()
        K = len(hk)
        n_ch = len(self.fiber.mu_a)
        UInt = self.mod.UInt32
        cast = (lambda a: a.astype(np.float32)) if self.dtype == "float32" else (lambda a: a)
        # nodes per kernel: B unrolled nodes (tabulated path) or a block of Kc nodes x n points (general path)
        chunk = 8 if uniform else max(1, min(K, _LANES // max(n, 1)))
        pad = (-K) % chunk
        H = F(cast(np.concatenate([hk, np.zeros(pad)])))
        W = F(cast(np.concatenate([wk, np.zeros(pad)])))
        acc = [[dr.zeros(F, n) for _ in range(n_ch)] for _ in range(P_MAX)]

        if uniform:
            acc, rest = self._azimuthal_uniform(float(ti_np[0]), ph)
        else:
            # lane = point * Kc + node: one trace per block, reduced with block_sum
            full = lambda x: x if dr.width(x) == n else dr.zeros(F, n) + x
            pt = dr.repeat(dr.arange(UInt, n), chunk)
            node = dr.tile(dr.arange(UInt, chunk), n)
            t_l, p_l = dr.gather(F, full(ti), pt), dr.gather(F, full(ph), pt)
            dr.eval(t_l, p_l, node)
            rest = [dr.zeros(F, n) for _ in range(n_ch)]
            for k0 in range(0, K + pad, chunk):
                idx = node + dr.opaque(UInt, k0)
                w_l = dr.gather(F, W, idx)
                A_all, Phi = self._terms(t_l, dr.gather(F, H, idx))
                for p in range(P_MAX):
                    N = self._N(p_l, Phi[p]) * w_l
                    acc[p] = [s + dr.block_sum(a * N, chunk) for s, a in zip(acc[p], A_all[p])]
                rest = [r + dr.block_sum(a * w_l, chunk) for r, a in zip(rest, A_all[3])]
                dr.eval(acc, rest)

        out = {}
        for p, name in enumerate(("R", "TT", "TRT")):
            M = self._M(p, ti, to)
            out[name] = [M * a for a in acc[p]]
        M3 = self._M(3, ti, to) * (1.0 / (2.0 * math.pi))
        out["rest"] = [M3 * r for r in rest]
        if n > 1:
            out = {k: [v if dr.width(v) == n else dr.zeros(F, n) + v for v in vals] for k, vals in out.items()}
        return out

    def _azimuthal_uniform(self, theta_i: float, phi):
        """The h-integrals 1/2 int A_p(h) N_p(phi - Phi(p, h)) dh (p = 0..2, per channel) and
        1/2 int A_3(h) dh at one arrival angle theta_i: A_p and Phi are tabulated once over the
        nodes, then gathered in unrolled batches of 8 nodes (one cached kernel per batch).
        Returns (acc[p][channel] of phi's width, rest[channel])."""
        F = self.Float
        n = dr.width(phi)
        hk, wk = self.quadrature()
        K = len(hk)
        n_ch = len(self.fiber.mu_a)
        UInt = self.mod.UInt32
        cast = (lambda a: a.astype(np.float32)) if self.dtype == "float32" else (lambda a: a)
        chunk = 8
        pad = (-K) % chunk
        H = F(cast(np.concatenate([hk, np.zeros(pad)])))
        W = F(cast(np.concatenate([wk, np.zeros(pad)])))
        acc = [[dr.zeros(F, n) for _ in range(n_ch)] for _ in range(P_MAX)]
        A_tab, Phi_tab = self._terms(F(cast(np.full(K + pad, theta_i))), H)
        A_tab = [[a * W for a in row] for row in A_tab]
        dr.eval(A_tab, Phi_tab)
        rest = [dr.sum(a) for a in A_tab[3]]
        for k0 in range(0, K + pad, chunk):
            base = dr.opaque(UInt, k0)
            for j in range(chunk):
                idx = base + j
                for p in range(P_MAX):
                    N = self._N(phi, dr.gather(F, Phi_tab[p], idx))
                    acc[p] = [s + dr.gather(F, A_tab[p][c], idx) * N for c, s in enumerate(acc[p])]
            dr.eval(acc, rest)
        return acc, rest

    def image(self, theta_i: float, resolution=(400, 100), supersample: int = 3):
        """:meth:`FiberModel.image`, computed on the two axes separately. At one theta_i the far
        field factors exactly, S_p(theta_o, phi) = M_p(theta_i, theta_o) x 1/2 int A_p N_p dh (phi)
        (A_p and Phi depend on theta_i and h only), and on the tensor grid of sub-samples the bin
        average of a product of a theta factor and a phi factor is the product of their 1-D bin
        averages. Same numbers as the 2-D path (to float rounding) at ~n_theta times fewer
        h-integrals; the speed that makes chiang2016 affordable over the suite's whole grid."""
        theta_i, g, th, ph = self._image_grid(theta_i, resolution, supersample)
        k = th.shape[1]
        F = self.Float
        cast = (lambda a: a.astype(np.float32)) if self.dtype == "float32" else (lambda a: a)
        acc, rest = self._azimuthal_uniform(theta_i, F(cast(ph.ravel())))
        to = F(cast(th.ravel()))
        ti = F(cast(np.full(th.size, theta_i)))
        row = lambda x: np.asarray(x, dtype=np.float64).reshape(-1, k).mean(axis=1)   # noqa: E731
        M = [row(self._M(p, ti, to)) for p in range(P_MAX + 1)]
        n_mu = len(self.fiber.mu_a)
        S = np.zeros((len(LOBES), n_mu, g.n_theta, g.n_phi))
        for p, name in enumerate(("R", "TT", "TRT")):
            for c in range(n_mu):
                S[LOBES.index(name), c] = M[p][:, None] * row(acc[p][c])[None, :]
        for c in range(n_mu):
            S[LOBES.index("rest"), c] = (M[3] * (float(rest[c][0]) / (2.0 * math.pi)))[:, None]
        return self._image_dataset(S, g, theta_i)

    # -- sampling (fiberlab.sampling.chiang2016) ----------------------------------------------------
    sample_dimensions = 4

    def sample(self, wi, u):
        from ..sampling.chiang2016 import sample

        return sample(self, wi, u)

    def pdf(self, wi, wo):
        from ..sampling.chiang2016 import pdf

        return pdf(self, wi, wo)

    def describe(self) -> dict:
        return dict(beta_m=self.beta_m, beta_n=self.beta_n, bessel=self.bessel, n_nodes=int(self.n_nodes),
                    v0=self.v[0], s=self.s)

    def __repr__(self) -> str:
        f = self.fiber
        return (f"Chiang2016(eta={f.eta}, beta_m={self.beta_m:.4g}, beta_n={self.beta_n:.4g}, "
                f"alpha={f.alpha:.4g}, mu_a={f.mu_a}, bessel={self.bessel!r})")
