"""The paper's importance sampler (§3) for nonsep, and d'Eon et al. 2013's for deon2011.

Per sample (all random numbers drawn once, u = (u_h, u_p, u_g1, u_g2, u_m1, u_m2)):

1. h = 2 u_h - 1 (uniform offset);
2. the order p from the attenuation proxy P(p | h) = Ā_p(h) / Σ_q Ā_q(h), Ā the channel mean of
   A(p, h) at θ_d = -θ_i (the exit angle is not known yet; MATH.md §2.2 step 2);
3. a Gaussian offset g (Box-Muller) for the azimuth;
4. the fixed-point iteration, starting on the specular cone θ_r = -θ_i:
       θ_d = (θ_r - θ_i)/2  →  φ = Φ(p, h; η'(θ_d)) + sqrt(v_p,N) g
       →  (θ_cone, v) at φ  →  θ_r = sampleM(u_m1, u_m2; v, θ_cone),
   and a last φ update so that φ and θ_r are consistent. For separable lobes (deon2011, TRT and
   beyond) one iteration is exact; the paper reports ~2 on average for nonsep (§3, Fig. 6).

R has no azimuthal roughness (φ = Φ(0, h) exactly), the closed-form tail of orders above
``max_order`` is uniform in φ (as the models define it).

The pdf is the density this procedure draws, up to the paper's residual term (Appendix A):

    pdf(ω_o) = Σ_p M_p(θ_o; φ) · ½ ∫ P(p|h) D_p(φ - Φ(p, h; η'(θ_d))) dh

(MATH.md §2.2) with the same Gauss-Legendre rule as N_p. Weights: ``"eval"`` (default) is
S(ω_i, ω_o) / pdf — unbiased whenever pdf is the true density, which is what multiple importance
sampling needs; ``"paper"`` is A(p, h) / P(p | h) with A at the final θ_d (the paper's
pseudo-code), unbiased only where the residual vanishes. Both are measured in
tests/test_sampling_fixed_point.py and docs/sampling.md.
"""
from __future__ import annotations

import math

import drjit as dr

from ..errors import FiberlabError
from ..frame import angles, direction, eta_perp, wrap_pi
from ..lobes.azimuthal import attenuation, attenuation_residual, azimuthal_shift
from ..lobes.longitudinal import longitudinal_scattering, sample_longitudinal
from ..special import gauss_legendre, wrapped_gaussian

__all__ = ["SAMPLE_DIMENSIONS", "DEFAULT_ITERATIONS", "FixedPointSampling", "sample", "pdf", "orders"]

SAMPLE_DIMENSIONS = 6
#: fixed iteration count (the paper's Fig. 7 uses 6)
DEFAULT_ITERATIONS = 6
WEIGHTS = ("eval", "paper")


class FixedPointSampling:
    """Mixin giving a model (nonsep, deon2011) ``sample``/``pdf`` through this module."""

    sample_dimensions = SAMPLE_DIMENSIONS

    def sample(self, wi, u, iterations: int | None = None, weights: str = "eval"):
        """The fixed-point sampler (module docstring); ``iterations`` defaults to 6 (paper Fig. 7),
        one is exact for separable lobes (deon2011: d'Eon et al. 2013)."""
        return sample(self, wi, u, iterations=DEFAULT_ITERATIONS if iterations is None else iterations,
                      weights=weights)

    def pdf(self, wi, wo):
        return pdf(self, wi, wo)


# --- what the sampler needs to know about a model ---------------------------------------------------

def orders(model) -> int:
    """Explicit orders sampled: 0 .. max_order; order max_order + 1 stands for the closed-form tail."""
    return int(model.max_order)


def lobe_geometry(model, p: int, theta_i, theta_o, phi):
    """(θ_cone, v) of order p as the model defines it (nonsep: non-separable R/TT/TRT)."""
    cone, v = model.geometry(p, theta_i, theta_o, phi)
    return cone + 0.0 * phi, v + 0.0 * phi


def azimuthal_variance(model, p: int) -> float:
    from ..models.deon2011 import azimuthal_variance as av

    return av(p, model.fiber.beta)


# --- the lobe proxy P(p | h) -------------------------------------------------------------------------

def _proxy_weights(model, h, theta_i):
    """[Ā_0, ..., Ā_P, Ā_tail] at offset h, θ_d = -θ_i (channel means)."""
    f = model.fiber
    mus = list(f.mu_a)
    n = len(mus)
    P = orders(model)
    theta = -theta_i
    out = [attenuation(0, h, theta, f.eta, 0.0)]
    for p in range(1, P + 1):
        a = attenuation(p, h, theta, f.eta, mus)
        out.append(sum(a[1:], a[0]) * (1.0 / n))
    tail = attenuation_residual(P + 1, h, theta, f.eta, mus)
    out.append(sum(tail[1:], tail[0]) * (1.0 / n))
    return out


def _lobe_probabilities(model, h, theta_i):
    w = _proxy_weights(model, h, theta_i)
    total = w[0]
    for x in w[1:]:
        total = total + x
    inv = 1.0 / dr.maximum(total, 1e-30)
    return [x * inv for x in w]


# --- sampling ------------------------------------------------------------------------------------------

def _azimuth(model, p: int, P: int, h, theta_d, g, u_tail):
    """φ for order p at offset h and θ_d (wrapped Gaussian offset g; tail uniform)."""
    if p == P + 1:
        return dr.two_pi * u_tail - dr.pi
    eta_p = eta_perp(model.fiber.eta, theta_d)
    phi = azimuthal_shift(p, h, eta_p)
    if p > 0:
        phi = phi + math.sqrt(azimuthal_variance(model, p)) * g
    return wrap_pi(phi)


def sample(model, wi, u, iterations: int = DEFAULT_ITERATIONS, weights: str = "eval", tolerance: float | None = None,
           return_info: bool = False):
    """Draw exit directions for ``wi`` with the fixed-point scheme (module docstring).

    Returns (wo, weight, pdf), plus a dict (order p, offset h, iterations to converge to
    ``tolerance`` in θ_r, default 1e-4) when ``return_info``.
    """
    if weights not in WEIGHTS:
        raise FiberlabError(f"weights must be one of {WEIGHTS}, got {weights!r}")
    if len(u) != SAMPLE_DIMENSIONS:
        raise FiberlabError(f"sample needs {SAMPLE_DIMENSIONS} uniform numbers per direction, got {len(u)}")
    iterations = int(iterations)
    if not 1 <= iterations <= 64:
        raise FiberlabError(f"iterations must be in [1, 64], got {iterations}")
    Float = model.Float
    UInt32 = model.mod.UInt32
    u = [Float(x) for x in u]
    theta_i, phi_i = angles(Float(wi[0]), Float(wi[1]), Float(wi[2]))
    P = orders(model)
    h = dr.clip(2.0 * u[0] - 1.0, -1.0, 1.0)
    probs = _lobe_probabilities(model, h, theta_i)
    # choose p by the cumulative probabilities
    cdf = Float(0.0)
    p_sel = dr.zeros(UInt32, dr.width(h))
    for k, pk in enumerate(probs[:-1]):
        cdf = cdf + pk
        p_sel = dr.select(u[1] >= cdf, k + 1, p_sel)
    # Box-Muller normal for the azimuthal offset; u2 doubles as the tail's uniform azimuth
    g = dr.sqrt(-2.0 * dr.log(dr.maximum(1.0 - u[2], 1e-30))) * dr.cos(dr.two_pi * u[3])
    theta_r = -theta_i
    phi = Float(0.0) * h
    converged_at = dr.full(UInt32, iterations, dr.width(h))
    tol = 1e-4 if tolerance is None else float(tolerance)
    for it in range(iterations):
        theta_d = 0.5 * (theta_r - theta_i)
        new_r = Float(0.0) * h
        new_phi = Float(0.0) * h
        for p in range(P + 2):
            sel = p_sel == p
            ph = _azimuth(model, p, P, h, theta_d, g, u[2])
            cone, v = lobe_geometry(model, min(p, P + 1), theta_i, theta_r, ph)
            tr = sample_longitudinal(u[4], u[5], v, cone)
            new_phi = dr.select(sel, ph, new_phi)
            new_r = dr.select(sel, tr, new_r)
        done = dr.abs(new_r - theta_r) < tol
        converged_at = dr.select(done & (converged_at == iterations), it + 1, converged_at)
        theta_r, phi = new_r, new_phi
        dr.eval(theta_r, phi, converged_at)
    # final azimuth consistent with the sampled θ_r
    theta_d = 0.5 * (theta_r - theta_i)
    for p in range(P + 2):
        phi = dr.select(p_sel == p, _azimuth(model, p, P, h, theta_d, g, u[2]), phi)
    wo = direction(theta_r, phi_i + phi)
    pd = pdf(model, wi, wo)
    S = model.eval(wi, wo)
    if weights == "eval":
        w = [dr.select(pd > 0.0, s / dr.maximum(pd, 1e-30), 0.0) for s in S]
    else:
        w = _paper_weight(model, p_sel, h, theta_i, theta_r, probs, P)
    if return_info:
        return wo, w, pd, {"p": p_sel, "h": h, "converged_at": converged_at}
    return wo, w, pd


def _paper_weight(model, p_sel, h, theta_i, theta_r, probs, P):
    """A(p, h) / P(p | h), A at the final θ_d (the paper's "A(p,h) / w_p")."""
    f = model.fiber
    mus = list(f.mu_a)
    theta_d = 0.5 * (theta_r - theta_i)
    out = [dr.zeros(model.Float, dr.width(h)) for _ in mus]
    for p in range(P + 2):
        sel = p_sel == p
        if p == 0:
            a = [attenuation(0, h, theta_d, f.eta, 0.0)] * len(mus)
        elif p <= P:
            a = attenuation(p, h, theta_d, f.eta, mus)
        else:
            a = attenuation_residual(P + 1, h, theta_d, f.eta, mus)
        for c in range(len(mus)):
            out[c] = dr.select(sel, a[c] / dr.maximum(probs[p], 1e-30), out[c])
    return out


# --- pdf -------------------------------------------------------------------------------------------------

def pdf(model, wi, wo):
    """Solid-angle density of :func:`sample` (up to the paper's residual): MATH.md §2.2."""
    Float = model.Float
    theta_i, phi_i = angles(Float(wi[0]), Float(wi[1]), Float(wi[2]))
    theta_o, phi_o = angles(Float(wo[0]), Float(wo[1]), Float(wo[2]))
    phi = phi_o - phi_i
    phi = wrap_pi(phi)
    P = orders(model)
    f = model.fiber
    theta_d = 0.5 * (theta_o - theta_i)
    eta_p = eta_perp(f.eta, theta_d)
    Ms = []
    for p in range(P + 2):
        cone, v = lobe_geometry(model, p, theta_i, theta_o, phi)
        Ms.append(longitudinal_scattering(v, cone, theta_o))
    dr.eval(Ms)
    # R: φ = -2 asin h exactly, so its azimuthal density is P(0|h(φ)) |dh/dφ| / 2 = P(0|h) cos(φ/2) / 4
    h_r = -dr.sin(0.5 * phi)
    p0 = _lobe_probabilities(model, h_r, theta_i)[0]
    total = Ms[0] * p0 * 0.25 * dr.maximum(dr.cos(0.5 * phi), 0.0)
    # p >= 1 and the tail: ½ Σ_k w_k P(p|h_k) D_p(φ - Φ(p, h_k))
    x, w = gauss_legendre(model.n_nodes)
    acc = Float(0.0) * phi
    for hk, wk in zip(x, w):
        hk_ = dr.opaque(Float, float(hk))
        probs = _lobe_probabilities(model, hk_ + 0.0 * phi, theta_i)
        for p in range(1, P + 1):
            D = wrapped_gaussian(phi - azimuthal_shift(p, hk_, eta_p), azimuthal_variance(model, p))
            acc = acc + (0.5 * float(wk)) * probs[p] * Ms[p] * D
        acc = acc + (0.5 * float(wk)) * probs[P + 1] * Ms[P + 1] * dr.inv_two_pi
        dr.eval(acc)
    return total + acc
