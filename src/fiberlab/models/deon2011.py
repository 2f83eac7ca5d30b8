"""d'Eon et al. 2011, "An Energy-Conserving Hair Reflectance Model": far-field, separable lobes.

    S(theta_i, theta_o, phi) = sum_p M_p(v_p, theta_cone_p, theta_o) N_p(phi; theta_d)

M_p is the longitudinal function of paper eq. 5 (:mod:`fiberlab.lobes.longitudinal`), N_p the
azimuthal function of paper eq. 4 (:mod:`fiberlab.lobes.azimuthal`), theta_d = (theta_o - theta_i)/2
drives Bravais' eta', the Fresnel factors and the absorption. See ``docs/deon2011.md``.

Parameters from the :class:`~fiberlab.Fiber` (beta = Beckmann RMS slope alpha_b of the surface,
alpha = scale tilt, eta, mu_a per unit radius):

* Longitudinal standard deviation sqrt(v_p): the paper's non-separable widths taken at h = 0,
  alpha = 0, theta = 0, with a per-interface tilt std of beta/sqrt(2) (docs/nonseparable.md):
  the exit angle changes by (eta z' - z) = eta - 1 per transmission and by 2 eta z' = 2 eta per
  internal reflection (2 per external reflection), so for the p + 1 interfaces of order p

      R:      sqrt(v_0) = sqrt(2) beta
      p >= 1: sqrt(v_p) = (beta/sqrt(2)) sqrt(2 (eta - 1)^2 + (p - 1)(2 eta)^2)
              (TT: (eta - 1) beta;  TRT: beta sqrt(((eta - 1)^2 2 + 4 eta^2) / 2))

* Cone angle theta_cone_p = -(theta_i - s_p alpha): the lobe peaks at theta_i + theta_o ~ s_p alpha
  with s = +2 (R), -1 (TT), -4 (TRT and every p >= 3). With the simulator's convention (scale normal
  tilted toward +x by alpha) R peaks at theta_i + theta_o = +2 alpha.
* Azimuthal roughness (variance of the wrapped Gaussian D): none for R (the smooth R azimuth
  1/4 cos(phi/2) F), v_N = beta^2 / 2 for TT and 2 beta^2 for TRT and above (the paper's v_1,N, v_2,N).
* Orders: R, TT, TRT, TRRT explicitly; the "rest" lobe sums the orders p = 4 .. max_order explicitly
  (each with its own v_p, shift -4 alpha and Phi(p, h)) and adds the closed-form geometric remainder
  of all orders p > max_order, sum_{p>P} A(p, h) = (1-F)^2 F^P T^{P+1} / (1 - F T), integrated over
  h by the same quadrature and spread uniformly in phi (N = 1/(2 pi)) with M of order P + 1. Nothing
  is dropped: at mu_a = 0 the lobes integrate to 1 up to the Gauss-Legendre error of int F dh.
  ``max_order=None`` picks the smallest P in [4, 64] for which that remainder is <= 1e-4 of the
  scattered power for |theta_d| <= 1.4 rad, for the least absorbing channel; closer to grazing the
  remainder grows (at most ~1/(e (P + 1)) of the power, all of it near theta_d = pi/2).
* ``azimuthal``: "table" (default) reads N_p (p = 1..P) and the remainder's energy from the
  material's :class:`~fiberlab.lobes.azimuthal_table.AzimuthalTable`, built once from the same
  quadrature (float64; linear in phi, linear or cubic in cos theta_d; <= 0.5 % relative L1 per
  theta_d, measured <= 0.31 %), and evaluates all lobes in one kernel, with a float32 M
  (:func:`fast_longitudinal`, within 1e-6 of the reference M) in float32. Orders the table cannot
  hold at full resolution (small beta: ``table.quadrature_orders``) are still integrated over h
  per call. "quadrature" runs the n_nodes-point h-quadrature for every order at every call (the
  reference).
* Sampling: the fixed-point sampler of :mod:`fiberlab.sampling.fixed_point`, which with separable
  lobes is d'Eon et al. 2013's (one iteration is exact); its pdf shares the longitudinal functions
  with eval (:meth:`DEon2011.eval_and_pdf`).
"""
from __future__ import annotations

from ..grid import LOBES
from .lobe_parts import Lobe, cone_shift, deon_lobes, longitudinal_std
from .lobe_sum import (AUTO_ORDER_RANGE, AZIMUTHAL, RESIDUAL_THETA_D_MAX, RESIDUAL_TOLERANCE, ProductModel,
                       auto_max_order)

__all__ = ["DEon2011", "longitudinal_std", "cone_shift", "auto_max_order", "AZIMUTHAL", "RESIDUAL_TOLERANCE",
           "RESIDUAL_THETA_D_MAX", "AUTO_ORDER_RANGE"]


class DEon2011(ProductModel):
    """Separable d'Eon 2011 fiber model with explicit orders (module docstring for parameters).

    ========== ===================================== =============================================
    order      longitudinal geometry                 azimuthal profile
    ========== ===================================== =============================================
    R .. P + 1 d'Eon's constant cone and width v_p   d'Eon's N_p (v_N: none for R, beta^2/2 TT,
               (:class:`~.lobe_parts.DEonCone`)      2 beta^2 above; :class:`~.lobe_parts.DEonAzimuth`)
    ========== ===================================== =============================================

    Options: ``n_nodes`` (Gauss-Legendre nodes in h, paper: 70), ``max_order`` (last explicit order
    P >= 3 of the "rest" lobe; None = automatic), ``azimuthal`` ("table" or "quadrature"),
    ``dtype``, ``backend``.
    """

    name = "deon2011"
    lobe_names = LOBES

    def compose(self) -> dict[int, Lobe]:
        return deon_lobes(self.fiber, self.max_order)

    def variance(self, p: int) -> float:
        """v_p of the longitudinal function of order p."""
        return longitudinal_std(p, self.fiber.eta, self.fiber.beta) ** 2
