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
