"""nonsep's eval and sample of two checkouts in one process, run alternately with Mitsuba's
``hair``: this checkout against another (``BASE``, e.g. the main branch), on the inputs and material
of ``fiberlab bench eval`` / ``bench sample`` (2^22 direction pairs, 2^20 samples with pdf).

    .venv/bin/python scripts/eval_sample_ab.py /path/to/base/checkout [rounds]

On a shared machine the load changes from one run to the next; calls of both versions interleaved
in one process (the order alternating per round) see the same load. Per round and version it
prints evaluations (samples) per CPU-second and per wall-second and the ratio to ``hair`` timed in
the same round, then the medians of the per-round ratios this / base. CPU seconds are those of the
process (all threads; ``resource.getrusage``), which other jobs on the cores inflate less than wall
time. It also reports how far this checkout's eval, pdf and sample outputs are from the base's.
"""
from __future__ import annotations

import importlib
import resource
import statistics
import time

import numpy as np

from ab_checkout import arguments, base_package


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _timed(fn) -> tuple[float, float]:
    """(wall, CPU) seconds of one call."""
    c0, t0 = _cpu(), time.perf_counter()
    fn()
    return time.perf_counter() - t0, _cpu() - c0


def main() -> None:
    args = arguments(__doc__, "rounds", 5, threads=False)
    with base_package(args.base) as base:
        import fiberlab as here
        import drjit as dr
        import mitsuba as mi
        from fiberlab.tools.bench import EVAL_MATERIAL as m, eval_directions

        mi.set_variant("llvm_ad_rgb")
        ne, ns = 1 << 22, 1 << 20
        wi_np, wo_np = eval_directions(ne, seed=2023)
        ws_np, _ = eval_directions(ns, seed=2024)
        rng = np.random.default_rng(7)
        u_np = rng.random((6, ns), dtype=np.float32)
        hair = mi.load_dict({"type": "hair", "longitudinal_roughness": m["beta"], "azimuthal_roughness": m["beta"],
                             "scale_tilt": m["alpha_deg"], "int_ior": m["eta"], "ext_ior": 1.0,
                             "sigma_a": {"type": "rgb", "value": list(m["sigma_a"])}})
        ctx = mi.BSDFContext()
        si_e = mi.SurfaceInteraction3f()
        si_e.wi = mi.Vector3f(np.stack([wi_np[1], wi_np[0], wi_np[2]]))
        wo_e = mi.Vector3f(np.stack([wo_np[1], wo_np[0], wo_np[2]]))
        si_s = mi.SurfaceInteraction3f()
        si_s.wi = mi.Vector3f(np.stack([ws_np[1], ws_np[0], ws_np[2]]))
        u1, u2 = mi.Float(u_np[0]), mi.Point2f(u_np[1:3])
        wi, wo, ws = dr.llvm.Array3f(wi_np), dr.llvm.Array3f(wo_np), dr.llvm.Array3f(ws_np)

        def run(fn):
            def go():
                dr.eval(fn())
                dr.sync_thread()
            return go

        def hair_sample():
            bs, w = hair.sample(ctx, si_s, u1, u2)
            return bs.wo, bs.pdf, w

        jobs = {"hair": {"eval": run(lambda: hair.eval(ctx, si_e, wo_e)), "sample": run(hair_sample)}}
        outputs = {}
        for name, mod in (("base", base), ("this", here)):
            fib = mod.Fiber(eta=m["eta"], beta=m["beta"], alpha=mod.deg(m["alpha_deg"]), mu_a=m["sigma_a"])
            # the class itself: models.get resolves names in the package "fiberlab"
            model = importlib.import_module(mod.__name__ + ".models.nonseparable").NonSeparable(fib)
            u = [model.Float(x) for x in u_np]
            jobs[name] = {"eval": run(lambda model=model: model.eval(wi, wo)),
                          "sample": run(lambda model=model, u=u: model.sample(ws, u))}
            k = 1 << 18
            wi_k, wo_k, ws_k = (dr.llvm.Array3f(a[:, :k]) for a in (wi_np, wo_np, ws_np))
            S, pd = model.eval_and_pdf(wi_k, wo_k)
            wo_s, wt, pds = model.sample(ws_k, [x[:k] for x in u])
            outputs[name] = [np.asarray(x) for x in (*S, pd, *wo_s, *wt, pds)]
        for job in jobs.values():
            for fn in job.values():
                fn()                                             # compile and warm up
        rates = {(v, w): [] for v in jobs for w in ("eval", "sample")}
        for r in range(args.rounds):
            order = ("base", "this") if r % 2 == 0 else ("this", "base")
            for what, count in (("eval", ne), ("sample", ns)):
                t_h = _timed(jobs["hair"][what])
                line = [f"round {r} {what:6s}"]
                for v in order:
                    t = _timed(jobs[v][what])
                    rates[(v, what)].append((count / t[0], count / t[1], t_h[0] / t[0], t_h[1] / t[1]))
                    line.append(f"{v} {count / t[1] / 1e6:6.2f} M/CPU-s {count / t[0] / 1e6:6.2f} M/s "
                                f"(hair ratio {t_h[1] / t[1]:.3f} CPU, {t_h[0] / t[0]:.3f} wall)")
                print("   ".join(line), flush=True)
        for what in ("eval", "sample"):
            cpu = [t[1] / b[1] for t, b in zip(rates[("this", what)], rates[("base", what)])]
            wall = [t[0] / b[0] for t, b in zip(rates[("this", what)], rates[("base", what)])]
            hc = statistics.median(t[3] for t in rates[("this", what)])
            hb = statistics.median(t[3] for t in rates[("base", what)])
            print(f"{what}: this / base median {statistics.median(cpu):.3f} (CPU), {statistics.median(wall):.3f} (wall); "
                  f"median hair ratio (CPU) base {hb:.3f}, this {hc:.3f}")
        names = ["S"] * 3 + ["pdf"] + ["wo"] * 3 + ["weight"] * 3 + ["sample pdf"]
        worst = {}
        for name, a, b in zip(names, outputs["base"], outputs["this"]):
            a64, b64 = a.astype(np.float64), b.astype(np.float64)
            big = np.abs(a64) >= 1e-3 * np.max(np.abs(a64))
            rel = float(np.max(np.abs(a64 - b64)[big] / np.abs(a64)[big])) if np.any(big) else 0.0
            worst[name] = max(worst.get(name, 0.0), rel)
        print("outputs, 2^18 pairs / samples, max relative difference this vs base (values >= 1e-3 of the largest): "
              + ", ".join(f"{k} {v:.2e}" for k, v in worst.items()))


if __name__ == "__main__":
    main()
