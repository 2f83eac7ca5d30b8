"""The error of huang2022's binned image (the last event integrated over the bins) next to the noise
floor of a 10^7-ray simulation, per lobe (docs/huang2022.md §6.1).

    .venv/bin/python scripts/huang2022_image_error.py

For each setting: relative L1 of ``image_bins`` at the default facet count against the same image with
2^25 facets per order, and half the relative L1 between two 5e6-ray simulations (the noise floor of
their 1e7-ray mean). mu_a 0.25, 400 x 100 bins, one Dr.Jit thread; about 2 minutes.
"""
from __future__ import annotations

import time

import drjit as dr
import numpy as np

import fiberlab as fl
import fiberlab.models.huang2022 as huang
from fiberlab.grid import LOBES, LatLong

SETTINGS = ((1.55, 0.3, 4.0, 0.5), (1.55, 0.15, -4.0, 1.4), (1.55, 0.08, 2.0, 1.2), (1.55, 0.04, -2.0, 1.5),
            (1.55, 0.02, -4.0, 0.75), (1.55, 0.0025, -2.0, 1.0))


def main() -> None:
    dr.set_thread_count(1)
    solid = LatLong(400, 100).solid_angle[:, None]

    def rel_l1(a, b):
        return float((np.abs(a - b) * solid).sum() / max((np.abs(b) * solid).sum(), 1e-30))

    for eta, beta, alpha, theta_i in SETTINGS:
        fib = fl.Fiber(eta=eta, beta=beta, alpha=fl.deg(alpha), mu_a=[0.25])
        model = fl.models.get("huang2022", fib)
        model.image_bins(theta_i, resolution=(40, 20))                  # compile
        t0 = time.perf_counter()
        img = model.image_bins(theta_i)
        seconds = time.perf_counter() - t0
        saved = huang.IMAGE_FACETS_PER_ORDER, huang.IMAGE_FACETS_MAX
        huang.IMAGE_FACETS_PER_ORDER = huang.IMAGE_FACETS_MAX = 1 << 25
        try:
            ref = model.image_bins(theta_i)
        finally:
            huang.IMAGE_FACETS_PER_ORDER, huang.IMAGE_FACETS_MAX = saved
        halves = [fl.simulate(fib, theta_i, rays=5_000_000, seed=s) for s in (11, 12)]
        cells = []
        for lobe in LOBES[:4]:
            a, b = (h["S"].sel(lobe=lobe).isel(mu_a=0).values for h in halves)
            floor = rel_l1(a, 0.5 * (a + b))            # = |a - b| / 2 relative to the mean
            err = rel_l1(img["S"].sel(lobe=lobe).isel(mu_a=0).values, ref["S"].sel(lobe=lobe).isel(mu_a=0).values)
            cells.append(f"{lobe} {err:.3f} (floor {floor:.3f})")
        print(f"eta {eta:.4g} beta {beta:<6g} alpha {alpha:+g} theta_i {theta_i:<4g} {seconds:5.2f} s | "
              + " | ".join(cells), flush=True)


if __name__ == "__main__":
    main()
