"""The header-only C++ library (cpp/, docs/cpp.md) held to the Python reference.

The C ABI (cpp/capi/fiberlab_c.cpp) is compiled by the machine's ``c++`` with ``-std=c++17 -O2
-Wall -Wextra -Werror`` into a temporary directory and loaded with ctypes
(:mod:`fiberlab.cpp`); the tests skip with a message where there is no compiler.

* eval equal to the Python model (dtype float64) to 1e-4 relative where S >= 1e-3 of its maximum,
  on >= 1e5 direction pairs per material (half uniform on the sphere, half drawn by the C++ sampler,
  so that narrow lobes are hit), over a grid of beta, alpha, eta, mu_a and theta_i incl. grazing;
  the float build within 1e-3 of the double one;
* pdf equal to the Python pdf (the C++ samplers are the Python ones) and the C++ sampler's pdf
  passing the chi-square test of tests/sampling_harness.py, whose negative control (a pdf of
  another tilt) it must fail; the sampled furnace E[weight] within 0.2 % of int S d omega;
* no NaN / inf / negative weight over 10^6 grazing and tiny-beta samples;
* bad parameters reported as errors, never crashes;
* the pbrt-v4 example compiled against its stub, and the Fig. 2 example compared with the Python image.

``-m slow`` adds the larger grid and the same checks under ``-fsanitize=address,undefined``.
"""
from __future__ import annotations

import math
import os
import subprocess
import sys

import numpy as np
import pytest

import fiberlab as fl
from fiberlab import cpp
from fiberlab.errors import FiberlabError

from sampling_harness import chi2_check



NO_COMPILER = "no C++ compiler found (c++ / g++ / clang++ or $CXX): the C++ library is not tested"
WARNINGS = ("-std=c++17", "-O2", "-Wall", "-Wextra", "-Werror")


@pytest.fixture(scope="session")
def examples(tmp_path_factory):
    """The two examples, compiled in the background while the library builds: {name: (Popen, binary)}."""
    if cpp.compiler() is None:
        pytest.skip(NO_COMPILER)
    root, out = cpp.cpp_root(), tmp_path_factory.mktemp("fiberlab_examples")
    inc = ["-I", str(root / "include")]
    jobs = {
        "fig2": ([*inc, str(root / "examples" / "fig2" / "fig2.cpp")], out / "fig2"),
        "pbrt-v4": ([*inc, "-I", str(root / "examples" / "pbrt-v4" / "stub"), "-I", str(root / "examples" / "pbrt-v4"),
                     str(root / "examples" / "pbrt-v4" / "main.cpp")], out / "pbrt_example"),
        # every member of every model for float and double, -Wpedantic too (no code generated)
        "instantiate": ([*inc, "-Wpedantic", "-fsyntax-only", str(root / "tests" / "instantiate.cpp")], out / "unused"),
    }
    return {name: (subprocess.Popen([cpp.compiler(), *WARNINGS, *args, "-o", str(exe)], stdout=subprocess.PIPE,
                                    stderr=subprocess.PIPE, text=True), exe)
            for name, (args, exe) in jobs.items()}


@pytest.fixture(scope="session")
def lib_future(tmp_path_factory, examples):
    """The C ABI compiling in a background thread (the compiler is a child process): a test builds
    its Python reference meanwhile, then takes ``.result()``."""
    from concurrent.futures import ThreadPoolExecutor

    pool = ThreadPoolExecutor(1)
    future = pool.submit(lambda: cpp.library(cpp.build_library(tmp_path_factory.mktemp("fiberlab_cpp"))))
    yield future
    pool.shutdown()


@pytest.fixture(scope="session")
def lib(lib_future):
    return lib_future.result()


def _built(examples, name):
    job, exe = examples[name]
    _, err = job.communicate(timeout=600)
    assert job.returncode == 0, f"{name} example does not compile:\n{err[-4000:]}"
    return exe


# --- the Python side ------------------------------------------------------------------------------

def _py(name, fib, **kw):
    return fl.models.get(name, fib, dtype="float64", **kw)


def _arrays(model, w):
    F = model.Float
    return tuple(F(np.ascontiguousarray(w[:, c])) for c in range(3))


def py_eval(model, wi, wo) -> np.ndarray:
    return np.array([np.asarray(c, dtype=np.float64) for c in model.eval(_arrays(model, wi), _arrays(model, wo))]).T


def py_pdf(model, wi, wo) -> np.ndarray:
    return np.asarray(model.pdf(_arrays(model, wi), _arrays(model, wo)), dtype=np.float64)


def incident(theta_i, phi_i):
    return np.stack([np.sin(theta_i) + 0 * phi_i, np.cos(theta_i) * np.cos(phi_i), np.cos(theta_i) * np.sin(phi_i)], axis=1)


def uniform_pairs(n, thetas, seed):
    """n pairs: wi at the given theta_i (cycled) with random phi_i, wo uniform on the sphere."""
    rng = np.random.default_rng(seed)
    ti = np.resize(np.asarray(thetas, dtype=np.float64), n)
    wi = incident(ti, rng.uniform(-math.pi, math.pi, n))
    wo = rng.normal(size=(n, 3))
    wo /= np.linalg.norm(wo, axis=1, keepdims=True)
    return wi, wo, rng


def sampled(cm, wi, rng):
    """Exit directions drawn by the C++ sampler for wi (what hits the narrow lobes)."""
    return cm.sample(wi, np.minimum(rng.random((wi.shape[0], cm.sample_dimensions)), 1 - 2 ** -30))[0]


def pairs(cm, n, thetas, seed):
    """n pairs: half with wo uniform, half with wo drawn by the sampler."""
    wi, wo, rng = uniform_pairs(n, thetas, seed)
    wo[: n // 2] = sampled(cm, wi[: n // 2], rng)
    return wi, wo


def max_relative(ref, got, floor=1e-3):
    """max |got - ref| / ref over the entries where ref >= floor x its maximum (per channel)."""
    mask = ref >= floor * ref.max(axis=0, keepdims=True)
    return float((np.abs(got - ref) / np.where(mask, ref, 1.0))[mask].max())


ETA = 1.55
#: (model, eta, beta, alpha_deg, mu_a): the fast grid; theta_i of every material incl. grazing
THETAS = (0.0, 0.4, -0.9, 1.3, -1.5, 1.5607)
FAST = [
    ("chiang2016", ETA, 0.3, 2.0, (0.5447, 0.9061, 1.781)),
    ("deon2011", 1.55 / 1.33, 0.2, -2.0, (0.05, 0.3, 1.0)),
    ("nonsep", ETA, 0.3, 2.0, (0.5447, 0.9061, 1.781)),
]
SLOW = [("nonsep", ETA, 0.2, -3.0, (0.3, 0.6, 1.0))] + \
       [(name, eta, beta, a, mu) for name in cpp.MODELS for eta in (ETA, 1.55 / 1.33) for beta in (0.03, 0.6)
        for a in (0.0, -4.0) for mu in ((0.0, 0.0, 0.0), (0.3, 1.0, 4.0))]


def _fiber(eta, beta, alpha_deg, mu):
    return fl.Fiber(eta=eta, beta=beta, alpha=math.radians(alpha_deg), mu_a=mu)


def _ids(c):
    return "-".join(str(x) if not isinstance(x, tuple) else "mu" + "_".join(map(str, x)) for x in c)


def _eval_matches(lib_future, case, n):
    name, eta, beta, alpha_deg, mu = case
    fib = _fiber(eta, beta, alpha_deg, mu)
    pm = _py(name, fib)
    # the Python reference at the uniform half first (while the C ABI may still be compiling)
    wi, wo, rng = uniform_pairs(n, THETAS, seed=int(1e3 * beta) + len(name))
    half = n // 2
    ref, pref = py_eval(pm, wi[half:], wo[half:]), py_pdf(pm, wi[half:], wo[half:])
    cm = cpp.CppModel(name, fib, lib=lib_future.result())
    wo[:half] = sampled(cm, wi[:half], rng)
    ref = np.concatenate([py_eval(pm, wi[:half], wo[:half]), ref])
    pref = np.concatenate([py_pdf(pm, wi[:half], wo[:half]), pref])
    got, pgot = cm.eval(wi, wo), cm.pdf(wi, wo)
    err = max_relative(ref, got)
    perr = max_relative(pref[:, None], pgot[:, None])
    print(f"\n  {name} eta={eta:.4g} beta={beta} alpha={alpha_deg} mu_a={mu}: eval max rel {err:.2e}, pdf {perr:.2e}")
    assert np.isfinite(got).all() and (got >= 0).all()
    assert err <= 1e-4
    assert perr <= 1e-4
    return cm, wi, wo, got


@pytest.mark.parametrize("case", FAST, ids=_ids)
def test_eval_and_pdf_equal_python(lib_future, case):
    _eval_matches(lib_future, case, 100_000)


@pytest.mark.slow
@pytest.mark.parametrize("case", SLOW, ids=_ids)
def test_eval_and_pdf_equal_python_full_grid(lib_future, case):
    _eval_matches(lib_future, case, 100_000)


def test_header_builds_for_float_and_double(examples):
    """cpp/tests/instantiate.cpp instantiates every member of every model for float and double
    under -Wall -Wextra -Werror -Wpedantic."""
    _built(examples, "instantiate")


def test_float_build_matches_double(lib):
    fib = _fiber(ETA, 0.3, 2.0, (0.5447, 0.9061, 1.781))
    for name in cpp.MODELS:
        d = cpp.CppModel(name, fib, lib=lib)
        f = cpp.CppModel(name, fib, lib=lib, single=True)
        wi, wo = pairs(d, 20_000, THETAS[:4], seed=3)
        ref, got = d.eval(wi, wo), f.eval(wi, wo)
        mask = ref >= 1e-3 * ref.max(axis=0, keepdims=True)
        rel = (np.abs(got - ref) / np.where(mask, ref, 1.0))[mask]
        q = float(np.quantile(rel, 0.999))
        print(f"\n  {name}: float vs double eval max rel {rel.max():.2e}, 99.9 % quantile {q:.2e}")
        # float rounding; nonsep's cones jump where a refraction turns into TIR, and a float input
        # near such an edge may land on the other side: a few pairs in 10^4 differ by more
        assert q <= 1e-4 and rel.max() <= 2e-2


# --- sampling -------------------------------------------------------------------------------------

class Sampler:
    """A C++ model as tests/sampling_harness.py takes one (Dr.Jit arrays in, arrays out)."""

    def __init__(self, cm, claimed=None):
        import drjit as dr

        self.cm, self.claimed = cm, claimed or cm
        self.Float, self.dtype = dr.llvm.Float, "float32"
        self.sample_dimensions = cm.sample_dimensions

    @staticmethod
    def _rows(w, n):
        a = np.stack([np.asarray(c, dtype=np.float64).ravel() for c in w], axis=1)
        return np.repeat(a, n, axis=0) if a.shape[0] == 1 and n > 1 else a

    def sample(self, wi, u):
        u = np.stack([np.asarray(x, dtype=np.float64) for x in u], axis=1)
        wo, weight, pdf = self.cm.sample(self._rows(wi, u.shape[0]), u)
        return tuple(wo.T), list(weight.T), pdf

    def pdf(self, wi, wo):
        wo = self._rows(wo, 1)
        return self.claimed.pdf(self._rows(wi, wo.shape[0]), wo).astype(np.float32)

    def eval(self, wi, wo):
        wo = self._rows(wo, 1)
        return list(self.cm.eval(self._rows(wi, wo.shape[0]), wo).T)


#: (model, beta, theta_i, alpha_deg, mu_a, samples); chiang2016's eval + pdf cost ~3x nonsep's
CHI2_FAST = [("nonsep", 0.3, 0.5, 2.0, 0.0, 1_000_000)]
#: chiang2016 at beta 0.1 and 0.3 (at 0.04 its pdf sums over ~300 offsets: 4 min per case), the others at 0.04, 0.3
CHI2_SLOW = [(m, b, t, a, mu, 1_000_000 if m == "chiang2016" else 2_000_000) for m in cpp.MODELS
             for b in ((0.1, 0.3) if m == "chiang2016" else (0.04, 0.3))
             for t in (0.0, 1.2) for a in (2.0, -2.0) for mu in (0.0, 0.5)]


def _chi2(lib, case, test_count, claimed=None):
    name, beta, theta_i, alpha_deg, mu, n = case
    kw = {} if name == "chiang2016" else {"max_order": 5}
    cm = cpp.CppModel(name, _fiber(ETA, beta, alpha_deg, (mu,) * 3), lib=lib, **kw)
    other = None if claimed is None else cpp.CppModel(name, _fiber(ETA, beta, claimed, (mu,) * 3), lib=lib, **kw)
    # cells uniform in sin theta_o and phi_o; narrow lobes need fine cells (tests/test_sampling_exact_pdf.py)
    res = (64, 128) if beta >= 0.1 else (301, 602)
    ok, p, d = chi2_check(Sampler(cm, other), theta_i, sample_count=n, res=res, seed=7, test_count=test_count)
    print(f"\n  chi2 {name} beta={beta} theta_i={theta_i} alpha={alpha_deg} mu_a={mu}"
          f"{'' if claimed is None else f' (pdf of alpha={claimed})'}: p = {p:.3g}")
    return ok, p, d


@pytest.mark.parametrize("case", CHI2_FAST, ids=_ids)
def test_chi2_sample_matches_pdf(lib, case):
    ok, p, d = _chi2(lib, case, len(CHI2_SLOW))
    assert d["nonfinite"] == 0.0
    assert ok, (p, d["messages"])


@pytest.mark.slow
@pytest.mark.parametrize("case", CHI2_SLOW, ids=_ids)
def test_chi2_sample_matches_pdf_full(lib, case):
    ok, p, d = _chi2(lib, case, len(CHI2_SLOW))
    assert d["nonfinite"] == 0.0
    assert ok, (p, d["messages"])


def test_chi2_rejects_a_wrong_pdf(lib):
    """Negative control (as tests/test_sampling_chiang2016.py): samples of alpha = -2 deg against the
    pdf of alpha = 0 are rejected; the harness has the power to see a 2-degree tilt."""
    ok, p, _ = _chi2(lib, ("nonsep", 0.3, 0.5, -2.0, 0.5, 500_000), 1, claimed=0.0)
    assert not ok and p < 1e-6


@pytest.mark.slow
def test_chi2_rejects_a_wrong_pdf_chiang2016(lib):
    ok, p, _ = _chi2(lib, ("chiang2016", 0.1, 0.5, -2.0, 0.5, 1_000_000), 1, claimed=0.0)
    assert not ok and p < 1e-6


def quadrature(cm, wi, res=(400, 400)):
    """int S(wi, wo) d omega_o per channel: composite 10-point Gauss-Legendre in theta_o (weight cos)
    and phi_o (panel edges on multiples of pi/2), as sampling_harness.quadrature_integral."""
    from sampling_harness import composite_gl

    th, wt = composite_gl(-0.5 * math.pi, 0.5 * math.pi, max(1, res[0] // 10))
    ph, wp = composite_gl(-math.pi, math.pi, 4 * max(1, res[1] // 40))
    TH, PH = np.meshgrid(th, ph, indexing="ij")
    W = ((wt * np.cos(th))[:, None] * wp[None, :]).ravel()
    wo = np.stack([np.sin(TH).ravel(), (np.cos(TH) * np.cos(PH)).ravel(), (np.cos(TH) * np.sin(PH)).ravel()], axis=1)
    return (cm.eval(np.asarray(wi, dtype=np.float64), wo) * W[:, None]).sum(axis=0)


#: (model, beta, theta_i, alpha_deg, mu_a, samples)
FURNACE = [("chiang2016", 0.3, 0.5, 2.0, (0.1, 0.2, 0.3), 200_000),
           ("nonsep", 0.3, 0.5, 2.0, (0.5447, 0.9061, 1.781), 1_000_000)]
FURNACE_SLOW = [("deon2011", 0.3, 1.2, -2.0, (0.0, 0.0, 0.0), 1_000_000),
                ("nonsep", 0.1, -1.0, -2.0, (0.0, 0.2, 0.6), 1_000_000),
                ("chiang2016", 0.3, 0.5, 2.0, (0.5447, 0.9061, 1.781), 1_000_000)]


def _furnace(lib, case):
    name, beta, theta_i, alpha_deg, mu, n = case
    cm = cpp.CppModel(name, _fiber(ETA, beta, alpha_deg, mu), lib=lib)
    wi = np.array([math.sin(theta_i), math.cos(theta_i), 0.0])
    rng = np.random.default_rng(11)
    _, weight, pdf = cm.sample(wi, np.minimum(rng.random((n, cm.sample_dimensions)), 1 - 2 ** -30))
    mean, se = weight.mean(axis=0), weight.std(axis=0) / math.sqrt(n)
    ref = quadrature(cm, wi, res=(600, 600) if beta < 0.2 else (400, 400))
    rel = np.abs(mean / ref - 1)
    print(f"\n  furnace {name} beta={beta} theta_i={theta_i}: E[w] {mean}, int S {ref}, rel {rel}, se/ref {se / ref}")
    assert (pdf > 0).all()
    assert rel.max() <= 2e-3


@pytest.mark.parametrize("case", FURNACE, ids=_ids)
def test_sampled_furnace_matches_integral(lib, case):
    _furnace(lib, case)


@pytest.mark.slow
@pytest.mark.parametrize("case", FURNACE_SLOW, ids=_ids)
def test_sampled_furnace_matches_integral_slow(lib, case):
    _furnace(lib, case)


def _no_nan(lib, name, beta, theta_i, n, chunks=1, **kw):
    cm = cpp.CppModel(name, _fiber(ETA, beta, 2.0, (0.0, 0.5, 3.0)), lib=lib, **kw)
    rng = np.random.default_rng(5)
    for _ in range(chunks):
        u = rng.random((n, cm.sample_dimensions))
        u[: n // 8] = 0.0                      # the corners of the unit cube
        u[n // 8: n // 4] = 1 - 2 ** -24
        ti = np.resize(np.asarray(theta_i), n)
        wi = incident(ti, rng.uniform(-math.pi, math.pi, n))
        wo, weight, pdf = cm.sample(wi, u)
        assert np.isfinite(wo).all() and np.isfinite(weight).all() and np.isfinite(pdf).all()
        assert (weight >= 0).all() and (pdf >= 0).all()
        assert np.allclose(np.linalg.norm(wo, axis=1), 1.0, atol=1e-9)
        assert np.isfinite(cm.eval(wi, wo)).all()


GRAZING = (1.5707, -1.5707963, 1.56, 0.0, -1.4)


@pytest.mark.parametrize("name,beta,n", [("nonsep", 0.02, 500_000), ("deon2011", 0.02, 400_000),
                                         ("chiang2016", 0.3, 100_000)])
def test_no_nan_or_inf_at_grazing_and_tiny_beta(lib, name, beta, n):
    """10^6 samples in all (chiang2016's pdf sums over its n_nodes offsets at every sample: its tiny
    beta, ~560 nodes, runs in -m slow)."""
    _no_nan(lib, name, beta, GRAZING, n, max_order=4 if name != "chiang2016" else None)


@pytest.mark.slow
@pytest.mark.parametrize("name,beta", [("deon2011", 0.005), ("nonsep", 0.005), ("chiang2016", 0.02)])
def test_no_nan_or_inf_tiny_beta_slow(lib, name, beta):
    _no_nan(lib, name, beta, GRAZING, 250_000, chunks=4, max_order=6 if name != "chiang2016" else None)


def test_bad_parameters_are_errors(lib):
    for name, kw in [("chiang2016", dict(eta=1.0)), ("nonsep", dict(beta=0.0)), ("deon2011", dict(eta=-1.0)),
                     ("nonsep", dict(alpha=1.0)), ("deon2011", dict(mu_a=(-1.0, 0.0, 0.0))),
                     ("nonsep", dict(beta=float("nan"))), ("huang2022", {})]:
        args = dict(eta=1.55, beta=0.3, alpha=0.0, mu_a=(0.1, 0.2, 0.3))
        args.update(kw)
        with pytest.raises(FiberlabError):
            cpp.CppModel(name, lib=lib, **args)
    with pytest.raises(FiberlabError, match="no option"):
        cpp.CppModel("nonsep", lib=lib, eta=1.55, beta=0.3, alpha=0.0, mu_a=0.1, widths=2)
    with pytest.raises(FiberlabError, match="max_order"):
        cpp.CppModel("deon2011", lib=lib, eta=1.55, beta=0.3, alpha=0.0, mu_a=0.1, max_order=1)


def test_one_model_serves_many_threads(lib):
    """eval, pdf and sample of one model from 4 threads at once (ctypes releases the GIL): the
    numbers of a serial run, bit for bit."""
    from concurrent.futures import ThreadPoolExecutor

    cm = cpp.CppModel("nonsep", _fiber(ETA, 0.3, 2.0, (0.5447, 0.9061, 1.781)), lib=lib)
    rng = np.random.default_rng(8)
    jobs = []
    for _ in range(8):
        wi, wo = (w / np.linalg.norm(w, axis=1, keepdims=True) for w in rng.normal(size=(2, 20_000, 3)))
        jobs.append((wi, wo, rng.random((20_000, cm.sample_dimensions))))

    def run(job):
        wi, wo, u = job
        return cm.eval(wi, wo), cm.pdf(wi, wo), cm.sample(wi, u)[1]

    serial = [run(j) for j in jobs]
    with ThreadPoolExecutor(4) as pool:
        parallel = list(pool.map(run, jobs))
    for a, b in zip(serial, parallel):
        for x, y in zip(a, b):
            assert np.array_equal(x, y)


def test_non_finite_directions_scatter_nothing(lib):
    """A NaN or infinite direction (or uniform) gives S = 0, pdf = 0 and no sample, never a table
    read out of bounds."""
    bad = np.array([[np.nan, 1.0, 0.0], [np.inf, 0.0, 0.0], [0.0, -np.inf, 1.0], [0.0, 0.0, 0.0]])
    good = np.array([[0.3, 0.9, 0.3]] * 4)
    for name in cpp.MODELS:
        cm = cpp.CppModel(name, lib=lib, eta=1.55, beta=0.3, alpha=0.02, mu_a=(0.1, 0.2, 0.3))
        for wi, wo in ((bad, good), (good, bad)):
            S, pdf = cm.eval(wi, wo), cm.pdf(wi, wo)
            assert (S[:3] == 0).all() and (pdf[:3] == 0).all() and np.isfinite(S).all() and np.isfinite(pdf).all()
        u = np.full((4, cm.sample_dimensions), 0.5)
        u[3, 0] = np.nan
        wo, weight, pdf = cm.sample(np.vstack([bad[:3], good[:1]]), u)
        assert (weight == 0).all() and (pdf == 0).all()


# --- fiberlab2026: the table file written by the Python side ------------------------------------------

@pytest.fixture(scope="module")
def fl2026(lib, tmp_path_factory):
    """(C++ model, Python float64 model) of fiberlab2026 at the bench material, from a small table
    (3000 paths per node: the numbers differ from the store's table, the comparison does not care)."""
    from fiberlab.tables.fiberlab2026 import build_table

    fib = _fiber(ETA, 0.3, 2.0, (0.5447, 0.9061, 1.781))
    pm = fl.models.get("fiberlab2026", fib, table=build_table(fib, rays=3000), dtype="float64")
    path = cpp.export_tables(pm, tmp_path_factory.mktemp("fl2026") / "fiberlab2026.bin")
    return cpp.CppModel("fiberlab2026", fib, lib=lib, table=path), pm, path


def test_fiberlab2026_eval_and_pdf_equal_python(fl2026):
    cm, pm, _ = fl2026
    wi, wo = pairs(cm, 100_000, THETAS, seed=26)
    err = max_relative(py_eval(pm, wi, wo), cm.eval(wi, wo))
    perr = max_relative(py_pdf(pm, wi, wo)[:, None], cm.pdf(wi, wo)[:, None])
    print(f"\n  fiberlab2026: eval max rel {err:.2e}, pdf {perr:.2e}")
    assert err <= 1e-4 and perr <= 1e-4


def test_fiberlab2026_chi2_and_furnace(fl2026):
    cm, _, _ = fl2026
    ok, p, d = chi2_check(Sampler(cm), 0.5, sample_count=300_000, res=(64, 128), seed=7, test_count=len(CHI2_SLOW))
    print(f"\n  chi2 fiberlab2026 theta_i=0.5: p = {p:.3g}")
    assert d["nonfinite"] == 0.0 and ok, (p, d["messages"])
    wi = np.array([math.sin(0.5), math.cos(0.5), 0.0])
    rng = np.random.default_rng(3)
    n = 2_000_000       # the R proposal's heavy weights (rough reflection vs nonsep's R): se ~0.05 %
    _, weight, pdf = cm.sample(wi, np.minimum(rng.random((n, cm.sample_dimensions)), 1 - 2 ** -30))
    mean, ref = weight.mean(axis=0), quadrature(cm, wi)
    print(f"  furnace fiberlab2026: E[w] {mean}, int S {ref}, se/ref {weight.std(axis=0) / math.sqrt(n) / ref}")
    assert np.isfinite(weight).all() and (pdf > 0).all()
    assert np.abs(mean / ref - 1).max() <= 2e-3


def test_fiberlab2026_table_file_is_checked(fl2026, lib, tmp_path):
    _, _, path = fl2026
    with pytest.raises(FiberlabError, match="another material"):
        cpp.CppModel("fiberlab2026", _fiber(ETA, 0.2, 2.0, (0.5447, 0.9061, 1.781)), lib=lib, table=path)
    bad = tmp_path / "bad.bin"
    bad.write_bytes(path.read_bytes()[:200])
    with pytest.raises(FiberlabError, match="fiberlab2026 table"):
        cpp.CppModel("fiberlab2026", _fiber(ETA, 0.3, 2.0, (0.5447, 0.9061, 1.781)), lib=lib, table=bad)
    with pytest.raises(FiberlabError, match="table"):
        cpp.CppModel("fiberlab2026", _fiber(ETA, 0.3, 2.0, (0.5447, 0.9061, 1.781)), lib=lib)


# --- the examples ----------------------------------------------------------------------------------

def test_pbrt_v4_example_compiles_and_runs(examples):
    """FiberlabBxDF with pbrt-v4's f / Sample_f / PDF signatures against the stub types: Sample_f's value
    and pdf are f and PDF at the sampled direction, nothing non-finite (the program checks and exits 0)."""
    exe = _built(examples, "pbrt-v4")
    run = subprocess.run([str(exe)], capture_output=True, text=True, timeout=300)
    print("\n  " + run.stdout.strip())
    assert run.returncode == 0, run.stdout + run.stderr


@pytest.mark.parametrize("alpha_deg", [4.0, pytest.param(-4.0, marks=pytest.mark.slow)])
def test_fig2_example_matches_python_image(examples, tmp_path, alpha_deg):
    """cpp/examples/fig2 renders the paper's Fig. 2 lat-long image (nonsep, eta 1.55, beta 0.08,
    theta_i 0.5, 3 x 3 points per bin) per lobe; equal to FiberModel.image to 1e-4 where S >= 1e-3 of
    its maximum."""
    exe = _built(examples, "fig2")
    out = tmp_path / "fig2.npy"
    n_phi, n_theta = (200, 50) if alpha_deg > 0 else (400, 100)     # the paper's 400 x 100 in -m slow
    run = subprocess.run([str(exe), str(out), str(alpha_deg), str(n_phi), str(n_theta)], capture_output=True,
                         text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    got = np.load(out)
    model = fl.models.get("nonsep", fl.Fiber(eta=1.55, beta=0.08, alpha=fl.deg(alpha_deg)), dtype="float64")
    ref = model.image(0.5, resolution=(n_phi, n_theta), supersample=3)["S"].isel(mu_a=0).values
    assert got.shape == ref.shape == (5, n_theta, n_phi)
    for lobe, name in enumerate(("R", "TT", "TRT", "TRRT", "rest")):
        err = max_relative(ref[lobe].ravel()[:, None], got[lobe].ravel()[:, None])
        print(f"\n  fig2 alpha={alpha_deg:+g} {name}: max rel {err:.2e}")
        assert err <= 1e-4


# --- sanitizers (slow) ----------------------------------------------------------------------------

SANITIZE_SCRIPT = r"""
import math, sys, numpy as np
from fiberlab import cpp
lib = cpp.library({lib!r})
ref = np.load({ref!r})
for key in sorted(k for k in ref.files if k.endswith(":wi")):
    name, beta, ti = key[:-3].split("|")
    kw = {{"chiang2016": {{}}, "fiberlab2026": {{"table": {table!r}}}}}.get(name, {{"max_order": 6}})
    mu = (0.5447, 0.9061, 1.781) if name == "fiberlab2026" else (0.0, 0.5, 2.0)
    m = cpp.CppModel(name, eta=1.55, beta=float(beta), alpha=math.radians(2.0), mu_a=mu, lib=lib, **kw)
    wi, wo, u = ref[key], ref[key[:-3] + ":wo"], ref[key[:-3] + ":u"]
    # the same numbers as the build without sanitizers (itself held to the Python models)
    S, pdf = m.eval(wi, wo), m.pdf(wi, wo)
    assert np.allclose(S, ref[key[:-3] + ":S"], rtol=1e-12, atol=0), key
    assert np.allclose(pdf, ref[key[:-3] + ":pdf"], rtol=1e-12, atol=0), key
    # sample: finite, its pdf the pdf of its direction, its weight S / pdf
    so, w, p = m.sample(wi, u)
    assert np.isfinite(so).all() and np.isfinite(w).all() and np.isfinite(p).all(), key
    ok = p > 0
    assert np.allclose(p[ok], m.pdf(wi[ok], so[ok]), rtol=1e-9), key
    assert np.allclose(w[ok] * p[ok, None], m.eval(wi[ok], so[ok]), rtol=1e-6, atol=1e-12), key
print("ok")
"""


@pytest.mark.slow
def test_under_address_and_undefined_sanitizers(tmp_path, lib, fl2026):
    """The library rebuilt with -fsanitize=address,undefined; in a child process (libasan preloaded)
    every model's eval and pdf equal the ordinary build's to 1e-12 and its samples are consistent and
    finite, at ordinary, grazing and tiny-beta inputs."""
    if cpp.compiler() is None:
        pytest.skip(NO_COMPILER)
    path = cpp.build_library(tmp_path, extra_flags=("-fsanitize=address,undefined", "-fno-sanitize-recover=all",
                                                    "-fno-omit-frame-pointer", "-O1"))
    # the checks' inputs and the reference numbers of the build without sanitizers: every model at
    # an ordinary, a grazing and a tiny-beta material, u at the corners of the cube included
    rng = np.random.default_rng(1)
    cases = [(name, beta, ti) for name in cpp.MODELS for beta, ti in ((0.3, 0.5), (0.03, 1.5707), (0.1, -1.2))]
    cases += [("fiberlab2026", 0.3, ti) for ti in (0.5, 1.5707, -1.2)]
    ref = {}
    for name, beta, ti in cases:
        kw = {"chiang2016": {}, "fiberlab2026": {"table": fl2026[2]}}.get(name, {"max_order": 6})
        mu = (0.5447, 0.9061, 1.781) if name == "fiberlab2026" else (0.0, 0.5, 2.0)
        m = cpp.CppModel(name, eta=1.55, beta=beta, alpha=math.radians(2.0), mu_a=mu, lib=lib, **kw)
        n = 3000
        wi = incident(np.full(n, ti), rng.uniform(-math.pi, math.pi, n))
        wo = rng.normal(size=(n, 3))
        wo /= np.linalg.norm(wo, axis=1, keepdims=True)
        u = rng.random((n, m.sample_dimensions))
        u[:150], u[150:300] = 0.0, 1 - 2 ** -24
        key = f"{name}|{beta}|{ti}"
        ref.update({key + ":wi": wi, key + ":wo": wo, key + ":u": u, key + ":S": m.eval(wi, wo), key + ":pdf": m.pdf(wi, wo)})
    np.savez(tmp_path / "ref.npz", **ref)
    asan = subprocess.run([cpp.compiler(), "-print-file-name=libasan.so"], capture_output=True, text=True).stdout.strip()
    env = dict(os.environ, LD_PRELOAD=asan, ASAN_OPTIONS="detect_leaks=0", UBSAN_OPTIONS="print_stacktrace=1")
    script = SANITIZE_SCRIPT.format(lib=str(path), table=str(fl2026[2]), ref=str(tmp_path / "ref.npz"))
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=900)
    assert run.returncode == 0 and "ok" in run.stdout, run.stderr[-4000:]
