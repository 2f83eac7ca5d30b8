"""Claims about the suite on elliptical fibers (docs/elliptical.md §5): the named grid, the grid's
identity and seeds, a store with the cross-section axes whose tasks are the simulator's, a report
per cross-section, and the round grid's layout kept as before ellipses existed."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

import fiberlab as fl
from fiberlab.errors import FiberlabError
from fiberlab.suite import store as st
from fiberlab.suite.grid import ELLIPTICAL, PAPER, UNIFORM_PHI_I, SuiteGrid, load_grid
from fiberlab.suite.report import build_report
from fiberlab.suite.runner import default_metrics, run_suite

GRID = ELLIPTICAL.subset(aspect=[1.0, 0.7], phi_i=[math.pi / 4, "uniform"], beta=[0.3], alpha_deg=[-2],
                         theta_i=[0.75], mu_a=[0.0, 0.5])
RAYS = 200_000


def test_the_elliptical_grid_is_four_cross_sections_of_four_orientations_on_a_thinned_paper_grid():
    g = load_grid("elliptical")
    assert g.aspect == (0.55, 0.7, 0.85, 1.0) and g.phi_i == (0.0, math.pi / 4, math.pi / 2, UNIFORM_PHI_I)
    assert g.task_axes == ("aspect", "phi_i", "eta", "beta", "alpha", "theta_i") and g.n_tasks == 288
    assert SuiteGrid.from_json(g.to_json()) == g
    assert g.task((1, 3, 0, 0, 0, 0)).fiber().aspect == 0.7 and g.task((1, 3, 0, 0, 0, 0)).orientation == "uniform"


def test_a_round_grid_keeps_its_identity_layout_and_seeds():
    assert not PAPER.is_elliptical and PAPER.task_axes == ("eta", "beta", "alpha", "theta_i")
    assert "aspect" not in json.loads(PAPER.to_json())
    t = PAPER.task((1, 5, 1, 2))
    assert t.key == "1-5-1-2" and "aspect" not in t.coords
    # the round slice of an elliptical grid is its own set of tasks (seeds of all six coordinates)
    e = ELLIPTICAL.subset(eta=[t.eta], beta=[t.beta], alpha=[t.alpha], theta_i=[t.theta_i]).task((3, 0, 0, 0, 0, 0))
    assert e.aspect == 1.0 and e.seeds != t.seeds


def test_grid_files_take_aspect_and_phi_i(tmp_path):
    toml = tmp_path / "g.toml"
    toml.write_text('beta = [0.3]\naspect = [0.6, 1.0]\nphi_i = [0.5, "uniform"]\n')
    g = load_grid(toml)
    assert g.aspect == (0.6, 1.0) and g.phi_i == (0.5, UNIFORM_PHI_I) and g.beta == (0.3,)
    for bad, needle in (('aspect = [0.0]', "aspect"), ('aspect = [1.5]', "aspect"), ('phi_i = ["sideways"]', "phi_i"),
                        ('phi_i = [nan]', "phi_i")):
        toml.write_text(bad + "\n")
        with pytest.raises(FiberlabError, match=needle):
            load_grid(toml)


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    path = tmp_path_factory.mktemp("ellipse") / "e.zarr"
    report = run_suite(GRID, path, rays=RAYS, scheduler="serial", progress=False, metrics=default_metrics())
    assert report.ok and report.ran == GRID.n_tasks == 4
    return path


def test_the_store_has_the_cross_section_axes_and_its_tasks_are_the_simulators(store):
    ds = st.open_store(store)
    assert ds["S"].dims[:6] == ("aspect", "phi_i", "eta", "beta", "alpha", "theta_i")
    assert list(ds.aspect.values) == [0.7, 1.0] and ds.phi_i.values[-1] == math.inf
    index = (0, 1, 0, 0, 0, 0)                                # aspect 0.7, uniform orientation
    sim = st.task_simulation(store, index)
    assert sim.attrs["aspect"] == 0.7 and sim.attrs["phi_i"] == "uniform"
    task = GRID.task(index)
    halves = [fl.simulate(task.fiber(), task.theta_i, rays=RAYS // 2, seed=s, mu_a=GRID.mu_a, phi_i="uniform")
              for s in task.seeds]
    direct = 0.5 * (halves[0]["energy"].values + halves[1]["energy"].values)
    np.testing.assert_allclose(sim["energy"].values, direct, rtol=1e-12)
    # the elliptical fiber's cross-section moves TRT: the two aspects' stored TRT energies differ
    e = ds["energy"].sel(lobe="TRT", mu_a=0.0).isel(phi_i=1, eta=0, beta=0, alpha=0, theta_i=0).values
    assert abs(e[0] - e[1]) > 0.05


def test_status_and_verify_see_every_task(store):
    status = st.task_status(store)
    assert set(status) == {f"{c}-{o}-0-0-0-0" for c in (0, 1) for o in (0, 1)}
    assert all(m["status"] == "done" and m["metrics"] for m in status.values())
    assert st.task_status(store)["0-1-0-0-0-0"]["coords"]["phi_i"] == math.inf


def test_the_report_has_a_headline_row_and_error_maps_per_cross_section(store, tmp_path):
    page = build_report(store, tmp_path / "rep")
    text = page.read_text()
    for label in ("aspect 0.7, φi 0.7854", "aspect 0.7, φi uniform", "aspect 1, φi uniform"):
        assert label in text
    assert "fiberlab2026" in text and "Fig. 2" not in text
    assert (tmp_path / "rep" / "aspect0.7_phiuniform" / "heat_fiberlab2026_eta1.55.png").stat().st_size > 5000


def test_a_store_refuses_the_round_grid_of_its_fibers(store):
    with pytest.raises(FiberlabError):
        st.create_store(store, GRID.subset(aspect=[1.0], phi_i=[0.0]), RAYS)
