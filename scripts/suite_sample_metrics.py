"""Fill the model metrics of a stratified sample of a suite store's done tasks.

The full metrics pass over the paper's grid (every model, all 14 mu_a) takes hours on two cores
(docs/benchmarks.md); this scores a fixed, stratified sample of traces (``fiberlab.tools.bench``'s
GRID_SAMPLE: every beta with both eta, alpha and theta_i spread over their axes) so that
``fiberlab suite report`` gives headline numbers over that sample. Tasks whose metrics are
already in the store are skipped; interrupting loses only the task in progress.

    python scripts/suite_sample_metrics.py STORE [--first N] [--min-beta B] [--workers 2]
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed

from fiberlab.suite import store as st
from fiberlab.suite.grid import SuiteGrid
from fiberlab.suite.runner import default_metrics, fill_metrics
from fiberlab.tools.bench import GRID_SAMPLE


def _grid(store: str) -> SuiteGrid:
    return SuiteGrid.from_json(json.dumps(st.store_grid(store)))


def _fill(store: str, index: tuple, mu_a: tuple) -> tuple[str, bool, float, str]:
    task = _grid(store).task(index)
    t0 = time.perf_counter()
    marker = fill_metrics(store, task, list(mu_a), default_metrics(), drjit_threads=1)
    return task.describe(), bool(marker.get("metrics")), time.perf_counter() - t0, marker.get("metrics_error", "")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("store")
    ap.add_argument("--first", type=int, default=None, help="only the first N traces of the sample")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--min-beta", type=float, default=0.0,
                    help="skip the sample's traces of smaller beta (their model images are the slowest)")
    args = ap.parse_args(argv)
    grid = _grid(args.store)
    status = st.task_status(args.store)
    jobs = []
    for eta, beta, alpha_deg, theta_i, _ in GRID_SAMPLE[: args.first]:
        if beta < args.min_beta:
            continue
        task = grid.nearest_task(eta, beta, math.radians(alpha_deg), theta_i)
        marker = status[task.key]
        if marker.get("status") == "done" and not marker.get("metrics"):
            jobs.append(task.index)
    print(f"{len(jobs)} sampled tasks to score", flush=True)
    with ProcessPoolExecutor(args.workers) as pool:
        futures = [pool.submit(_fill, args.store, index, grid.mu_a) for index in jobs]
        for f in as_completed(futures):
            what, ok, seconds, err = f.result()
            print(f"{what}: {'metrics' if ok else 'FAILED ' + err} in {seconds:.0f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
