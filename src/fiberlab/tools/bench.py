"""``fiberlab bench``: throughput of fiberlab's kernels against a peer measured in the same run.

Every line names what was measured and ends in ``ratio R`` (fiberlab relative to the peer), because
these machines are shared and noisy: only ratios measured side by side mean something.
"""
from __future__ import annotations

import math
import os
import time

PAPER_MU_A = (0.0, 0.003, 0.006, 0.015, 0.03, 0.06, 0.12, 0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0)
PAPER_GRID_TRACES = 11 * 5 * 10 * 2      # theta_i x alpha x beta x eta; all mu_a per trace
PAPER_RAYS = 10_000_000


def _best_of(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _best_of_with_cpu(fn, repeats: int) -> tuple[float, float]:
    """(best wall time, best CPU time) over ``repeats`` calls: CPU time, summed over all threads,
    moves less than wall time when other jobs share the cores."""
    wall = cpu = float("inf")
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        fn()
        wall, cpu = min(wall, time.perf_counter() - t0), min(cpu, time.process_time() - c0)
    return wall, cpu


def bench_simulate(rays: int, out, repeats: int = 3) -> dict:
    """fiberlab.simulate vs the same physics traced by Mitsuba 3 (cylinder + roughdielectric).

    Both sides get the same protocol: a small call (kernel compilation), then two full-size calls
    (warm-up), then ``repeats`` timed calls, alternating fiberlab and Mitsuba, best of each. The
    first full-size call is reported on its own: it faults in the memory that later calls find in
    Dr.Jit's allocation cache (docs/benchmarks.md: on these VMs a first touch costs seconds of
    system time), which a long run such as the suite pays once per worker."""
    import resource

    from ..fiber import Fiber, deg
    from ..simulator import simulate
    from .mitsuba_peer import trace_with_mitsuba

    fib = Fiber(eta=1.55, beta=0.1, alpha=deg(-2), mu_a=PAPER_MU_A)

    def ours(seed):
        simulate(fib, 0.5, rays=rays, seed=seed)

    def peer(seed):
        # Mitsuba's roughdielectric has no scale tilt: the peer runs alpha = 0 (same cost per bounce)
        trace_with_mitsuba(0.5, 1.55, 0.1, rays=rays, mu_a=PAPER_MU_A, seed=seed, max_depth=1024)

    simulate(fib, 0.5, rays=min(rays, 1 << 16), seed=1)                       # compile
    trace_with_mitsuba(0.5, 1.55, 0.1, rays=min(rays, 1 << 16), mu_a=PAPER_MU_A, seed=1, max_depth=1024)
    r0, t0 = resource.getrusage(resource.RUSAGE_SELF), time.perf_counter()
    ours(1)
    cold, r1 = time.perf_counter() - t0, resource.getrusage(resource.RUSAGE_SELF)
    cold_sys = r1.ru_stime - r0.ru_stime
    ours(1)
    peer(1)
    peer(1)
    t_fl = c_fl = t_mi = c_mi = float("inf")
    for k in range(repeats):
        w, c = _best_of_with_cpu(lambda: ours(2 + k), 1)
        t_fl, c_fl = min(t_fl, w), min(c_fl, c)
        w, c = _best_of_with_cpu(lambda: peer(2 + k), 1)
        t_mi, c_mi = min(t_mi, w), min(c_mi, c)
    r_fl, r_mi = rays / t_fl, rays / t_mi
    prof = profile_simulate(fib, 0.5, min(rays, 1 << 23))
    _print(out, "simulate  where the time goes, one batch of {rays} paths (kernel times; host = wall - kernels): "
                "trace {trace:.0f} ms (pass 1: {pass1:.0f}, later passes: {later:.0f}), tally {tally:.0f} ms "
                "(kernels {tally_kernels:.0f}), results {results:.0f} ms".format(**prof))
    _print(out, f"simulate  first full-size call in this process: {cold:.2f} s ({rays / cold / 1e6:.2f} M paths/s), "
                f"{cold_sys:.2f} s of it system time (memory faulted in; later calls reuse it)")
    _print(out, f"simulate  fiberlab (θi=0.5, β=0.1, α=-2°, 14 μa): {r_fl / 1e6:7.2f} M paths/s   "
              f"mitsuba cylinder+roughdielectric: {r_mi / 1e6:7.2f} M paths/s   ratio {r_fl / r_mi:.2f}")
    _print(out, f"simulate  CPU seconds per {rays} paths (all threads, best of {repeats}): fiberlab {c_fl:.3f} s   "
              f"mitsuba {c_mi:.3f} s   ratio {c_mi / max(c_fl, 1e-9):.2f}")
    ellipse = bench_ellipse(fib, rays, repeats)
    _print(out, f"simulate  elliptical fiber (aspect {ELLIPSE_ASPECT}, φi π/4 / uniform) vs round, same material: "
                f"{ellipse['fixed_paths_per_s'] / 1e6:.2f} / {ellipse['uniform_paths_per_s'] / 1e6:.2f} M paths/s vs "
                f"{ellipse['round_paths_per_s'] / 1e6:.2f}   ratio {ellipse['fixed_ratio']:.2f} / "
                f"{ellipse['uniform_ratio']:.2f} (goal >= 0.7)")
    grid_s = PAPER_GRID_TRACES * PAPER_RAYS / r_fl
    _print(out, f"simulate  paper grid estimate ({PAPER_GRID_TRACES} traces x 1e7 rays, 14 μa each): "
              f"{grid_s / 60:.1f} min fiberlab vs {PAPER_GRID_TRACES * PAPER_RAYS / r_mi / 60:.1f} min mitsuba   "
              f"ratio {r_fl / r_mi:.2f}")
    return {"fiberlab_paths_per_s": r_fl, "mitsuba_paths_per_s": r_mi, "paper_grid_minutes": grid_s / 60,
            "fiberlab_cpu_s": c_fl, "mitsuba_cpu_s": c_mi, "first_call_s": cold, "first_call_system_s": cold_sys,
            **{f"ellipse_{k}": v for k, v in ellipse.items()}}


#: the elliptical fiber of ``bench simulate`` (a typical hair's minor / major axis)
ELLIPSE_ASPECT = 0.7


def bench_ellipse(fib, rays: int, repeats: int = 3) -> dict:
    """Paths per second of ``fib`` with an elliptical cross-section (at phi_i = pi/4, and averaged
    over orientations) against the round ``fib``, alternating, best of ``repeats``. The ellipse's
    paths differ (more TRT, other chords): the ratio is the cost of a setting, not of a bounce."""
    from ..simulator import simulate

    ell = fib.with_(aspect=ELLIPSE_ASPECT)
    runs = {"round": lambda k: simulate(fib, 0.5, rays=rays, seed=k),
            "fixed": lambda k: simulate(ell, 0.5, rays=rays, seed=k, phi_i=math.pi / 4),
            "uniform": lambda k: simulate(ell, 0.5, rays=rays, seed=k, phi_i="uniform")}
    for run in runs.values():
        run(1)                                                # compile and fault in
    best = {name: float("inf") for name in runs}
    for k in range(repeats):
        for name, run in runs.items():
            best[name] = min(best[name], _best_of(lambda: run(2 + k), 1))
    out = {f"{name}_paths_per_s": rays / t for name, t in best.items()}
    out["fixed_ratio"] = best["round"] / best["fixed"]
    out["uniform_ratio"] = best["round"] / best["uniform"]
    return out


def profile_simulate(fib, theta_i: float, rays: int, seed: int = 3) -> dict:
    """Milliseconds of the phases of one simulator batch, as ``simulate`` runs them: the tracer's
    pass kernels (pass 1 and the later, compacted passes), the tally (its kernels, and its wall time
    including the host's share) and the results (histogram, energies, errors). Best of 3."""
    import drjit as dr

    from .. import backend as _backend
    from ..grid import LOBES
    from ..simulator import tracer
    from ..simulator.tally import Tally

    mod = _backend.arrays("llvm")
    lay = tracer.Layout(len(LOBES), 100, 400)
    best: dict = {}
    for _ in range(3):
        dr.sync_thread()
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        dr.kernel_history()
        try:
            paths = tracer.trace_batch(mod, 0, rays, seed, theta_i, fib.eta, fib.beta, fib.alpha, lay,
                                       microfacets=fib.microfacets)
            dr.eval(*paths)
            dr.sync_thread()
            passes = [k for k in dr.kernel_history() if k.get("type") == dr.KernelType.JIT]
            tally = Tally(mod, lay, fib.mu_a)
            t0 = time.perf_counter()
            tally.add(paths)
            dr.sync_thread()
            t_tally = time.perf_counter() - t0
            tally_kernels = sum(k.get("execution_time", 0.0) for k in dr.kernel_history())
            t0 = time.perf_counter()
            tally.histogram()
            tally.group_energy(), tally.group_stderr(), tally.total_stderr()
            t_results = time.perf_counter() - t0
        finally:
            dr.set_flag(dr.JitFlag.KernelHistory, False)
        times = [k.get("execution_time", 0.0) for k in passes]
        cur = {"rays": rays, "trace": sum(times), "pass1": times[0] if times else 0.0,
               "later": sum(times[1:]), "tally": 1e3 * t_tally, "tally_kernels": tally_kernels,
               "results": 1e3 * t_results}
        best = cur if not best or cur["trace"] + cur["tally"] < best["trace"] + best["tally"] else best
    return best


#: the material of ``bench eval``: Mitsuba's / pbrt's default hair (beta_m = beta_n = 0.3, 2 deg scale
#: tilt, eta 1.55, eumelanin 1.3 -> sigma_a = 1.3 (0.419, 0.697, 1.37) per unit radius), the same
#: numbers for fiberlab (beta = 0.3 Beckmann; chiang2016 with beta_m = beta_n = 0.3 exactly)
EVAL_MATERIAL = dict(eta=1.55, beta=0.3, alpha_deg=2.0, sigma_a=(0.5447, 0.9061, 1.781))
#: timings of each side per case in ``bench eval`` / ``bench sample`` (best of): each takes ~0.1 s,
#: and on this shared VM the best of 3 still moved a ratio by +-10 % between runs
EVAL_REPEATS = 7
EVAL_SLOW_PAIRS = 1 << 18      # pairs timed for the h-quadrature paths (~0.1-0.2 M evals/s)
#: pairs / samples timed for huang2022 on its fixed lattice (256 nodes for TT and above: ~0.2 M evals/s);
#: its stochastic evaluation (16 rotated nodes) is timed on EVAL_SLOW_PAIRS
HUANG_PAIRS = 1 << 16
#: the narrow material of huang2022's second eval goal (beta 0.04, else EVAL_MATERIAL)
HUANG_NARROW_BETA = 0.04


def _print(out, line: str) -> None:
    """One line, unwrapped when ``out`` is a rich Console."""
    try:
        out.print(line, soft_wrap=True)
    except TypeError:
        out.print(line)


def hair_peer(m: dict, sigma_a) -> dict:
    """Mitsuba's ``hair`` for the bench material ``m`` (its pbrt roughnesses from the Beckmann beta,
    as ``fiberlab render --model chiang2016`` renders it: :func:`fiberlab.render.scenes.bsdf_dict`)."""
    from ..render.material import HairMaterial
    from ..render.scenes import bsdf_dict

    return bsdf_dict("chiang2016", HairMaterial(eta=m["eta"], beta=m["beta"], alpha_deg=m["alpha_deg"],
                                                sigma_a=tuple(sigma_a)))


def eval_directions(n: int, seed: int):
    """n random pairs (wi, wo) of unit vectors, float32, in fiberlab's fiber frame (axis +x); wi has
    z >= 0 (Mitsuba's hair wants si.wi in the front hemisphere of its local frame, whose z is ours)."""
    import numpy as np

    rng = np.random.default_rng(seed)
    w = rng.normal(size=(2, 3, n))
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    w[0, 2] = np.abs(w[0, 2])
    return w[0].astype(np.float32), w[1].astype(np.float32)


def bench_eval(rays: int, out, repeats: int = EVAL_REPEATS) -> dict:
    """model.eval (float32, LLVM) of nonsep, deon2011, chiang2016 vs Mitsuba 3's ``hair`` BSDF eval.

    Both sides evaluate the same random direction pairs (>= 2^20; 2^18 for the h-quadrature paths),
    3 channels. Each fiberlab timing alternates with a Mitsuba timing (best of ``repeats`` each, after
    a warm-up that also compiles the kernels and builds nonsep's / deon2011's azimuthal table), and
    every launch is followed by dr.sync_thread() (Dr.Jit launches are asynchronous)."""
    import numpy as np

    from .. import backend as _backend  # noqa: F401  (libLLVM selection before drjit loads)
    import drjit as dr
    import mitsuba as mi

    from .. import models
    from ..fiber import Fiber, deg

    m = EVAL_MATERIAL
    fib = Fiber(eta=m["eta"], beta=m["beta"], alpha=deg(m["alpha_deg"]), mu_a=m["sigma_a"])
    n = int(min(max(rays, 1 << 20), 1 << 22))
    wi_np, wo_np = eval_directions(n, seed=2023)
    previous = mi.variant()
    mi.set_variant("llvm_ad_rgb")
    try:
        def hair_bsdf(sigma_a):
            return mi.load_dict(hair_peer(m, sigma_a))

        hair = hair_bsdf(m["sigma_a"])
        ctx = mi.BSDFContext()

        def mitsuba_inputs(k):
            # Mitsuba's hair frame: tangent = local y, normal = local z; fiberlab (x, y, z) = Mitsuba (y, x, z)
            si = mi.SurfaceInteraction3f()
            si.wi = mi.Vector3f(np.stack([wi_np[1, :k], wi_np[0, :k], wi_np[2, :k]]))
            return si, mi.Vector3f(np.stack([wo_np[1, :k], wo_np[0, :k], wo_np[2, :k]]))

        mits = {k: mitsuba_inputs(k) for k in (n, EVAL_SLOW_PAIRS, HUANG_PAIRS)}
        Array3f = dr.llvm.Array3f
        ours = {k: (Array3f(wi_np[:, :k]), Array3f(wo_np[:, :k])) for k in (n, EVAL_SLOW_PAIRS, HUANG_PAIRS)}

        def run_hair(k, bsdf):
            si, wo = mits[k]
            dr.eval(bsdf.eval(ctx, si, wo))
            dr.sync_thread()

        def run_model(model, k):
            wi, wo = ours[k]
            dr.eval(model.eval(wi, wo))
            dr.sync_thread()

        def measure(model, k, bsdf):
            """(fiberlab evals/s, mitsuba evals/s), timed alternately, best of ``repeats``."""
            run_model(model, k)                       # warm-up: kernels, table
            run_hair(k, bsdf)
            t_fl = t_mi = float("inf")
            for _ in range(repeats):
                t_fl = min(t_fl, _best_of(lambda: run_model(model, k), 1))
                t_mi = min(t_mi, _best_of(lambda: run_hair(k, bsdf), 1))
            return k / t_fl, k / t_mi

        lossless = Fiber(eta=m["eta"], beta=m["beta"], alpha=deg(m["alpha_deg"]), mu_a=(0.0, 0.0, 0.0))
        narrow = Fiber(eta=m["eta"], beta=HUANG_NARROW_BETA, alpha=deg(m["alpha_deg"]), mu_a=m["sigma_a"])
        hair_narrow = mi.load_dict(hair_peer(dict(m, beta=HUANG_NARROW_BETA), m["sigma_a"]))
        cases = [
            ("nonsep (table)", models.get("nonsep", fib), n, hair, ""),
            ("fiberlab2026", models.get("fiberlab2026", fib), n, hair, ""),
            ("nonsep (quadrature)", models.get("nonsep", fib, azimuthal="quadrature"), EVAL_SLOW_PAIRS, hair, ""),
            ("deon2011 (table)", models.get("deon2011", fib), n, hair, ""),
            ("deon2011 (quadrature)", models.get("deon2011", fib, azimuthal="quadrature"), EVAL_SLOW_PAIRS, hair, ""),
            ("chiang2016", models.get("chiang2016", fib, beta_m=m["beta"], beta_n=m["beta"]), EVAL_SLOW_PAIRS,
             hair, ""),
            # no absorption: d'Eon's explicit orders run to P = 28 (Mitsuba: closed-form tail from p = 3)
            ("nonsep (table, sigma_a = 0)", models.get("nonsep", lossless), n, hair_bsdf((0.0, 0.0, 0.0)),
             " (sigma_a = 0)"),
            ("huang2022 (fixed lattice)", models.get("huang2022", fib), HUANG_PAIRS, hair, ""),
            ("huang2022 (stochastic)", models.get("huang2022", fib, stochastic=True), EVAL_SLOW_PAIRS, hair, ""),
            (f"huang2022 (stochastic, beta {HUANG_NARROW_BETA})", models.get("huang2022", narrow, stochastic=True),
             EVAL_SLOW_PAIRS, hair_narrow, f" (beta {HUANG_NARROW_BETA})"),
            (f"huang2022 (fixed lattice, beta {HUANG_NARROW_BETA})", models.get("huang2022", narrow), HUANG_PAIRS,
             hair_narrow, f" (beta {HUANG_NARROW_BETA})"),
        ]
        results = {}
        for label, model, k, bsdf, peer in cases:
            t0 = time.perf_counter()
            table = getattr(model, "table", None) if getattr(model, "azimuthal", None) == "table" else None
            note = ""
            if table is not None:
                note = (f", table {table.cells / 1e6:.2f} M values {table.interpolation} built in "
                        f"{table.build_seconds:.2f} s")
            r_fl, r_mi = measure(model, k, bsdf)
            results[label] = {"fiberlab_evals_per_s": r_fl, "mitsuba_evals_per_s": r_mi, "pairs": k,
                              "seconds": time.perf_counter() - t0}
            _print(out, f"eval  {label} (P={getattr(model, 'max_order', '-')}, {k} pairs{note}): "
                        f"{r_fl / 1e6:.3f} M evals/s   mitsuba hair{peer}: {r_mi / 1e6:.2f} M evals/s   "
                        f"ratio {r_fl / r_mi:.3f}")
    finally:
        if previous is not None and previous != "llvm_ad_rgb":
            mi.set_variant(previous)
    return results


def bench_sample(rays: int, out, repeats: int = EVAL_REPEATS) -> dict:
    """model.sample (direction, weight and pdf; float32, LLVM) of each model vs Mitsuba 3's ``hair``
    ``sample`` on the same incident directions and material as ``bench eval``."""
    import numpy as np

    from .. import backend as _backend  # noqa: F401
    import drjit as dr
    import mitsuba as mi

    from .. import models
    from ..fiber import Fiber, deg

    m = EVAL_MATERIAL
    fib = Fiber(eta=m["eta"], beta=m["beta"], alpha=deg(m["alpha_deg"]), mu_a=m["sigma_a"])
    n = int(min(max(rays, 1 << 16), 1 << 20))
    wi_np, _ = eval_directions(n, seed=2024)
    rng = np.random.default_rng(7)
    previous = mi.variant()
    mi.set_variant("llvm_ad_rgb")
    try:
        hair = mi.load_dict(hair_peer(m, m["sigma_a"]))
        ctx = mi.BSDFContext()
        results = {}
        cases = [(name, models.get(name, fib), n) for name in ("nonsep", "fiberlab2026", "deon2011")]
        cases += [("chiang2016", models.get("chiang2016", fib, beta_m=m["beta"], beta_n=m["beta"]), n),
                  ("huang2022 (fixed lattice)", models.get("huang2022", fib), min(n, HUANG_PAIRS)),
                  ("huang2022 (stochastic)", models.get("huang2022", fib, stochastic=True), min(n, EVAL_SLOW_PAIRS))]
        for name, model, k in cases:
            si = mi.SurfaceInteraction3f()
            si.wi = mi.Vector3f(np.stack([wi_np[1, :k], wi_np[0, :k], wi_np[2, :k]]))   # fiberlab (x, y, z) = Mitsuba (y, x, z)
            u1 = mi.Float(rng.random(k, dtype=np.float32))
            u2 = mi.Point2f(rng.random((2, k), dtype=np.float32))

            def run_hair():
                bs, w = hair.sample(ctx, si, u1, u2)
                dr.eval(bs.wo, bs.pdf, w)
                dr.sync_thread()

            wi = dr.llvm.Array3f(wi_np[:, :k])
            fresh = lambda: [model.Float(rng.random(k, dtype=np.float32))   # noqa: E731
                             for _ in range(model.sample_dimensions)]
            u = fresh()

            def run_model():
                wo, w, pd = model.sample(wi, u)
                dr.eval(wo, w, pd)
                dr.sync_thread()

            run_model()
            run_hair()
            t_fl = t_mi = float("inf")
            for _ in range(repeats):
                u = fresh()                       # new uniforms every repetition, as a renderer's
                t_fl = min(t_fl, _best_of(run_model, 1))
                t_mi = min(t_mi, _best_of(run_hair, 1))
            results[name] = {"fiberlab_samples_per_s": k / t_fl, "mitsuba_samples_per_s": k / t_mi}
            _print(out, f"sample  {name} ({k} samples, with pdf): {k / t_fl / 1e6:.4f} M samples/s   "
                        f"mitsuba hair: {k / t_mi / 1e6:.2f} M samples/s   ratio {t_mi / t_fl:.4f}")
        results["small_batch"] = _small_batch_samples(out, hair, ctx, wi_np)
        results["first_call_s"] = _first_sample_call(out)
    finally:
        if previous is not None and previous != "llvm_ad_rgb":
            mi.set_variant(previous)
    return results


#: directions per call of the small-batch line of ``bench sample`` (a researcher's loop)
SMALL_BATCH = 10_000
SMALL_BATCH_CALLS = 9


def _small_batch_samples(out, hair, ctx, wi_np) -> dict:
    """nonsep's ``sample`` on SMALL_BATCH directions with fresh NumPy inputs each call, at every β of
    the paper grid: the median time per call (the per-call overhead a Python loop pays), against
    Mitsuba's ``hair`` at the same batch size."""
    import numpy as np

    import drjit as dr
    import mitsuba as mi

    from .. import models
    from ..fiber import Fiber, deg
    from ..suite.grid import PAPER_VALUES

    m = EVAL_MATERIAL
    k = SMALL_BATCH
    rng = np.random.default_rng(11)
    times = {}
    for beta in PAPER_VALUES["beta"]:
        model = models.get("nonsep", Fiber(eta=m["eta"], beta=beta, alpha=deg(m["alpha_deg"]), mu_a=m["sigma_a"]))
        per_call = []
        for j in range(SMALL_BATCH_CALLS + 1):
            wi = tuple(model.Float(c) for c in np.ascontiguousarray(wi_np[:, :k]))
            u = [model.Float(rng.random(k, dtype=np.float32)) for _ in range(model.sample_dimensions)]
            t0 = time.perf_counter()
            dr.eval(model.sample(wi, u))
            dr.sync_thread()
            if j:                                 # the first call builds the material's tables
                per_call.append(time.perf_counter() - t0)
        times[beta] = float(np.median(per_call))
    si = mi.SurfaceInteraction3f()
    si.wi = mi.Vector3f(np.stack([wi_np[1, :k], wi_np[0, :k], wi_np[2, :k]]))
    hair_calls = []
    for _ in range(SMALL_BATCH_CALLS):
        u1, u2 = mi.Float(rng.random(k, dtype=np.float32)), mi.Point2f(rng.random((2, k), dtype=np.float32))
        t0 = time.perf_counter()
        bs, w = hair.sample(ctx, si, u1, u2)
        dr.eval(bs.wo, bs.pdf, w)
        dr.sync_thread()
        hair_calls.append(time.perf_counter() - t0)
    t_hair = float(np.median(hair_calls))
    worst = max(times, key=times.get)
    _print(out, f"sample  nonsep, {k} samples per call, fresh inputs: median per call "
                + ", ".join(f"beta {b:g} {t * 1e3:.1f} ms" for b, t in times.items())
                + f"   mitsuba hair: {t_hair * 1e3:.1f} ms   ratio (worst beta {worst:g}) {t_hair / times[worst]:.4f}")
    return {"per_call_s": times, "mitsuba_per_call_s": t_hair}


_FIRST_CALL = """
import time, numpy as np
t0 = time.perf_counter()
import drjit as dr, fiberlab as fl
fib = fl.Fiber(eta=1.55, beta=0.3, alpha=fl.deg(-2), mu_a=[0.0, 0.25, 1.0])
model = fl.models.get("nonsep", fib)
F, n = model.Float, 10_000
rng = np.random.default_rng(0)
wi = (F(np.full(n, np.sin(0.5))), F(np.full(n, np.cos(0.5))), F(np.zeros(n)))
u = [F(rng.random(n, dtype=np.float32)) for _ in range(model.sample_dimensions)]
t1 = time.perf_counter()
dr.eval(model.sample(wi, u))
print(time.perf_counter() - t1, t1 - t0)
"""


def _first_sample_call(out) -> float:
    """The README's first ``model.sample`` call (10^4 directions, β 0.3) in a new process: tables,
    trace and the kernels' compilation or loading from Dr.Jit's cache (~/.drjit; what it holds
    decides which), against the process's imports."""
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-c", _FIRST_CALL], capture_output=True, text=True)
    if r.returncode != 0:
        _print(out, f"sample  first call of a process: failed ({r.stderr.strip().splitlines()[-1:]})")
        return float("nan")
    call, imports = (float(x) for x in r.stdout.split())
    _print(out, f"sample  first call of a process (nonsep, beta 0.3, 10^4 samples, with Dr.Jit's kernel cache as "
                f"it is): {call:.2f} s   imports and model: {imports:.2f} s")
    return call


#: the scene of ``bench render``: the issue's ">= 2,000 strands, 256 x 256, 64 spp, env + area light"
RENDER_SCENE = dict(scene="wavy", strands=2000, res=(256, 256), spp=64, light="env+area")


def bench_render(rays: int, out, repeats: int = 1) -> dict:
    """The same hair scene path traced (Mitsuba 3 ``path``, llvm_ad_rgb, max_depth 64) with Mitsuba's
    ``hair`` and fiberlab's ``fiberlab_deon2011`` and ``fiberlab_nonsep`` plugins (each skipped, with
    a note, when unavailable); ``rays`` is unused. Every model gets a 1-spp warm-up render (kernel
    compilation, the plugins' tables) and is then timed on the full render (best of ``repeats``);
    the ratio is its time over ``hair``'s (goals: nonsep <= 1.5, huang2022 <= 10; huang2022 renders
    with a render's default, the stochastic lattice: render.scenes.RENDER_OPTIONS)."""

    from ..render import scenes

    cfg = RENDER_SCENE
    geometry = scenes.scene_strands(cfg["scene"], cfg["strands"], seed=0)
    load = os.getloadavg()
    _print(out, f"render  scene: {cfg['scene']} hair, {geometry.num_strands} strands ({geometry.num_segments} "
                f"segments), {cfg['res'][0]}x{cfg['res'][1]}, {cfg['spp']} spp, {cfg['light']}, max_depth "
                f"{scenes.DEFAULT_MAX_DEPTH}, {scenes.VARIANT}; load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    results, t_hair = {}, None
    for model, label in (("chiang2016", "hair (Mitsuba)"), ("deon2011", "fiberlab_deon2011"),
                         ("nonsep", "fiberlab_nonsep"), ("fiberlab2026", "fiberlab_fiberlab2026"),
                         ("huang2022", "fiberlab_huang2022 (stochastic)")):
        t0 = time.perf_counter()
        scene = scenes.load_scene(cfg["scene"], model, cfg["light"], res=cfg["res"], hair=geometry)
        scenes.render(scene, 1, seed=1)
        warm = time.perf_counter() - t0
        t = _best_of(lambda: scenes.render(scene, cfg["spp"], seed=2), repeats)
        if model == "chiang2016":
            t_hair = t
        samples = cfg["res"][0] * cfg["res"][1] * cfg["spp"]
        results[model] = {"seconds": t, "warmup_seconds": warm, "samples_per_s": samples / t}
        _print(out, f"render  {label}: {t:.2f} s ({samples / t / 1e6:.3f} M camera samples/s; load + 1-spp "
                    f"warm-up {warm:.1f} s)   ratio {t / t_hair:.2f}")
    return results


#: ``bench grid``: a fixed stratified sample of the paper grid's traces (eta, beta, alpha in degrees,
#: theta_i): every beta with both eta, alpha and theta_i spread over their axes. The traces marked
#: True are also timed on the point-sampled path (the reference) in the same run.
GRID_SAMPLE = (
    (1.55, 0.0025, -2.0, 1.0, False), (1.55 / 1.33, 0.0025, 4.0, 0.25, False),
    (1.55, 0.005, 0.0, 0.5, True), (1.55 / 1.33, 0.005, -4.0, 1.4, False),
    (1.55, 0.01, 2.0, 1.3, False), (1.55 / 1.33, 0.01, -2.0, 0.0, False),
    (1.55, 0.02, -4.0, 0.75, True), (1.55 / 1.33, 0.02, 0.0, 1.55, False),
    (1.55, 0.03, 4.0, 1.1, False), (1.55 / 1.33, 0.03, 2.0, 0.5, False),
    (1.55, 0.04, -2.0, 1.5, False), (1.55 / 1.33, 0.04, 4.0, 1.2, False),
    (1.55, 0.06, 0.0, 0.0, False), (1.55 / 1.33, 0.06, -4.0, 1.0, False),
    (1.55, 0.08, 2.0, 1.2, True), (1.55 / 1.33, 0.08, -2.0, 0.75, False),
    (1.55, 0.15, -4.0, 1.4, False), (1.55 / 1.33, 0.15, 0.0, 0.25, False),
    (1.55, 0.3, 4.0, 0.5, True), (1.55 / 1.33, 0.3, 2.0, 1.55, False),
)
#: traces of the paper grid per (eta, beta) material: alpha x theta_i
GRID_TRACES_PER_MATERIAL = 5 * 11
#: fibers of the paper grid per (eta, beta): the alpha values (each compiles its own kernels)
GRID_FIBERS_PER_MATERIAL = 5


#: suite models not timed on the point-sampled reference path (huang2022's point image takes 40 s
#: to hours per trace, docs/huang2022.md §6; its tests check its binned image against it)
GRID_POINTS_SKIP = ("huang2022",)


def bench_grid(rays: int, out, repeats: int = 1) -> dict:
    """The paper grid's cost: the suite's simulations and metrics pass (every model, all 14 mu_a,
    automatic sub-sampling) per trace on :data:`GRID_SAMPLE`, on one Dr.Jit thread as a suite worker,
    and the extrapolation to the grid; the default image path ("bins") against the point-sampled
    reference ("points", every model but :data:`GRID_POINTS_SKIP`) on the marked traces.

    Times are CPU seconds of the process (wall seconds in brackets). The metrics do not depend on the
    ray count, so each trace is scored on a 2e5-ray simulation; its simulation cost is measured at
    ``rays`` (at most 2e6) and scaled to :data:`PAPER_RAYS`. The per-material azimuthal table is built first and timed
    apart (each worker builds it once per material and reuses it for that material's 55 traces).
    A fiber's first trace also compiles that fiber's kernels and fills its per-fiber state
    (fiberlab2026's energy nodes, ...), and the material's first fiber the material's state (the
    table's device copy, ...): timed as the warm-up call's CPU time less that of the next call, at
    another incidence (a repeat of the same call would reuse the per-incidence factors), for
    the sampled fiber ("first": the material's first fiber) and then for a second fiber of the same
    material, another alpha ("fiber"). Extrapolation: per (eta, beta) the sampled trace's time x 55
    traces, plus per worker one table build per material, plus the first traces: the suite gives
    each fiber's traces to one worker (fiberlab.suite.runner.fiber_groups), so each of a material's
    five fibers pays "first" where it is the first of its material on its worker (at most one per
    worker) and "fiber" otherwise; all divided by the workers (the cores). Costs once per process
    (kernels every fiber shares, material-independent tables) are paid in a warm-up before the
    sample and left out."""
    import drjit as dr

    from ..analysis.metrics import model_metrics, scored_models, supersample_for
    from ..backend import retain_freed_memory
    from ..fiber import Fiber, deg
    from ..models import get
    from ..simulator import simulate
    from ..suite.runner import cpu_count

    point_models = [m for m in scored_models() if m not in GRID_POINTS_SKIP]
    retain_freed_memory()                                     # as the suite's workers do
    workers = cpu_count()
    threads = dr.thread_count()
    dr.set_thread_count(1)
    sim_rays = min(int(rays), 2_000_000)
    t_bins, t_points, t_ref_bins, t_table, t_sim, t_first, t_fiber, per_model = {}, {}, {}, {}, {}, {}, {}, {}
    try:
        # once per process: a fiber outside the sample
        model_metrics(simulate(Fiber(eta=1.5, beta=0.05, alpha=deg(1.0)), 0.6, rays=20_000, seed=4, mu_a=PAPER_MU_A))
        for eta, beta, alpha, theta_i, ref in GRID_SAMPLE:
            fib = Fiber(eta=eta, beta=beta, alpha=deg(alpha))
            key = (eta, beta, alpha, theta_i)
            simulate(fib, theta_i, rays=20_000, seed=3, mu_a=PAPER_MU_A)          # compile
            _, cpu = _best_of_with_cpu(lambda: simulate(fib, theta_i, rays=sim_rays, seed=3, mu_a=PAPER_MU_A), 1)
            t_sim[key] = cpu * PAPER_RAYS / sim_rays
            sim = simulate(fib, theta_i, rays=200_000, seed=1, mu_a=PAPER_MU_A)
            t_table[(eta, beta)] = _best_of_with_cpu(lambda: get("deon2011", Fiber(
                eta=eta, beta=beta, alpha=deg(alpha), mu_a=PAPER_MU_A)).table, 1)[1]
            # compile the kernels of this (eta, beta, alpha) at another theta_i, as the suite's worker
            # has done for the material's earlier traces (on the same grid: some kernels hold its sizes)
            k = supersample_for(fib, sim.sizes["theta_o"])
            theta_w = 0.5 * theta_i + 0.3                      # incidences outside the sample (-theta_w too)
            warm, next_ = (simulate(fib, t, rays=20_000, seed=2, mu_a=PAPER_MU_A) for t in (theta_w, -theta_w))
            t_first[key] = _first_call_cost(lambda: model_metrics(warm, supersample=k),
                                            lambda: model_metrics(next_, supersample=k))
            other = Fiber(eta=eta, beta=beta, alpha=deg(-alpha if alpha else 2.0))
            warm_o, next_o = (simulate(other, t, rays=20_000, seed=2, mu_a=PAPER_MU_A) for t in (theta_w, -theta_w))
            t_fiber[key] = _first_call_cost(lambda: model_metrics(warm_o, supersample=k),
                                            lambda: model_metrics(next_o, supersample=k))
            if ref:
                model_metrics(warm, point_models, supersample=k, images="points")
            seconds = {}
            wall, cpu = _best_of_with_cpu(lambda: model_metrics(sim, seconds=seconds), 1)
            t_bins[key] = cpu
            for name, sec in seconds.items():
                per_model[name] = per_model.get(name, 0.0) + sec
            text = (f"grid  η={eta:.4g} β={beta:<6g} α={alpha:+g}° θi={theta_i:<4g} k={k}: simulation {t_sim[key]:5.2f} s, "
                    f"metrics {cpu:6.2f} s ({wall:.1f} s wall; table {t_table[(eta, beta)]:4.1f} s, first {t_first[key]:4.1f} s, fiber {t_fiber[key]:4.1f} s)")
            if ref:
                t_ref_bins[key] = _best_of_with_cpu(lambda: model_metrics(sim, point_models), 1)[1]
                t_points[key] = _best_of_with_cpu(lambda: model_metrics(sim, point_models, images="points"), 1)[1]
                text += (f"   without huang2022: bins {t_ref_bins[key]:.2f} s, points {t_points[key]:.2f} s   "
                         f"ratio {t_points[key] / t_ref_bins[key]:.2f}")
            _print(out, text)
    finally:
        dr.set_thread_count(threads)
    common = list(t_points)
    ratio = sum(t_points.values()) / sum(t_ref_bins.values())
    _print(out, f"grid  metrics on the {len(common)} reference traces ({len(point_models)} models): bins "
                f"{sum(t_ref_bins.values()):.1f} s, points {sum(t_points.values()):.1f} s   ratio {ratio:.2f}")
    total = sum(per_model.values())
    _print(out, "grid  where the models' image time goes (wall, summed over the sample): "
                + ", ".join(f"{m} {100 * s / total:.0f} %" for m, s in sorted(per_model.items(), key=lambda x: -x[1])))
    tables = sum(t_table.values())
    openers = min(workers, GRID_FIBERS_PER_MATERIAL)        # a material's first fiber on each worker
    firsts = openers * sum(t_first.values()) + (GRID_FIBERS_PER_MATERIAL - openers) * sum(t_fiber.values())
    metrics_s = (GRID_TRACES_PER_MATERIAL * sum(t_bins.values()) + workers * tables + firsts) / workers
    sims_s = GRID_TRACES_PER_MATERIAL * sum(t_sim.values()) / workers
    load = os.getloadavg()
    _print(out, f"grid  paper grid estimate ({PAPER_GRID_TRACES} traces, 14 μa, {PAPER_RAYS:.0e} rays, automatic k, "
                f"{workers} workers, load {load[0]:.1f}): simulations {sims_s / 60:.1f} min + metrics "
                f"{metrics_s / 60:.1f} min (of which tables {tables / 60:.1f} and first traces {firsts / workers / 60:.1f}) = "
                f"{(sims_s + metrics_s) / 60:.1f} min   (goal 60 min: ratio "
                f"{60 * 60 / (sims_s + metrics_s):.2f})")
    return {"metrics_seconds": t_bins, "points_seconds": t_points, "table_seconds": t_table, "first_seconds": t_first,
            "fiber_seconds": t_fiber,
            "simulation_seconds": t_sim, "model_seconds": per_model, "grid_metrics_minutes": metrics_s / 60,
            "grid_simulation_minutes": sims_s / 60, "ratio": ratio, "workers": workers}


def _first_call_cost(call, next_call) -> float:
    """CPU seconds of ``call`` beyond those of ``next_call`` made right after it, the same work on
    the next input (what the first call builds; not a repeat of ``call``, which per-input caches
    would make cheaper than the next trace)."""
    first = _best_of_with_cpu(call, 1)[1]
    return max(0.0, first - _best_of_with_cpu(next_call, 1)[1])


#: the materials of ``bench table``: ``bench eval``'s default hair (tilted, rough: the typical case) and
#: a smooth untilted fiber (the slow end: its trapped paths bounce up to the tracer's cap)
TABLE_MATERIALS = (dict(beta=0.3, alpha_deg=2.0, mu_a=(0.5447, 0.9061, 1.781)),
                   dict(beta=0.02, alpha_deg=0.0, mu_a=(0.0,)))


def bench_table(rays: int, out, repeats: int = 3) -> dict:
    """fiberlab2026's complete energy table (fiberlab.tables.fiberlab2026.build_table: every node's energy simulation and
    shape tally, each in one wavefront of simulate_incidences) vs the same simulations one
    fl.simulate call per node and tally, timed in the same run.

    Both build bit-identical energies (checked here). The per-node loop runs once (tens of seconds at
    small beta), the wavefront best of ``repeats``; kernels are compiled by a warm-up first."""
    import resource

    import numpy as np

    from ..fiber import Fiber, deg
    from ..models.fiberlab2026 import PROFILE_BINS, RAYS_PER_NODE, SHAPE_PHI, SHAPE_THETA
    from ..simulator import simulate
    from ..tables.fiberlab2026 import build_table, shape_fiber

    def cpu() -> float:
        r = resource.getrusage(resource.RUSAGE_SELF)
        return r.ru_utime + r.ru_stime

    results = {}
    for m in TABLE_MATERIALS:
        fib = Fiber(eta=1.55, beta=m["beta"], alpha=deg(m["alpha_deg"]), mu_a=m["mu_a"])
        t0 = time.perf_counter()
        build_table(fib, rays=1000)                   # compile (once per process)
        build_table(fib, rays=1000)
        t_compile = time.perf_counter() - t0
        t_wave = c_wave = float("inf")
        for _ in range(repeats):
            t0, c0 = time.perf_counter(), cpu()
            table = build_table(fib)
            t, c = time.perf_counter() - t0, cpu() - c0
            if t < t_wave:
                t_wave, c_wave = t, c
        nodes = table.theta.size
        simulate(fib, 0.3, rays=1000, seed=0, resolution=(2, PROFILE_BINS))       # compile
        t0, c0 = time.perf_counter(), cpu()
        same = True
        shape_fib = shape_fiber(table)
        for k in range(nodes):
            ds = simulate(fib, float(table.theta[k]), rays=RAYS_PER_NODE, seed=table.seed + k,
                          resolution=(2, PROFILE_BINS))
            same &= bool(np.array_equal(ds["energy"].values, table.energy[:, :, k]))
            simulate(shape_fib, float(table.theta[k]), rays=table.shape_rays, seed=table.shape_seed(k),
                     resolution=(SHAPE_PHI, SHAPE_THETA))                 # the node's shape tally
        t_loop, c_loop = time.perf_counter() - t0, cpu() - c0
        label = f"β={m['beta']:g}, α={m['alpha_deg']:+g}°, {len(m['mu_a'])} μa"
        _print(out, f"table  fiberlab2026 energy table ({label}: {nodes} nodes x {RAYS_PER_NODE} paths + shape tally x {table.shape_rays}, "
                    f"one wavefront each): "
                    f"{t_wave:.2f} s ({c_wave:.2f} s CPU; warm-up with compilation {t_compile:.2f} s)   "
                    f"per-node fl.simulate loop: {t_loop:.2f} s ({c_loop:.2f} s CPU), identical: {'yes' if same else 'NO'}   "
                    f"ratio {t_loop / t_wave:.2f}")
        results[label] = {"wavefront_seconds": t_wave, "loop_seconds": t_loop, "wavefront_cpu": c_wave,
                          "loop_cpu": c_loop, "nodes": nodes, "identical": same}
    return results


def bench_cpp(rays: int, out, repeats: int = 5) -> dict:
    """The C++ header (cpp/, docs/cpp.md): single-thread evals/s and samples/s of nonsep,
    fiberlab2026 and deon2011 against the header's own chiang2016, each against the Python model
    per core, and nonsep's material build time against its goals (:func:`fiberlab.cpp.bench`).
    Needs a C++17 compiler (``c++``, or ``$CXX``); without one it says so and measures nothing."""
    from .. import cpp

    if cpp.compiler() is None:
        _print(out, "cpp: no C++ compiler found ($CXX, c++, g++, clang++): skipped")
        return {}
    return cpp.bench(EVAL_MATERIAL, out=out, repeats=repeats)


BENCHES = {"simulate": bench_simulate, "eval": bench_eval, "sample": bench_sample, "render": bench_render,
           "grid": bench_grid, "table": bench_table, "cpp": bench_cpp}
#: benchmarks that "all" leaves out (``grid`` takes ~20 min on a loaded 2-core machine)
NOT_IN_ALL = ("grid",)


def run(what: str, rays: int, out, progress=None) -> None:
    """Run the benchmark ``what`` (a name of BENCHES, or "all"); ``progress(done, total)`` is called
    after each benchmark (each takes tens of seconds)."""
    from ..errors import FiberlabError

    names = [n for n in BENCHES if n not in NOT_IN_ALL] if what == "all" else [what]
    for name in names:
        if name not in BENCHES:
            raise FiberlabError(f"unknown benchmark {name!r}; available: {', '.join(BENCHES)} or all")
    if progress is not None:
        progress(0, len(names))
    for i, name in enumerate(names):
        BENCHES[name](rays, out)
        if progress is not None:
            progress(i + 1, len(names))
