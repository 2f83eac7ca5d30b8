"""docs/interface.md §2.3.3 "Adding a model", executed: the user's file ``my_fibers.py`` and the
registration are taken from the page, and the model must then work in ``fl.models.get``, ``fiberlab
models`` / ``model`` / ``compare`` (through FIBERLAB_MODELS), a suite store, and as the Mitsuba plugin
``fiberlab_wide_tt``.

Physics checks on the user's model: with tt_scale = 1 its lobes are d'Eon 2011's exactly (the same
parts, the width multiplied by 1.0); with tt_scale = 2 only TT changes, and its energy does not (M is
a normalised density whatever its width, so the lobe's power is N_TT's: equal to the quadrature
error of the image).
"""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import fiberlab as fl
from fiberlab import models

DOC = Path(__file__).resolve().parents[1] / "docs" / "interface.md"
FIBER = fl.Fiber(beta=0.1, alpha=fl.deg(2), mu_a=[0.0, 0.4])


def section_blocks() -> list[str]:
    text = DOC.read_text()
    start = text.index("### 2.3.3 Adding a model")
    end = text.index("\n### ", start + 1)
    return re.findall(r"```python\n(.*?)```", text[start:end], flags=re.S)


@pytest.fixture(scope="module")
def user_dir(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("user")
    blocks = section_blocks()
    assert len(blocks) == 2, "the section shows the user's file and its registration"
    (d / "my_fibers.py").write_text(blocks[0])
    (d / "register.py").write_text(blocks[1])
    return d


@pytest.fixture(scope="module")
def registered(user_dir):
    sys.path.insert(0, str(user_dir))
    ns: dict = {}
    exec(compile((user_dir / "register.py").read_text(), "register.py", "exec"), ns)
    assert "wide_tt" in models.names() and ns["model"].tt_scale == 2.0
    yield ns["model"]
    sys.path.remove(str(user_dir))
    models.unregister("wide_tt")      # later tests in this process (a suite store's models) must not see it


def env_with(user_dir: Path) -> dict:
    return {**os.environ, "FIBERLAB_MODELS": "my_fibers:WideTT",
            "PYTHONPATH": os.pathsep.join([str(user_dir), os.environ.get("PYTHONPATH", "")]), "COLUMNS": "200"}


def test_the_users_model_with_scale_one_is_deon2011_exactly(registered):
    a = models.get("wide_tt", FIBER, tt_scale=1.0).image(0.4, resolution=(48, 24), supersample=2)["S"].values
    b = models.get("deon2011", FIBER).image(0.4, resolution=(48, 24), supersample=2)["S"].values
    assert np.array_equal(a, b)


def test_a_wider_tt_changes_tt_alone_and_keeps_its_energy(registered):
    wide = models.get("wide_tt", FIBER, tt_scale=2.0).image(0.4, resolution=(200, 200), supersample=2)
    base = models.get("deon2011", FIBER).image(0.4, resolution=(200, 200), supersample=2)
    for lobe in ("R", "TRT", "TRRT", "rest"):
        assert np.array_equal(wide["S"].sel(lobe=lobe).values, base["S"].sel(lobe=lobe).values), lobe
    tt_w, tt_b = wide["S"].sel(lobe="TT").values, base["S"].sel(lobe="TT").values
    assert tt_w.max() < 0.75 * tt_b.max()                            # wider, so lower: it did change
    e_w, e_b = wide["energy"].sel(lobe="TT").values, base["energy"].sel(lobe="TT").values
    np.testing.assert_allclose(e_w, e_b, rtol=2e-3)


def test_its_options_are_checked_by_the_declaration(registered):
    with pytest.raises(fl.FiberlabError, match="tt_scale must be"):
        models.get("wide_tt", FIBER, tt_scale=-1.0)
    with pytest.raises(fl.FiberlabError, match="has no option 'widths'"):
        models.get("wide_tt", FIBER, widths="printed")


def test_the_command_line_finds_it_through_the_environment(user_dir, tmp_path):
    sim = fl.simulate(FIBER, 0.4, rays=200_000, seed=1, resolution=(48, 24))
    fl.save(sim, tmp_path / "sim.zarr")
    env = env_with(user_dir)
    run = lambda *a: subprocess.run([sys.executable, "-m", "fiberlab.cli", *a], capture_output=True, text=True,  # noqa: E731
                                    env=env, cwd=tmp_path, timeout=600)
    r = run("models", "wide_tt")
    assert r.returncode == 0 and "tt_scale" in r.stdout and "fiberlab_wide_tt" in r.stdout, r.stderr
    r = run("model", "wide_tt", "--beta", "0.1", "--resolution", "48x24", "-O", "tt_scale=2", "-o", "m.zarr")
    assert r.returncode == 0, r.stderr
    assert fl.load(tmp_path / "m.zarr").attrs["model"] == "wide_tt"
    r = run("compare", "sim.zarr", "--models", "wide_tt,deon2011", "-o", "cmp.png", "--table", "cmp.json")
    assert r.returncode == 0, r.stderr
    rows = json.loads((tmp_path / "cmp.json").read_text())["rows"]
    assert {"wide_tt", "deon2011"} <= {row["model"] for row in rows}
    # negative control: without the environment the name is unknown
    r = subprocess.run([sys.executable, "-m", "fiberlab.cli", "models", "wide_tt"], capture_output=True, text=True,
                       env={k: v for k, v in env.items() if k != "FIBERLAB_MODELS"}, timeout=120)
    assert r.returncode == 2 and "unknown model 'wide_tt'" in r.stderr


def test_a_suite_store_scores_it_and_records_its_path(registered, tmp_path):
    from fiberlab.suite import store as st
    from fiberlab.suite.grid import PAPER
    from fiberlab.suite.runner import default_metrics, run_suite

    grid = PAPER.subset(eta=[1.55], beta=[0.3], alpha_deg=[2], theta_i=[0.4], mu_a=[0.5])
    path = tmp_path / "s.zarr"
    report = run_suite(grid, path, rays=100_000, scheduler="serial", progress=False, metrics=default_metrics())
    assert report.ok and report.ran == 1
    ds = st.open_store(path)
    assert list(ds["model"].values)[-1] == "wide_tt"
    assert json.loads(ds.attrs["model_paths"]) == {"wide_tt": "my_fibers:WideTT"}
    m = ds["metrics"].sel(model="wide_tt").values
    assert np.isfinite(m).any()


def test_it_is_the_mitsuba_plugin_fiberlab_wide_tt(registered):
    mi = pytest.importorskip("mitsuba")
    import drjit as dr

    import fiberlab.mitsuba as fm

    mi.set_variant("llvm_ad_rgb")
    assert "fiberlab_wide_tt" in fm.register()
    bsdf = mi.load_dict({"type": "fiberlab_wide_tt", "beta": 0.1, "alpha": 2.0, "tt_scale": 2.0,
                         "sigma_a": {"type": "rgb", "value": [0.4, 0.4, 0.4]}}, parallel=False)
    lib = models.get("wide_tt", fl.Fiber(beta=0.1, alpha=fl.deg(2.0), mu_a=[0.4] * 3), tt_scale=2.0)
    rng = np.random.default_rng(3)
    w = rng.normal(size=(2, 3, 1024))
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    wi, wo = w[0].astype(np.float32), w[1].astype(np.float32)
    si = mi.SurfaceInteraction3f()
    si.wi = mi.Vector3f(wi[1], wi[0], wi[2])
    got = np.array(bsdf.eval(mi.BSDFContext(), si, mi.Vector3f(wo[1], wo[0], wo[2])))
    want = np.array([np.array(c) for c in lib.eval(dr.llvm.Array3f(wi), dr.llvm.Array3f(wo))])
    np.testing.assert_allclose(got, want, rtol=2e-3, atol=1e-5 * float(want.max()))
    with pytest.raises(Exception, match="tt_scale"):
        mi.load_dict({"type": "fiberlab_wide_tt", "tt_scale": 0.0}, parallel=False)
