"""Two versions of the simulator in one process, run alternately: ``fiberlab.simulate`` of this
checkout against that of another checkout (``BASE``, e.g. the main branch), 2^23 paths of the
benchmark's fiber (θi = 0.5, β = 0.1, α = -2°, the paper's 14 μa) per call.

    .venv/bin/python scripts/simulate_ab.py /path/to/base/checkout [pairs] [--threads N]

On a shared machine the load changes from one run to the next; calls of both versions interleaved
in one process (the order alternating per pair) see the same load, so the median of the per-pair
ratios is the comparison to quote. It prints wall and CPU time per batch (all threads) and the
ratios base / this checkout, and checks that both give bit-identical S and energies.
"""
from __future__ import annotations

import resource
import time

import numpy as np

from ab_checkout import arguments, base_package
from fiberlab.tools.bench import PAPER_MU_A


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def main() -> None:
    args = arguments(__doc__, "pairs", 8)
    with base_package(args.base) as base:
        import drjit as dr

        import fiberlab as here
        if args.threads:
            dr.set_thread_count(args.threads)
        runs = {}
        for name, mod in (("base", base), ("this", here)):
            fib = mod.Fiber(eta=1.55, beta=0.1, alpha=mod.deg(-2), mu_a=PAPER_MU_A)
            runs[name] = (mod.simulate, fib)
            mod.simulate(fib, 0.5, rays=1 << 20, seed=1)                 # compile and warm up
        times = {name: [] for name in runs}
        results = {}
        for i in range(args.pairs):
            for name in (("base", "this") if i % 2 == 0 else ("this", "base")):
                simulate, fib = runs[name]
                dr.sync_thread()
                c0, t0 = _cpu(), time.perf_counter()
                ds = simulate(fib, 0.5, rays=1 << 23, seed=2)
                times[name].append((time.perf_counter() - t0, _cpu() - c0))
                results[name] = (ds.S.values, ds.energy.values, ds.energy_stderr.values)
        same = all(np.array_equal(a, b) for a, b in zip(results["base"], results["this"]))
        for name, v in times.items():
            v = np.array(v)
            print(f"{name:5s} wall best {1e3 * v[:, 0].min():6.0f} ms, median {1e3 * np.median(v[:, 0]):6.0f} ms "
                  f"({(1 << 23) / v[:, 0].min() / 1e6:5.2f} M paths/s best)   "
                  f"cpu best {v[:, 1].min():.3f} s, median {np.median(v[:, 1]):.3f} s")
        b, t = np.array(times["base"]), np.array(times["this"])
        print(f"base / this, median of {args.pairs} pairs: wall {np.median(b[:, 0] / t[:, 0]):.3f}   "
              f"cpu {np.median(b[:, 1] / t[:, 1]):.3f}   results bit-identical: {same}")


if __name__ == "__main__":
    main()
