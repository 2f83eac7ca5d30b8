"""fiberlab2026 reads a table; building one is a separate step (fiberlab.tables): the file round
trip is exact, a model built from a file or a table object simulates nothing and equals the one
built through the store bit for bit, a table of another fiber or an incomplete one is refused, and
the opt-in cache directory lets a second process start without simulating."""
from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

import fiberlab as fl
from fiberlab import models
from fiberlab.models import table_store
from fiberlab.models.fiberlab2026 import TABLE_KIND, FiberLab2026Table
from fiberlab.tables.fiberlab2026 import build_table

FIBER = fl.Fiber(eta=1.55, beta=0.3, alpha=fl.deg(2), mu_a=[0.3, 1.1])


def _eval(model):
    F = model.Float
    rng = np.random.default_rng(5)
    d = rng.normal(size=(2, 3, 2048))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    wi, wo = [tuple(F(np.ascontiguousarray(c, dtype=np.float32)) for c in x) for x in d]
    return np.stack([np.asarray(c) for c in model.eval(wi, wo)])


@pytest.fixture(scope="module")
def table():
    return table_store.table(TABLE_KIND, FIBER)


def test_the_file_round_trip_is_exact(table, tmp_path):
    fl.save(table.to_dataset(), tmp_path / "t.nc")
    back = FiberLab2026Table.from_dataset(fl.load(tmp_path / "t.nc"))
    for name in ("theta", "energy", "stderr", "loss", "profile_mean", "profile_std", "shape_power", "shape_mean",
                 "shape_std"):
        assert np.array_equal(getattr(back, name), getattr(table, name), equal_nan=True), name
    assert back.fiber == table.fiber and (back.rays, back.shape_rays, back.seed) == (table.rays, table.shape_rays,
                                                                                     table.seed)


def test_a_model_from_a_file_simulates_nothing_and_is_the_same_model(table, tmp_path, monkeypatch):
    fl.save(table.to_dataset(), tmp_path / "t.nc")

    def no_simulation(*args, **kwargs):
        raise AssertionError("a model given its table simulated")

    monkeypatch.setattr(table_store, "_load_or_build", no_simulation)
    from_file = models.get("fiberlab2026", FIBER, table=str(tmp_path / "t.nc"))
    from_object = models.get("fiberlab2026", FIBER, table=table)
    monkeypatch.undo()
    stored = models.get("fiberlab2026", FIBER)
    assert np.array_equal(_eval(from_file), _eval(stored))
    assert np.array_equal(_eval(from_object), _eval(stored))


def test_a_table_of_another_fiber_or_an_incomplete_one_is_refused(table, tmp_path):
    with pytest.raises(fl.FiberlabError, match="is for the fiber"):
        models.get("fiberlab2026", FIBER.with_(beta=0.25), table=table)
    part = build_table(FIBER, rays=1000, nodes=[0, 1])
    with pytest.raises(fl.FiberlabError, match="complete table"):
        models.get("fiberlab2026", FIBER, table=part)
    fl.save(fl.simulate(FIBER, 0.3, rays=1000), tmp_path / "sim.nc")
    with pytest.raises(fl.FiberlabError, match="not a fiberlab2026 table"):
        models.get("fiberlab2026", FIBER, table=str(tmp_path / "sim.nc"))
    with pytest.raises(fl.FiberlabError, match="table must be"):
        models.get("fiberlab2026", FIBER, table=3)


def test_the_cache_directory_spares_a_second_process_the_simulation(tmp_path):
    fib = fl.Fiber(eta=1.55, beta=0.2, alpha=fl.deg(-1), mu_a=[0.4])
    code = ("import sys, fiberlab as fl, fiberlab.tables.fiberlab2026 as builder\n"
            "if sys.argv[1] == 'read':   # any simulation stops the process\n"
            "    builder.build_table = lambda *a, **k: sys.exit('built')\n"
            "fib = fl.Fiber(eta=1.55, beta=0.2, alpha=fl.deg(-1), mu_a=[0.4])\n"
            "m = fl.models.get('fiberlab2026', fib)\n"
            "print(float(m.energies_table.energy[1, 0, 10]))\n")
    env = {**os.environ, table_store.ENVIRONMENT: str(tmp_path)}
    first = subprocess.run([sys.executable, "-c", code, "build"], capture_output=True, text=True, env=env, timeout=300)
    assert first.returncode == 0, first.stderr
    assert (tmp_path / table_store.file_name(TABLE_KIND, fib, "llvm")).exists()
    second = subprocess.run([sys.executable, "-c", code, "read"], capture_output=True, text=True, env=env, timeout=300)
    assert second.returncode == 0, second.stderr                # the builder would exit with "built"
    assert second.stdout == first.stdout
    # negative control: without the directory the second process builds (and is stopped)
    bare = {k: v for k, v in env.items() if k != table_store.ENVIRONMENT}
    third = subprocess.run([sys.executable, "-c", code, "read"], capture_output=True, text=True, env=bare, timeout=300)
    assert third.returncode != 0 and "built" in third.stderr


def test_the_table_command_writes_a_file_the_model_reads(tmp_path):
    r = subprocess.run([sys.executable, "-m", "fiberlab.cli", "table", "--beta", "0.3", "--alpha-deg", "2", "--mu-a",
                        "0.3,1.1", "-o", str(tmp_path / "t.nc")], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    m = models.get("fiberlab2026", FIBER, table=str(tmp_path / "t.nc"))
    assert np.array_equal(_eval(m), _eval(models.get("fiberlab2026", FIBER)))
