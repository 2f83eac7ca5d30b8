"""Every code block of README.md works as written.

* python blocks are executed (in a temporary directory);
* sh blocks: every ``fiberlab ...`` line parses (the subcommand exists and accepts every option
  used, with values of the right type), and the cheap ones run for real, in README order, with
  tiny sizes substituted (fewer rays, smaller images); ``make ...`` lines are skipped;
* the layout block names files and folders that exist.
"""
from __future__ import annotations

import os
import re
import shlex
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")
BLOCKS = re.findall(r"```(\w*)\n(.*?)```", README, flags=re.S)


#: the README's one line that puts `fiberlab` on PATH
ACTIVATE = ".venv/bin/activate"


def blocks(lang: str) -> list[str]:
    return [body for kind, body in BLOCKS if kind == lang]


def fiberlab_lines() -> list[list[str]]:
    out = []
    for body in blocks("sh"):
        for line in body.splitlines():
            tokens = shlex.split(line, comments=True)
            if tokens and tokens[0] == "fiberlab":
                out.append(tokens)
            elif tokens:
                assert tokens[0] in ("make", ".") and (tokens[0] == "make" or tokens == [".", ACTIVATE]), \
                    f"README sh line neither fiberlab, make nor the activation line: {line!r}"
    return out


def test_readme_has_the_blocks():
    assert len(blocks("python")) >= 1 and len(fiberlab_lines()) >= 10


@pytest.mark.parametrize("body", blocks("python"), ids=lambda b: b.splitlines()[0][:40])
def test_python_block_runs_as_written(body, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    exec(compile(body, "README.md", "exec"), {"__name__": "__readme__"})


def _command(tokens):
    """(click command, its path, the remaining arguments) of a fiberlab command line."""
    from typer.main import get_command

    from fiberlab import cli

    cmd, path, rest = get_command(cli.app), ["fiberlab"], tokens[1:]
    while hasattr(cmd, "commands") and rest and rest[0] in cmd.commands:
        cmd = cmd.commands[rest[0]]
        path.append(rest[0])
        rest = rest[1:]
    assert not hasattr(cmd, "commands"), f"{' '.join(tokens)}: no such subcommand"
    return cmd, " ".join(path), rest


@pytest.mark.parametrize("tokens", fiberlab_lines(), ids=lambda t: " ".join(t[1:3]))
def test_shell_line_parses(tokens):
    cmd, path, rest = _command(tokens)
    options = {o for p in cmd.params for o in p.opts + getattr(p, "secondary_opts", [])}
    for t in rest:
        if t.startswith("-") and not re.fullmatch(r"-\d.*", t):
            assert t.split("=")[0] in options, f"{path} has no option {t} (options: {sorted(options)})"
    ctx = cmd.make_context(path, list(rest))        # types and required options, as the real run
    ctx.close()


#: the README lines that run for real, with these options replaced (or added) to keep them tiny
CHEAP = {
    "simulate": {"--rays": "2e4"},
    "show": {},
    "model": {"--resolution": "100x50"},
    "models": {},
    "table": {},
    "compare": {},
    "suite run": {"--eta": "1.55", "--beta": "0.04", "--alpha-deg": "0", "--theta-i": "0.5", "--mu-a": "0",
                  "--rays": "2e4", "--scheduler": "serial", "--no-metrics": None},
    "suite status": {},
    "suite verify": {},
    "render": {"--spp": "1", "--res": "24x24", "--strands": "40", "--max-depth": "8"},
}
#: not run here (minutes each at any size, or covered elsewhere): sample-study, bench, suite report
SKIPPED = ("sample-study", "bench", "suite report")


def _cheap(tokens, overrides):
    out = list(tokens)
    for opt, value in overrides.items():
        if opt in out:
            i = out.index(opt)
            if value is not None:
                out[i + 1] = value
        else:
            out += [opt] if value is None else [opt, value]
    return out


def test_cheap_shell_lines_run(tmp_path):
    from fiberlab import cli

    ran = []
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        for tokens in fiberlab_lines():
            _, path, _ = _command(tokens)
            name = path.removeprefix("fiberlab ")
            if name.startswith(SKIPPED):
                continue
            if name == "render" and "--compare" in tokens:
                continue                        # four renders; tests/test_render.py runs the layout
            args = _cheap(tokens, CHEAP[name])[1:]
            code = cli.run(args)
            assert code == 0, f"README line failed: fiberlab {' '.join(args)}"
            ran.append(name)
    finally:
        os.chdir(cwd)
    assert {"simulate", "show", "model", "models", "table", "compare", "suite run", "suite status", "suite verify",
            "render"} <= set(ran)
    assert (tmp_path / "sim.zarr").is_dir() and (tmp_path / "cmp.png").stat().st_size > 10_000
    assert (tmp_path / "hair.png").exists() and (tmp_path / "model.png").exists()
    assert (tmp_path / "cmp.csv").read_text().startswith("model,lobe,rel_l1")
    # the Python block, in the tour's folder (its files exist now), twice in a row
    os.chdir(tmp_path)
    try:
        for _ in range(2):
            for body in blocks("python"):
                exec(compile(body, "README.md", "exec"), {"__name__": "__readme__"})
    finally:
        os.chdir(cwd)


def test_the_activation_line_puts_fiberlab_on_path():
    """After `make setup` (what `make demo` and `make test` run first), the README's one line."""
    import subprocess
    import sys

    venv = Path(sys.prefix)
    if not (ROOT / ACTIVATE).is_file() or venv.resolve() != (ROOT / ".venv").resolve():
        pytest.skip("not run from the project's .venv")
    r = subprocess.run(["bash", "-c", f". {ACTIVATE} && command -v fiberlab && fiberlab --version"], cwd=ROOT,
                       capture_output=True, text=True, timeout=120, env={"PATH": "/usr/bin:/bin", "HOME": os.environ.get("HOME", "/tmp")})
    assert r.returncode == 0, r.stderr
    assert r.stdout.splitlines()[0] == str(ROOT / ".venv" / "bin" / "fiberlab")


def test_layout_block_names_what_exists():
    layout = [body for kind, body in BLOCKS if kind == "" and "src/fiberlab/" in body]
    assert layout
    src = ROOT / "src" / "fiberlab"
    for line in layout[0].splitlines():
        for token in line.split():
            if token.endswith(".py"):
                assert (src / token).exists(), token
            elif token.endswith("/") and token not in ("src/fiberlab/",):
                assert (src / token).is_dir() or (ROOT / token).is_dir(), token
