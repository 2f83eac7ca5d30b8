"""Running the suite: every pending task of a grid simulated (on Dask) and written into the store.

    report = run_suite(grid, "suite.zarr", rays=10_000_000)            # LocalCluster on this machine
    report = run_suite(grid, "suite.zarr", scheduler="tcp://head:8786")  # an existing cluster

A task (:func:`run_task`) is one trace (eta, beta, alpha, theta_i) tallying all mu_a: two independent
half simulations (rays//2 and rays - rays//2 paths, seeds from the coordinate values), combined into
the full result; their difference gives the Monte Carlo noise floor of every measure; then, if a
``metrics`` callable is given, the model metrics. The worker that ran the task writes its chunks
and then its completion marker (docs/suite.md: why the workers write, and what makes it safe).

Resume: tasks whose marker says done are skipped; failed and unfinished ones run again; done
tasks without metrics get them in a metrics pass when ``metrics`` is given. A done task whose
chunks are damaged (store.damaged_chunks) stops the run with an error naming it; ``repair=True``
recomputes exactly the damaged tasks (the same seeds give the same bytes).
Faults: an exception inside a task's computation is recorded in its marker (status failed, the
error message) and the run goes on; a worker that dies mid-task has that task rescheduled by Dask
on another worker (``distributed.scheduler.allowed-failures`` times), and the result is the same
bit for bit because nothing depends on which worker or in which order.
"""
from __future__ import annotations

import os
import signal
import threading
import time
import traceback
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from ..analysis.measures import LOBES_TOTAL, MEASURES, combine_halves, noise_floor
from ..backend import retain_freed_memory
from ..errors import FiberlabError
from ..fiber import check_rays
from . import store as st
from .grid import TASK_AXES, SuiteGrid, Task

#: Metrics = callable(sim Dataset as fiberlab.simulate returns it) -> DataArray (model, measure,
#: mu_a, lobe_total)
Metrics = Callable


def default_metrics() -> Metrics:
    """The function `fiberlab suite run` computes the model metrics with unless ``--no-metrics``
    (:func:`fiberlab.analysis.metrics.model_metrics`)."""
    from ..analysis.metrics import model_metrics

    return model_metrics


def cpu_count() -> int:
    """Cores this process may use (the affinity mask, not the machine's total)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover  (non-Linux)
        return max(1, os.cpu_count() or 1)


def default_layout(workers: Optional[int] = None) -> tuple[int, int]:
    """(Dask workers, Dr.Jit threads per worker) for a LocalCluster on this machine, with
    workers × threads = cores so neither pool oversubscribes the other. Default: one worker per
    core, each Dr.Jit single-threaded: a task's host-side work (tally conversion, noise floors,
    compression) is serial and overlaps with the other workers' tracing, which makes it ~10 % faster
    than 1 worker x 2 threads on 2 cores (docs/suite.md, "Workers and threads")."""
    cores = cpu_count()
    if workers is None:
        workers = cores
    if not isinstance(workers, int) or workers < 1:
        raise FiberlabError(f"workers must be a positive integer, got {workers!r}")
    return workers, max(1, cores // workers)


def check_scheduler(scheduler: Optional[str]) -> None:
    """None (a LocalCluster), "serial" or a Dask scheduler address."""
    if scheduler is not None and scheduler != "serial" and \
            not str(scheduler).startswith(("tcp://", "tls://", "inproc://", "ucx://")):
        raise FiberlabError(f"scheduler must be tcp://HOST:PORT (or 'serial'), got {scheduler!r}")


#: seconds to wait for a Dask scheduler to answer
CONNECT_TIMEOUT = 10


def _connect(scheduler: str):
    from distributed import Client

    try:
        return Client(scheduler, timeout=CONNECT_TIMEOUT)
    except (OSError, TimeoutError) as e:
        raise FiberlabError(f"cannot connect to the Dask scheduler {scheduler} within {CONNECT_TIMEOUT} s "
                            f"({type(e).__name__}); nothing was written") from None


def probe_scheduler(scheduler: Optional[str]) -> None:
    """That a scheduler address answers (a FiberlabError, before any store is created, if not)."""
    check_scheduler(scheduler)
    if scheduler is not None and scheduler != "serial":
        _connect(scheduler).close()


def _combine_stderr(se_a, se_b, n_a: int, n_b: int) -> np.ndarray:
    """Standard error of the ray-weighted mean of two independent estimates."""
    n = n_a + n_b
    return np.sqrt((n_a * np.asarray(se_a)) ** 2 + (n_b * np.asarray(se_b)) ** 2) / n


def simulate_task(task: Task, mu_a, rays: int) -> tuple[dict, float]:
    """The simulation part of a task: its arrays in store layout (without metrics) and the wall
    time of the two half simulations."""
    from ..simulator import simulate

    n_a = rays // 2
    n_b = rays - n_a
    seed_a, seed_b = task.seeds
    fiber = task.fiber()
    t0 = time.perf_counter()
    half_a = simulate(fiber, task.theta_i, rays=n_a, seed=seed_a, mu_a=mu_a, phi_i=task.orientation)
    half_b = simulate(fiber, task.theta_i, rays=n_b, seed=seed_b, mu_a=mu_a, phi_i=task.orientation)
    seconds = time.perf_counter() - t0
    order = ("mu_a", "lobe", "theta_o", "phi")
    S_a = half_a["S"].transpose(*order).values
    S_b = half_b["S"].transpose(*order).values
    mean = lambda name: combine_halves(half_a[name].values, half_b[name].values, n_a, n_b)  # noqa: E731
    se = lambda name: _combine_stderr(half_a[name].values, half_b[name].values, n_a, n_b)  # noqa: E731
    arrays = {
        "S": combine_halves(S_a, S_b, n_a, n_b).astype(np.float32),
        "energy": mean("energy").T, "energy_stderr": se("energy_stderr").T,
        "loss": mean("loss"), "total_stderr": se("total_stderr"),
        "noise": noise_floor(S_a, S_b),
        "rays": np.int64(rays), "seed": np.int64(seed_a),
    }
    return arrays, seconds


def compute_metrics(metrics: Metrics, sim, mu_a) -> np.ndarray:
    """``metrics(sim)`` as an array (model, measure, mu_a, lobe_total) in the store's order."""
    out = metrics(sim)
    dims = ("model", "measure", "mu_a", "lobe_total")
    if not hasattr(out, "dims") or set(out.dims) != set(dims):
        raise FiberlabError(f"the metrics function must return a DataArray with dims {dims}, "
                            f"got {getattr(out, 'dims', type(out).__name__)}")
    out = out.transpose(*dims)
    try:
        out = out.sel(model=list(st.scored_models()), measure=list(MEASURES), lobe_total=list(LOBES_TOTAL))
        out = out.sel(mu_a=list(mu_a))
    except KeyError as e:
        raise FiberlabError(f"the metrics lack a coordinate value the store has: {e}") from None
    return np.asarray(out.values, dtype=np.float64)


def _error_text(e: BaseException) -> str:
    """One line: the exception and where it was raised."""
    tb = traceback.extract_tb(e.__traceback__)
    where = f" (at {Path(tb[-1].filename).name}:{tb[-1].lineno})" if tb else ""
    return f"{type(e).__name__}: {e}{where}".replace("\n", " ")


def _prepare_worker(drjit_threads: Optional[int]) -> None:
    """A worker's process settings: Dr.Jit's thread count, and freed memory kept for reuse
    (fiberlab.backend.retain_freed_memory: the metrics pass allocates the same large temporaries
    task after task)."""
    retain_freed_memory()
    if drjit_threads:
        import drjit as dr

        if dr.thread_count() != drjit_threads:
            dr.set_thread_count(int(drjit_threads))


def run_task(store_path, task: Task, mu_a, rays: int, metrics: Optional[Metrics] = None,
             drjit_threads: Optional[int] = None) -> dict:
    """Simulate one task and write it: chunks first, then the completion marker. Returns the
    marker. An exception in the computation gives a marker with status failed and the error; an
    exception while writing propagates (Dask retries the task)."""
    _prepare_worker(drjit_threads)
    try:
        arrays, seconds = simulate_task(task, mu_a, rays)
    except Exception as e:  # the task's own failure: recorded, the run goes on
        marker = st.new_marker(task, "failed", error=_error_text(e), rays=int(rays))
        st.write_marker(store_path, task.key, marker)
        return marker
    arrays["seconds"] = np.float64(seconds)
    extra = {}
    if metrics is not None:
        try:
            st.register_store_models(store_path)
            sim = st.simulation_dataset(arrays, task.coords, mu_a, rays, int(arrays["seed"]), seconds,
                                        microfacets=task.microfacets)
            arrays["metrics"] = compute_metrics(metrics, sim, mu_a)
        except Exception as e:
            extra["metrics_error"] = _error_text(e)
    chunks = st.write_task(store_path, task.index, arrays)
    marker = st.new_marker(task, "done", error="", rays=int(rays), seed=int(arrays["seed"]),
                           seconds=float(seconds), metrics="metrics" in arrays, chunks=chunks, **extra)
    st.write_marker(store_path, task.key, marker)
    return marker


def fill_metrics(store_path, task: Task, mu_a, metrics: Metrics, drjit_threads: Optional[int] = None) -> dict:
    """The metrics of a done task, from its stored simulation; rewrites its marker with metrics
    true (or with the metrics error). Returns the marker."""
    _prepare_worker(drjit_threads)
    marker = st.read_marker(store_path, task.key) or {}
    if marker.get("status") != "done":
        raise FiberlabError(f"task {task.key} is not done; cannot fill its metrics")
    damaged = [v for v in st.damaged_chunks(store_path, marker) if v != "metrics"] \
        if isinstance(marker.get("chunks"), dict) else []
    if damaged:
        raise FiberlabError(f"task {task.key}: damaged chunks ({', '.join(damaged)}); cannot fill its metrics")
    try:
        st.register_store_models(store_path)
        sim = st.task_simulation(store_path, task.index)
        values = compute_metrics(metrics, sim, mu_a)
    except Exception as e:
        marker.update(metrics=False, metrics_error=_error_text(e))
        st.write_marker(store_path, task.key, marker)
        return marker
    chunks = st.write_task(store_path, task.index, {"metrics": values})
    if isinstance(marker.get("chunks"), dict):
        marker["chunks"] = {**marker["chunks"], **chunks}
    marker.update(metrics=True, metrics_filled=st.timestamp())
    marker.pop("metrics_error", None)
    st.write_marker(store_path, task.key, marker)
    return marker


@dataclass
class SuiteReport:
    """What a run did."""

    store: Path
    tasks: int                          # tasks in the grid
    skipped: int                        # already done when the run started
    ran: int = 0                        # simulated now
    metrics_filled: int = 0             # done tasks whose metrics were filled by this run
    repaired: int = 0                   # damaged tasks recomputed (run --repair)
    failed: list = field(default_factory=list)        # (key, description, error)
    metrics_failed: list = field(default_factory=list)
    seconds: float = 0.0               # wall time of the run
    startup_seconds: float = 0.0       # of which starting or connecting to the cluster
    workers: int = 0
    drjit_threads: int = 0

    @property
    def ok(self) -> bool:
        return not self.failed and not self.metrics_failed


def _progress(enabled: bool):
    from contextlib import nullcontext

    if not enabled:
        return nullcontext(None)
    from rich.console import Console
    from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn,
                               TimeRemainingColumn)

    return Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TextColumn("tasks"), TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(),
                    TextColumn("{task.fields[last]}"), console=Console(stderr=True), transient=False)


def run_suite(grid: SuiteGrid, store_path, rays: int = 10_000_000, scheduler: Optional[str] = None,
              workers: Optional[int] = None, metrics: Optional[Metrics] = None, progress: bool = True,
              drjit_threads: Optional[int] = None, repair: bool = False) -> SuiteReport:
    """Run every task of ``grid`` not yet done in the store at ``store_path`` (created if absent;
    an existing store must have been created for this grid and ray count).

    ``scheduler``: None — a LocalCluster of ``workers`` processes (default: one per core, see
    :func:`default_layout`); ``"tcp://HOST:PORT"`` — an existing Dask cluster, whose workers must
    see ``store_path`` at the same path (a shared file system); ``"serial"`` — in this process,
    no Dask (debugging, tests). ``drjit_threads``: Dr.Jit's pool per worker (default: cores //
    workers locally, Dr.Jit's own default — all cores of the worker's machine — on a cluster).
    ``metrics``: the model-metrics callable (:func:`default_metrics` in the CLI); None leaves
    the metrics NaN. Failed tasks are listed in the report, not raised. A store with damaged
    tasks (:func:`fiberlab.suite.store.damaged_chunks`) is an error unless ``repair``, which
    recomputes exactly those (the simulation, or only the metrics where only they are damaged).
    """
    if not isinstance(grid, SuiteGrid):
        raise FiberlabError(f"expected a SuiteGrid, got {type(grid).__name__}")
    rays = check_rays(rays, minimum=2, why=" (two halves per task)")
    store_path = Path(store_path)
    probe_scheduler(scheduler)          # an unreachable cluster is an error before the store exists
    if scheduler is None:
        workers, threads = default_layout(workers)
        drjit_threads = drjit_threads or threads
    st.create_store(store_path, grid, rays)

    status = st.task_status(store_path)
    st.check_intact(store_path, status, "suite run", repair=repair)
    todo, fill = [], []
    for task in grid.tasks():
        m = status[task.key]
        if m.get("status") == "damaged" and set(m["damaged"]) == {"metrics"}:
            (fill if metrics is not None else todo).append(task)
        elif m.get("status") != "done":
            todo.append(task)
        elif metrics is not None and not m.get("metrics"):
            fill.append(task)
    report = SuiteReport(store=store_path, tasks=grid.n_tasks, skipped=grid.n_tasks - len(todo),
                         repaired=sum(1 for m in status.values() if m.get("status") == "damaged"))
    mu_a = tuple(grid.mu_a)
    jobs = [("run", t) for t in todo] + [("metrics", t) for t in fill]
    t0 = time.perf_counter()
    with _progress(progress and bool(jobs)) as bar:
        bar_id = bar.add_task("suite", total=len(jobs), last="") if bar is not None else None

        def record(kind: str, task: Task, marker: dict) -> None:
            if kind == "run":
                report.ran += 1
                if marker.get("status") != "done":
                    report.failed.append((task.key, task.describe(), marker.get("error", "")))
            else:
                report.metrics_filled += bool(marker.get("metrics"))
            if marker.get("status") == "done" and marker.get("metrics_error"):
                report.metrics_failed.append((task.key, task.describe(), marker["metrics_error"]))
            if bar is not None:
                bar.update(bar_id, advance=1, last=f"{task.describe()}: {marker.get('status')}")

        if scheduler == "serial":
            report.workers, report.drjit_threads = 1, drjit_threads or 0
            for kind, task in jobs:
                record(kind, task, _job(kind, store_path, task, mu_a, rays, metrics, drjit_threads))
        elif jobs:
            _run_distributed(jobs, store_path, mu_a, rays, metrics, scheduler, workers, drjit_threads,
                             record, report)
    report.seconds = time.perf_counter() - t0
    return report


def _job(kind, store_path, task, mu_a, rays, metrics, drjit_threads) -> dict:
    if kind == "run":
        return run_task(store_path, task, mu_a, rays, metrics, drjit_threads)
    return fill_metrics(store_path, task, mu_a, metrics, drjit_threads)


def _finished(marker: dict, kind: str) -> bool:
    """Whether a task's marker says the job of this kind is done (simulated; or its metrics filled)."""
    return marker.get("status") == "done" and (kind == "run" or bool(marker.get("metrics")))


def fiber_groups(jobs, min_groups: int = 1) -> list[tuple[str, list[Task]]]:
    """The jobs grouped by kind and fiber (every task axis but theta_i), in their order: a worker runs one
    fiber's traces one after another, so the fiber's kernels and per-fiber state (compiled and built
    at its first trace: 1-9 CPU-s per fiber, docs/benchmarks.md) serve its other traces instead of
    being built again by every worker that meets the fiber. A fiber's group is split into pieces of
    at most len(jobs) // min_groups traces, so that a grid of few fibers still gives every worker
    work (the run's ``min_groups``: four per worker)."""
    size = max(1, len(jobs) // max(1, int(min_groups)))
    groups: dict[tuple, list[Task]] = {}
    for kind, task in jobs:
        groups.setdefault((kind, task.index[:-1]), []).append(task)     # all but theta_i: the fiber
    return [(kind, tasks[i:i + size]) for (kind, _), tasks in groups.items() for i in range(0, len(tasks), size)]


def _fiber_job(kind, store_path, tasks, mu_a, rays, metrics, drjit_threads) -> list[dict]:
    """The jobs of one fiber group, one after another; a task already finished (a retried group)
    is not run again: its marker is returned."""
    markers = []
    for task in tasks:
        m = st.read_marker(store_path, task.key) or {}
        if _finished(m, kind):
            markers.append(m)
        else:
            markers.append(_job(kind, store_path, task, mu_a, rays, metrics, drjit_threads))
    return markers


def _group_failure(store_path, kind: str, task: Task, error: BaseException, rays: int) -> dict:
    """The marker of one task of a group that kept failing: its own marker where the task finished
    before the failure, else a failed one (written for a simulation; the metrics error recorded
    beside a done task's marker)."""
    m = st.read_marker(store_path, task.key) or {}
    if _finished(m, kind):
        return m
    failed = st.new_marker(task, "failed", error=_error_text(error), rays=int(rays))
    if kind == "run":
        st.write_marker(store_path, task.key, failed)
        return failed
    return dict(m, metrics_error=failed["error"])


@contextmanager
def _workers_ignore_sigint():
    """Start processes that ignore SIGINT: a terminal's Ctrl-C goes to the whole process group,
    and a local worker killed by it mid-task makes its nanny print tracebacks; this process alone
    takes the interrupt and closes the cluster. (An ignored signal stays ignored across exec, so
    the spawned workers inherit it.)"""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        _start_quiet_resource_tracker()
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _start_quiet_resource_tracker() -> None:
    """Start multiprocessing's resource tracker (if it is not running yet) with its one warning
    silenced: workers stopped mid-task by a Ctrl-C leave their semaphores to it, and it reports
    them as "leaked" at exit; the tracker cleans them up all the same."""
    from multiprocessing import resource_tracker

    quiet = "ignore::UserWarning:multiprocessing.resource_tracker"
    old = os.environ.get("PYTHONWARNINGS")
    os.environ["PYTHONWARNINGS"] = quiet if not old else f"{old},{quiet}"
    try:
        resource_tracker.ensure_running()
    finally:
        if old is None:
            os.environ.pop("PYTHONWARNINGS", None)
        else:
            os.environ["PYTHONWARNINGS"] = old


#: the loggers that report a cluster's shutdown after Ctrl-C (the cancelled messages, an error in
#: distributed's own cancel callback logged by tornado): noise once the user has stopped the run
_SHUTDOWN_LOGGERS = ("distributed", "tornado", "asyncio")


@contextmanager
def _quiet_after_interrupt():
    """While the client drives a cluster: a SIGINT silences the shutdown loggers, then raises
    KeyboardInterrupt as Python's own handler does. The logs come from the event loop's thread
    while the interrupt unwinds the main one, so they must be silenced before it does."""
    import logging

    if threading.current_thread() is not threading.main_thread() or \
            signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        yield                           # not ours to change (a thread, or SIGINT ignored or handled)
        return

    def interrupt(signum, frame):
        for name in _SHUTDOWN_LOGGERS:
            logging.getLogger(name).setLevel(logging.CRITICAL + 1)
        raise KeyboardInterrupt

    signal.signal(signal.SIGINT, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)


def _run_distributed(jobs, store_path, mu_a, rays, metrics, scheduler, workers, drjit_threads, record,
                     report) -> None:
    t0 = time.perf_counter()
    with _quiet_after_interrupt():
        _distributed_jobs(jobs, store_path, mu_a, rays, metrics, scheduler, workers, drjit_threads, record, report,
                          t0)


def _distributed_jobs(jobs, store_path, mu_a, rays, metrics, scheduler, workers, drjit_threads, record, report,
                      t0) -> None:
    import logging

    from distributed import Client, LocalCluster, as_completed

    cluster = None
    try:
        if scheduler is None:
            # one Dask thread per worker: Dr.Jit keeps its own pool (drjit_threads) in each process
            with _workers_ignore_sigint():
                cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                       dashboard_address=None, silence_logs=logging.ERROR)
            client = Client(cluster)
        else:
            client = _connect(scheduler)
        with client:
            info = client.scheduler_info()["workers"]
            report.startup_seconds = time.perf_counter() - t0
            report.workers, report.drjit_threads = len(info), drjit_threads or 0
            by_future = {}
            for kind, tasks in fiber_groups(jobs, min_groups=4 * max(1, len(info))):
                fut = client.submit(_fiber_job, kind, str(store_path), tasks, mu_a, rays, metrics, drjit_threads,
                                    key=f"fiberlab-suite-{kind}-{tasks[0].key}-{os.getpid()}-{id(jobs):x}",
                                    pure=False, retries=2)
                by_future[fut] = (kind, tasks)
            for fut in as_completed(by_future):
                kind, tasks = by_future[fut]
                try:
                    markers = fut.result()
                except Exception as e:  # the worker died too often or the write kept failing
                    markers = [_group_failure(store_path, kind, task, e, rays) for task in tasks]
                for task, marker in zip(tasks, markers):
                    record(kind, task, marker)
    finally:
        if cluster is not None:
            cluster.close()


__all__ = ["run_suite", "run_task", "fill_metrics", "simulate_task", "default_metrics", "default_layout",
           "SuiteReport", "TASK_AXES"]
