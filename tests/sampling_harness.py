"""Shared checks for the importance samplers of any :class:`fiberlab.models.base.FiberModel`.

Not a test module: test files import it (``from sampling_harness import chi2_check`` -- pytest puts
``tests/`` on sys.path -- or ``import tests.sampling_harness``). Every function takes a model with
``sample(wi, u) -> (wo, weight, pdf)``, ``pdf(wi, wo)``, ``eval(wi, wo)`` and ``sample_dimensions``,
and a fixed incident direction ``wi = (sin theta_i, cos theta_i, 0)`` (fiber frame, axis +x).

* :func:`chi2_check`   Pearson chi-square of ``model.sample`` against ``model.pdf`` with
  ``mitsuba.chi2.ChiSquareTest`` on ``SphericalDomain``. The domain's polar axis is put on the fiber
  axis (Mitsuba vector (w_y, w_z, w_x)), so its cells are uniform in sin theta_o and in phi_o.
* :func:`weight_moments`       mean of ``weight * g(wo)`` over n samples and its standard error.
* :func:`quadrature_integral`  ``int S g d omega_o`` by a composite Gauss-Legendre lat-long rule on
  ``model.eval``; E[weight g] must equal it for any g when pdf is the density actually sampled.

Test functions ``g`` take ``wo`` as a tuple ``(x, y, z)`` of float64 numpy arrays and return an array
of the same length (e.g. ``lambda w: w[0] ** 2`` for sin^2 theta_o).
"""
from __future__ import annotations

import math
import os
import tempfile
from contextlib import contextmanager

import fiberlab  # noqa: F401  (selects libLLVM before drjit/mitsuba load)
import drjit as dr
import numpy as np

__all__ = ["chi2_check", "weight_moments", "quadrature_integral", "incident", "draw", "composite_gl",
           "mitsuba_variant"]


@contextmanager
def mitsuba_variant(name: str = "llvm_ad_rgb"):
    """Set a Mitsuba variant for the block and restore the previous one afterwards."""
    import mitsuba as mi

    try:
        previous = mi.variant()
    except Exception:  # pragma: no cover - older Mitsuba raised when none was set
        previous = None
    mi.set_variant(name)
    try:
        yield mi
    finally:
        if previous is not None and previous != name:
            mi.set_variant(previous)


def incident(model, theta_i: float, phi_i: float = 0.0):
    """wi = (sin theta_i, cos theta_i cos phi_i, cos theta_i sin phi_i) as a tuple of the model's Float
    (width 1); phi_i != 0 orients an elliptical fiber (the y axis is its major axis)."""
    F = model.Float
    if phi_i == 0.0:
        return (F(math.sin(theta_i)), F(math.cos(theta_i)), F(0.0))
    ct = math.cos(theta_i)
    return (F(math.sin(theta_i)), F(ct * math.cos(phi_i)), F(ct * math.sin(phi_i)))


def _uniforms(model, n: int, seed: int):
    rng = np.random.default_rng(seed)
    dt = np.float32 if model.dtype == "float32" else np.float64
    # [0, 1) in the model's precision (float32 rounding of a float64 in [0,1) can give exactly 1)
    cap = np.nextafter(dt(1.0), dt(0.0))
    return [model.Float(np.minimum(rng.random(n).astype(dt), cap)) for _ in range(model.sample_dimensions)]


def draw(model, theta_i: float, n: int, seed: int = 0, u=None, phi_i: float = 0.0):
    """n samples of ``model.sample`` at theta_i: (wo (3, n), weight (channels, n), pdf (n,)) as float64 numpy."""
    wi = incident(model, theta_i, phi_i)
    if u is None:
        u = _uniforms(model, n, seed)
    wo, weight, pdf = model.sample(wi, u)
    wo = np.array([np.asarray(c, dtype=np.float64) for c in wo])
    weight = np.array([np.asarray(c, dtype=np.float64) for c in weight])
    return wo, weight, np.asarray(pdf, dtype=np.float64)


def chi2_check(model, theta_i: float, sample_count: int = 1_000_000, res=(64, 128), seed: int = 0,
               ires: int = 6, significance: float = 0.01, test_count: int = 1, variant: str = "llvm_ad_rgb",
               phi_i: float = 0.0):
    """Pearson chi-square test that ``model.sample`` draws with density ``model.pdf``.

    ``res = (theta bins, phi bins)``: cells uniform in sin theta_o (equal solid angle per row) and in
    phi_o. ``ires``: trapezoid points per cell edge when Mitsuba integrates the pdf over a cell (raise
    it for lobes narrower than a few cells). Low-count cells are pooled by Mitsuba (expected >= 5).
    Returns ``(passed, p_value, details)``; details holds Mitsuba's messages, the histogram and
    integrated pdf as (theta, phi) numpy arrays, the pdf integral over the sphere and the fraction of
    samples with a non-finite direction.
    """
    n_theta, n_phi = (int(r) for r in res)
    wi = incident(model, theta_i, phi_i)
    F = model.Float
    with mitsuba_variant(variant) as mi:
        import mitsuba.chi2 as mchi2

        stats = {}
        # Mitsuba's test draws at most 4 dimensions; further ones come from an independent stream
        dims = min(model.sample_dimensions, 4)
        extra_rng = np.random.default_rng(seed + 12345)

        def sample_func(sample):
            u = [F(sample[i]) for i in range(dims)]
            n = dr.width(u[0])
            u += [F(extra_rng.random(n).astype(np.float32)) for _ in range(model.sample_dimensions - dims)]
            wo, _, _ = model.sample(wi, u)
            comps = np.array([np.asarray(c, dtype=np.float64) for c in wo])
            drawn = np.isfinite(comps).all(axis=0)
            stats["nonfinite"] = float(np.mean(~drawn))
            # a draw that gives no sample (NaN direction) counts for nothing: weight 0 at any direction
            comps = np.where(drawn, comps, np.array([[1.0], [0.0], [0.0]]))
            # Mitsuba's polar axis (z) = fiber axis (x): (a, b, c) = (w_y, w_z, w_x), phi = atan2(w_z, w_y)
            return (mi.Vector3f(mi.Float(comps[1]), mi.Float(comps[2]), mi.Float(comps[0])),
                    mi.Float(drawn.astype(np.float32)))

        def pdf_func(p):
            wo = (F(p.z), F(p.x), F(p.y))
            return mi.Float(model.pdf(wi, wo))

        test = mchi2.ChiSquareTest(domain=mchi2.SphericalDomain(), sample_func=sample_func, pdf_func=pdf_func,
                                   sample_dim=dims, sample_count=int(sample_count),
                                   res=n_theta, ires=int(ires), seed=int(seed))
        test.res = mi.ScalarVector2u(n_phi, n_theta)      # x = phi cells, y = cos(polar) = sin theta_o cells
        # on failure Mitsuba writes chi2_data.py into the working directory: keep it out of the tree
        cwd = os.getcwd()
        with tempfile.TemporaryDirectory() as tmp:
            os.chdir(tmp)
            try:
                passed = bool(test.run(significance_level=significance, test_count=test_count, quiet=True))
            finally:
                os.chdir(cwd)
        # Mitsuba's y coordinate is -z = -sin theta_o: flip rows so that row 0 is theta_o = -pi/2
        hist = np.asarray(test.histogram, dtype=np.float64).reshape(n_theta, n_phi)[::-1]
        pdf = np.asarray(test.pdf, dtype=np.float64).reshape(n_theta, n_phi)[::-1]
        details = dict(messages=test.messages, histogram=hist, pdf=pdf,
                       pdf_integral=float(pdf.sum() / sample_count), nonfinite=stats.get("nonfinite", 0.0),
                       fail=bool(test.fail))
        p_value = float(test.p_value) if test.p_value is not None else float("nan")
    return passed, p_value, details


def weight_moments(model, theta_i: float, n: int, g, seed: int = 0, phi_i: float = 0.0):
    """(mean, standard error) of ``weight * g(wo)`` over n samples, one entry per channel (numpy arrays)."""
    wo, weight, _ = draw(model, theta_i, n, seed, phi_i=phi_i)
    gv = np.asarray(g(tuple(wo)), dtype=np.float64)
    x = weight * gv[None, :]
    return x.mean(axis=1), x.std(axis=1, ddof=1) / math.sqrt(n)


def composite_gl(a: float, b: float, panels: int, k: int = 10):
    """Nodes and weights of a composite k-point Gauss-Legendre rule with ``panels`` equal panels on [a, b]."""
    x, w = np.polynomial.legendre.leggauss(k)
    edges = np.linspace(a, b, panels + 1)
    half, mid = 0.5 * np.diff(edges), 0.5 * (edges[1:] + edges[:-1])
    return (mid[:, None] + half[:, None] * x).ravel(), (half[:, None] * w).ravel()


def quadrature_integral(model, theta_i: float, g=None, res=(400, 400), batch: int = 1 << 18, phi_i: float = 0.0):
    """``int S(wi, wo) g(wo) d omega_o`` per channel by a lat-long composite Gauss-Legendre rule.

    ``res = (theta nodes, phi nodes)``, each rounded up to whole 10-point panels; theta_o in
    [-pi/2, pi/2] with weight cos theta_o, phi_o in [-pi, pi) with a panel count that is a multiple of 4,
    so panel edges fall on phi = 0, +-pi/2, +-pi (a g with jumps there is integrated exactly).
    ``g=None`` means g = 1. Evaluates ``model.eval`` in batches of ``batch`` directions.
    """
    n_t = max(1, math.ceil(int(res[0]) / 10))
    n_p = 4 * max(1, math.ceil(int(res[1]) / 40))
    th, wt = composite_gl(-0.5 * math.pi, 0.5 * math.pi, n_t)
    ph, wp = composite_gl(-math.pi, math.pi, n_p)
    TH, PH = np.meshgrid(th, ph, indexing="ij")
    W = ((wt * np.cos(th))[:, None] * wp[None, :]).ravel()
    TH, PH = TH.ravel(), PH.ravel()
    st, ct = np.sin(TH), np.cos(TH)
    wo_all = (st, ct * np.cos(PH), ct * np.sin(PH))
    gv = np.ones_like(W) if g is None else np.asarray(g(wo_all), dtype=np.float64)
    F = model.Float
    cast = (lambda a: a.astype(np.float32)) if model.dtype == "float32" else (lambda a: a)
    wi = incident(model, theta_i, phi_i)
    total = None
    for i0 in range(0, W.size, batch):
        sl = slice(i0, i0 + batch)
        wo = tuple(F(cast(c[sl])) for c in wo_all)
        S = np.array([np.asarray(c, dtype=np.float64) for c in model.eval(wi, wo)])
        part = (S * (W[sl] * gv[sl])[None, :]).sum(axis=1)
        total = part if total is None else total + part
    return total
