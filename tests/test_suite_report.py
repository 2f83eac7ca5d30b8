"""Suite metrics (model_metrics, the best-fit separable reference) and the HTML report, loaded in
headless Chromium. The store is built by tests/suite_fixture.py in the contract's format."""
from __future__ import annotations

import math
from dataclasses import dataclass
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

import fiberlab as fl
from fiberlab.analysis.bestfit import AzimuthalOnly, fit_separable
from fiberlab.analysis.metrics import MODELS, model_metrics, sim_images
from fiberlab.grid import LOBES, LatLong
from fiberlab.lobes.longitudinal import longitudinal_scattering
from fiberlab.models.lobe_parts import Lobe, deon_lobes
from fiberlab.models.lobe_sum import ProductModel

sys.path.insert(0, str(Path(__file__).parent))
from suite_fixture import build_store  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
# 1e6 rays: the MC noise floor of TT's rel L1 is ~0.04 at theta_i = 1 (0.012 at 1e7, docs/accuracy.md,
# times sqrt(10)), far below the nonsep / deon2011 gap there (~0.1 vs ~1.2)
RAYS = 1_000_000


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return build_store(tmp_path_factory.mktemp("suite") / "suite.zarr", beta=(0.04,), alpha_deg=(-2.0,),
                       theta_i=(0.5, 1.0), mu_a=(0.0, 0.25), rays=RAYS, supersample=None)


def _as_sim(img: xr.Dataset, theta_i: float) -> xr.Dataset:
    """A model image dressed as a simulation (what model_metrics takes)."""
    sim = img.copy()
    sim.attrs.update(kind="simulation", rays=0)
    return sim


def test_model_against_itself_is_zero():
    fib = fl.Fiber(eta=1.55, beta=0.06, alpha=fl.deg(3), mu_a=[0.0, 0.5])
    # the image the metrics compare (image_bins), made into a simulation
    sim = _as_sim(fl.models.get("deon2011", fib).image_bins(0.7, supersample=2), 0.7)
    m = model_metrics(sim, models=("deon2011",), supersample=2)
    assert m.dims == ("model", "measure", "mu_a", "lobe_total")
    v = m.sel(model="deon2011").values
    finite = np.isfinite(v)
    assert finite[:, :, :3].all()                     # R, TT, TRT measured at every mu_a
    assert np.abs(v[finite]).max() < 1e-12
    # and the point-sampled path against its own image
    sim = _as_sim(fl.models.get("deon2011", fib).image(0.7, supersample=2), 0.7)
    v = model_metrics(sim, models=("deon2011",), supersample=2, images="points").sel(model="deon2011").values
    assert np.abs(v[np.isfinite(v)]).max() < 1e-12


def test_bestfit_recovers_known_shift_and_width():
    """A d'Eon 2011 image with chosen constant cones and widths (not the model's own) is fitted back."""
    truth = {0: (-0.55, 0.05), 1: (-0.8, 0.035), 2: (-0.35, 0.09)}        # p: (cone, sigma)

    @dataclass(frozen=True)
    class Fixed:                 # a lobe part: a constant cone and width
        cone: float
        v: float
        depends_on: frozenset = frozenset()

        def cone_and_variance(self, theta_i, theta_o, phi):
            return self.cone, self.v

        def longitudinal(self, theta_i, theta_o, phi):
            return longitudinal_scattering(self.v, self.cone, theta_o)

    class Synthetic(ProductModel):
        name = "synthetic"

        def compose(self):
            lobes = deon_lobes(self.fiber, self.max_order)
            for p, (cone, sigma) in truth.items():
                lobes[p] = Lobe(p, Fixed(cone, sigma ** 2), lobes[p].azimuthal)
            return lobes

    fib = fl.Fiber(eta=1.55, beta=0.05, alpha=0.0, mu_a=[0.0, 0.3])
    theta_i, grid = 0.6, LatLong(400, 100)
    img = Synthetic(fib).image(theta_i, supersample=3)
    S = img["S"].transpose("mu_a", "lobe", "theta_o", "phi").values
    az = AzimuthalOnly(fib).image(theta_i, supersample=3)["S"].transpose("mu_a", "lobe", "theta_o", "phi").values[:, :3]
    deon = fl.models.get("deon2011", fib).image(theta_i, supersample=3)["S"].transpose("mu_a", "lobe", "theta_o", "phi").values
    fit = fit_separable(S, az, deon, theta_i, fib, grid)
    for j, p in enumerate((0, 1, 2)):
        cone, sigma = truth[p]
        # tolerance: the fit's factorisation ignores N's change with theta_d inside one bin
        np.testing.assert_allclose(fit.cone[:, j], cone, atol=0.1 * sigma)
        np.testing.assert_allclose(fit.sigma[:, j], sigma, rtol=0.05)
    assert fit.fitted.all()


def test_metrics_against_mc_at_least_noise(store):
    ds = xr.open_zarr(store)
    m = ds["metrics"].sel(measure="rel_l1", lobe_total=["R", "TT", "TRT", "total"]).load()
    noise = ds["noise"].sel(measure="rel_l1", lobe_total=["R", "TT", "TRT", "total"]).load()
    assert np.isfinite(m.values).all() and np.isfinite(noise.values).all()
    # E|S_model - S_MC| >= E|S_MC - truth| bin by bin (the model is not the truth's own noise); the
    # sum over thousands of bins fluctuates by a few per cent, so 0.8 x the floor cannot fail by chance
    assert (m >= 0.8 * noise).all()
    assert float(noise.max()) < 0.2


def test_nonsep_beats_deon2011_tt_at_grazing_theta(store):
    ds = xr.open_zarr(store)
    pt = dict(eta=1.55, beta=0.04, alpha=math.radians(-2.0), theta_i=1.0)
    m = ds["metrics"].sel(pt, method="nearest").sel(measure="rel_l1", lobe_total="TT").load()
    floor = ds["noise"].sel(pt, method="nearest").sel(measure="rel_l1", lobe_total="TT").load()
    gap = m.sel(model="deon2011") - m.sel(model="nonsep")
    assert (gap > 5 * floor).all(), (m.values, floor.values)


def test_headline_energy_errors_are_those_of_each_simulation(store):
    """The headline's lobe-energy columns, recomputed here per simulation (task x mu_a) with explicit
    loops: the median of |dE| / E_MC and the share within 10 % + 2e-3, where E_MC >= 1e-3."""
    from fiberlab.suite.report import HEADLINE_MIN_ENERGY, headline_table, open_suite

    ds, status = open_suite(store)
    table = headline_table(ds, status)["energy"]
    raw = xr.open_zarr(store)
    for model in ("nonsep", "deon2011"):
        for lobe in ("R", "TT"):
            rel, within = [], []
            for theta_i in raw.theta_i.values:
                for mu in raw.mu_a.values:
                    pt = dict(eta=0, beta=0, alpha=0)
                    e_mc = float(raw["energy"].isel(pt).sel(theta_i=theta_i, mu_a=mu, lobe=lobe))
                    de = float(raw["metrics"].isel(pt).sel(theta_i=theta_i, mu_a=mu, model=model,
                                                           measure="energy_error", lobe_total=lobe))
                    if e_mc >= HEADLINE_MIN_ENERGY:
                        rel.append(abs(de) / e_mc)
                        within.append(abs(de) <= 0.1 * e_mc + 2e-3)
            median, share, n = table[model][lobe]
            assert n == len(rel) > 0
            assert median == pytest.approx(float(np.median(rel)), rel=1e-12)
            assert share == pytest.approx(float(np.mean(within)), rel=1e-12)


def test_metrics_at_a_subset_of_mu_a_equal_the_full_ones(store):
    """``suite run --metrics-mu-a``: the chosen absorption values get the numbers of a full
    computation for R, TT and TRT (those lobes do not depend on the other channels; the rest lobe
    does, through max_order, chosen for the least absorbing channel), the others NaN."""
    from fiberlab.suite.store import task_simulation

    sim = task_simulation(store, (0, 0, 0, 1))
    full = model_metrics(sim, models=("nonsep", "deon2011"), supersample=2)
    part = model_metrics(sim, models=("nonsep", "deon2011"), supersample=2, mu_a=[0.25])
    lobes = dict(mu_a=0.25, lobe_total=["R", "TT", "TRT"])
    np.testing.assert_allclose(part.sel(lobes).values, full.sel(lobes).values, rtol=1e-4, equal_nan=True)
    assert np.isnan(part.sel(mu_a=0.0).values).all()
    capped = model_metrics(sim, models=("deon2011",), mu_a=[0.25], max_supersample=1)
    assert capped.attrs["supersample"] == 1
    with pytest.raises(fl.FiberlabError, match="mu_a"):
        model_metrics(sim, mu_a=[7.0])


def test_model_metrics_rejects_bad_input():
    with pytest.raises(fl.FiberlabError):
        model_metrics(xr.Dataset())


# --- the report -------------------------------------------------------------------------------------

def _chromium() -> str:
    exe = os.environ.get("FIBERLAB_CHROMIUM") or shutil.which("chromium")
    if exe:
        return exe
    r = subprocess.run([str(ROOT / "scripts" / "chromium.sh")], capture_output=True, text=True, timeout=900)
    if r.returncode != 0 or not r.stdout.strip():
        pytest.skip(f"chromium cannot be installed here: {r.stderr.strip()[-200:]}")
    return r.stdout.strip().splitlines()[-1]


CHECK = """<script>
window.addEventListener('load', function () {
  var imgs = document.images, bad = [];
  for (var i = 0; i < imgs.length; i++)
    if (!imgs[i].complete || imgs[i].naturalWidth === 0) bad.push(imgs[i].getAttribute('src'));
  var p = document.createElement('pre'); p.id = 'imgcheck';
  p.textContent = 'IMAGES ' + imgs.length + ' BROKEN ' + bad.length + ' ' + bad.join(',');
  document.body.appendChild(p);
});
</script>"""


def test_report_builds_and_loads_in_chromium(store, tmp_path):
    from typer.testing import CliRunner

    from fiberlab.cli import app

    out = tmp_path / "report"
    r = CliRunner().invoke(app, ["suite", "report", str(store), "-o", str(out), "--fig7-samples", "1e5"])
    assert r.exit_code == 0, r.output
    page = (out / "index.html").read_text()
    srcs = re.findall(r"<img src='([^']+)'", page)
    # Figs. 3, 4, 7 and one error map per model are present; Figs. 2 and 5 are skipped with a note
    assert {"fig3_TT.png", "fig4_TRT.png", "fig7_validation.png"} <= set(srcs)
    assert sum(s.startswith("heat_") for s in srcs) == len(MODELS)
    assert "fig5_colour.png" not in srcs and "fig2_R.png" not in srcs
    assert page.count("class='note'") >= 3 and "skipped" in page
    assert "http://" not in page and "https://" not in page         # nothing fetched from the network
    for s in srcs:
        assert (out / s).stat().st_size > 1000
    assert "nonsep vs deon2011" in page and "energy error median" in page and "Provenance" in page

    exe = _chromium()
    check = out / "_check.html"
    check.write_text(page.replace("</body>", CHECK + "</body>"))
    flags = ["--headless", "--no-sandbox", "--disable-gpu", "--allow-file-access-from-files",
             "--run-all-compositor-stages-before-draw", "--virtual-time-budget=10000"]
    dom = subprocess.run([exe, *flags, "--dump-dom", check.as_uri()], capture_output=True, text=True, timeout=120)
    found = re.search(r"IMAGES (\d+) BROKEN (\d+)(.*)", dom.stdout)
    assert found, dom.stderr[-500:]
    assert int(found.group(1)) == len(srcs) and int(found.group(2)) == 0, found.group(0)
    shot = tmp_path / "shot.png"
    subprocess.run([exe, *flags, "--window-size=1280,2400", f"--screenshot={shot}", (out / "index.html").as_uri()],
                   capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert shot.exists() and shot.stat().st_size > 10_000
    import matplotlib.image as mpimg

    px = mpimg.imread(shot)[..., :3]
    assert px.std() > 0.05                          # not blank: text, tables and figures
    assert (px.mean(axis=2) < 0.3).mean() > 0.01    # dark lat-long panels are on the page


def test_report_cli_rejects_missing_store(tmp_path):
    r = subprocess.run([sys.executable, "-m", "fiberlab.cli", "suite", "report", str(tmp_path / "nope.zarr"),
                        "-o", str(tmp_path / "out")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "no such suite store" in r.stderr and "Traceback" not in r.stderr


def test_the_headline_says_what_its_n_leaves_out(store, tmp_path):
    """No case drops silently: with one of two tasks' markers removed (pending), the notes count
    the grid's cases, those scored and those pending; the intact store states all scored."""
    import shutil

    from fiberlab.suite.report import coverage_notes, open_suite

    ds, status = open_suite(store)
    notes = coverage_notes(ds, status)
    assert "2 tasks × 2 μa = 4 cases: 2 tasks done with metrics (4 cases), 0 done without metrics, 0 pending" in notes[0]
    part = tmp_path / "part.zarr"
    shutil.copytree(store, part)
    (part / "tasks" / "0-0-0-1.json").unlink()
    ds, status = open_suite(part)
    notes = coverage_notes(ds, status)
    assert "1 tasks done with metrics (2 cases), 0 done without metrics, 1 pending, 0 failed" in notes[0]
