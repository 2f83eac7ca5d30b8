"""Building blocks of the far-field fiber lobes.

* :mod:`fiberlab.lobes.longitudinal` -- d'Eon 2011 longitudinal function M(v, theta_cone, theta_o)
  and its exact sampler (d'Eon 2013).
* :mod:`fiberlab.lobes.azimuthal` -- Phi(p, h), attenuation A(p, h) and the azimuthal function
  N_p(phi) of d'Eon 2011 (Gauss-Legendre over the offset h), plus the smooth R azimuth.

All functions are written over Dr.Jit arrays (see :mod:`fiberlab.special`).
"""
