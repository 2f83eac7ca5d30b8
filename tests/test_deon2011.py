"""The d'Eon 2011 model: energy bookkeeping, lobe placement, robustness, validation.

Energy facts the tests rely on (docs/deon2011.md):
* every M_p is normalised and sum_p int N_p dphi = 1 at every theta_d (mu_a = 0), so a model whose
  lobes all shared one M would integrate to exactly 1;
* the real lobes have different M_p, and N_p depends on theta_o through theta_d, so lobe p carries
  ~ E_p(theta_d at its own peak), E_p(theta) = 1/2 int A(p, h; theta) dh. The total is 1 only when
  the lobes are narrow *and* untilted; the tilt moves the peaks to theta_d = -theta_i + s_p alpha/2
  and the total to sum_p E_p(-theta_i + s_p alpha/2), which is predicted independently below.
"""
import functools
import math

import fiberlab as fl
import drjit as dr
import numpy as np
import pytest
from drjit.llvm import Float, Float64

from fiberlab.errors import FiberlabError
from fiberlab.lobes.azimuthal import attenuation, attenuation_residual, residual_energy
from fiberlab.models.deon2011 import (RESIDUAL_THETA_D_MAX, RESIDUAL_TOLERANCE, DEon2011,
                                      cone_shift, longitudinal_std)
from fiberlab.models.lobe_parts import Lobe, deon_lobes
from fiberlab.models.lobe_sum import ProductModel
from fiberlab.special import gauss_legendre

ETA = 1.55
SHIFT = {"R": 2, "TT": -1, "TRT": -4, "TRRT": -4, "rest": -4}
ORDER = {"R": 0, "TT": 1, "TRT": 2, "TRRT": 3, "rest": 4}


def resolution(beta):
    """A lat-long grid fine enough for spectral accuracy of the bin sums: theta step <= the
    narrowest longitudinal std (TT), phi step <= the narrowest azimuthal std (TT, beta/sqrt 2)."""
    n_theta = max(180, math.ceil(math.pi / longitudinal_std(1, ETA, beta)))
    n_phi = max(360, math.ceil(2 * math.pi / (beta / math.sqrt(2))))
    return n_phi, n_theta


@functools.lru_cache(maxsize=None)
def energies(beta, alpha_deg, theta_i, max_order=6, mu_a=(0.0,)):
    """Per-lobe energy {lobe: [per channel]} of the model, by the bin sums of model.image().

    max_order = 6 keeps the tests fast: orders above it are carried by the closed-form residual,
    so the total does not depend on it (checked in test_max_order_only_moves_energy_within_rest)."""
    m = DEon2011(fl.Fiber(eta=ETA, beta=beta, alpha=fl.deg(alpha_deg), mu_a=mu_a), max_order=max_order)
    ds = m.image(theta_i, resolution=resolution(beta), supersample=1)
    return {l: np.asarray(ds["energy"].sel(lobe=l).values, dtype=np.float64) for l in ds.lobe.values}


def total(e, c=0):
    return sum(v[c] for v in e.values())


def h_rule(n=400):
    """int_{-1}^{1} dh through h = sin(gamma) (removes the sqrt(1-h^2) edge behaviour of A)."""
    g, w = gauss_legendre(n)
    g = g * np.pi / 2
    return np.sin(g), w * np.pi / 2 * np.cos(g)


def attenuation_energy(lobe, theta, mu_a=0.0):
    """E_p(theta) = 1/2 int A(p, h; theta) dh, independent of the model's quadrature (rest: p >= 4)."""
    h, w = h_rule()
    H, T = Float64(h), Float64(np.full(h.size, theta))
    p = ORDER[lobe]
    a = attenuation_residual(4, H, T, ETA, mu_a) if lobe == "rest" else attenuation(p, H, T, ETA, mu_a)
    return 0.5 * float(np.sum(w * np.asarray(a, dtype=np.float64)))


# --- white furnace ------------------------------------------------------------------------------

@pytest.mark.parametrize("alpha_deg", [0.0, -2.0])
@pytest.mark.parametrize("theta_i", [0.0, 0.5, 1.2])
def test_narrow_lobes_carry_the_attenuation_integrals(alpha_deg, theta_i):
    # beta = 0.02: each lobe's energy is E_p at its specular theta_d = -theta_i + s_p alpha / 2.
    # Tolerance 1e-3 absolute: the residual is O(v) (off-specular shift and curvature of E_p over the
    # lobe width, largest at theta_i = 1.2; ~3e-4 there) plus grid error ~1e-5.
    e = energies(0.02, alpha_deg, theta_i)
    a = math.radians(alpha_deg)
    predicted = {l: attenuation_energy(l, -theta_i + SHIFT[l] * a / 2) for l in e}
    for l in e:
        assert abs(e[l][0] - predicted[l]) < 1e-3, (l, e[l][0], predicted[l])
    assert abs(total(e) - sum(predicted.values())) < 1e-3
    if alpha_deg == 0.0:
        # untilted, narrow lobes: the white furnace holds (sum_p E_p(theta) = 1 exactly)
        assert abs(total(e) - 1.0) < 1e-3


@pytest.mark.parametrize("beta", [0.02, 0.1, 0.3])
@pytest.mark.parametrize("alpha_deg", [0.0, -2.0])
@pytest.mark.parametrize("theta_i", [0.0, 0.5])
def test_white_furnace_within_one_percent(beta, alpha_deg, theta_i):
    # mu_a = 0: the lobes integrate to 1 within 1 % away from grazing (measured <= 0.52 %, at
    # beta = 0.3, alpha = -2 deg, theta_i = 0.5: the O(v) and O(alpha) terms of the module docstring)
    e = energies(beta, alpha_deg, theta_i)
    assert abs(total(e) - 1.0) < 0.01, total(e)
    assert all(np.all(v >= 0) for v in e.values())


def test_white_furnace_converges_to_one_as_lobes_narrow_at_grazing():
    # theta_i = 1.2, alpha = 0: the deviation from 1 comes from the lobe widths (v_p) and shrinks
    # as beta -> 0 (at beta = 0.3 the broad R and TRT lobes spill toward theta_o = 0, where F is
    # smaller; docs/deon2011.md); it never exceeds 1 + 1e-3.
    dev = [total(energies(b, 0.0, 1.2)) - 1.0 for b in (0.02, 0.1, 0.3)]
    assert abs(dev[0]) < 1e-3
    assert abs(dev[0]) < abs(dev[1]) < abs(dev[2])
    assert max(dev) <= 1e-3


class _SharedM(ProductModel):
    """Every lobe with the same M (d'Eon's TRT cone and width): isolates N, A and the residual."""

    name = "shared_m"

    def compose(self):
        lobes = deon_lobes(self.fiber, self.max_order)
        return {p: Lobe(p, lobes[2].geometry, lobe.azimuthal) for p, lobe in lobes.items()}


@pytest.mark.parametrize("beta", [0.02, 0.3])
@pytest.mark.parametrize("theta_i", [0.0, 1.2])
def test_shared_M_conserves_energy_exactly(beta, theta_i):
    # with one M for all lobes, int S = int M cos sum_p E_p(theta_d) = 1 for any widths, tilts and
    # angles; what is left is the Gauss-Legendre error of int F dh against the exact smooth R
    # (~1e-5) and the grid error.
    m = _SharedM(fl.Fiber(eta=ETA, beta=beta, alpha=fl.deg(-2)), max_order=6)
    ds = m.image(theta_i, resolution=resolution(beta), supersample=1)
    assert abs(float(ds["energy"].sum()) - 1.0) < 1e-3


def test_energy_decreases_monotonically_with_absorption():
    mus = (0.0, 0.02, 0.1, 0.5, 2.0, 8.0)
    for theta_i in (0.0, 1.0):
        e = energies(0.1, -2.0, theta_i, mu_a=mus)
        tot = np.array([total(e, c) for c in range(len(mus))])
        assert np.all(np.diff(tot) < 0), tot
        for l in ("TT", "TRT", "TRRT", "rest"):
            assert np.all(np.diff(e[l]) < 0), (l, e[l])
        assert np.allclose(e["R"], e["R"][0], rtol=1e-12)       # R never enters the fiber
        # strong absorption leaves R only (TT decays like exp(-2 mu_a) at h = 0)
        assert tot[-1] - e["R"][-1] < 1e-5


def test_max_order_only_moves_energy_within_rest():
    a, b = energies(0.1, 0.0, 0.5, max_order=3), energies(0.1, 0.0, 0.5, max_order=12)
    for l in ("R", "TT", "TRT", "TRRT"):
        assert np.allclose(a[l], b[l], rtol=1e-6)
    # the rest lobe keeps its energy up to the theta_d averaging: the explicit orders each have
    # their own M width, the residual one M (of order P + 1); measured 1e-5 of the incident power
    assert abs(a["rest"][0] - b["rest"][0]) < 1e-4


def test_automatic_max_order_bounds_the_residual():
    for mu_a in (0.0, 0.25):
        m = DEon2011(fl.Fiber(eta=ETA, beta=0.1, mu_a=mu_a))
        P = m.max_order
        assert m.describe() == {"n_nodes": 70, "max_order": P, "azimuthal": "table"}
        td = Float64(np.linspace(0, RESIDUAL_THETA_D_MAX, 36))
        # total scattered power >= R's share, which is >= F at normal incidence ~ 0.047
        res = np.asarray(residual_energy(P + 1, td, ETA, mu_a), dtype=np.float64)
        assert res.max() <= RESIDUAL_TOLERANCE
        if P > 4:   # minimal: one order fewer would leave more than the tolerance somewhere
            worse = np.asarray(residual_energy(P, td, ETA, mu_a), dtype=np.float64)
            assert worse.max() > RESIDUAL_TOLERANCE * 0.04
    # absorption shortens the series
    assert DEon2011(fl.Fiber(eta=ETA, beta=0.1, mu_a=0.25)).max_order < DEon2011(fl.Fiber(eta=ETA, beta=0.1)).max_order


# --- lobe placement ---------------------------------------------------------------------------------

def test_r_peak_sits_at_minus_theta_i_plus_two_alpha():
    # beta = 0.02 (R std sqrt(2) beta = 0.028), theta_i = 0.3, alpha = 3 deg: the peak at phi = 0 is
    # at theta_o = -theta_i + 2 alpha up to the off-specular shift O(v tan theta) ~ 1e-4 and the
    # theta_d slope of F over the lobe (~1e-4); tolerance 2e-3 = 0.07 std, vs the 2 alpha = 0.105 shift.
    ti, alpha = 0.3, math.radians(3)
    m = DEon2011(fl.Fiber(eta=ETA, beta=0.02, alpha=alpha), dtype="float64", max_order=4)
    to = np.linspace(-0.6, 0.2, 8001)
    n = to.size
    s = np.asarray(m.lobes(Float64(np.full(n, ti)), Float64(to), Float64(np.zeros(n)))["R"][0])
    peak = to[np.argmax(s)]
    assert abs(peak - (-ti + 2 * alpha)) < 2e-3, peak
    # and it moves with the sign of alpha (simulator convention: R at theta_i + theta_o = +2 alpha)
    m0 = DEon2011(fl.Fiber(eta=ETA, beta=0.02, alpha=-alpha), dtype="float64", max_order=4)
    s0 = np.asarray(m0.lobes(Float64(np.full(n, ti)), Float64(to), Float64(np.zeros(n)))["R"][0])
    assert abs(to[np.argmax(s0)] - (-ti - 2 * alpha)) < 2e-3


@pytest.mark.parametrize("lobe", ["TT", "TRT"])
def test_transmission_lobes_are_shifted_by_their_tilt(lobe):
    # the phi-integrated lobe has its mode at theta_o = -theta_i + s_p alpha (s = -1 TT, -4 TRT)
    ti, alpha = 0.3, math.radians(3)
    m = DEon2011(fl.Fiber(eta=ETA, beta=0.02, alpha=alpha), dtype="float64", max_order=4)
    to = np.linspace(-1.0, 0.4, 701)
    phi = np.linspace(-np.pi, np.pi, 256, endpoint=False)
    T, P = np.meshgrid(to, phi, indexing="ij")
    s = np.asarray(m.lobes(Float64(np.full(T.size, ti)), Float64(T.ravel()), Float64(P.ravel()))[lobe][0])
    marginal = s.reshape(T.shape).sum(axis=1) * np.cos(to)
    # grid step 2e-3; TRT std 0.045: off-specular and E_p-slope shifts ~1e-3
    assert abs(to[np.argmax(marginal)] - (-ti + SHIFT[lobe] * alpha)) < 5e-3


def test_lobes_use_documented_widths_and_shifts():
    assert longitudinal_std(0, ETA, 0.1) == pytest.approx(math.sqrt(2) * 0.1)
    assert longitudinal_std(1, ETA, 0.1) == pytest.approx((ETA - 1) * 0.1)
    assert longitudinal_std(2, ETA, 0.1) == pytest.approx(0.1 * math.sqrt(((ETA - 1) ** 2 * 2 + 4 * ETA ** 2) / 2))
    assert [cone_shift(p) for p in range(5)] == [2, -1, -4, -4, -4]


# --- robustness and validation ------------------------------------------------------------------

@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_lobes_finite_nonnegative_on_random_inputs(dtype):
    rng = np.random.default_rng(7)
    n = 4000
    ti = rng.uniform(-np.pi / 2, np.pi / 2, n)
    to = rng.uniform(-np.pi / 2, np.pi / 2, n)
    ti[:200], to[100:300] = np.pi / 2 * np.sign(rng.normal(size=200)), -np.pi / 2   # exactly at the poles
    phi = rng.uniform(-10, 10, n)
    phi[:50] = np.pi
    for fib in (fl.Fiber(eta=1.55, beta=0.3, alpha=fl.deg(-4), mu_a=(0.0, 1.0, 100.0)),
                fl.Fiber(eta=1.55 / 1.33, beta=0.002, alpha=fl.deg(4), mu_a=0.0),
                fl.Fiber(eta=1.01, beta=2.0, alpha=0.7, mu_a=0.0)):
        m = DEon2011(fib, dtype=dtype, max_order=5)
        F = m.Float
        out = m.lobes(F(ti), F(to), F(phi))
        assert set(out) == {"R", "TT", "TRT", "TRRT", "rest"}
        for l, chans in out.items():
            assert len(chans) == len(fib.mu_a)
            for c in chans:
                a = np.asarray(c, dtype=np.float64)
                assert np.all(np.isfinite(a)) and np.all(a >= 0), (l, fib)


def test_eval_sums_lobes_and_registry():
    m = fl.models.get("deon2011", fl.Fiber(eta=1.55, beta=0.1, mu_a=0.2))
    assert isinstance(m, DEon2011) and m.name == "deon2011"
    wi = dr.llvm.Array3f(math.sin(0.3), math.cos(0.3), 0.0)
    wo = dr.llvm.Array3f(math.sin(-0.3), -math.cos(-0.3), 0.0)     # phi = pi: TT direction
    s = m.eval(wi, wo)
    parts = m.lobes(Float(0.3), Float(-0.3), Float(np.pi))
    assert np.allclose(np.asarray(s[0]), sum(np.asarray(v[0]) for v in parts.values()), rtol=1e-5)


@pytest.mark.parametrize("kw, msg", [
    (dict(eta=1.0), "eta > 1"), (dict(eta=0.8), "eta > 1"), (dict(beta=0.0), "beta > 0"),
])
def test_invalid_fiber_raises_clear_error(kw, msg):
    args = dict(eta=1.55, beta=0.1)
    args.update(kw)
    with pytest.raises(FiberlabError, match=msg):
        DEon2011(fl.Fiber(**args))


@pytest.mark.parametrize("kw", [dict(n_nodes=1), dict(n_nodes="x"), dict(max_order=2), dict(max_order=1.5j)])
def test_invalid_options_raise(kw):
    with pytest.raises(FiberlabError):
        DEon2011(fl.Fiber(), **kw)
