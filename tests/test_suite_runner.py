"""The validation suite's runner: grid, store, resume, determinism, fault tolerance, noise floors, CLI.

Every comparison of two stores is over the raw bytes of every chunk file of every data variable
except ``seconds`` (wall time): "bit for bit" literally.
"""
from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import fiberlab as fl
from fiberlab.errors import FiberlabError
from fiberlab.analysis.measures import LOBES_TOTAL, MEASURES, measure_images
from fiberlab.suite import store as st
from fiberlab.suite.grid import PAPER, SuiteGrid, load_grid, task_seed
from fiberlab.suite.runner import fiber_groups, run_suite, run_task, simulate_task

# 4 tasks, 3 absorption values; 4e5 rays keep a task near half a second on these 2 cores
GRID = PAPER.subset(eta=[1.55], beta=[0.04, 0.3], alpha_deg=[-2], theta_i=[0.5, 1.0], mu_a=[0, 0.5, 4])
RAYS = 400_000
CLI_AXES = ["--eta", "1.55", "--beta", "0.04,0.3", "--alpha-deg", "-2", "--theta-i", "0.5,1.0", "--mu-a", "0,0.5,4"]
ENV = dict(os.environ, COLUMNS="400")        # rich wraps stderr at 80 columns otherwise


def chunk_bytes(path: Path) -> dict:
    """{variable/chunk: bytes} for every written chunk of every data variable but ``seconds``."""
    out = {}
    for name, _, _ in st.VARIABLES:
        if name == "seconds":
            continue
        for f in sorted((path / name).iterdir()):
            if not f.name.startswith("."):
                out[f"{name}/{f.name}"] = f.read_bytes()
    return out


def assert_same_store(a: Path, b: Path):
    ca, cb = chunk_bytes(a), chunk_bytes(b)
    assert sorted(ca) == sorted(cb)
    different = [k for k in ca if ca[k] != cb[k]]
    assert not different, f"chunks differ: {different[:5]}"


def done_keys(path: Path) -> set:
    return {k for k, m in st.task_status(path).items() if m["status"] == "done"}


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """The uninterrupted run, in this process, in grid order."""
    path = tmp_path_factory.mktemp("ref") / "ref.zarr"
    report = run_suite(GRID, path, rays=RAYS, scheduler="serial", progress=False)
    assert report.ok and report.ran == 4
    return path


# -- the grid ---------------------------------------------------------------------------------------
def test_paper_grid_is_the_papers_section_2_1():
    assert PAPER.shape == (2, 10, 5, 11) and PAPER.n_tasks == 1100 and len(PAPER.mu_a) == 14
    assert PAPER.eta == (1.55 / 1.33, 1.55)
    assert np.allclose(np.degrees(PAPER.alpha), [-4, -2, 0, 2, 4])
    assert PAPER.theta_i[-1] == 1.55 and PAPER.beta[0] == 0.0025 and PAPER.mu_a[-1] == 16


def test_nearest_task_picks_the_nearest_value_on_each_axis():
    t = PAPER.nearest_task(1.17, 0.045, math.radians(-3.1), 1.52)
    assert t.index == (0, 5, 0, 9) and t.beta == 0.04 and t.theta_i == 1.5
    assert PAPER.nearest_task(t.eta, t.beta, t.alpha, t.theta_i).index == t.index     # exact values


def test_grid_files_take_missing_keys_from_the_paper(tmp_path):
    toml = tmp_path / "g.toml"
    toml.write_text("beta = [0.2, 0.05]\nalpha_deg = [-2.0]\ntheta_i = [0.9, 0.2]\n")
    g = load_grid(toml)
    assert g.beta == (0.05, 0.2) and g.theta_i == (0.2, 0.9) and g.eta == PAPER.eta and g.mu_a == PAPER.mu_a
    assert g.alpha == (fl.deg(-2),)
    yml = tmp_path / "g.yaml"
    yml.write_text("eta: [1.55]\nmu_a: [0, 0.25]\n")
    g = load_grid(yml)
    assert g.eta == (1.55,) and g.mu_a == (0.0, 0.25) and g.beta == PAPER.beta
    for text, needle in [("beta = [-0.1]", "beta must be >= 0"), ("theta_i = [1.6]", "theta_i must satisfy"),
                         ("alpha_deg = [50]", "alpha"), ("mu_a = [0, 0]", "duplicate"), ("gamma = [1]", "unknown key"),
                         ("beta = [0.1", "cannot parse"), ("eta = []", "no values")]:
        toml.write_text(text)
        with pytest.raises(FiberlabError, match=needle):
            load_grid(toml)


def test_the_ggx_grid_is_the_papers_fibers_with_ggx_microfacets(tmp_path):
    g = load_grid("ggx")
    assert g.microfacets == "ggx" and PAPER.microfacets == "beckmann"
    assert g.eta == (1.55,) and g.beta == PAPER.beta and g.alpha == PAPER.alpha and g.theta_i == PAPER.theta_i
    assert g.mu_a == (0.0, 0.25, 1.0) and g.n_tasks == 550
    assert all(t.fiber().microfacets == "ggx" for t in g.subset(beta=[0.3]).tasks())
    # the paper's grid keeps its identity (stores written before GGX existed stay valid); GGX is named
    assert "microfacets" not in PAPER.to_json() and '"microfacets": "ggx"' in g.to_json()
    assert type(g).from_json(g.to_json()) == g and type(g).from_json(PAPER.to_json()) == PAPER
    toml = tmp_path / "g.toml"
    toml.write_text('beta = [0.2]\nmicrofacets = "GGX"\n')
    assert load_grid(toml).microfacets == "ggx"
    toml.write_text('microfacets = "phong"\n')
    with pytest.raises(FiberlabError, match="microfacets must be one of"):
        load_grid(toml)


def test_a_ggx_store_simulates_ggx_fibers_and_refuses_beckmann(tmp_path):
    grid = GRID.subset(microfacets="ggx", theta_i=[0.5], beta=[0.3])
    path = tmp_path / "g.zarr"
    report = run_suite(grid, path, rays=RAYS, scheduler="serial", progress=False)
    assert report.ok and report.ran == 1
    sim = st.task_simulation(path, (0, 0, 0, 0))
    assert sim.attrs["microfacets"] == "ggx"
    direct = fl.simulate(grid.task((0, 0, 0, 0)).fiber(), 0.5, rays=RAYS // 2, seed=grid.task((0, 0, 0, 0)).seeds[0],
                         mu_a=grid.mu_a)
    beckmann = fl.simulate(grid.task((0, 0, 0, 0)).fiber().with_(microfacets="beckmann"), 0.5, rays=RAYS // 2,
                           seed=grid.task((0, 0, 0, 0)).seeds[0], mu_a=grid.mu_a)
    assert direct.attrs["microfacets"] == "ggx"
    # the stored energy is the mean of the halves: it is near the GGX half, not the Beckmann one
    e = float(sim["energy"].sel(lobe="R").isel(mu_a=0))
    eg, eb = (float(x["energy"].sel(lobe="R").isel(mu_a=0)) for x in (direct, beckmann))
    assert abs(e - eg) < abs(e - eb)
    with pytest.raises(FiberlabError, match="ggx microfacets"):
        st.create_store(path, grid.subset(microfacets="beckmann"), RAYS)


def test_store_refuses_a_resume_by_a_fiberlab_that_scores_other_models(tmp_path, monkeypatch):
    path = tmp_path / "s.zarr"
    st.create_store(path, GRID, RAYS)
    scored = st.scored_models()
    monkeypatch.setattr(st, "scored_models", lambda: scored + ("another_model",))
    with pytest.raises(FiberlabError, match="holds metrics of the models"):
        st.create_store(path, GRID, RAYS)


def test_seeds_come_from_coordinate_values_not_indices():
    a = PAPER.subset(beta=[0.04, 0.3]).task((1, 0, 1, 2))          # beta 0.04 at index 0 here ...
    b = PAPER.subset(beta=[0.01, 0.02, 0.04]).task((1, 2, 1, 2))   # ... and at index 2 here
    assert a.coords == b.coords and a.seeds == b.seeds and a.seeds[0] != a.seeds[1]
    seeds = {t.seeds[0] for t in PAPER.tasks()} | {t.seeds[1] for t in PAPER.tasks()}
    assert len(seeds) == 2 * PAPER.n_tasks                          # no two streams alike
    assert task_seed(a.coords, 0) == a.seeds[0] < 2**63


# -- the store --------------------------------------------------------------------------------------
def test_store_refuses_another_grid_or_ray_count(tmp_path):
    path = tmp_path / "s.zarr"
    st.create_store(path, GRID, RAYS)
    st.create_store(path, GRID, RAYS)                              # same: resumed
    with pytest.raises(FiberlabError, match="another grid or ray count"):
        st.create_store(path, GRID, 2 * RAYS)
    with pytest.raises(FiberlabError, match="another grid or ray count"):
        st.create_store(path, GRID.subset(theta_i=[0.5]), RAYS)
    ds = st.open_store(path)
    assert ds["S"].dims == ("eta", "beta", "alpha", "theta_i", "mu_a", "lobe", "theta_o", "phi")
    assert ds["S"].dtype == np.float32 and ds["S"].chunks[4:] == ((3,), (5,), (100,), (400,))
    assert bool(np.isnan(ds["noise"]).all()) and int(ds["rays"].sum()) == 0
    assert all(m["status"] == "pending" for m in st.task_status(path).values())


def test_store_of_the_earlier_random_streams_is_readable_but_not_resumed(tmp_path):
    """A store written before the per-path streams were hashed (no ``random_streams`` attribute, as
    every store of fiberlab 0.1) holds traces of other streams: resuming it would mix two estimators
    in one store, so it is refused with a one-line error that says why; it still opens."""
    import zarr

    path = tmp_path / "s.zarr"
    st.create_store(path, GRID, RAYS)
    group = zarr.open_group(str(path), mode="r+", zarr_format=2)
    del group.attrs["random_streams"]
    zarr.consolidate_metadata(str(path))
    with pytest.raises(FiberlabError, match="earlier random streams") as e:
        st.create_store(path, GRID, RAYS)
    assert "\n" not in str(e.value)
    assert "random_streams" not in st.open_store(path).attrs          # readable as it was


def test_resume_skips_done_tasks_and_any_order_gives_the_same_bytes(tmp_path, reference):
    path = tmp_path / "s.zarr"
    st.create_store(path, GRID, RAYS)
    tasks = list(GRID.tasks())
    for task in (tasks[3], tasks[1]):                              # two tasks, out of order
        assert run_task(path, task, GRID.mu_a, RAYS)["status"] == "done"
    before = {k: st.marker_path(path, k).read_bytes() for k in (tasks[3].key, tasks[1].key)}
    report = run_suite(GRID, path, rays=RAYS, scheduler="serial", progress=False)
    assert (report.skipped, report.ran, report.ok) == (2, 2, True)
    assert {k: st.marker_path(path, k).read_bytes() for k in before} == before     # not redone
    assert_same_store(path, reference)
    again = run_suite(GRID, path, rays=RAYS, scheduler="serial", progress=False)
    assert (again.skipped, again.ran) == (4, 0)
    # a task written twice: identical chunk files
    first = chunk_bytes(path)
    run_task(path, tasks[0], GRID.mu_a, RAYS)
    assert chunk_bytes(path) == first


def test_a_failing_task_is_recorded_and_the_others_complete(tmp_path):
    bad = GRID.subset(beta=[0.04])
    object.__setattr__(bad, "theta_i", (0.5, 2.0))   # a corrupted grid: validation never saw 2.0
    path = tmp_path / "s.zarr"
    report = run_suite(bad, path, rays=RAYS, scheduler="serial", progress=False)
    assert not report.ok and report.ran == 2 and len(report.failed) == 1
    key, _, error = report.failed[0]
    assert key == "0-0-0-1" and "theta_i must satisfy" in error
    status = st.task_status(path)
    assert status["0-0-0-0"]["status"] == "done" and status[key]["status"] == "failed"
    assert "theta_i must satisfy" in status[key]["error"]
    assert int(st.open_store(path)["rays"].sum()) == RAYS         # the failed task wrote no data
    r = subprocess.run([sys.executable, "-m", "fiberlab.cli", "suite", "status", str(path)],
                       capture_output=True, text=True, env=ENV, timeout=120)
    assert r.returncode == 0 and "1 done" in r.stdout and "1 failed" in r.stdout
    assert "failed 0-0-0-1" in r.stdout and "theta_i must satisfy" in r.stdout


def _scaled_metrics(sim):
    """A stand-in for model_metrics with a known answer: "model" k is the simulation scaled by
    (1 + k/10), so its rel_l1 is k/10 wherever a lobe has power. Dims deliberately out of order."""
    import xarray as xr

    S = sim["S"].transpose("mu_a", "lobe", "theta_o", "phi").values
    vals = np.stack([measure_images(S * (1 + k / 10), S) for k in range(len(st.MODELS))])
    da = xr.DataArray(vals, dims=("model", "measure", "mu_a", "lobe_total"),
                      coords={"model": list(st.MODELS), "measure": list(MEASURES), "mu_a": sim["mu_a"].values,
                              "lobe_total": list(LOBES_TOTAL)})
    if sim.attrs["theta_i"] == 1.0 and sim.attrs["beta"] == 0.3:
        raise RuntimeError("no model here")
    return da.transpose("lobe_total", "mu_a", "model", "measure")


def test_metrics_are_stored_in_place_and_a_later_pass_fills_missing_ones(tmp_path, reference):
    path = tmp_path / "s.zarr"
    shutil.copytree(reference, path)                               # done, metrics NaN
    report = run_suite(GRID, path, rays=RAYS, scheduler="serial", progress=False, metrics=_scaled_metrics)
    assert report.ran == 0 and report.metrics_filled == 3 and len(report.metrics_failed) == 1
    assert "no model here" in report.metrics_failed[0][2]
    ds = st.open_store(path)
    rel = ds["metrics"].sel(measure="rel_l1", lobe_total="total").isel(eta=0, alpha=0).load()
    assert np.allclose(rel.sel(beta=0.04), np.arange(len(st.MODELS))[None, :, None] / 10, rtol=1e-12)
    assert bool(np.isnan(rel.sel(beta=0.3, theta_i=1.0)).all())
    assert st.task_status(path)["0-1-0-1"]["metrics"] is False
    # computed right after the simulation (run_task) or later from the store: the same number
    fresh = tmp_path / "fresh.zarr"
    st.create_store(fresh, GRID, RAYS)
    task = GRID.task((0, 0, 0, 0))
    assert run_task(fresh, task, GRID.mu_a, RAYS, metrics=_scaled_metrics)["metrics"] is True
    assert chunk_bytes(fresh)["metrics/0.0.0.0.0.0.0.0"] == chunk_bytes(path)["metrics/0.0.0.0.0.0.0.0"]


# -- fault tolerance on Dask ------------------------------------------------------------------------
def test_a_killed_worker_changes_nothing(tmp_path, reference):
    from distributed import Client, LocalCluster

    path = tmp_path / "s.zarr"
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        pids = client.run(os.getpid)                               # worker address -> pid
        box = {}
        runner = threading.Thread(target=lambda: box.update(report=run_suite(
            GRID, path, rays=RAYS, scheduler=cluster.scheduler_address, drjit_threads=1, progress=False)))
        runner.start()
        victim = None
        deadline = time.time() + 60
        while victim is None and time.time() < deadline:
            for addr, keys in client.processing().items():
                if keys and addr in pids:
                    victim, victim_keys = addr, keys
                    break
            time.sleep(0.01)
        assert victim is not None, "no task ever started"
        os.kill(pids[victim], signal.SIGKILL)
        runner.join(timeout=120)
    report = box["report"]
    assert report.ok and report.ran == 4
    assert_same_store(path, reference)
    # the tasks the killed worker held (key fiberlab-suite-run-<ie>-<ib>-<ia>-<it>-...) were redone
    # by another process: at least the one it was running had not finished when it died
    held = [st.read_marker(path, "-".join(k.split("-")[3:7])) for k in victim_keys]
    assert any(m["status"] == "done" and m["pid"] != pids[victim] for m in held)


def test_fiber_groups_keep_one_fibers_traces_together_in_order():
    tasks = list(GRID.tasks())
    jobs = [("run", t) for t in tasks] + [("metrics", t) for t in tasks[:1]]
    groups = fiber_groups(jobs)
    assert [(k, [t.key for t in ts]) for k, ts in groups] == [
        ("run", [t.key for t in tasks if t.index[:3] == (0, 0, 0)]),
        ("run", [t.key for t in tasks if t.index[:3] == (0, 1, 0)]),
        ("metrics", [tasks[0].key])]
    assert sum(len(ts) for _, ts in groups) == len(jobs)
    # too few fibers for the workers: the groups are split (here into single traces)
    assert [len(ts) for _, ts in fiber_groups(jobs, min_groups=5)] == [1, 1, 1, 1, 1]


def test_each_fibers_traces_run_in_one_worker_and_give_the_same_store(tmp_path, reference, monkeypatch):
    import fiberlab.suite.runner as runner

    # whole fibers even though this grid has fewer fibers than four per worker
    monkeypatch.setattr(runner, "fiber_groups", lambda jobs, min_groups=1: fiber_groups(jobs))
    path = tmp_path / "s.zarr"
    report = run_suite(GRID, path, rays=RAYS, workers=2, drjit_threads=1, progress=False)
    assert report.ok and report.ran == 4
    assert_same_store(path, reference)
    pids = {}
    for m in st.task_status(path).values():
        pids.setdefault(json.dumps(m["coords"]["beta"]), set()).add(m["pid"])
    assert len(pids) == 2 and all(len(p) == 1 for p in pids.values())


def test_a_run_killed_with_sigkill_resumes_to_the_same_store(tmp_path, reference):
    path = tmp_path / "s.zarr"
    cmd = [sys.executable, "-m", "fiberlab.cli", "suite", "run", "--store", str(path), *CLI_AXES,
           "--rays", str(RAYS), "--no-metrics", "--workers", "1"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=ENV,
                            start_new_session=True)           # its own process group: cluster and all
    try:
        deadline = time.time() + 90
        while time.time() < deadline and proc.poll() is None:
            if path.exists() and done_keys(path):
                break
            time.sleep(0.02)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    done = done_keys(path)
    assert 1 <= len(done) < 4, f"kill landed after {len(done)} tasks"
    # a resumed CLI run completes exactly the rest
    r = subprocess.run(cmd, capture_output=True, text=True, env=ENV, timeout=180)
    assert r.returncode == 0, r.stderr
    assert f"{4 - len(done)} tasks simulated, {len(done)} already done" in " ".join(r.stderr.split())
    assert_same_store(path, reference)


# -- the noise floor --------------------------------------------------------------------------------
def test_noise_floor_scales_as_one_over_sqrt_rays_and_predicts_the_real_error():
    """(S_a - S_b)/2 of two independent halves has the variance of the full estimate's error, so
    (i) every measure of it falls as 1/sqrt(rays): rmse exactly (its square is a sum of per-bin
    variances, each ∝ 1/N), rel_l1 once the bins hold many paths (TT and the total at β = 0.04,
    8e5 rays; sparse lobes fall slower, which is why they are not asserted); and (ii) it predicts
    the distance to a 16x longer run, whose own noise adds in quadrature (factor sqrt(1 + 1/16)).
    Tolerance: the sums run over ~2000 occupied bins, so each value fluctuates by ~0.76/sqrt(2000)
    ≈ 2 %, a ratio by ~3 %; 10 % is 3σ with room for the residual sparse-bin bias (measured
    1.93–2.04 for these ratios)."""
    g = GRID.subset(beta=[0.04], theta_i=[0.5], mu_a=[0.0])
    task = next(g.tasks())
    n = 200_000
    small, _ = simulate_task(task, g.mu_a, n)
    large, _ = simulate_task(task, g.mu_a, 4 * n)
    m, lt = MEASURES.index, LOBES_TOTAL.index
    rmse_ratio = small["noise"][m("rmse"), 0] / large["noise"][m("rmse"), 0]
    assert np.all(np.abs(rmse_ratio - 2) < 0.2), rmse_ratio
    for lobe in ("TT", "total"):
        ratio = small["noise"][m("rel_l1"), 0, lt(lobe)] / large["noise"][m("rel_l1"), 0, lt(lobe)]
        assert abs(ratio - 2) < 0.2, (lobe, ratio)
    truth, _ = simulate_task(task, g.mu_a, 16 * 4 * n)
    actual = measure_images(large["S"].astype(np.float64), truth["S"].astype(np.float64))
    for lobe in ("TT", "total"):
        predicted = large["noise"][m("rel_l1"), 0, lt(lobe)] * math.sqrt(1 + 1 / 16)
        assert abs(actual[m("rel_l1"), 0, lt(lobe)] / predicted - 1) < 0.1, lobe


# -- the CLI ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("args,needle", [
    (["run", "--store", "{store}", "--beta", "-1", "--no-metrics"], "beta must be >= 0"),
    (["run", "--store", "{store}", "--theta-i", "0.5,x", "--no-metrics"], "--theta-i"),
    (["run", "--store", "{store}", "--grid", "missing.toml", "--no-metrics"], "neither a named grid (paper, ggx, elliptical) nor a grid file"),
    (["run", "--store", "{store}", "--rays", "1e7", *CLI_AXES, "--no-metrics"], "another grid or ray count"),
    (["run", "--store", "{store}", "--rays", "0", "--no-metrics"], "--rays"),
    (["run", "--store", "{store}", "--rays", str(RAYS), *CLI_AXES, "--scheduler", "localhost:1", "--no-metrics"],
     "tcp://"),
    (["status", "nowhere.zarr"], "no such suite store"),
])
def test_cli_errors_are_one_line_with_exit_code_2(args, needle, tmp_path):
    store = tmp_path / "s.zarr"
    st.create_store(store, GRID, RAYS)
    args = [a.replace("{store}", str(store)) for a in args]
    r = subprocess.run([sys.executable, "-m", "fiberlab.cli", "suite", *args], capture_output=True, text=True,
                       cwd=tmp_path, env=ENV, timeout=120)
    lines = [l for l in r.stderr.splitlines() if l.strip()]
    assert r.returncode == 2 and len(lines) == 1 and lines[0].startswith("error:") and needle in lines[0], r.stderr
