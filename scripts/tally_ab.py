"""The tally of two versions of the simulator on the same traced paths, run alternately in one
process: ``Tally.add`` (its main kernel) and ``Tally.histogram`` (the read-out) of this checkout
against those of another checkout (``BASE``, e.g. the main branch), on one batch of 2^23 paths of the
benchmark's fiber (θi = 0.5, β = 0.1, α = -2°, the paper's 14 μa).

    .venv/bin/python scripts/tally_ab.py /path/to/base/checkout [pairs] [--threads N]

Prints the kernel times (medians and bests) and the medians of the per-pair ratios base / this, and
checks that both give bit-identical sums, sums of squares and histograms.
"""
from __future__ import annotations

import importlib

import numpy as np

from ab_checkout import arguments, base_package
from fiberlab.tools.bench import PAPER_MU_A


def main() -> None:
    args = arguments(__doc__, "pairs", 8)
    with base_package(args.base) as base:
        import drjit as dr

        import fiberlab as here
        from fiberlab import backend
        from fiberlab.grid import LOBES, LatLong
        from fiberlab.simulator import tracer
        if args.threads:
            dr.set_thread_count(args.threads)
        tallies = {"base": importlib.import_module("fiberlab_base.simulator.tally").Tally,
                   "this": importlib.import_module("fiberlab.simulator.tally").Tally}
        mod = backend.arrays("llvm")
        lay = tracer.Layout(len(LOBES), 100, 400)
        paths = tracer.trace_batch(mod, 0, 1 << 23, 3, 0.5, 1.55, 0.1, here.deg(-2), lay)
        dr.eval(*paths)
        solid_angle = LatLong(400, 100).solid_angle
        times = {name: [] for name in tallies}
        results = {}
        for i in range(args.pairs + 1):                                 # the first pair compiles
            for name in (("base", "this") if i % 2 == 0 else ("this", "base")):
                dr.sync_thread()
                dr.set_flag(dr.JitFlag.KernelHistory, True)
                dr.kernel_history()
                try:
                    tally = tallies[name](mod, lay, PAPER_MU_A)
                    tally.add(paths)
                    dr.sync_thread()
                    add = [k["execution_time"] for k in dr.kernel_history() if k.get("type") == dr.KernelType.JIT]
                    hist = tally.histogram(solid_angle)
                    read = [k["execution_time"] for k in dr.kernel_history() if k.get("type") == dr.KernelType.JIT]
                finally:
                    dr.set_flag(dr.JitFlag.KernelHistory, False)
                if i:
                    times[name].append((max(add), sum(read)))
                results[name] = (tally.sums.copy(), tally.squares.copy(), hist)
        same = all(np.array_equal(a.view(np.uint64), b.view(np.uint64)) for a, b in zip(results["base"], results["this"]))
        for name, v in times.items():
            v = np.array(v)
            print(f"{name:5s} tally kernel median {np.median(v[:, 0]):6.1f} ms (best {v[:, 0].min():6.1f})   "
                  f"histogram read-out median {np.median(v[:, 1]):5.1f} ms (best {v[:, 1].min():5.1f})")
        b, t = np.array(times["base"]), np.array(times["this"])
        print(f"base / this, median of {args.pairs} pairs: tally kernel {np.median(b[:, 0] / t[:, 0]):.3f}   "
              f"histogram read-out {np.median(b[:, 1] / t[:, 1]):.3f}   results bit-identical: {same}")


if __name__ == "__main__":
    main()
