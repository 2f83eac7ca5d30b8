"""The suite's metrics pass of one material at three incidences, timed per model: this checkout or
another one's ``src`` (an A/B of the model layer's cost: run it once per checkout, in turn).

    .venv/bin/python scripts/metrics_ab.py [CHECKOUT/src]

Per beta (0.3, 0.04; alpha 2 deg; mu_a 0.12, 0.5) and theta_i (0.3, 0.9, -0.5): the wall time of
``model_metrics`` on a 2e5-ray simulation and each model's share (the first incidence of a
material pays its tables and, in a fresh process, the kernels' compilation).
"""
import sys
import time

if len(sys.argv) > 1:
    sys.path.insert(0, sys.argv[1])

import fiberlab as fl  # noqa: E402
from fiberlab.analysis.metrics import model_metrics  # noqa: E402

print(fl.__file__)
for beta in (0.3, 0.04):
    fib = fl.Fiber(eta=1.55, beta=beta, alpha=fl.deg(2), mu_a=[0.12, 0.5])
    total = 0.0
    for k, theta_i in enumerate((0.3, 0.9, -0.5)):
        sim = fl.simulate(fib, theta_i, rays=200_000, seed=k)
        seconds = {}
        t0 = time.perf_counter()
        model_metrics(sim, seconds=seconds)
        dt = time.perf_counter() - t0
        total += dt
        print(f"beta {beta} theta_i {theta_i}: {dt:.2f} s  " + " ".join(f"{m}={s:.2f}" for m, s in seconds.items()),
              flush=True)
    print(f"beta {beta}: total {total:.2f} s")
