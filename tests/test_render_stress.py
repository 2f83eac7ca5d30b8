"""No crash: small hair scenes rendered with every fiberlab plugin in many child processes
(``render_stress_child.py``: fiberlab's scene path, and scenes with four fiberlab materials
loaded by ``fiberlab.mitsuba.load_dict`` and by a serial ``mi.load_dict``). Two children run at a time, so loading and rendering overlap with another
process's, as on a busy machine. Every child must exit 0 and print ``ok``; a crash (negative
exit code) fails with the child's fault-handler stacks."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("mitsuba")
pytest.importorskip("fiberlab.mitsuba")

sys.path.insert(0, str(Path(__file__).parent))
import child_processes  # noqa: E402

CHILD = Path(__file__).with_name("render_stress_child.py")


def run_children(n: int) -> list[dict]:
    """n children (seeds 0 .. n - 1), two at a time."""
    return child_processes.run_children(CHILD, range(n))


def assert_no_crash(results) -> None:
    child_processes.assert_no_crash(results, "render ")


def test_three_children_render_every_plugin_without_a_crash():
    """One child per scene (straight, wavy, curly); the hundred-child run is in `make test-slow`."""
    assert_no_crash(run_children(3))


@pytest.mark.slow
def test_a_hundred_children_render_every_plugin_without_a_crash():
    assert_no_crash(run_children(100))


def test_a_crashing_child_is_reported(tmp_path):
    """Negative control: a child killed by a signal is a failure, with its exit code."""
    p = subprocess.run([sys.executable, "-c", "import os, signal; os.kill(os.getpid(), signal.SIGSEGV)"],
                       capture_output=True, text=True)
    with pytest.raises(AssertionError, match="exit -11"):
        assert_no_crash([{"seed": 0, "rc": p.returncode, "out": p.stdout, "err": p.stderr}])
