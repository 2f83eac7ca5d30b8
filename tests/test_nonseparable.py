"""The paper's non-separable model: limits it must reach, the simulator it must beat, inputs it must
survive. Simulator references are traced in the test (no stored numbers)."""
from __future__ import annotations

import math

import drjit as dr
import numpy as np
import pytest

import fiberlab as fl
from fiberlab.analysis.compare import compare
from fiberlab.errors import FiberlabError
from fiberlab.grid import LatLong

F64 = dr.llvm.Float64


def test_cone_angles_are_minus_theta_i_without_tilt():
    m = fl.models.get("nonsep", fl.Fiber(eta=1.55, beta=0.05, alpha=0.0), dtype="float64")
    rng = np.random.default_rng(0)
    ti = rng.uniform(-1.5, 1.5, 5000)
    to = rng.uniform(-1.5, 1.5, 5000)
    ph = rng.uniform(-math.pi, math.pi, 5000)
    for p in (0, 1, 2):
        cone, v = m.geometry(p, F64(ti), F64(to), F64(ph))
        np.testing.assert_allclose(np.asarray(cone), -ti, atol=1e-9)
        assert np.all(np.asarray(v) > 0)


def test_default_widths_are_the_derived_ones_and_differ_from_printed_for_tt():
    fib = fl.Fiber(eta=1.55, beta=0.04)
    d = fl.models.get("nonsep", fib, dtype="float64")
    p = fl.models.get("nonsep", fib, widths="printed", dtype="float64")
    assert d.widths == "derived"
    _, vd = d.geometry(1, F64([0.0]), F64([0.0]), F64([math.pi]))
    _, vp = p.geometry(1, F64([0.0]), F64([0.0]), F64([math.pi]))
    # derived TT std at h = 0, theta = 0 is (eta - 1) beta (first-order derivative with tilt std beta/sqrt 2)
    assert math.sqrt(vd[0]) == pytest.approx(0.55 * 0.04, rel=1e-6)
    assert math.sqrt(vp[0]) > 4 * math.sqrt(vd[0])           # the printed TT width is garbled (~2.5 beta)
    with pytest.raises(FiberlabError, match="widths"):
        fl.models.get("nonsep", fib, widths="wide")


def _near_cone_energy(model, theta_i, lobes=("R", "TT", "TRT")):
    """∫ S dω per lobe with a grid fine enough for beta = 0.02 lobes (uniform in sin θ near the cone)."""
    phi = np.linspace(-math.pi, math.pi, 1441)[:-1] + math.pi / 1440
    s = np.linspace(math.sin(-theta_i - 0.35), math.sin(-theta_i + 0.35), 561)
    ds = s[1] - s[0]
    s = s[:-1] + ds / 2
    TH, PH = np.meshgrid(np.arcsin(s), phi, indexing="ij")
    vals = model.lobes(F64(np.full(TH.size, theta_i)), F64(TH.ravel()), F64(PH.ravel()))
    dA = ds * (2 * math.pi / 1440)
    return {l: float(np.asarray(vals[l][0]).sum() * dA) for l in lobes}


@pytest.mark.parametrize("theta_i", [0.2, 0.9])
def test_small_beta_lobe_energies_match_the_smooth_simulation(theta_i):
    sim = fl.simulate(fl.Fiber(eta=1.55, beta=0.0), theta_i, rays=1 << 21, seed=4)
    for name in ("nonsep", "deon2011", "chiang2016"):
        m = fl.models.get(name, fl.Fiber(eta=1.55, beta=0.02), dtype="float64")
        e = _near_cone_energy(m, theta_i)
        for lobe, val in e.items():
            ref = float(sim["energy"].sel(lobe=lobe).isel(mu_a=0))
            assert abs(val / ref - 1) < 0.01, (name, lobe, val, ref)


@pytest.mark.parametrize("alpha_deg", [4.0, -4.0])
def test_nonsep_R_beats_deon2011_against_the_simulator(alpha_deg):
    """The paper's Fig. 2: eta 1.55, beta 0.08, alpha +-4 deg, theta_i 0.5."""
    sim = fl.simulate(fl.Fiber(eta=1.55, beta=0.08, alpha=fl.deg(alpha_deg)), 0.5, rays=1 << 22, seed=2)
    table, *_ = compare(sim, ["nonsep", "deon2011"], lobes=["R"])
    print(f"\nFig. 2 alpha={alpha_deg:+g}: relative L1 of R  nonsep {table['nonsep']['R']:.3f}  "
          f"deon2011 {table['deon2011']['R']:.3f}  (MC noise {table['MC noise']['R']:.3f})")
    assert table["nonsep"]["R"] < 0.5 * table["deon2011"]["R"]


def test_nonsep_tt_beats_deon2011_at_the_papers_fig3_setting():
    sim = fl.simulate(fl.Fiber(eta=1.55, beta=0.04, alpha=fl.deg(-2)), 0.5, rays=1 << 22, seed=3)
    table, *_ = compare(sim, ["nonsep", "deon2011"], lobes=["TT", "TRT"])
    print(f"\nFig. 3-4 theta_i=0.5: TT nonsep {table['nonsep']['TT']:.3f} deon2011 {table['deon2011']['TT']:.3f}; "
          f"TRT nonsep {table['nonsep']['TRT']:.3f} deon2011 {table['deon2011']['TRT']:.3f}")
    assert table["nonsep"]["TT"] < 0.25 * table["deon2011"]["TT"]
    assert table["nonsep"]["TRT"] < table["deon2011"]["TRT"]


FURNACE = {}


@pytest.mark.parametrize("beta", [0.05, 0.1, 0.3])
@pytest.mark.parametrize("alpha_deg", [0.0, -2.0])
def test_white_furnace(beta, alpha_deg):
    """∫ S dω at mu_a = 0 on a grid of (beta, alpha, theta_i), printed.

    The paper's lobes carry d'Eon's attenuation at theta_d = (theta_o - theta_i)/2, which varies
    across a lobe, so they conserve energy only approximately: within 1 % (and never 1 % above 1)
    where the lobes sit near theta_d = -theta_i (alpha = 0, theta_i <= 0.6), and with a bounded gain
    or loss elsewhere (grazing incidence, tilted lobes; docs/nonseparable.md has the table).
    """
    m = fl.models.get("nonsep", fl.Fiber(eta=1.55, beta=beta, alpha=fl.deg(alpha_deg)), dtype="float64")
    for theta_i in (0.0, 0.6, 1.2):
        total = float(m.image(theta_i, resolution=(360, 180), supersample=2)["energy"].sum())
        FURNACE[(beta, alpha_deg, theta_i)] = total
        print(f"furnace nonsep beta={beta} alpha={alpha_deg:+g} theta_i={theta_i}: {total:.4f}")
        if alpha_deg == 0.0 and theta_i <= 0.6:
            assert abs(total - 1) < 0.01, (beta, alpha_deg, theta_i, total)
        assert 0.85 < total < 1.08, (beta, alpha_deg, theta_i, total)


def test_finite_non_negative_on_random_inputs():
    rng = np.random.default_rng(7)
    n = 20_000
    for k in range(12):
        beta = float(10 ** rng.uniform(-3, 0))
        alpha = fl.deg(rng.uniform(-10, 10))
        mu = [0.0, float(rng.uniform(0, 50))]
        m = fl.models.get("nonsep", fl.Fiber(eta=float(rng.uniform(1.05, 2.0)), beta=beta, alpha=alpha, mu_a=mu))
        ti = rng.uniform(-math.pi / 2, math.pi / 2, n)
        to = rng.uniform(-math.pi / 2, math.pi / 2, n)
        ti[:200], to[200:400] = np.sign(rng.uniform(-1, 1, 200)) * math.pi / 2, math.pi / 2
        ph = rng.uniform(-math.pi, math.pi, n)
        ph[400:600] = math.pi                                         # h = +-1 for R
        out = m.lobes(dr.llvm.Float(ti), dr.llvm.Float(to), dr.llvm.Float(ph))
        for lobe, chans in out.items():
            for c in chans:
                a = np.asarray(c)
                assert np.isfinite(a).all() and (a >= 0).all(), (lobe, beta, alpha)


def test_bad_fibers_are_refused_clearly():
    with pytest.raises(FiberlabError, match="eta"):
        fl.models.get("nonsep", fl.Fiber(eta=1.0, beta=0.1))
    with pytest.raises(FiberlabError, match="beta"):
        fl.models.get("nonsep", fl.Fiber(eta=1.55, beta=0.0))
    with pytest.raises(FiberlabError, match="unknown model"):
        fl.models.get("marschner", fl.Fiber())


def test_image_has_the_simulators_coordinates():
    fib = fl.Fiber(eta=1.55, beta=0.1, mu_a=[0.0, 0.5])
    sim = fl.simulate(fib, 0.4, rays=1 << 14, seed=1)
    img = fl.models.get("nonsep", fib).image(0.4)
    diff = img["S"] - sim["S"]
    assert diff.shape == sim["S"].shape
    assert np.isfinite(diff.values).all()
    g = LatLong(400, 100)
    assert np.allclose(img.theta_o.values, g.theta) and np.allclose(img.phi.values, g.phi)


@pytest.mark.parametrize("eta,beta,alpha_deg", [(1.55, 0.3, 2.0), (1.55, 0.01, -4.0), (1.55 / 1.33, 0.06, 4.0),
                                               (1.55, 0.0025, 0.0)])
def test_trt_geometry_table_matches_the_exact_maps(eta, beta, alpha_deg):
    """The table path reads TRT's (cone, v) from a table in theta_i; against the exact float64 maps
    the error is below 1e-4 rad / 0.3 % except in one window (< 0.03 rad) around a TIR switch."""
    import drjit as dr

    from fiberlab.lobes.nusselt import lobe_geometry
    from fiberlab.models.nusselt_parts import V_MIN, trt_geometry

    f = fl.Fiber(eta=eta, beta=beta, alpha=fl.deg(alpha_deg))
    t = np.random.default_rng(0).uniform(-1.5, 1.5, 100_000)
    cone, v = trt_geometry(f.eta, f.alpha, f.beta).lookup(dr.llvm.Float(t))
    ti = dr.llvm.Float64(t)
    ce, ve = lobe_geometry(2, ti, -ti, 0.0 * ti, eta=f.eta, alpha=f.alpha, beta=f.beta, widths="derived")
    dc = np.abs(np.asarray(cone, dtype=np.float64) - np.asarray(ce + 0.0 * ti))
    ds = np.abs(np.sqrt(np.asarray(v, dtype=np.float64) / np.maximum(np.asarray(ve + 0.0 * ti), V_MIN)) - 1.0)
    bad = (dc > 1e-4) | (ds > 3e-3)
    assert bad.mean() < 3e-3
    if bad.any():                          # all in one narrow window
        assert np.ptp(t[bad]) < 0.03 or alpha_deg == 0.0
    assert np.isfinite(np.asarray(cone)).all() and (np.asarray(v) > 0).all()
