"""Mitsuba's default loaders never crash on a scene holding fiberlab BSDFs.

Each child (``loader_stress_child.py``) loads a five-material scene (every fiberlab model) with
Mitsuba's own default ``mi.load_dict(d)`` (even seeds) or, written as XML, ``mi.load_file(path)``
(odd seeds) -- both parallel, constructing the BSDFs as tasks of Dr.Jit's thread pool -- renders it
and prints ``ok``. Two children run at a time. Every child must exit 0; its image must equal, bit for
bit, the prepared path's (``fiberlab.mitsuba.prepare`` first, same seed); and every model must have
been built on the one builder thread, never nested in another build.

The negative controls run the old constructor (``FIBERLAB_PLUGIN_BUILD=inline``: the model built on
the constructing thread, inside the loader task): there builds run on the loading thread and pool
workers and nest inside each other -- the interleaving behind the crashes of docs/rendering.md --
and the builder check fails. (The SIGSEGV itself is rare: docs/rendering.md has the counts.)
"""
from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mitsuba")
pytest.importorskip("fiberlab.mitsuba")

sys.path.insert(0, str(Path(__file__).parent))
import child_processes  # noqa: E402

CHILD = Path(__file__).with_name("loader_stress_child.py")
BUILDER = "fiberlab-model-builder"


def run_children(seeds, extra=(), env=None, **kw) -> list[dict]:
    """:func:`child_processes.run_children` of this file's child, on the fixed path unless ``env``
    asks for the old one (FIBERLAB_PLUGIN_BUILD)."""
    return child_processes.run_children(CHILD, seeds, extra, {"FIBERLAB_PLUGIN_BUILD": None, **(env or {})}, **kw)


def builds(result: dict) -> tuple[int, set]:
    """(deepest nesting of builds, threads that built) from a child's ``builds:`` line."""
    m = re.search(r"^builds: depth=(\d+) threads=(.*)$", result["out"], flags=re.M)
    assert m, result["out"][-500:]
    return int(m.group(1)), set(filter(None, m.group(2).split(",")))


def assert_no_crash(results) -> None:
    child_processes.assert_no_crash(results, "loader ")


def assert_built_by_the_builder(results) -> None:
    """Every model built on the builder thread, one build at a time (no build nested in another)."""
    seen = {r["seed"]: builds(r) for r in results}
    bad = {s: b for s, b in seen.items() if b[0] > 1 or not b[1] <= {BUILDER}}
    assert not bad, f"builds off the builder thread or nested (seed: (depth, threads)): {bad}"


def assert_same_images(tmp_path, seeds) -> None:
    """The default loaders' image of each seed equals the prepared path's, bit for bit."""
    assert_no_crash(run_children(seeds, ["--prepared", "--save", str(tmp_path / "prepared-{seed}.npy")]))
    for s in seeds:
        a, b = np.load(tmp_path / f"default-{s}.npy"), np.load(tmp_path / f"prepared-{s}.npy")
        assert a.shape == (16, 16, 3) and np.array_equal(a, b), (s, float(np.abs(a - b).max()))


def test_six_children_load_with_mitsubas_default_loaders(tmp_path):
    """Six children, three mi.load_dict and three mi.load_file; the first two compared with the
    prepared path. The hundred-child run is in `make test-slow`."""
    results = run_children(range(6), ["--save", str(tmp_path / "default-{seed}.npy")])
    assert_no_crash(results)
    assert_built_by_the_builder(results)
    assert_same_images(tmp_path, [0, 1])


@pytest.mark.slow
def test_a_hundred_children_load_with_mitsubas_default_loaders(tmp_path):
    results = run_children(range(100, 200), ["--save", str(tmp_path / "default-{seed}.npy")])
    assert_no_crash(results)
    assert_built_by_the_builder(results)
    assert_same_images(tmp_path, [100, 101, 150, 151])


@pytest.mark.slow
def test_forty_children_with_eight_pool_threads():
    """More pool threads than cores: more loader tasks in flight at once, more interleaving."""
    results = run_children(range(300, 340), ["--threads", "8"])
    assert_no_crash(results)
    assert_built_by_the_builder(results)


def test_the_old_constructor_nests_builds_on_pool_threads():
    """Negative control: with FIBERLAB_PLUGIN_BUILD=inline (the model built in the constructor, on
    the loader task's thread) the builder check fails: builds ran on the loading thread and the pool
    worker, and one build's Dr.Jit wait ran another fiberlab constructor's loader task, which built
    its model right there, nested (depth 3 in each of 20 children measured)."""
    results = run_children(range(2), env={"FIBERLAB_PLUGIN_BUILD": "inline"})
    assert_no_crash(results)
    with pytest.raises(AssertionError, match="builds off the builder thread or nested"):
        assert_built_by_the_builder(results)
    seen = [builds(r) for r in results]
    assert all(threads and BUILDER not in threads for _, threads in seen), seen
    assert max(depth for depth, _ in seen) >= 2, seen


@pytest.mark.slow
def test_sixty_children_of_the_old_constructor_all_show_the_hazard():
    """The negative control at the size of the crash counts: (nearly) every child of the old
    constructor nests builds or crashes (20 of 20 nested, measured); docs/rendering.md has how many
    crashed."""
    results = run_children(range(500, 560), env={"FIBERLAB_PLUGIN_BUILD": "inline"})
    safe = [r["seed"] for r in results if r["rc"] == 0 and builds(r)[0] < 2]
    assert len(safe) <= len(results) // 10, f"old-constructor children without a nested build: {safe}"


def test_a_crashing_child_is_reported():
    """Negative control of the crash check: a child killed by a signal is a failure, with its code."""
    p = subprocess.run([sys.executable, "-c", "import os, signal; os.kill(os.getpid(), signal.SIGSEGV)"],
                       capture_output=True, text=True)
    with pytest.raises(AssertionError, match="exit -11"):
        assert_no_crash([{"seed": 0, "rc": p.returncode, "out": p.stdout, "err": p.stderr}])
