"""The lobe formulas of the fiber models, each in one place, shared by the models' eval, pdf and
tables, the samplers and the plugins.

* :mod:`.longitudinal` -- d'Eon 2011's longitudinal function M(v, theta_cone, theta_o) and its
  exact sampler (d'Eon 2013).
* :mod:`.azimuthal` -- Phi(p, h), attenuation A(p, h), the azimuthal variances and the azimuthal
  function N_p(phi) of d'Eon 2011 (Gauss-Legendre over the offset h), plus the smooth R azimuth.
* :mod:`.azimuthal_table` -- N_p(phi, theta_d) tabulated once per material.
* :mod:`.nusselt` -- the Nusselt-disk maps of the non-separable lobes (d'Eon, Marschner, Hanika
  2014): cone angles, widths, h(phi) of R and TT.
* :mod:`.logistic` -- Chiang 2016's trimmed logistic azimuth and its sampler.
* :mod:`.quadrature` -- batching of integrals over h (many points without one kernel per node).
* :mod:`.tables` -- the LRU cache of built tables and float32 pair packing (TRT's geometry table).

All functions are written over Dr.Jit arrays (see :mod:`fiberlab.special`).
"""
