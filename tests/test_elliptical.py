"""Claims about the simulator on elliptical fibers (docs/elliptical.md): energy is conserved, the
symmetries of the ellipse hold (phi_i -> -phi_i mirrors the image, phi_i -> phi_i + pi leaves it),
the ellipse tends to the circle, the twisting fiber is the width-weighted average of orientations,
the circle is the 0.5.0 simulator bit for bit, and a smooth ellipse agrees with an independent 2-D
trace with Bravais' indices (tests/smooth_ellipse_2d.py) — each statistical claim with a negative
control that the same statistic rejects.

The image comparisons use replicates: K simulations per setting with different seeds (one
wavefront), the per-bin Welch statistic t^2 between two settings, and its mean over the bins that
hold enough paths. Under the claim each t^2 follows roughly the square of a t distribution with
nu = 2K - 2 degrees of freedom: mean nu / (nu - 2), variance 2 nu^2 (nu - 1) / ((nu - 2)^2 (nu - 4));
a claim fails when the mean exceeds its expectation by 6 standard errors.
"""
from __future__ import annotations

import functools
import hashlib
import math

import numpy as np
import pytest

import fiberlab as fl
from fiberlab.errors import FiberlabError
from fiberlab.grid import LatLong
from fiberlab.simulator import simulate_incidences

import smooth_ellipse_2d

ETA = 1.55
RES = (24, 12)
K = 12                       # replicates per setting
REPLICATE_RAYS = 1 << 16
MIN_PATHS = 25               # a bin is compared when it holds this many paths per replicate


@functools.lru_cache(maxsize=None)
def replicates(fiber, theta_i, phi_i, seed0=0, rays=REPLICATE_RAYS):
    """(K, lobe, theta_o, phi) power fractions per bin at mu_a = fiber.mu_a[0], K seeds (cached:
    a claim and its control share their simulations; never modified)."""
    sims = simulate_incidences(fiber, [theta_i] * K, rays=rays, seeds=list(range(seed0, seed0 + K)),
                               resolution=RES, phi_i=phi_i)
    g = LatLong(*RES)
    return sims["S"].values[:, :, 0] * g.solid_angle[None, None, :, None]


def welch_excess(a, b, rays=REPLICATE_RAYS) -> float:
    """How many standard errors the mean Welch t^2 of replicate sets ``a`` and ``b`` lies above its
    expectation under equal means (module docstring)."""
    keep = (a.mean(axis=0) * rays >= MIN_PATHS) & (b.mean(axis=0) * rays >= MIN_PATHS)
    ma, mb = a.mean(axis=0)[keep], b.mean(axis=0)[keep]
    va, vb = a.var(axis=0, ddof=1)[keep], b.var(axis=0, ddof=1)[keep]
    t2 = (ma - mb) ** 2 / ((va + vb) / K)
    nu = 2 * K - 2
    mean = nu / (nu - 2)
    var = 2 * nu * nu * (nu - 1) / ((nu - 2) ** 2 * (nu - 4))
    assert keep.sum() > 100
    return float((t2.mean() - mean) / math.sqrt(var / keep.sum()))


def mirrored(x):
    """The image at phi -> -phi (bin k <-> n_phi - 1 - k: the bins are symmetric about 0)."""
    return x[..., ::-1]


FIBER = fl.Fiber(eta=ETA, beta=0.2, alpha=fl.deg(-2), mu_a=[0.0])


# --- energy -----------------------------------------------------------------------------------------

@pytest.mark.parametrize("microfacets", ["beckmann", "ggx"])
@pytest.mark.parametrize("aspect,phi_i,theta_i", [(0.85, 0.0, 0.3), (0.55, 1.0, 1.1), (0.7, "uniform", 0.6),
                                                  (0.55, math.pi / 2, 0.0)])
def test_energy_plus_loss_is_one_without_absorption(aspect, phi_i, theta_i, microfacets):
    fiber = fl.Fiber(eta=ETA, beta=0.15, alpha=fl.deg(3), microfacets=microfacets, aspect=aspect)
    sim = fl.simulate(fiber, theta_i, rays=1 << 20, seed=3, phi_i=phi_i, resolution=RES)
    total = float(sim["energy"].sum("lobe").isel(mu_a=0) + sim["loss"].isel(mu_a=0))
    se = float(sim["total_stderr"].isel(mu_a=0))
    assert 0 < se < 0.01
    assert abs(total - 1) < 4 * se + 1e-6, (total, se)


# --- symmetries --------------------------------------------------------------------------------------

def test_mirroring_phi_i_mirrors_the_image():
    f = FIBER.with_(aspect=0.6)
    a = replicates(f, 0.5, 0.6, seed0=0)
    b = replicates(f, 0.5, -0.6, seed0=100)
    assert welch_excess(a, mirrored(b)) < 6


def test_negative_control_the_image_at_minus_phi_i_unmirrored_differs():
    f = FIBER.with_(aspect=0.6)
    a = replicates(f, 0.5, 0.6, seed0=0)
    b = replicates(f, 0.5, -0.6, seed0=100)
    assert welch_excess(a, b) > 6


def test_turning_phi_i_by_pi_leaves_the_image():
    f = FIBER.with_(aspect=0.6)
    assert welch_excess(replicates(f, 0.5, 0.6, seed0=0), replicates(f, 0.5, 0.6 + math.pi, seed0=200)) < 6


def test_negative_control_turning_phi_i_by_half_pi_changes_the_image():
    f = FIBER.with_(aspect=0.6)
    assert welch_excess(replicates(f, 0.5, 0.6, seed0=0), replicates(f, 0.5, 0.6 + math.pi / 2, seed0=200)) > 6


def test_an_ellipse_tends_to_the_circle():
    circle = replicates(FIBER, 0.5, 0.0, seed0=0)
    assert welch_excess(replicates(FIBER.with_(aspect=0.999), 0.5, 0.7, seed0=300), circle) < 6


def test_negative_control_an_ellipse_of_aspect_0_9_is_not_the_circle():
    circle = replicates(FIBER, 0.5, 0.0, seed0=0)
    assert welch_excess(replicates(FIBER.with_(aspect=0.9), 0.5, 0.7, seed0=300), circle) > 6


# --- the twisting fiber -----------------------------------------------------------------------------

@functools.lru_cache(maxsize=None)
def _orientation_average(fiber, theta_i, weighted: bool, n: int = 32):
    """The mean over n equally spaced phi_i of each orientation's image, weighted by its projected
    half-width W (the power it intercepts) or not."""
    phis = (np.arange(n) + 0.5) * (2 * math.pi / n)
    a = fiber.aspect
    total, wsum = 0.0, 0.0
    for k, ph in enumerate(phis):
        w = math.sqrt(math.sin(ph) ** 2 + (a * math.cos(ph)) ** 2) if weighted else 1.0
        total = total + w * replicates(fiber, theta_i, float(ph), seed0=1000 + K * k, rays=REPLICATE_RAYS // 4)
        wsum += w
    return total / wsum


def test_uniform_orientation_is_the_width_weighted_average_of_orientations():
    f = FIBER.with_(aspect=0.55)
    # the average of 32 orientations' replicates: each replicate's image is a mean of 32 images of
    # a quarter of the rays, so replicate variances stay comparable to the uniform run's
    avg = _orientation_average(f, 0.4, weighted=True)
    uni = replicates(f, 0.4, "uniform", seed0=5000, rays=REPLICATE_RAYS * 8)
    assert welch_excess(uni, avg, rays=REPLICATE_RAYS * 8) < 6


def test_negative_control_the_unweighted_average_of_orientations_differs():
    f = FIBER.with_(aspect=0.55)
    avg = _orientation_average(f, 0.4, weighted=False)
    uni = replicates(f, 0.4, "uniform", seed0=5000, rays=REPLICATE_RAYS * 8)
    assert welch_excess(uni, avg, rays=REPLICATE_RAYS * 8) > 6


# --- an independent check: the smooth ellipse in 2-D ------------------------------------------------

SMOOTH = dict(eta=ETA, theta_i=0.6, mu_a=(0.0, 0.5))


def _smooth_simulation(aspect, phi_i, rays=1 << 21):
    f = fl.Fiber(eta=ETA, beta=0.0, alpha=0.0, mu_a=list(SMOOTH["mu_a"]), aspect=aspect)
    sim = fl.simulate(f, SMOOTH["theta_i"], rays=rays, seed=11, phi_i=phi_i, resolution=(36, 18))
    g = LatLong(36, 18)
    per_phi = (sim["S"].values * g.solid_angle[None, None, :, None]).sum(axis=2)     # (lobe, mu, phi)
    return sim, per_phi, rays


def _chi2_per_dof(per_phi, hist, rays) -> float:
    """Pearson's chi^2 per bin of the simulated path counts against the 2-D reference's
    expectation, over lobes p <= 3 at mu_a = 0 (weights are 1 on a smooth lossless fiber: the counts
    are multinomial, and the stratified h only lowers their variance), bins expecting >= 20 paths."""
    obs = np.stack([per_phi[p, 0] for p in range(4)]) * rays
    exp = np.stack([hist[p][0] for p in range(4)]) * rays
    keep = exp >= 20
    return float(((obs[keep] - exp[keep]) ** 2 / exp[keep]).mean()), int(keep.sum())


@pytest.mark.parametrize("aspect,phi_i", [(0.7, 0.6), (0.55, 1.3), (1.0, 0.0)])
def test_smooth_ellipse_agrees_with_the_2d_bravais_trace(aspect, phi_i):
    sim, per_phi, rays = _smooth_simulation(aspect, phi_i)
    energy, hist = smooth_ellipse_2d.trace(ETA, SMOOTH["theta_i"], aspect, phi_i, mu_a=SMOOTH["mu_a"], n_h=100_000)
    for p, lobe in enumerate(["R", "TT", "TRT", "TRRT", "rest"]):
        for c in range(2):
            e, se = (float(sim[v].sel(lobe=lobe).isel(mu_a=c)) for v in ("energy", "energy_stderr"))
            assert abs(e - energy[p][c]) < 4 * se + 2e-5, (lobe, c, e, energy[p][c], se)
    chi2, n = _chi2_per_dof(per_phi, hist, rays)
    assert n > 40 and chi2 < 1 + 6 * math.sqrt(2 / n), chi2
    assert float(sim["loss"].isel(mu_a=0)) < 1e-3        # smooth: only the few paths truncated by the cap


@pytest.mark.parametrize("wrong", ["aspect", "mirror"])
def test_negative_control_the_2d_trace_of_another_ellipse_is_rejected(wrong):
    sim, per_phi, rays = _smooth_simulation(0.7, 0.6)
    aspect, phi_i = (0.8, 0.6) if wrong == "aspect" else (0.7, -0.6)
    _, hist = smooth_ellipse_2d.trace(ETA, SMOOTH["theta_i"], aspect, phi_i, mu_a=SMOOTH["mu_a"], n_h=100_000)
    chi2, n = _chi2_per_dof(per_phi, hist, rays)
    assert chi2 > 1 + 6 * math.sqrt(2 / n), chi2


# --- the circle ------------------------------------------------------------------------------------

#: sha256 of S and energy of the circle below, written by fiberlab 0.5.0 (before ellipses existed)
CIRCLE_050 = "f4b975d2a54f7f50eb3e0a36e176dcfe34b49baeb6b38d47c58b804d98ff0afb"


def _digest(sim) -> str:
    h = hashlib.sha256()
    for v in ("S", "energy", "loss_cause"):
        h.update(np.ascontiguousarray(sim[v].values).tobytes())
    return h.hexdigest()


def test_the_circle_is_the_050_simulator_bit_for_bit_at_any_phi_i():
    f = fl.Fiber(eta=ETA, beta=0.1, alpha=fl.deg(-2), mu_a=[0.0, 0.5])
    digests = {_digest(fl.simulate(f, 0.5, rays=1 << 18, seed=4, phi_i=ph, resolution=RES)) for ph in (0.0, 1.1, "uniform")}
    assert digests == {CIRCLE_050}


def test_the_dataset_records_aspect_and_phi_i():
    f = fl.Fiber(eta=ETA, beta=0.1, aspect=0.8)
    assert fl.simulate(f, 0.5, rays=1000, phi_i=0.3, resolution=RES).attrs["phi_i"] == 0.3
    sim = fl.simulate(f, 0.5, rays=1000, phi_i="uniform", resolution=RES)
    assert sim.attrs["phi_i"] == "uniform" and sim.attrs["aspect"] == 0.8


# --- bad input ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("aspect", [0.0, -0.5, 1.5, float("nan"), float("inf"), "round", None, 0.01])
def test_a_bad_aspect_is_a_clear_error(aspect):
    with pytest.raises(FiberlabError, match="aspect"):
        fl.Fiber(aspect=aspect)


@pytest.mark.parametrize("phi_i", [float("nan"), float("inf"), -float("inf"), "sideways", None, [0.1]])
def test_a_bad_phi_i_is_a_clear_error(phi_i):
    with pytest.raises(FiberlabError, match="phi_i"):
        fl.simulate(fl.Fiber(aspect=0.7), 0.5, rays=1000, phi_i=phi_i)


# --- the models on ellipses -------------------------------------------------------------------------

ELLIPSE_MODEL_FIBER = fl.Fiber(eta=ETA, beta=0.3, alpha=fl.deg(-2), mu_a=[0.0, 0.5], aspect=0.7)
MODEL_RES = (90, 45)


@functools.lru_cache(maxsize=None)
def _twisting_halves(theta_i, fiber=ELLIPSE_MODEL_FIBER):
    """Two independent half simulations of the twisting elliptical fiber (seeds 0 and 1)."""
    return tuple(fl.simulate(fiber, theta_i, rays=1 << 21, seed=s, phi_i="uniform", resolution=MODEL_RES)
                 for s in (0, 1))


def _scores(model, theta_i, fiber=ELLIPSE_MODEL_FIBER):
    """{lobe: (rel-L1 of the model against both halves together, the halves' rel-L1 between
    themselves: the noise floor)} at mu_a = 0, against the simulations of ``fiber``."""
    from fiberlab.analysis.measures import relative_l1

    a, b = _twisting_halves(theta_i, fiber)
    g = LatLong(*MODEL_RES)
    img = model.image(theta_i, resolution=MODEL_RES, supersample=2)
    out = {}
    for lobe in ("R", "TT", "TRT"):
        sa, sb = (s["S"].sel(lobe=lobe).isel(mu_a=0).values for s in (a, b))
        m = img["S"].sel(lobe=lobe).isel(mu_a=0).values
        out[lobe] = (relative_l1(m, 0.5 * (sa + sb), g.solid_angle), relative_l1(sa, sb, g.solid_angle))
    return out


@pytest.mark.parametrize("theta_i", [0.3, 1.0])
def test_fiberlab2026_tracks_the_twisting_elliptical_fiber(theta_i):
    """Its table measured on the orientation-averaged ellipse, TRT's tallied profile: R, TT and TRT
    within 0.05 + 2 noise floors of the simulation (huang2022's acceptance of docs/huang2022.md)."""
    scores = _scores(fl.models.get("fiberlab2026", ELLIPSE_MODEL_FIBER), theta_i)
    for lobe, (err, floor) in scores.items():
        assert err <= 0.05 + 2 * floor, (lobe, err, floor)


@pytest.mark.slow
@pytest.mark.parametrize("aspect", [0.85, 0.55])
@pytest.mark.parametrize("beta,theta_i", [(0.3, 1.25), (0.08, 0.25), (0.08, 1.0)])
def test_fiberlab2026_is_as_accurate_on_the_twisting_fiber_as_on_the_round_one(aspect, beta, theta_i):
    """Per lobe, its error against the twisting ellipse exceeds its error against the round fiber
    (same material and incidence) by at most 2 noise floors (at beta 0.08 its TT misses the
    stricter 0.05 + 2 floors of the tests above on the round fiber too: 0.085 at theta_i 1)."""
    fiber = ELLIPSE_MODEL_FIBER.with_(aspect=aspect, beta=beta)
    ellipse = _scores(fl.models.get("fiberlab2026", fiber), theta_i, fiber)
    round_ = _scores(fl.models.get("fiberlab2026", fiber.with_(aspect=1.0)), theta_i, fiber.with_(aspect=1.0))
    for lobe in ellipse:
        (err, floor), (err_round, floor_round) = ellipse[lobe], round_[lobe]
        assert err - err_round <= 2 * max(floor, floor_round), (lobe, err, err_round, floor, floor_round)


@pytest.mark.slow
@pytest.mark.parametrize("beta,theta_i", [(0.3, 1.25), (0.08, 0.25), (0.08, 1.0)])
def test_negative_control_the_round_fiberlab2026_on_the_twisting_fiber_is_less_accurate(beta, theta_i):
    fiber = ELLIPSE_MODEL_FIBER.with_(aspect=0.55, beta=beta)
    round_model = fl.models.get("fiberlab2026", fiber.with_(aspect=1.0))
    err, floor = _scores(round_model, theta_i, fiber)["TRT"]
    err_round, floor_round = _scores(round_model, theta_i, fiber.with_(aspect=1.0))["TRT"]
    assert err - err_round > 2 * max(floor, floor_round), (err, err_round, floor, floor_round)


@pytest.mark.parametrize("theta_i", [0.3, 1.0])
def test_negative_control_the_round_fiberlab2026_misses_the_ellipse_s_trt(theta_i):
    err, floor = _scores(fl.models.get("fiberlab2026", ELLIPSE_MODEL_FIBER.with_(aspect=1.0)), theta_i)["TRT"]
    assert err > 0.05 + 2 * floor, (err, floor)


def _r_energy(fiber, phi_i):
    # independent seeds for the round and the elliptical run: the same seed would stratify h alike
    sim = fl.simulate(fiber, 0.4, rays=1 << 21, seed=21 if fiber.is_round else 22, phi_i=phi_i, resolution=RES)
    return float(sim["energy"].sel(lobe="R").isel(mu_a=0)), float(sim["energy_stderr"].sel(lobe="R").isel(mu_a=0))


@pytest.mark.parametrize("aspect", [0.85, 0.55])
def test_orientation_averaged_reflection_is_the_circle_s(aspect):
    """For a convex cross-section each surface element sees every direction equally often under
    the width-weighted orientation average, so R is the circle's (docs/elliptical.md §3)."""
    (e, se), (c, sc) = _r_energy(FIBER.with_(aspect=aspect), "uniform"), _r_energy(FIBER, 0.0)
    assert abs(e - c) < 4 * math.hypot(se, sc), (e, c, se, sc)


def test_negative_control_reflection_at_one_orientation_is_not_the_circle_s():
    (e, se), (c, sc) = _r_energy(FIBER.with_(aspect=0.85), 0.0), _r_energy(FIBER, 0.0)
    assert abs(e - c) > 4 * math.hypot(se, sc), (e, c, se, sc)


@pytest.mark.parametrize("phi_i", [0.9, "uniform"])
def test_each_incidence_of_an_elliptical_wavefront_is_its_own_simulation_bit_for_bit(phi_i):
    f = fl.Fiber(eta=ETA, beta=0.1, alpha=fl.deg(2), mu_a=[0.0, 1.0], aspect=0.6)
    many = simulate_incidences(f, [0.2, 1.1], rays=1 << 15, seeds=[5, 6], resolution=RES, phi_i=phi_i)
    for k, (theta_i, seed) in enumerate(((0.2, 5), (1.1, 6))):
        one = fl.simulate(f, theta_i, rays=1 << 15, seed=seed, resolution=RES, phi_i=phi_i)
        for v in ("S", "energy", "loss_cause"):
            assert np.array_equal(many[v].isel(incidence=k).values, one[v].values), v


@pytest.mark.parametrize("phi_i", [(0.3, 1.2), ("uniform", "uniform")])
def test_another_aspect_and_orientation_compile_no_new_kernel(phi_i):
    """Aspect and phi_i are opaque in the tracer: a suite's next ellipse reuses the last one's
    kernels (a literal would compile the tracer's kernels again). Compared: the first kernels a
    simulation launches (the entry and the first pass, which every path runs); which later passes
    run depends on how the paths end, so the whole sets may differ between two fibers."""
    import drjit as dr

    def first_kernels(aspect, ph, n=2):
        dr.eval()
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        dr.kernel_history()
        try:
            fl.simulate(FIBER.with_(aspect=aspect), 0.4, rays=1 << 14, seed=1, phi_i=ph, resolution=RES)
            history = dr.kernel_history()
        finally:
            dr.set_flag(dr.JitFlag.KernelHistory, False)
        return [k["hash"] for k in history if k.get("type") == dr.KernelType.JIT][:n]

    first_kernels(0.8, phi_i[0])                # one-time work of this process (caches) out of the way
    first = first_kernels(0.7, phi_i[0])
    assert len(first) == 2 and first_kernels(0.6, phi_i[1]) == first
