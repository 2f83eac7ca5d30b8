"""Every model's outputs on a fixed set of materials and inputs, written to one ``.npz`` (or compared
with one): the check that a restructuring of the model layer changed no arithmetic.

    .venv/bin/python scripts/model_outputs.py write OUT.npz [--src CHECKOUT/src]
    .venv/bin/python scripts/model_outputs.py compare BASE.npz [--src CHECKOUT/src]

Per model, material and option set: eval, pdf, eval_and_pdf and sample (fixed random inputs, 4096
direction pairs including grazing ones), image (40 x 20 bins, supersample 2) and image_bins at two
incidences. ``compare`` prints every array that differs (largest absolute and relative difference)
and exits 1 if any does; arrays equal to the bit (NaN equal to NaN) pass.
"""
from __future__ import annotations

import argparse
import math
import sys

import numpy as np

CASES = [
    ("deon2011", dict(beta=0.3, alpha=math.radians(2)), {}),
    ("deon2011", dict(beta=0.3, alpha=math.radians(2)), {"azimuthal": "quadrature"}),
    ("deon2011", dict(beta=0.02, alpha=math.radians(-2)), {}),
    ("deon2011", dict(beta=0.3, alpha=math.radians(2)), {"dtype": "float64"}),
    ("nonsep", dict(beta=0.3, alpha=math.radians(2)), {}),
    ("nonsep", dict(beta=0.3, alpha=math.radians(2)), {"azimuthal": "quadrature"}),
    ("nonsep", dict(beta=0.3, alpha=math.radians(2)), {"widths": "printed"}),
    ("nonsep", dict(beta=0.02, alpha=math.radians(-2)), {}),
    ("nonsep", dict(beta=0.1, alpha=0.0), {"dtype": "float64"}),
    ("nonsep", dict(beta=0.1, alpha=0.0), {"max_order": 6, "n_nodes": 40}),
    ("fiberlab2026", dict(beta=0.3, alpha=math.radians(2)), {}),
    ("fiberlab2026", dict(beta=0.04, alpha=math.radians(-2)), {}),
    ("chiang2016", dict(beta=0.3, alpha=math.radians(2)), {}),
    ("huang2022", dict(beta=0.3, alpha=math.radians(2)), {}),
]
MU_A = [0.12, 0.5, 1.4]
SAMPLED = {"deon2011", "nonsep", "fiberlab2026", "chiang2016", "huang2022"}


def directions(n: int, seed: int):
    rng = np.random.default_rng(seed)
    t = rng.uniform(-1.0, 1.0, n) * (0.5 * math.pi - 1e-3)
    t[:16] = np.linspace(-1.0, 1.0, 16) * (0.5 * math.pi - 1e-3)      # grazing included
    p = rng.uniform(-math.pi, math.pi, n)
    return np.stack([np.sin(t), np.cos(t) * np.cos(p), np.cos(t) * np.sin(p)])


def outputs() -> dict[str, np.ndarray]:
    import drjit as dr

    import fiberlab as fl
    from fiberlab import models

    out = {}
    wi_np, wo_np = directions(4096, 1), directions(4096, 2)
    for k, (name, fib, opts) in enumerate(CASES):
        fiber = fl.Fiber(eta=1.55, mu_a=MU_A, **fib)
        m = models.get(name, fiber, **opts)
        F = m.Float
        key = f"{k:02d}_{name}"
        wi = tuple(F(np.ascontiguousarray(x)) for x in wi_np)
        wo = tuple(F(np.ascontiguousarray(x)) for x in wo_np)
        S = m.eval(wi, wo)
        out[f"{key}/eval"] = np.stack([np.asarray(s) for s in S])
        if name in SAMPLED:
            out[f"{key}/pdf"] = np.asarray(m.pdf(wi, wo))
            S2, pd = m.eval_and_pdf(wi, wo)
            out[f"{key}/eval_and_pdf.S"] = np.stack([np.asarray(s) for s in S2])
            out[f"{key}/eval_and_pdf.pdf"] = np.asarray(pd)
            rng = np.random.default_rng(3)
            u = [F(np.ascontiguousarray(rng.random(4096, dtype=np.float64).astype(np.float32)))
                 for _ in range(m.sample_dimensions)]
            w_o, weight, pdf = m.sample(wi, u)
            out[f"{key}/sample.wo"] = np.stack([np.asarray(x) for x in w_o])
            out[f"{key}/sample.weight"] = np.stack([np.asarray(x) for x in weight])
            out[f"{key}/sample.pdf"] = np.asarray(pdf)
        for ti in (0.3, -1.1):
            out[f"{key}/image{ti}"] = m.image(ti, resolution=(40, 20), supersample=2)["S"].values
            out[f"{key}/image_bins{ti}"] = m.image_bins(ti, resolution=(40, 20), supersample=2)["S"].values
        dr.sync_thread()
        print(f"{key} {opts}: done", flush=True)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mode", choices=("write", "compare"))
    ap.add_argument("path")
    ap.add_argument("--src", help="import fiberlab from this src folder")
    a = ap.parse_args(argv)
    if a.src:
        sys.path.insert(0, a.src)
    got = outputs()
    if a.mode == "write":
        np.savez_compressed(a.path, **got)
        print(f"wrote {len(got)} arrays to {a.path}")
        return 0
    base = dict(np.load(a.path))
    bad = 0
    for key in sorted(set(base) | set(got)):
        if key not in base or key not in got:
            print(f"{key}: only in {'this checkout' if key in got else 'the base'}")
            bad += 1
            continue
        x, y = base[key], got[key]
        if x.shape != y.shape:
            print(f"{key}: shape {x.shape} vs {y.shape}")
            bad += 1
        elif not np.array_equal(x, y, equal_nan=True):
            d = np.abs(x.astype(np.float64) - y)
            rel = d / np.maximum(np.abs(x), 1e-30)
            print(f"{key}: differs at {int(np.sum(d > 0))} of {x.size}: max abs {np.nanmax(d):.3g}, "
                  f"max rel {np.nanmax(rel):.3g}")
            bad += 1
    print(f"{len(base)} arrays compared, {bad} differ")
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
