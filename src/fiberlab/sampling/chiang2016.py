"""Importance sampling of the far-field Chiang 2016 model (pbrt-v4's sampler, h drawn uniformly).

:class:`fiberlab.models.chiang2016.Chiang2016` evaluates the far field ``S = 1/2 int f(h) dh`` of the
pbrt-v4 near-field model ``f(h)`` (MATH.md §3). Its sampler is (MATH.md §2.2, §3.6):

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
marginal over h (MATH.md §2.2 item 6)::

    pdf(omega_o) = 1/2 int sum_p P(p | h) M_p(theta_i, theta_o) N_p(phi - Phi(p, h)) dh
                 = sum_{p<3} M_p  sum_k w_k P(p | h_k) N_p(phi - Phi(p, h_k))  +  M_3 / (2 pi) sum_k w_k P(3 | h_k)

evaluated with the model's own h-quadrature (:meth:`Chiang2016.quadrature`, the nodes that
:meth:`Chiang2016.lobes` uses). M here is always the exact M (:func:`longitudinal_scattering`),
because that is what step 3 draws, whatever ``bessel`` the model evaluates S with.

Weight = ``S(omega_i, omega_o) / pdf`` per channel (``model.eval``). At mu_a = 0, sum_q A_q = 1, so
``P(p | h) = A_p`` and pdf = S node by node: the weight is 1 up to rounding (bessel="accurate"),
or the ratio of the series M to the exact M (0.997-1) for bessel="pbrt"/"mitsuba".

Uniforms: ``u = [u_h, u_lobe_and_azimuth, u_theta1, u_theta2]`` (``model.sample_dimensions = 4``).

The near-field pieces (at a fixed h) are public: :func:`lobe_pdf`, :func:`sample_near`, :func:`pdf_near`.
"""
from __future__ import annotations

import math

import drjit as dr
import numpy as np

from ..frame import angles, direction, wrap_pi
from ..lobes.longitudinal import longitudinal_scattering, sample_longitudinal
from ..models.chiang2016 import _TILT, P_MAX, sample_trimmed_logistic

__all__ = ["lobe_pdf", "sample_near", "pdf_near", "sample", "pdf"]

_INV_2PI = 1.0 / (2.0 * math.pi)
_ONE_MINUS = 1.0 - 2.0 ** -24          # largest float32 below 1
#: nodes per kernel in the tabulated (single theta_i) marginal, and lanes per kernel otherwise
_UNROLL = 8
_LANES = 1 << 20


def _tilt_k(p: int) -> float:
    return _TILT.get(p, 0.0)


def _M(model, p: int, theta_i, theta_o):
    """Exact M_p(theta_i', theta_o; v_p), cone at -(theta_i + k_p alpha) (what sample_longitudinal draws)."""
    return longitudinal_scattering(model.v[p], -(theta_i + _tilt_k(p) * model.fiber.alpha), theta_o)


def _proxy(model, theta_i, h):
    """(P[p] for p = 0..3, Phi[p] for p = 0..2) at (theta_i, h): lobe probabilities from the channel
    averages of A_p (pbrt-v4's ``apPdf``) and the specular azimuths."""
    A, Phi = model._terms(theta_i, h)
    n_ch = len(A[0])
    abar = [sum(a[1:], a[0]) * (1.0 / n_ch) if n_ch > 1 else a[0] for a in A]
    total = abar[0] + abar[1] + abar[2] + abar[3]
    inv = dr.select(total > 0.0, 1.0 / total, 0.0)
    return [a * inv for a in abar], Phi


def lobe_pdf(model, theta_i, h) -> list:
    """P(p | h) for p = 0..3 (R, TT, TRT, rest) at arrival angle theta_i and offset h."""
    ti, hh = model._as(theta_i), model._as(h)
    return _proxy(model, ti, hh)[0]


def _broadcast(F, n, *xs):
    return [x if dr.width(x) == n else dr.zeros(F, n) + x for x in xs]


def sample_near(model, theta_i, h, u):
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
    ti, hh, uc, u1, u2 = _broadcast(F, n, ti, hh, uc, u1, u2)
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
    ur = dr.clip(ur, 0.0, _ONE_MINUS)

    # longitudinal: exact M_p sampling around the tilted cone
    alpha = model.fiber.alpha
    k = dr.select(p == 0, _tilt_k(0), dr.select(p == 1, _tilt_k(1), dr.select(p == 2, _tilt_k(2), 0.0)))
    v = dr.select(p == 0, model.v[0], dr.select(p == 1, model.v[1], dr.select(p == 2, model.v[2], model.v[3])))
    theta_o = sample_longitudinal(u1, u2, v, -(ti + k * alpha))

    # azimuth: trimmed logistic around Phi(p, h) for p < 3, uniform for the rest
    shift = dr.select(p == 0, Phi[0], dr.select(p == 1, Phi[1], Phi[2]))
    delta = sample_trimmed_logistic(ur, model.s)
    phi = dr.select(p < P_MAX, shift + delta, dr.two_pi * ur)
    return theta_o, wrap_pi(phi), p


def pdf_near(model, theta_i, theta_o, phi, h):
    """Near-field density per solid angle of :func:`sample_near` at offset h:
    ``sum_{p<3} P(p|h) M_p N_p(phi - Phi(p, h)) + P(3|h) M_3 / (2 pi)`` (M exact)."""
    ti, to, ph, hh = (model._as(x) for x in (theta_i, theta_o, phi, h))
    P, Phi = _proxy(model, ti, dr.clip(hh, -1.0, 1.0))
    out = _M(model, 3, ti, to) * (P[3] * _INV_2PI)
    for p in range(P_MAX):
        out = out + _M(model, p, ti, to) * P[p] * model._N(ph, Phi[p])
    return out


def _azimuthal_marginal(model, ti, ph):
    """(G[p] for p < 3, R): G_p(phi) = sum_k w_k P(p|h_k) N_p(phi - Phi(p, h_k)), R = sum_k w_k P(3|h_k),
    over the model's h-quadrature, at arrays theta_i, phi (widths 1 or n)."""
    F = model.Float
    UInt = model.mod.UInt32
    n = max(dr.width(ti), dr.width(ph))
    hk, wk = model.quadrature()
    K = len(hk)
    cast = (lambda a: a.astype(np.float32)) if model.dtype == "float32" else (lambda a: a)
    ti_np = np.asarray(ti, dtype=np.float64).ravel()
    uniform = ti_np.size >= 1 and bool(np.all(ti_np == ti_np[0]))
    chunk = _UNROLL if uniform else max(1, min(K, _LANES // max(n, 1)))
    pad = (-K) % chunk
    H = F(cast(np.concatenate([hk, np.zeros(pad)])))
    W = F(cast(np.concatenate([wk, np.zeros(pad)])))          # padded nodes carry weight 0
    G = [dr.zeros(F, n) for _ in range(P_MAX)]
    if uniform:
        ph = _broadcast(F, n, ph)[0]
        P_tab, Phi_tab = _proxy(model, F(cast(np.full(K + pad, ti_np[0]))), H)
        P_tab = [a * W for a in P_tab]
        dr.eval(P_tab, Phi_tab)
        R = dr.zeros(F, n) + dr.sum(P_tab[3])
        for k0 in range(0, K + pad, chunk):
            base = dr.opaque(UInt, k0)
            for j in range(chunk):
                idx = base + j
                for p in range(P_MAX):
                    G[p] = G[p] + dr.gather(F, P_tab[p], idx) * model._N(ph, dr.gather(F, Phi_tab[p], idx))
            dr.eval(G)
    else:
        ti, ph = _broadcast(F, n, ti, ph)
        pt = dr.repeat(dr.arange(UInt, n), chunk)
        node = dr.tile(dr.arange(UInt, chunk), n)
        t_l, p_l = dr.gather(F, ti, pt), dr.gather(F, ph, pt)
        dr.eval(t_l, p_l, node)
        R = dr.zeros(F, n)
        for k0 in range(0, K + pad, chunk):
            idx = node + dr.opaque(UInt, k0)
            w_l = dr.gather(F, W, idx)
            P, Phi = _proxy(model, t_l, dr.gather(F, H, idx))
            for p in range(P_MAX):
                G[p] = G[p] + dr.block_sum(P[p] * w_l * model._N(p_l, Phi[p]), chunk)
            R = R + dr.block_sum(P[3] * w_l, chunk)
            dr.eval(G, R)
    return G, R


def _pdf_angles(model, ti, to, ph):
    G, R = _azimuthal_marginal(model, ti, ph)
    out = _M(model, 3, ti, to) * (R * _INV_2PI)
    for p in range(P_MAX):
        out = out + _M(model, p, ti, to) * G[p]
    return dr.select(dr.isfinite(out), dr.maximum(out, 0.0), 0.0)


def _dir(model, w):
    return tuple(model._as(c) for c in w)


def pdf(model, wi, wo):
    """Solid-angle density with which :func:`sample` draws ``wo`` given ``wi`` (the h-marginal above)."""
    wi, wo = _dir(model, wi), _dir(model, wo)
    ti, phi_i = angles(*wi)
    to, phi_o = angles(*wo)
    return _pdf_angles(model, ti, to, wrap_pi(phi_o - phi_i))


def sample(model, wi, u):
    """Draw omega_o for omega_i = ``wi``: h uniform, then :func:`sample_near`.

    ``u``: 4 Floats in [0, 1) (h, lobe + azimuth, two for theta_o). Returns ``(wo, weight, pdf)`` with
    wo = (x, y, z), weight = [S / pdf per channel] (0 where pdf = 0) and pdf = :func:`pdf` (wo).
    """
    F = model.Float
    if len(u) < 4:
        raise ValueError(f"chiang2016 sampling needs 4 uniforms per sample, got {len(u)}")
    wi = _dir(model, wi)
    uh, uc, u1, u2 = (model._as(x) for x in u[:4])
    n = max(dr.width(uh), dr.width(uc), dr.width(u1), dr.width(u2), *(dr.width(c) for c in wi))
    ti, phi_i = angles(*wi)
    h = dr.clip(2.0 * uh - 1.0, -1.0, 1.0)
    theta_o, phi, _ = sample_near(model, ti, h, [uc, u1, u2])
    wo = direction(theta_o, wrap_pi(phi_i + phi))
    wo = tuple(_broadcast(F, n, *wo))
    dr.eval(wo)
    pdf_val = pdf(model, wi, wo)
    S = model.eval(wi, wo)
    ok = pdf_val > 0.0
    weight = []
    for s in S:
        w = dr.select(ok, s / dr.select(ok, pdf_val, 1.0), 0.0)
        weight.append(dr.select(dr.isfinite(w), dr.maximum(w, 0.0), 0.0))
    pdf_val = _broadcast(F, n, pdf_val)[0]
    weight = _broadcast(F, n, *weight)
    return wo, weight, pdf_val
