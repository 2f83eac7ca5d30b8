"""Importance sampling of the fiber models (the paper's §3; d'Eon et al. 2013; pbrt-v4 for Chiang).

One module per scheme; the models' ``sample``/``pdf`` methods delegate here:

* :mod:`.fixed_point` — the paper's fixed-point iteration (nonsep) and, with one iteration on
  separable lobes, d'Eon et al. 2013's sampler (deon2011); pdf = marginal over h by quadrature.
* :mod:`.chiang2016` — pbrt-v4's exact sampler at a fixed offset h, h drawn uniformly for the far
  field; pdf = its average over h.
"""
