"""The process settings ``import fiberlab`` makes before the native libraries load (fiberlab.backend)."""
import os
import subprocess
import sys

import pytest

PROBE = "import fiberlab, os, numpy; print(os.environ.get('NUMPY_MADVISE_HUGEPAGE'))"


def _import_fiberlab(**env_overrides) -> str:
    env = {k: v for k, v in os.environ.items() if k != "NUMPY_MADVISE_HUGEPAGE"}
    env.update(env_overrides)
    return subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True,
                          check=True).stdout.strip()


def test_import_sets_numpys_huge_page_switch_off():
    assert _import_fiberlab() == "0"


@pytest.mark.parametrize("choice", ["1", "0"])
def test_import_keeps_the_users_own_huge_page_choice(choice):
    assert _import_fiberlab(NUMPY_MADVISE_HUGEPAGE=choice) == choice


REUSE_PROBE = """
import resource, sys
from fiberlab.backend import retain_freed_memory     # first: NumPy then loads without huge pages
import numpy as np
took = retain_freed_memory() if sys.argv[1] == 'retain' else None
a = np.ones(8 << 20); del a                      # 64 MB, freed
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
b = np.ones(8 << 20)
print(took, resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_retained_memory_is_reused_without_page_faults_and_the_default_faults_again():
    faults = {}
    for mode in ("retain", "default"):
        out = subprocess.run([sys.executable, "-c", REUSE_PROBE, mode], capture_output=True, text=True,
                             check=True).stdout.split()
        faults[mode] = int(out[1])
        if mode == "retain":
            assert out[0] == "True"
    pages = (64 << 20) // 4096
    assert faults["retain"] < pages // 20            # the freed block's pages, reused
    assert faults["default"] > pages // 2            # control: a fresh mapping faults its pages in


@pytest.mark.parametrize("n", [1, 5, 8192, 20_001])
def test_channels_last_is_the_stack_of_the_channels_for_any_width_and_precision(n):
    import drjit as dr
    import numpy as np

    from fiberlab.backend import arrays, channels_last

    F = arrays("llvm").Float32
    values = [dr.arange(F, n) * float(c + 1) + 0.25 for c in range(3)] + [F(7.5)]    # one of width 1
    expect = np.stack([np.broadcast_to(np.asarray(v), (n,)) for v in values], axis=1)
    got = channels_last(values)
    assert got.dtype == np.float32 and np.array_equal(got, expect)
    wide = channels_last(values, np.float64)
    assert wide.dtype == np.float64 and np.array_equal(wide, expect.astype(np.float64))
