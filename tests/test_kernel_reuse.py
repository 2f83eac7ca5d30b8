"""Claim: a public call of a model, called again with fresh inputs of the same shape and dtype,
runs only kernels it has compiled before (fiberlab.jit_inputs; docs/interface.md "Kernels
compiled once").

The check is by Dr.Jit's kernel history and independent of the disk cache: every kernel launched by
the second and third calls has the code (hash) of a kernel the first call launched. The inputs are
fresh NumPy arrays mapped by Dr.Jit, 64-byte aligned or not: call 1 all unaligned, call 2 all
aligned, call 3 mixed (the alignment of mapped memory is written into a kernel's loads). Negative
controls: the same check catches a call that bakes a per-call literal into its kernel, and the
undecorated method (inputs not owned) on differently aligned inputs.
"""
from __future__ import annotations

import drjit as dr
import numpy as np
import pytest

import fiberlab as fl
from fiberlab.jit_inputs import aligned, owned

N = 1000


def _mapped(F, values, is_aligned: bool):
    """``F`` of ``values`` in NumPy memory that Dr.Jit maps in place, at an address that is a
    multiple of 64 bytes or 8 bytes past one."""
    dt = np.float64 if dr.type_v(F) == dr.VarType.Float64 else np.float32
    raw = np.empty(values.size * 8 + 128, dtype=np.uint8)
    start = (-raw.ctypes.data) % 64 + (0 if is_aligned else 8)
    a = raw[start:start + values.size * np.dtype(dt).itemsize].view(dt)
    a[:] = values
    return F(a)


def _inputs(model, rng, is_aligned):
    F = model.Float
    ti, to = rng.uniform(-1.3, 1.3, N), rng.uniform(-1.3, 1.3, N)
    ph = rng.uniform(-np.pi, np.pi, N)
    wi = tuple(_mapped(F, v, is_aligned[0]) for v in (np.sin(ti), np.cos(ti), np.zeros(N)))
    wo = tuple(_mapped(F, v, is_aligned[1]) for v in (np.sin(to), np.cos(to) * np.cos(ph), np.cos(to) * np.sin(ph)))
    u = [_mapped(F, rng.random(N), is_aligned[2]) for _ in range(model.sample_dimensions)]
    return wi, wo, u


CALLS = {
    "eval": lambda m, wi, wo, u, t: m.eval(wi, wo),
    "pdf": lambda m, wi, wo, u, t: m.pdf(wi, wo),
    "eval_and_pdf": lambda m, wi, wo, u, t: m.eval_and_pdf(wi, wo),
    "sample": lambda m, wi, wo, u, t: m.sample(wi, u),
    "image": lambda m, wi, wo, u, t: m.image(t, resolution=(24, 12)),
}
#: call 1 all unaligned, call 2 all aligned, call 3 mixed (wi, wo, u)
ALIGNMENTS = ((False, False, False), (True, True, True), (True, False, True))


def kernel_hashes(model, call, seed: int = 0) -> list[set]:
    """The hashes of the JIT kernels each of three calls launched, with fresh inputs each.

    The process's caches are emptied first, so that call 1 builds every table it uses: a table
    that an earlier test built, found by call 1 and evicted before call 2 (the caches keep a few
    entries each) would be built by call 2 with kernels call 1 never launched — new to this test,
    not to the process (the CI failure of fiberlab2026's image, in one test order of many)."""
    fl.cache.clear()
    dr.eval()                                                 # and nothing of earlier tests is pending
    rng = np.random.default_rng(seed)
    out = []
    for is_aligned in ALIGNMENTS:
        wi, wo, u = _inputs(model, rng, is_aligned)
        theta_i = float(rng.uniform(0.1, 1.2))
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        dr.kernel_history()                                   # clears the history
        try:
            result = call(model, wi, wo, u, theta_i)
            if not hasattr(result, "data_vars"):
                dr.eval(result)
            history = dr.kernel_history()
        finally:
            dr.set_flag(dr.JitFlag.KernelHistory, False)
        out.append({k["hash"] for k in history if k.get("type") == dr.KernelType.JIT})
    return out


def new_kernels(hashes: list[set]) -> list[set]:
    """Kernels of calls 2 and 3 whose code call 1 did not launch."""
    return [h - hashes[0] for h in hashes[1:]]


MATERIAL = dict(eta=1.55, beta=0.3, alpha=fl.deg(-2), mu_a=[0.0, 0.5])
CASES = [(name, call, "float32", "beckmann") for name in ("nonsep", "deon2011", "chiang2016", "huang2022", "fiberlab2026")
         for call in CALLS]
CASES += [(name, call, "float64", "ggx") for name in ("nonsep", "chiang2016") for call in ("eval", "sample", "image")]


@pytest.mark.parametrize("name,call,dtype,microfacets", CASES)
def test_repeated_calls_with_fresh_inputs_compile_nothing_new(name, call, dtype, microfacets):
    model = fl.models.get(name, fl.Fiber(**MATERIAL, microfacets=microfacets), dtype=dtype)
    assert new_kernels(kernel_hashes(model, CALLS[call])) == [set(), set()]


def test_nonsep_fixed_point_scheme_compiles_nothing_new():
    model = fl.models.get("nonsep", fl.Fiber(**MATERIAL))
    sample = lambda m, wi, wo, u, t: m.sample(wi, u, scheme="fixed_point")   # noqa: E731
    assert new_kernels(kernel_hashes(model, sample)) == [set(), set()]


def test_negative_control_a_baked_literal_is_caught():
    model = fl.models.get("deon2011", fl.Fiber(**MATERIAL))
    rng = np.random.default_rng(5)
    baked = lambda m, wi, wo, u, t: [s * float(rng.uniform(1, 2)) for s in m.eval(wi, wo)]   # noqa: E731
    assert all(new_kernels(kernel_hashes(model, baked)))


def test_negative_control_inputs_not_owned_recompile():
    model = fl.models.get("deon2011", fl.Fiber(**MATERIAL))
    raw_eval = type(model).eval.__wrapped__                  # the method without public_call
    unowned = lambda m, wi, wo, u, t: raw_eval(m, wi, wo)    # noqa: E731
    assert all(new_kernels(kernel_hashes(model, unowned)))


def test_owned_copies_exactly_what_needs_it():
    F = dr.llvm.Float
    rng = np.random.default_rng(1)
    v = rng.random(100).astype(np.float32)
    a, b = _mapped(F, v, True), _mapped(F, v, False)
    assert owned(a) is a                                      # aligned mapped memory: as it is
    c = owned(b)
    assert c is not b and np.array_equal(np.asarray(c), v)    # unaligned: a copy, same values
    assert np.asarray(c).ctypes.data % 64 == 0
    lit = dr.full(F, 0.25, 8)
    o = owned(lit)
    assert o.state == dr.VarState.Evaluated and lit.state == dr.VarState.Literal
    assert np.array_equal(np.asarray(o), np.full(8, 0.25, np.float32))
    lazy = a * 2.0
    assert owned(lazy) is lazy                                # fused into the caller's kernel
    assert np.asarray(aligned(F, v[1:])).ctypes.data % 64 == 0
