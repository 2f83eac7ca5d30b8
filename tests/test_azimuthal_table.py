"""The tabulated azimuthal functions (fiberlab.lobes.azimuthal_table) against the h-quadrature they
are built from, and the models' azimuthal="table" path against azimuthal="quadrature".

Metric (module docstring of azimuthal_table, ``table_errors``): per channel and theta_d, the
relative L1 over phi of the tabulated N_p (or of the rest lobe's sum over p = 4..P) against the
float64 quadrature, at theta_d between the table rows, phi 4x finer than the table. Target 0.5 %.
"""
from __future__ import annotations

import math

import fiberlab as fl
import drjit as dr
import numpy as np
import pytest
from drjit.llvm import Array3f, Float, Float64

from fiberlab.errors import FiberlabError
from fiberlab.lobes import azimuthal_table as at
from fiberlab.lobes.azimuthal import residual_energy
from fiberlab.models.deon2011 import DEon2011
from fiberlab.models.nonseparable import NonSeparable

TOL = 5e-3
#: theta_d in [0, 1.5], none of them on a table row
THETA_D = np.linspace(0.013, 1.5, 9)
MU = (0.0, 0.5)
GROUPS = (("TT", [1]), ("TRT", [2]), ("TRRT", [3]))


@pytest.mark.parametrize("beta", [0.01, 0.04, 0.3])
@pytest.mark.parametrize("eta", [1.55, 1.55 / 1.33])
def test_table_reproduces_the_quadrature(beta, eta):
    m = DEon2011(fl.Fiber(eta=eta, beta=beta, mu_a=MU))     # both channels in one table
    table = m.table
    P = m.max_order
    # orders are tabulated from p = 1 up while they fit; the rest stay with the quadrature
    assert table.orders == list(range(1, len(table.orders) + 1))
    assert table.orders + table.quadrature_orders == list(range(1, P + 1))
    assert table.cells <= at.MAX_CELLS * len(MU) * 2           # float64 view; +2 ghost rows counted
    assert 1 in table.orders and 2 in table.orders             # TT and TRT at every beta here
    if beta >= 0.04:
        assert 3 in table.orders and 4 in table.orders
    if beta >= 0.3:
        assert not table.quadrature_orders
    groups = list(GROUPS) + [("rest", [p for p in range(4, P + 1) if p in table.grids])]
    report = []
    for name, orders in groups:
        if not orders or not all(p in table.grids for p in orders):
            continue
        e = at.table_errors(table, orders, THETA_D)
        report.append(f"{name} {e['l1'].max() * 100:.3f}%/{e['max'].max() * 100:.1f}%")
        assert e["l1"].max() <= TOL, (name, e["l1"])
        assert e["energy"].max() <= 2e-3, (name, e["energy"])  # int N dphi per theta_d (<= 0.12 %)
    print(f"\nbeta={beta} eta={eta:.4f} P={P} {table.interpolation} {table.cells / 1e6:.2f} M values, "
          f"built in {table.build_seconds:.2f} s, quadrature orders {table.quadrature_orders}: "
          f"l1/max {' '.join(report)}")


def test_cubic_and_linear_variants_and_float32_lookups():
    fib = fl.Fiber(eta=1.55, beta=0.3, mu_a=MU)
    terms = [(p, 0.5 * 0.09 if p == 1 else 2 * 0.09) for p in (1, 2, 3)]
    for interpolation in ("linear", "cubic"):
        table = at.AzimuthalTable(fib.eta, terms, fib.mu_a, interpolation=interpolation)
        assert table.interpolation == interpolation and not table.quadrature_orders
        for p in (1, 2, 3):
            assert at.table_errors(table, [p], THETA_D)["l1"].max() <= TOL
        # the float32 copy of the table reads the same values
        rng = np.random.default_rng(3)
        phi, td = rng.uniform(-7, 7, 20000), rng.uniform(-1.6, 1.6, 20000)
        a = table.orders_at([1, 2, 3], Float(phi), dr.cos(Float(td)))
        b = table.orders_at([1, 2, 3], Float64(phi), dr.cos(Float64(td)))
        for p in (1, 2, 3):
            for x, y in zip(a[p], b[p]):
                y = np.asarray(y)
                assert np.abs(np.asarray(x, dtype=np.float64) - y).max() <= 1e-5 * y.max()


def _levels_and_angles(bands, n=40_000, seed=5):
    """theta (float32, both signs) dense over every band, with the float32 neighbours of each band
    edge, and the band (channel) each one belongs to by the sampler's own rounding."""
    from fiberlab.sampling.fixed_point import proxy_level
    edges = np.array([math.acos(lo) for lo, _ in bands], dtype=np.float32)
    near = np.concatenate([np.nextafter(edges, np.float32(k * np.inf)) for k in (-1, 1)] + [edges])
    rng = np.random.default_rng(seed)
    th = np.concatenate([rng.uniform(0.0, 0.5 * math.pi, n).astype(np.float32), near, np.float32([0.0, 0.5 * math.pi])])
    th = np.concatenate([th, -th])
    q, _ = proxy_level(Float(th))
    return th, q


@pytest.mark.parametrize("reads", ["incidence", "exit"])
@pytest.mark.parametrize("interpolation", ["linear", "cubic"])
def test_channel_bands_read_the_tables_values_bit_for_bit(interpolation, reads):
    """ChannelBands (each channel stored on the rows of its band) returns exactly what the table's
    one-channel lookup returns wherever a lane reads its channel inside its band, for the sampler's
    two banded reads: at cos theta_i, and at cos theta_d = cos((theta_o - theta_i) / 2) with theta_o
    over [-pi/2, pi/2] and at both ends; float32 theta_i dense over every proxy level and at every
    level's edge. Negative control: with the bands given to the wrong levels, the lookups differ."""
    from fiberlab.sampling.fixed_point import PROXY_LEVELS, exit_bands, incidence_bands
    terms = [(p, 0.5 * 0.01 if p == 1 else 2 * 0.01) for p in (1, 2)]
    table = at.AzimuthalTable(1.55, terms, [float(a) for a in PROXY_LEVELS], interpolation=interpolation)
    bands = incidence_bands() if reads == "incidence" else exit_bands()
    banded = table.channel_bands([1, 2], bands)
    assert banded.cells < (0.3 if reads == "incidence" else 0.75) * table.cells
    th, q = _levels_and_angles(incidence_bands())
    rng = np.random.default_rng(6)
    phi = Float(rng.uniform(-7.0, 7.0, th.size).astype(np.float32))
    if reads == "incidence":
        cos = dr.cos(Float(th))
    else:
        half_pi = np.float32(0.5 * math.pi)          # rounds up: |theta_o| may exceed pi/2 by an ulp
        th_o = np.where(rng.random(th.size) < 0.3, np.where(th > 0, -half_pi, half_pi),
                        rng.uniform(-half_pi, half_pi, th.size)).astype(np.float32)
        cos = dr.cos(0.5 * (Float(th_o) - Float(th)))
    want = table.orders_at([1, 2], phi, cos, channel=q)
    got = banded.orders_at([1, 2], phi, cos, channel=q)
    for p in (1, 2):
        assert np.array_equal(np.asarray(got[p][0]), np.asarray(want[p][0])), p
    wrong = table.channel_bands([1, 2], bands[1:] + bands[:1]).orders_at([1, 2], phi, cos, channel=q)
    assert not all(np.array_equal(np.asarray(wrong[p][0]), np.asarray(want[p][0])) for p in (1, 2))


@pytest.mark.parametrize("interpolation", ["linear", "cubic"])
def test_weighted_sums_are_the_sums_of_the_lookups(interpolation):
    """weighted_sums contracts the table with the summed interpolation weights: it equals the same
    weighted sum of float64 orders_at lookups (phi wrapped and mirrored, theta_d both signs) to
    rounding, where no lookup is clamped (the interpolant >= 0 at these points)."""
    fib = fl.Fiber(eta=1.55, beta=0.3, mu_a=MU)
    terms = [(p, 0.5 * 0.09 if p == 1 else 2 * 0.09) for p in (1, 2, 3)]
    table = at.AzimuthalTable(fib.eta, terms, fib.mu_a, interpolation=interpolation)
    rng = np.random.default_rng(5)
    phi, td = rng.uniform(-7, 7, 60), rng.uniform(-1.5, 1.5, 40)
    W_rows, W_cols = rng.uniform(0, 1, (3, td.size)), rng.uniform(0, 1, (4, phi.size))
    PHI, TD = np.meshgrid(phi, td)              # lookups (row r, column j)
    for p in (1, 2, 3):
        got = table.weighted_sums({p: W_rows}, np.cos(td), W_cols, phi)
        vals = table.orders_at([p], Float64(PHI.ravel()), dr.cos(Float64(TD.ravel())))[p]
        for ch, v in enumerate(vals):
            N = np.asarray(v).reshape(td.size, phi.size)
            assert N.min() > 0.0
            ref = W_rows @ N @ W_cols.T
            assert np.abs(got[:, :, ch] - ref).max() <= 1e-12 * ref.max(), (p, ch)
    # negative control: the columns' weights applied to the wrong lookups differ
    both = table.weighted_sums({2: W_rows, 3: 2.0 * W_rows}, np.cos(td), W_cols, phi)
    one = [table.weighted_sums({p: W_rows}, np.cos(td), W_cols, phi) for p in (2, 3)]
    assert np.abs(both - (one[0] + 2.0 * one[1])).max() <= 1e-12 * both.max()
    # negative control: the columns' weights applied to the wrong lookups differ
    wrong = table.weighted_sums({2: W_rows}, np.cos(td), W_cols, phi + 0.5)
    assert np.abs(wrong - one[0]).max() > 1e-3 * np.abs(wrong).max()


@pytest.mark.parametrize("weighted", [False, True])
def test_grid_sum_is_the_pointwise_quadrature_bit_for_bit(weighted):
    """The tables' build (azimuthal_scattering_grid: per-(row, node) attenuation, one loop over the
    nodes) gives exactly the numbers of azimuthal_scattering_sum at every grid point, for the
    attenuation weights and for given node weights (the sampler's pdf table)."""
    from fiberlab.lobes.azimuthal import azimuthal_scattering_grid, azimuthal_scattering_sum

    phi = np.linspace(0.0, math.pi, 37)
    theta_d = np.arccos(np.linspace(0.02, 1.0, 11))
    mus = [0.0, 0.7, 3.0]
    terms = [(1, 0.002, None), (2, 0.03, None), (5, 4.0, None)]          # images and Fourier branches
    nw = np.random.default_rng(3).random((len(mus), 20, 5)) if weighted else None
    T, P = np.meshgrid(theta_d, phi, indexing="ij")
    point = azimuthal_scattering_sum(terms, Float64(P.ravel()), Float64(T.ravel()), 1.55, mus, 20, nw)
    grid = azimuthal_scattering_grid(terms, Float64(phi), Float64(theta_d), 1.55, mus, 20, nw)
    for a, b in zip(point, grid):
        assert np.array_equal(np.asarray(a), np.asarray(b))


def test_tail_matches_residual_energy():
    m = DEon2011(fl.Fiber(eta=1.55, beta=0.1, mu_a=MU))
    td = np.linspace(0.0, 1.5, 301)
    got = m.table.tail_at(dr.cos(Float64(td)))
    ref = residual_energy(m.max_order + 1, Float64(td), 1.55, list(MU))
    for g, r in zip(got, ref):
        r = np.asarray(r)
        assert np.abs(np.asarray(g) - r).max() <= 1e-3 * r.max()


@pytest.mark.parametrize("beta", [0.04, 0.3])
@pytest.mark.parametrize("name", ["deon2011", "nonsep"])
def test_model_images_table_vs_quadrature(name, beta):
    fib = fl.Fiber(eta=1.55, beta=beta, alpha=fl.deg(-2), mu_a=MU)
    t = fl.models.get(name, fib).image(0.5, resolution=(360, 90), supersample=1)
    q = fl.models.get(name, fib, azimuthal="quadrature").image(0.5, resolution=(360, 90), supersample=1)
    assert t.attrs["azimuthal"] == "table" and q.attrs["azimuthal"] == "quadrature"
    worst = {}
    for lobe in t.lobe.values:
        for c in range(len(MU)):
            a = t["S"].sel(lobe=lobe).isel(mu_a=c).values
            b = q["S"].sel(lobe=lobe).isel(mu_a=c).values
            rel = np.abs(a - b).sum() / max(np.abs(b).sum(), 1e-300)
            worst[lobe] = max(worst.get(lobe, 0.0), rel)
            assert rel <= TOL, (name, beta, lobe, c, rel)
    print(f"\n{name} beta={beta}: image rel L1 table vs quadrature " +
          " ".join(f"{k} {v * 100:.3f}%" for k, v in worst.items()))


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_finite_nonnegative_at_the_poles(dtype):
    half = math.pi / 2
    rng = np.random.default_rng(5)
    n = 3000
    ti = np.concatenate([np.full(n, half), np.full(n, -half), rng.uniform(-half, half, n)])
    to = np.concatenate([rng.uniform(-half, half, n), np.full(n, half), np.full(n, -half)])
    ti[:100], to[:100] = half, -half                            # theta_d = -pi/2: cos theta_d = 0
    ti[100:200], to[100:200] = -half, half                      # theta_d = +pi/2
    phi = rng.uniform(-10, 10, 3 * n)
    phi[200:300] = math.pi
    for beta in (0.01, 0.3):                                    # 0.01: TRRT and up by quadrature
        fib = fl.Fiber(eta=1.55, beta=beta, alpha=fl.deg(3), mu_a=(0.0, 1.0))
        for cls in (DEon2011, NonSeparable):
            m = cls(fib, dtype=dtype)
            out = m.lobes(m.Float(ti), m.Float(to), m.Float(phi))
            for lobe, chans in out.items():
                for c in chans:
                    a = np.asarray(c, dtype=np.float64)
                    assert np.isfinite(a).all() and (a >= 0).all(), (cls.name, beta, lobe)


def test_eval_is_the_sum_of_the_table_lobes():
    fib = fl.Fiber(eta=1.55, beta=0.2, alpha=fl.deg(2), mu_a=(0.2, 0.5, 0.9))
    rng = np.random.default_rng(11)
    w = rng.normal(size=(2, 3, 5000))
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    wi, wo = Array3f(w[0].astype(np.float32)), Array3f(w[1].astype(np.float32))
    for name in ("deon2011", "nonsep"):
        m = fl.models.get(name, fib)
        s = m.eval(wi, wo)
        ti, pi_ = fl.frame.angles(wi[0], wi[1], wi[2])
        to, po = fl.frame.angles(wo[0], wo[1], wo[2])
        parts = m.lobes(ti, to, po - pi_)
        for c in range(3):
            ref = sum(np.asarray(v[c], dtype=np.float64) for v in parts.values())
            assert np.allclose(np.asarray(s[c], dtype=np.float64), ref, rtol=1e-5, atol=1e-12 * ref.max())


def test_table_is_built_once_and_shared():
    fib = fl.Fiber(eta=1.5, beta=0.25, mu_a=(0.1, 0.3))
    a = fl.models.get("nonsep", fib)
    b = fl.models.get("deon2011", fib)
    assert a.table is b.table                                  # one table per material
    d = a.table.describe()
    assert d["build_seconds"] > 0 and d["cells"] == a.table.cells and not d["quadrature_orders"]
    assert a.describe()["azimuthal"] == "table"
    for name in ("nonsep", "deon2011"):
        with pytest.raises(FiberlabError, match="azimuthal"):
            fl.models.get(name, fib, azimuthal="fourier")
