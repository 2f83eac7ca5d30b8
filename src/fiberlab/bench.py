"""``fiberlab bench``: throughput of fiberlab's kernels against a peer measured in the same run.

Every line names what was measured and ends in ``ratio R`` (fiberlab relative to the peer), because
these machines are shared and noisy: only ratios measured side by side mean something.
"""
from __future__ import annotations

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


def bench_simulate(rays: int, out, repeats: int = 3) -> dict:
    """fiberlab.simulate vs the same physics traced by Mitsuba 3 (cylinder + roughdielectric)."""
    from .fiber import Fiber, deg
    from .simulator import simulate
    from .simulator.mitsuba_peer import trace_with_mitsuba

    fib = Fiber(eta=1.55, beta=0.1, alpha=deg(-2), mu_a=PAPER_MU_A)
    simulate(fib, 0.5, rays=min(rays, 1 << 20), seed=1)                       # compile + warm up
    t_fl = _best_of(lambda: simulate(fib, 0.5, rays=rays, seed=2), repeats)
    # Mitsuba's roughdielectric has no scale tilt: the peer runs alpha = 0 (same cost per bounce)
    trace_with_mitsuba(0.5, 1.55, 0.1, rays=min(rays, 1 << 20), mu_a=PAPER_MU_A, seed=1)
    t_mi = _best_of(lambda: trace_with_mitsuba(0.5, 1.55, 0.1, rays=rays, mu_a=PAPER_MU_A, seed=2), repeats)
    r_fl, r_mi = rays / t_fl, rays / t_mi
    out.print(f"simulate  fiberlab (θi=0.5, β=0.1, α=-2°, 14 μa): {r_fl / 1e6:7.2f} M paths/s   "
              f"mitsuba cylinder+roughdielectric: {r_mi / 1e6:7.2f} M paths/s   ratio {r_fl / r_mi:.2f}")
    grid_s = PAPER_GRID_TRACES * PAPER_RAYS / r_fl
    out.print(f"simulate  paper grid estimate ({PAPER_GRID_TRACES} traces x 1e7 rays, 14 μa each): "
              f"{grid_s / 60:.1f} min fiberlab vs {PAPER_GRID_TRACES * PAPER_RAYS / r_mi / 60:.1f} min mitsuba   "
              f"ratio {r_fl / r_mi:.2f}")
    return {"fiberlab_paths_per_s": r_fl, "mitsuba_paths_per_s": r_mi, "paper_grid_minutes": grid_s / 60}


BENCHES = {"simulate": bench_simulate}


def run(what: str, rays: int, out) -> None:
    from .errors import FiberlabError

    names = list(BENCHES) if what == "all" else [what]
    for name in names:
        if name not in BENCHES:
            raise FiberlabError(f"unknown benchmark {name!r}; available: {', '.join(BENCHES)} or all")
        BENCHES[name](rays, out)
