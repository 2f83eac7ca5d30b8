"""Child processes for the crash tests (tests/test_render_stress.py, tests/test_loader_stress.py):
one per seed, a few at a time, so that one child's loading and rendering overlap another's as on a
busy machine; a crash is a negative exit code, and the child's fault-handler stacks are kept."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path


def run_children(child: Path, seeds, extra=(), env=None, parallel: int = 2, timeout: float = 600.0) -> list[dict]:
    """Run ``child`` once per seed, ``parallel`` at a time (``extra``: its arguments after the seed,
    ``{seed}`` replaced; ``env``: variables set for it, None to remove one); per child: seed, rc, out, err."""
    full = {**os.environ, "PYTHONFAULTHANDLER": "1"}
    for k, v in (env or {}).items():
        if v is None:
            full.pop(k, None)
        else:
            full[k] = v
    results, running, todo = [], [], list(seeds)
    while todo or running:
        while todo and len(running) < parallel:
            s = todo.pop(0)
            args = [a.format(seed=s) for a in extra]
            running.append((s, subprocess.Popen([sys.executable, str(child), str(s), *args], stdout=subprocess.PIPE,
                                                stderr=subprocess.PIPE, text=True, env=full)))
        s, p = running.pop(0)
        try:
            out, err = p.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            out, err = p.communicate()
            err += "\n(timed out)"
        results.append({"seed": s, "rc": p.returncode, "out": out, "err": err})
    return results


def crashed(results) -> list[dict]:
    """The children that did not exit 0 with ``ok`` on their output."""
    return [r for r in results if r["rc"] != 0 or "ok" not in r["out"].split()]


def assert_no_crash(results, what: str = "") -> None:
    bad = crashed(results)
    detail = "\n\n".join(f"child {r['seed']}: exit {r['rc']}\n{r['err'][-3000:]}" for r in bad[:3])
    assert not bad, f"{len(bad)} of {len(results)} {what}children failed:\n{detail}"
