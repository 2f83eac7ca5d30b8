"""Every CLI command against a table of bad inputs: each is one line ``error: ...`` on stderr, exit
code 2, no traceback, and nothing written (no new file, no partial output, every existing file
untouched). Validation must fail before any work, so every case is fast (in-process, through
typer's CliRunner isolation); a few cases also run in subprocesses through both
``python -m fiberlab.cli`` and the ``fiberlab`` console script, which must behave the same."""
from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import fiberlab as fl
from fiberlab import cli

# -- the workspace: inputs of every kind, and existing outputs that must survive ---------------------


def _suite_store(path: Path) -> Path:
    """A one-task suite store with the task marked done (fake data: nothing is simulated)."""
    from fiberlab.suite import grid as sg
    from fiberlab.suite import store as st

    g = sg.load_grid("paper").subset(eta=[1.55], beta=[0.05], alpha=[0.0], theta_i=[0.3], mu_a=[0.0])
    st.create_store(path, g, 1000)
    ds = st.open_store(path)
    arrays = {name: (np.ones([ds.sizes[d] for d in dims], dtype) if dims else np.array(1, dtype))
              for name, dims, dtype in st.VARIABLES}
    chunks = st.write_task(path, (0, 0, 0, 0), arrays)
    task = next(iter(g.tasks()))
    st.write_marker(path, "0-0-0-0", st.new_marker(task, "done", rays=1000, seed=1, seconds=0.1, chunks=chunks))
    return path


@pytest.fixture(scope="module")
def ws(tmp_path_factory):
    d = tmp_path_factory.mktemp("ws")
    sim = fl.simulate(fl.Fiber(beta=0.05, mu_a=[0.0, 0.25]), 0.3, rays=20_000, seed=1, resolution=(40, 10))
    fl.save(sim, d / "sim.zarr")
    fl.save(sim, d / "exists.zarr")
    img = sim.copy()
    img.attrs = {k: v for k, v in sim.attrs.items() if k != "kind"}
    img.attrs["model"] = "nonsep"
    fl.save(img, d / "model.zarr")
    _suite_store(d / "suite.zarr")
    shutil.copytree(d / "suite.zarr", d / "corrupt.zarr")
    (d / "corrupt.zarr" / "S" / "0.0.0.0.0.0.0.0").write_bytes(b"not a blosc chunk")
    (d / "empty_dir").mkdir()
    (d / "garbage.nc").write_bytes(b"this is not netcdf")
    (d / "garbage.hair").write_bytes(b"HAIRnonsense")
    (d / "exists.png").write_bytes(b"\x89PNG\r\n\x1a\n an existing picture")
    (d / "exists.fl2026").write_bytes(b"FLB2026\0 an existing C++ table")
    (d / "report_full").mkdir()
    (d / "report_full" / "index.html").write_text("an existing report")
    (d / "notadir").write_text("a file where a directory is expected")
    (d / "bad_grid.toml").write_text("beta = [-1.0]\n")
    (d / "bad_syntax.yaml").write_text("beta: [0.1,\n")
    (d / "empty_grid.toml").write_text("# nothing here\n")
    (d / "quoted_grid.toml").write_text('beta = "0.1"\n')
    (d / "unknown_key_grid.yaml").write_text("beta: [0.1]\nroughness: [0.2]\n")
    shutil.copytree(d / "suite.zarr", d / "no_zarray.zarr")
    (d / "no_zarray.zarr" / "S" / ".zarray").unlink()
    return d


def snapshot(root: Path) -> dict:
    """Every path under ``root`` with its size, mtime and (for files) content hash."""
    out = {}
    for p in sorted(root.rglob("*")):
        st = p.lstat()
        digest = hashlib.sha1(p.read_bytes()).hexdigest() if p.is_file() else "dir"
        out[str(p.relative_to(root))] = (st.st_size if p.is_file() else 0, st.st_mtime_ns, digest)
    return out


def invoke(args, cwd: Path) -> tuple[int, str, str]:
    """The CLI in-process (cli.run, the console script's body) under typer's CliRunner isolation."""
    from typer.testing import CliRunner

    old = os.getcwd()
    os.chdir(cwd)
    try:
        with CliRunner().isolation() as streams:
            code = cli.run(list(args))
            out, err = streams[0].getvalue().decode(), streams[1].getvalue().decode()
    finally:
        os.chdir(old)
    return code, out, err


def assert_one_line_error(code: int, err: str, args) -> None:
    text = err.strip()
    assert code == 2, f"{args}: exit code {code}, stderr:\n{err}"
    assert "Traceback" not in err, f"{args}:\n{err}"
    assert len(text.splitlines()) == 1, f"{args}: not one line:\n{err}"
    assert text.startswith("error: "), f"{args}: {text}"


# -- the table ------------------------------------------------------------------------------------
SIM = ["simulate", "--rays", "1000", "--resolution", "40x10"]
MODEL = ["model", "nonsep", "--resolution", "40x10"]
REPORT = ["suite", "report", "suite.zarr", "--fig7-samples", "100"]
RENDER = ["render", "--spp", "1", "--res", "8x8", "--strands", "10"]
SUITE_RUN = ["suite", "run", "--grid", "paper", "--eta", "1.55", "--beta", "0.05", "--alpha-deg", "0",
             "--theta-i", "0.3", "--mu-a", "0", "--rays", "1000", "--scheduler", "serial", "--no-metrics"]

CASES = {
    # the top level
    "unknown command": ["nosuchcommand"],
    "unknown top-level option": ["--frobnicate"],
    # simulate: numbers
    "simulate eta not a number": SIM + ["--eta", "abc", "-o", "new.zarr"],
    "simulate eta nan": SIM + ["--eta", "nan", "-o", "new.zarr"],
    "simulate eta inf": SIM + ["--eta", "inf", "-o", "new.zarr"],
    "simulate eta negative": SIM + ["--eta", "-1", "-o", "new.zarr"],
    "simulate beta negative": SIM + ["--beta", "-0.1", "-o", "new.zarr"],
    "simulate microfacets unknown": SIM + ["--microfacets", "phong", "-o", "new.zarr"],
    "simulate microfacets empty": SIM + ["--microfacets", "", "-o", "new.zarr"],
    "simulate beta nan": SIM + ["--beta", "nan", "-o", "new.zarr"],
    "simulate beta huge": SIM + ["--beta", "1e9", "-o", "new.zarr"],
    "simulate alpha out of range": SIM + ["--alpha-deg", "60", "-o", "new.zarr"],
    "simulate alpha nan": SIM + ["--alpha-deg", "nan", "-o", "new.zarr"],
    "simulate mu_a not numbers": SIM + ["--mu-a", "abc", "-o", "new.zarr"],
    "simulate mu_a negative": SIM + ["--mu-a", "0,-1", "-o", "new.zarr"],
    "simulate mu_a nan": SIM + ["--mu-a", "nan", "-o", "new.zarr"],
    "simulate mu_a empty": SIM + ["--mu-a", ",", "-o", "new.zarr"],
    "simulate mu_a repeated": SIM + ["--mu-a", "0,0", "-o", "new.zarr"],
    "simulate aspect zero": SIM + ["--aspect", "0", "-o", "new.zarr"],
    "simulate aspect negative": SIM + ["--aspect", "-0.5", "-o", "new.zarr"],
    "simulate aspect above one": SIM + ["--aspect", "1.2", "-o", "new.zarr"],
    "simulate aspect nan": SIM + ["--aspect", "nan", "-o", "new.zarr"],
    "simulate aspect not a number": SIM + ["--aspect", "flat", "-o", "new.zarr"],
    "simulate phi_i nan": SIM + ["--aspect", "0.7", "--phi-i", "nan", "-o", "new.zarr"],
    "simulate phi_i inf": SIM + ["--aspect", "0.7", "--phi-i", "inf", "-o", "new.zarr"],
    "simulate phi_i not an angle": SIM + ["--aspect", "0.7", "--phi-i", "sideways", "-o", "new.zarr"],
    "simulate mu_a repeated with png": SIM + ["--mu-a", "0.5,0.5", "-o", "new.zarr", "--png", "new.png"],
    "simulate theta_i out of range": SIM + ["--theta-i", "2", "-o", "new.zarr"],
    "simulate theta_i pi/2": SIM + ["--theta-i", "1.5707963267948966", "-o", "new.zarr"],
    "simulate theta_i nan": SIM + ["--theta-i", "nan", "-o", "new.zarr"],
    "simulate theta_i -inf": SIM + ["--theta-i", "-inf", "-o", "new.zarr"],
    "simulate rays zero": ["simulate", "--rays", "0", "-o", "new.zarr"],
    "simulate rays fractional": ["simulate", "--rays", "1.5", "-o", "new.zarr"],
    "simulate rays not a number": ["simulate", "--rays", "many", "-o", "new.zarr"],
    "simulate rays inf": ["simulate", "--rays", "inf", "-o", "new.zarr"],
    "simulate resolution syntax": SIM + ["--resolution", "40by10", "-o", "new.zarr"],
    "simulate resolution zero": SIM + ["--resolution", "0x10", "-o", "new.zarr"],
    "simulate resolution huge": SIM + ["--resolution", "100000x100000", "-o", "new.zarr"],
    "simulate seed negative": SIM + ["--seed", "-1", "-o", "new.zarr"],
    "simulate seed not an int": SIM + ["--seed", "1.5", "-o", "new.zarr"],
    "simulate unknown backend": SIM + ["--backend", "metal", "-o", "new.zarr"],
    "simulate unknown option": SIM + ["--frobnicate", "-o", "new.zarr"],
    # simulate: outputs
    "simulate no output": SIM,
    "simulate output bad suffix": SIM + ["-o", "o.txt"],
    "simulate output missing directory": SIM + ["-o", "nodir/new.zarr"],
    "simulate output under a file": SIM + ["-o", "notadir/new.zarr"],
    "simulate output exists": SIM + ["-o", "exists.zarr"],
    "simulate png bad suffix": SIM + ["-o", "new.zarr", "--png", "x.jpgg"],
    "simulate png exists": SIM + ["-o", "new.zarr", "--png", "exists.png"],
    "simulate png missing directory": SIM + ["-o", "new.zarr", "--png", "nodir/x.png"],
    "simulate png same as output": SIM + ["-o", "new.zarr", "--png", "new.zarr"],
    # show
    "show missing input": ["show", "missing.zarr", "-o", "new.png"],
    "show no input": ["show", "-o", "new.png"],
    "show garbage input": ["show", "garbage.nc", "-o", "new.png"],
    "show empty directory": ["show", "empty_dir", "-o", "new.png"],
    "show suite store": ["show", "suite.zarr", "-o", "new.png"],
    "show output bad suffix": ["show", "sim.zarr", "-o", "x.jpgg"],
    "show output missing directory": ["show", "sim.zarr", "-o", "nodir/x.png"],
    "show output exists": ["show", "sim.zarr", "-o", "exists.png"],
    "show mu_a not stored": ["show", "sim.zarr", "-o", "new.png", "--mu-a", "0.3"],
    "show mu_a nan": ["show", "sim.zarr", "-o", "new.png", "--mu-a", "nan"],
    "show gamma zero": ["show", "sim.zarr", "-o", "new.png", "--gamma", "0"],
    "show gamma negative": ["show", "sim.zarr", "-o", "new.png", "--gamma", "-1"],
    "show gamma nan": ["show", "sim.zarr", "-o", "new.png", "--gamma", "nan"],
    # model
    "model unknown name": ["model", "nosuchmodel", "-o", "new.zarr"],
    "model aspect zero": MODEL + ["--aspect", "0", "-o", "new.zarr"],
    "model aspect nan": MODEL + ["--aspect", "nan", "-o", "new.zarr"],
    "models unknown name": ["models", "nosuchmodel"],
    "table of another model": ["table", "nonsep", "-o", "new.nc"],
    "table aspect above one": ["table", "fiberlab2026", "--aspect", "1.5", "-o", "new.nc"],
    "table eta 1": ["table", "--eta", "1", "-o", "new.nc"],
    "table beta 0": ["table", "--beta", "0", "-o", "new.nc"],
    "table mu_a negative": ["table", "--mu-a", "-1", "-o", "new.nc"],
    "table bad suffix": ["table", "-o", "new.txt"],
    "table cpp bad suffix": ["table", "-o", "new.nc", "--cpp", "new.bin"],
    "table cpp existing": ["table", "-o", "new.nc", "--cpp", "exists.fl2026"],
    "table cpp two channels": ["table", "--mu-a", "0,1", "-o", "new.nc", "--cpp", "new.fl2026"],
    "table no output": ["table"],
    "model microfacets unknown": MODEL + ["--microfacets", "blinn", "-o", "new.zarr"],
    "model no name": ["model", "-o", "new.zarr"],
    "model phi_i nan": MODEL + ["--aspect", "0.7", "--phi-i", "nan", "-o", "new.zarr"],
    "model phi_i not an angle": MODEL + ["--phi-i", "sideways", "-o", "new.zarr"],
    "model nonsep eta 1": MODEL + ["--eta", "1.0", "-o", "new.zarr"],
    "model eta nan": MODEL + ["--eta", "nan", "-o", "new.zarr"],
    "model deon2011 beta 0": ["model", "deon2011", "--resolution", "40x10", "--beta", "0", "-o", "new.zarr"],
    "model theta_i out of range": MODEL + ["--theta-i", "1.6", "-o", "new.zarr"],
    "model alpha out of range": MODEL + ["--alpha-deg", "50", "-o", "new.zarr"],
    "model mu_a negative": MODEL + ["--mu-a", "-1", "-o", "new.zarr"],
    "model mu_a repeated": MODEL + ["--mu-a", "0,0.25,0", "-o", "new.zarr", "--png", "new.png"],
    "model chiang2016 beta 0": ["model", "chiang2016", "--resolution", "40x10", "--beta", "0", "-o", "new.zarr"],
    "model widths unknown": MODEL + ["--option", "widths=wide", "-o", "new.zarr"],
    "model widths for deon2011": ["model", "deon2011", "--option", "widths=printed", "-o", "new.zarr"],
    "model option without a value": MODEL + ["--option", "widths", "-o", "new.zarr"],
    "model option unknown": MODEL + ["--option", "colour=red", "-o", "new.zarr"],
    "model option twice": MODEL + ["-O", "n_nodes=40", "-O", "n_nodes=50", "-o", "new.zarr"],
    "model option not an integer": MODEL + ["-O", "n_nodes=4.5", "-o", "new.zarr"],
    "model option out of range": MODEL + ["-O", "max_order=1", "-o", "new.zarr"],
    "model option nan": MODEL + ["-O", "n_nodes=nan", "-o", "new.zarr"],
    "model sample option": MODEL + ["-O", "iterations=3", "-o", "new.zarr"],
    "model resolution zero": MODEL + ["--resolution", "1x0", "-o", "new.zarr"],
    "model output bad suffix": MODEL + ["-o", "m.txt"],
    "model output exists": MODEL + ["-o", "exists.zarr"],
    "model output missing directory": MODEL + ["-o", "nodir/m.zarr"],
    "model png bad suffix": MODEL + ["-o", "new.zarr", "--png", "m.jpgg"],
    # compare
    "compare unknown lobe": ["compare", "sim.zarr", "--lobes", "R,XX", "-o", "new.png"],
    "compare no lobes": ["compare", "sim.zarr", "--lobes", ",", "-o", "new.png"],
    "compare lobe twice": ["compare", "sim.zarr", "--lobes", "R,R", "-o", "new.png"],
    "compare unknown model": ["compare", "sim.zarr", "--models", "nonsep,foo", "-o", "new.png"],
    "compare no models": ["compare", "sim.zarr", "--models", "", "-o", "new.png"],
    "compare mu_a not stored": ["compare", "sim.zarr", "--mu-a", "0.3", "-o", "new.png"],
    "compare mu_a inf": ["compare", "sim.zarr", "--mu-a", "inf", "-o", "new.png"],
    "compare output bad suffix": ["compare", "sim.zarr", "-o", "cmp.jpgg"],
    "compare output exists": ["compare", "sim.zarr", "-o", "exists.png"],
    "compare output missing directory": ["compare", "sim.zarr", "-o", "nodir/cmp.png"],
    "compare missing input": ["compare", "missing.zarr", "-o", "new.png"],
    "compare model image (wrong kind)": ["compare", "model.zarr", "-o", "new.png"],
    "compare suite store (wrong kind)": ["compare", "suite.zarr", "-o", "new.png"],
    "compare garbage input": ["compare", "garbage.nc", "-o", "new.png"],
    "compare model twice": ["compare", "sim.zarr", "--models", "nonsep,nonsep", "-o", "new.png"],
    "compare table bad suffix": ["compare", "sim.zarr", "-o", "new.png", "--table", "t.xlsx"],
    "compare table exists": ["compare", "sim.zarr", "-o", "new.png", "--table", "exists.png"],
    "compare table is the picture": ["compare", "sim.zarr", "-o", "new.png", "--table", "new.png"],
    "compare table missing directory": ["compare", "sim.zarr", "-o", "new.png", "--table", "nodir/t.csv"],
    # sample-study
    "sample-study output bad suffix": ["sample-study", "-o", "fig6.jpgg"],
    "sample-study output missing directory": ["sample-study", "-o", "nodir/fig6.png"],
    "sample-study output exists": ["sample-study", "-o", "exists.png"],
    "sample-study samples zero": ["sample-study", "-o", "new.png", "--samples", "0"],
    "sample-study samples not a number": ["sample-study", "-o", "new.png", "--samples", "lots"],
    "sample-study convergence samples negative": ["sample-study", "-o", "new.png", "--convergence-samples", "-5"],
    "sample-study cap zero": ["sample-study", "-o", "new.png", "--cap", "0"],
    "sample-study cap huge": ["sample-study", "-o", "new.png", "--cap", "100000"],
    # render
    "render output bad suffix": RENDER + ["-o", "hair.jpg"],
    "render aspect zero": RENDER + ["--model", "fiberlab2026", "--aspect", "0", "-o", "new.png"],
    "render aspect nan": RENDER + ["--model", "fiberlab2026", "--aspect", "nan", "-o", "new.png"],
    "render round model on ellipses": RENDER + ["--model", "nonsep", "--aspect", "0.7", "-o", "new.png"],
    "render compare column aspect not a number": RENDER + ["--compare", "--models", "fiberlab2026@flat", "-o", "new.png"],
    "render compare round column on ellipses": RENDER + ["--compare", "--models", "nonsep@0.6", "-o", "new.png"],
    "render compare column aspect above one": RENDER + ["--compare", "--models", "fiberlab2026@1.5", "-o", "new.png"],
    "render output missing directory": RENDER + ["-o", "nodir/hair.png"],
    "render output exists": RENDER + ["-o", "exists.png"],
    "render no output": RENDER,
    "render unknown scene": RENDER + ["--scene", "bald", "-o", "new.png"],
    "render unknown model": RENDER + ["--model", "kajiya", "-o", "new.png"],
    "render unknown light": RENDER + ["--light", "sun", "-o", "new.png"],
    "render light twice": RENDER + ["--light", "env+env", "-o", "new.png"],
    "render spp zero": ["render", "--spp", "0", "-o", "new.png"],
    "render res syntax": ["render", "--res", "8by8", "-o", "new.png"],
    "render res zero": ["render", "--res", "0x8", "-o", "new.png"],
    "render strands zero": RENDER + ["--strands", "0", "-o", "new.png"],
    "render max depth zero": RENDER + ["--max-depth", "0", "-o", "new.png"],
    "render seed negative": RENDER + ["--seed", "-3", "-o", "new.png"],
    "render eta 1": RENDER + ["--eta", "1.0", "-o", "new.png"],
    "render beta zero": RENDER + ["--beta", "0", "-o", "new.png"],
    "render beta nan": RENDER + ["--beta", "nan", "-o", "new.png"],
    "render alpha out of range": RENDER + ["--alpha-deg", "50", "-o", "new.png"],
    "render eumelanin negative": RENDER + ["--eumelanin", "-1", "-o", "new.png"],
    "render sigma_a not numbers": RENDER + ["--sigma-a", "a,b,c", "-o", "new.png"],
    "render sigma_a two values": RENDER + ["--sigma-a", "1,2", "-o", "new.png"],
    "render widths unknown": RENDER + ["--option", "widths=wide", "-o", "new.png"],
    "render iterations zero": RENDER + ["--option", "iterations=0", "-o", "new.png"],
    "render option the plugin does not take": RENDER + ["--option", "azimuthal=quadrature", "-o", "new.png"],
    "render option for hair": RENDER + ["--model", "chiang2016", "--option", "bessel=pbrt", "-o", "new.png"],
    "render hair beta 0": RENDER + ["--model", "chiang2016", "--beta", "0", "-o", "new.png"],
    "render old model name": RENDER + ["--model", "chiang", "-o", "new.png"],
    "render compare option no column takes": RENDER + ["--compare", "--option", "energy_compensation=true",
                                                       "-o", "new.png"],
    "render exposure nan": RENDER + ["--exposure", "nan", "-o", "new.png"],
    "render unknown curve": RENDER + ["--curve", "bezier", "-o", "new.png"],
    "render microfacets unknown": RENDER + ["--microfacets", "phong", "-o", "new.png"],
    "render ggx for nonsep": RENDER + ["--microfacets", "ggx", "-o", "new.png"],
    "render compare ggx for deon2011": RENDER + ["--compare", "--microfacets", "ggx", "-o", "new.png"],
    "render hair missing": RENDER + ["--hair", "missing.hair", "-o", "new.png"],
    "render hair garbage": RENDER + ["--hair", "garbage.hair", "-o", "new.png"],
    "render hair up axis": RENDER + ["--hair", "garbage.hair", "--hair-up", "x", "-o", "new.png"],
    "render hair radius negative": RENDER + ["--hair", "garbage.hair", "--hair-radius", "-1", "-o", "new.png"],
    "render compare exr": RENDER + ["--compare", "-o", "fig8.exr"],
    "render compare unknown model": RENDER + ["--compare", "--models", "nonsep,foo", "-o", "new.png"],
    "render compare unknown light": RENDER + ["--compare", "--lights", "env,sun", "-o", "new.png"],
    # bench
    "bench unknown benchmark": ["bench", "everything"],
    "bench rays zero": ["bench", "simulate", "--rays", "0"],
    "bench rays not a number": ["bench", "simulate", "--rays", "lots"],
    "bench rays huge power": ["bench", "simulate", "--rays", "2**99"],
    "bench rays negative": ["bench", "simulate", "--rays", "-5"],
    # suite run
    "suite run missing grid file": ["suite", "run", "--grid", "missing.toml", "--store", "new.zarr"],
    "suite run bad grid values": ["suite", "run", "--grid", "bad_grid.toml", "--store", "new.zarr"],
    "suite run bad grid syntax": ["suite", "run", "--grid", "bad_syntax.yaml", "--store", "new.zarr"],
    "suite run no store": ["suite", "run", "--grid", "paper"],
    "suite run microfacets unknown": SUITE_RUN + ["--microfacets", "cook", "--store", "new.zarr"],
    "suite run unknown named grid": ["suite", "run", "--grid", "nosuchgrid", "--store", "new.zarr"],
    "suite run aspect zero": SUITE_RUN + ["--aspect", "0", "--store", "new.zarr"],
    "suite run aspect above one": SUITE_RUN + ["--aspect", "0.7,1.2", "--store", "new.zarr"],
    "suite run aspect nan": SUITE_RUN + ["--aspect", "nan", "--store", "new.zarr"],
    "suite run phi_i nan": SUITE_RUN + ["--phi-i", "nan", "--store", "new.zarr"],
    "suite run phi_i not an angle": SUITE_RUN + ["--phi-i", "0,sideways", "--store", "new.zarr"],
    "suite run phi_i empty": SUITE_RUN + ["--phi-i", ",", "--store", "new.zarr"],
    "suite run store is a simulation": SUITE_RUN + ["--store", "sim.zarr"],
    "suite run store of another grid": SUITE_RUN[:7] + ["0.5"] + SUITE_RUN[8:] + ["--store", "suite.zarr"],
    "suite run store missing directory": SUITE_RUN + ["--store", "nodir/s.zarr"],
    "suite run store is an empty folder": SUITE_RUN + ["--store", "empty_dir"],
    "suite run rays zero": SUITE_RUN[:-5] + ["--rays", "0", "--scheduler", "serial", "--store", "new.zarr"],
    "suite run eta not numbers": ["suite", "run", "--eta", "abc", "--store", "new.zarr"],
    "suite run beta negative": ["suite", "run", "--beta", "-1", "--store", "new.zarr"],
    "suite run theta_i out of range": ["suite", "run", "--theta-i", "2", "--store", "new.zarr"],
    "suite run mu_a nan": ["suite", "run", "--mu-a", "nan", "--store", "new.zarr"],
    "suite run workers zero": ["suite", "run", "--workers", "0", "--store", "new.zarr"],
    "suite run drjit threads zero": ["suite", "run", "--drjit-threads", "0", "--store", "new.zarr"],
    "suite run bad scheduler": ["suite", "run", "--scheduler", "localhost:8786", "--store", "new.zarr"],
    "suite run max supersample zero": ["suite", "run", "--max-supersample", "0", "--store", "new.zarr"],
    "suite run metrics mu_a not numbers": ["suite", "run", "--metrics-mu-a", "abc", "--store", "new.zarr"],
    "suite run empty grid file": ["suite", "run", "--grid", "empty_grid.toml", "--store", "new.zarr"],
    "suite run quoted number in grid file": ["suite", "run", "--grid", "quoted_grid.toml", "--store", "new.zarr"],
    "suite run unknown key in grid file": ["suite", "run", "--grid", "unknown_key_grid.yaml", "--store", "new.zarr"],
    "suite run unreachable scheduler": SUITE_RUN[:-3] + ["--scheduler", "tcp://127.0.0.1:9", "--store", "new.zarr"],
    "suite run damaged store": SUITE_RUN + ["--store", "corrupt.zarr"],
    "suite run damaged metadata even with repair": SUITE_RUN + ["--store", "no_zarray.zarr", "--repair"],
    # suite verify
    "suite verify missing store": ["suite", "verify", "missing.zarr"],
    "suite verify no store": ["suite", "verify"],
    "suite verify simulation store": ["suite", "verify", "sim.zarr"],
    "suite verify empty folder": ["suite", "verify", "empty_dir"],
    # suite status
    "suite status missing store": ["suite", "status", "missing.zarr"],
    "suite status no store": ["suite", "status"],
    "suite status simulation store": ["suite", "status", "sim.zarr"],
    "suite status empty folder": ["suite", "status", "empty_dir"],
    "suite status a file": ["suite", "status", "garbage.nc"],
    # suite report
    "suite report missing store": ["suite", "report", "missing.zarr", "-o", "rep"],
    "suite report simulation store": ["suite", "report", "sim.zarr", "-o", "rep"],
    "suite report empty folder": ["suite", "report", "empty_dir", "-o", "rep"],
    "suite report corrupt chunk": ["suite", "report", "corrupt.zarr", "-o", "rep", "--fig7-samples", "100"],
    "suite report damaged metadata": ["suite", "report", "no_zarray.zarr", "-o", "rep", "--fig7-samples", "100"],
    "suite report output exists": REPORT + ["-o", "report_full"],
    "suite report output is a file": REPORT + ["-o", "exists.png"],
    "suite report output missing directory": REPORT + ["-o", "nodir/rep"],
    "suite report output under a file": REPORT + ["-o", "notadir/rep"],
    "suite report no output": REPORT,
    "suite report fig7 samples zero": ["suite", "report", "suite.zarr", "-o", "rep", "--fig7-samples", "0"],
}

try:
    import drjit as _dr

    HAS_CUDA = bool(_dr.has_backend(_dr.JitBackend.CUDA))
except Exception:  # pragma: no cover
    HAS_CUDA = True
if not HAS_CUDA:
    CASES["simulate backend cuda without a GPU"] = SIM + ["--backend", "cuda", "-o", "new.zarr"]
if os.geteuid() != 0:       # root may write anywhere: an unwritable directory cannot be made
    CASES["simulate output unwritable directory"] = SIM + ["-o", "ro/new.zarr"]
    CASES["show output unwritable directory"] = ["show", "sim.zarr", "-o", "ro/x.png"]


@pytest.fixture(scope="module")
def ro(ws):
    d = ws / "ro"
    d.mkdir(exist_ok=True)
    d.chmod(0o555)
    yield d
    d.chmod(0o755)


@pytest.mark.parametrize("args", list(CASES.values()), ids=list(CASES))
def test_bad_input_is_one_line_and_writes_nothing(args, ws, ro):
    before = snapshot(ws)
    code, out, err = invoke(args, ws)
    assert_one_line_error(code, err, args)
    assert snapshot(ws) == before, f"{args}: files changed or left behind"


def test_the_table_covers_every_command():
    commands = {a[0] if a[0] != "suite" else " ".join(a[:2]) for a in CASES.values() if a}
    from typer.main import get_command

    group = get_command(cli.app)
    every = set(group.commands) - {"suite"} | {f"suite {c}" for c in group.commands["suite"].commands}
    assert every <= commands, every - commands


def test_errors_name_the_problem(ws):
    """A few messages in full: the right model, the whole bad value, the available values."""
    _, _, err = invoke(MODEL + ["--eta", "1.0", "-o", "new.zarr"], ws)
    assert "nonsep needs eta > 1" in err and "deon2011" not in err
    _, _, err = invoke(["show", "sim.zarr", "-o", "new.png", "--mu-a", "0.3"], ws)
    assert "available: 0, 0.25" in err
    _, _, err = invoke(SIM + ["-o", "nodir/new.zarr"], ws)
    assert "directory nodir does not exist" in err
    _, _, err = invoke(SIM + ["-o", "exists.zarr"], ws)
    assert "exists" in err and "--overwrite" in err
    _, _, err = invoke(["suite", "status", "sim.zarr"], ws)
    assert "not a fiberlab suite store" in err
    _, _, err = invoke(["suite", "report", "corrupt.zarr", "-o", "rep", "--fig7-samples", "100"], ws)
    assert "corrupt.zarr" in err and "damaged chunks (first: 0-0-0-0, S)" in err and "--repair" in err
    _, _, err = invoke(SIM + ["--mu-a", "0,0.25,0", "-o", "new.zarr"], ws)
    assert "0 is given twice" in err
    with pytest.raises(fl.FiberlabError, match="got 'abc'"):
        fl.Fiber(mu_a="abc")


def test_mu_a_is_an_exact_match(ws):
    """--mu-a picks the stored value itself (within 1e-9 relative), never the nearest one."""
    code, _, err = invoke(["show", "sim.zarr", "-o", "mu.png", "--mu-a", str(0.25 * (1 + 1e-12))], ws)
    try:
        assert code == 0, err
        assert (ws / "mu.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    finally:
        (ws / "mu.png").unlink(missing_ok=True)
    code, _, err = invoke(["show", "sim.zarr", "-o", "mu.png", "--mu-a", "0.2500001"], ws)
    assert code == 2 and "not in the data" in err and not (ws / "mu.png").exists()


def test_overwrite_replaces_and_a_refusal_leaves_the_bytes(ws, tmp_path):
    target = tmp_path / "o.png"
    target.write_bytes(b"old")
    os.utime(target, ns=(1_000_000_000, 1_000_000_000))
    code, _, err = invoke(["show", str(ws / "sim.zarr"), "-o", str(target)], ws)
    assert code == 2 and target.read_bytes() == b"old" and target.stat().st_mtime_ns == 1_000_000_000
    code, _, err = invoke(["show", str(ws / "sim.zarr"), "-o", str(target), "--overwrite"], ws)
    assert code == 0, err
    assert target.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o.png"]        # no temporary sibling left


def test_a_real_bug_still_shows_its_traceback(monkeypatch, ws):
    """Only FiberlabError (and typer's usage errors) become exit 2; anything else propagates."""
    import fiberlab.analysis.figures as figures

    def broken(*a, **k):
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr(figures, "show", broken)
    with pytest.raises(ZeroDivisionError):
        invoke(["show", "sim.zarr", "-o", "bug.png"], ws)


# -- the same through real processes: python -m fiberlab.cli and the console script ------------------
SUBPROCESS_CASES = [
    ["simulate", "--eta", "nan", "-o", "new.zarr"],
    ["show", "sim.zarr", "-o", "x.jpgg"],
    ["suite", "status", "sim.zarr"],
    ["compare", "sim.zarr", "--lobes", "R,XX", "-o", "new.png"],
]


def _entry_point() -> str:
    exe = Path(sys.executable).with_name("fiberlab")
    if not exe.exists():
        found = shutil.which("fiberlab")
        if found is None:
            pytest.skip("the fiberlab console script is not installed")
        exe = Path(found)
    return str(exe)


@pytest.mark.parametrize("args", SUBPROCESS_CASES, ids=[" ".join(a[:2]) for a in SUBPROCESS_CASES])
def test_module_and_console_script_agree(args, ws):
    before = snapshot(ws)
    results = []
    for prefix in ([sys.executable, "-m", "fiberlab.cli"], [_entry_point()]):
        r = subprocess.run(prefix + args, capture_output=True, text=True, cwd=ws, timeout=120)
        assert_one_line_error(r.returncode, r.stderr, prefix + args)
        results.append((r.returncode, r.stdout, r.stderr))
    assert results[0] == results[1]
    assert results[0] == invoke(args, ws)
    assert snapshot(ws) == before


def test_version_and_help_in_both_ways():
    for prefix in ([sys.executable, "-m", "fiberlab.cli"], [_entry_point()]):
        r = subprocess.run(prefix + ["--version"], capture_output=True, text=True, timeout=120)
        assert r.returncode == 0 and r.stdout.strip() == f"fiberlab {fl.__version__}"
    code, out, _ = invoke(["--version"], Path.cwd())
    assert code == 0 and out.strip() == f"fiberlab {fl.__version__}"


def test_every_option_has_help_and_completion_is_on():
    from typer.main import get_command

    group = get_command(cli.app)
    missing = []

    def walk(cmd, path):
        for p in cmd.params:
            if getattr(p, "param_type_name", "") == "option" and not (getattr(p, "help", None) or "").strip():
                missing.append(f"{path} {p.opts[0]}")
            if getattr(p, "param_type_name", "") == "argument" and not (getattr(p, "help", None) or "").strip():
                missing.append(f"{path} {p.name}")
        for name, sub in getattr(cmd, "commands", {}).items():
            walk(sub, f"{path} {name}")

    walk(group, "fiberlab")
    assert not missing, missing
    assert any("--install-completion" in p.opts for p in group.params)


# -- fl.save: no silent overwrite, no created directories, atomic -----------------------------------
def test_save_refuses_an_existing_store_and_leaves_it(ws, tmp_path):
    sim = fl.load(ws / "sim.zarr")
    target = tmp_path / "s.zarr"
    fl.save(sim, target)
    before = snapshot(tmp_path)
    with pytest.raises(fl.FiberlabError, match="exists"):
        fl.save(sim, target)
    assert snapshot(tmp_path) == before
    fl.save(sim.isel(mu_a=[0]), target, overwrite=True)
    assert fl.load(target).sizes["mu_a"] == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.zarr"]
    with pytest.raises(fl.FiberlabError, match="does not exist"):
        fl.save(sim, tmp_path / "nodir" / "s.zarr")
    assert not (tmp_path / "nodir").exists()


def test_an_interrupted_save_leaves_the_old_store(ws, tmp_path, monkeypatch):
    import xarray as xr

    sim = fl.load(ws / "sim.zarr")
    target = tmp_path / "s.nc"
    fl.save(sim, target)
    before = snapshot(tmp_path)

    def interrupted(self, path, *a, **k):
        Path(path).write_bytes(b"half a file")
        raise KeyboardInterrupt

    monkeypatch.setattr(xr.Dataset, "to_netcdf", interrupted)
    with pytest.raises(KeyboardInterrupt):
        fl.save(sim, target, overwrite=True)
    assert snapshot(tmp_path) == before                       # the old file, and no temporary left


def test_report_failure_leaves_no_folder_and_an_old_report_stays(ws, tmp_path):
    old = tmp_path / "rep"
    old.mkdir()
    (old / "index.html").write_text("old report")
    before = snapshot(tmp_path)
    code, _, err = invoke(["suite", "report", str(ws / "corrupt.zarr"), "-o", str(old), "--overwrite",
                           "--fig7-samples", "100"], ws)
    assert_one_line_error(code, err, "report --overwrite on a corrupt store")
    assert snapshot(tmp_path) == before
    code, _, err = invoke(["suite", "report", str(ws / "corrupt.zarr"), "-o", str(tmp_path / "new"),
                           "--fig7-samples", "100"], ws)
    assert code == 2 and not (tmp_path / "new").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rep"]


@pytest.mark.parametrize("args", [SIM + ["-o", "ro/new.zarr"], ["show", "sim.zarr", "-o", "ro/x.png"],
                                  RENDER + ["-o", "ro/x.png"], REPORT + ["-o", "ro/rep"],
                                  ["sample-study", "-o", "ro/f.png"]], ids=lambda a: a[0] + " " + a[1])
def test_unwritable_directory_even_as_root(args, ws, monkeypatch):
    """An unwritable output directory (simulated: root may write anywhere) is one line, nothing written."""
    import fiberlab.outputs as outputs

    (ws / "ro").mkdir(exist_ok=True)
    real = os.access
    monkeypatch.setattr(outputs.os, "access",
                        lambda p, mode: False if Path(p).name == "ro" and mode & os.W_OK else real(p, mode))
    before = snapshot(ws)
    code, _, err = invoke(args, ws)
    assert_one_line_error(code, err, args)
    assert "not writable" in err
    assert snapshot(ws) == before


# -- the Python API: bad arguments of the public functions are one-line FiberlabErrors -------------
API_CASES = {
    "models.get unknown option": lambda ws: fl.models.get("nonsep", fl.Fiber(), nnodes=5),
    "models.get name not a string": lambda ws: fl.models.get(3, fl.Fiber()),
    "models.get chiang2016 smooth": lambda ws: fl.models.get("chiang2016", fl.Fiber(beta=0.0)),
    "save a dict": lambda ws: fl.save({}, ws / "new.zarr"),
    "save to a number": lambda ws: fl.save(fl.load(ws / "sim.zarr"), 42),
    "load a number": lambda ws: fl.load(42),
    "load None": lambda ws: fl.load(None),
    "load a damaged store": lambda ws: fl.load(ws / "damaged_sim.zarr"),
    "simulate repeated mu_a": lambda ws: fl.simulate(fl.Fiber(mu_a=[0, 0]), 0.5, rays=100),
    "simulate repeated mu_a override": lambda ws: fl.simulate(fl.Fiber(), 0.5, rays=100, mu_a=[1, 2, 1]),
    "image repeated mu_a": lambda ws: fl.models.get("nonsep", fl.Fiber(mu_a=(0, 0, 0))).image(0.5, resolution=(8, 4)),
    "metrics not a dataset": lambda ws: fl.metrics(42),
    "metrics unknown model": lambda ws: fl.metrics(fl.load(ws / "sim.zarr"), models=["kajiya"]),
}


@pytest.mark.parametrize("call", list(API_CASES.values()), ids=list(API_CASES))
def test_python_api_bad_arguments_raise_one_line_fiberlab_errors(call, ws):
    if not (ws / "damaged_sim.zarr").exists():
        shutil.copytree(ws / "sim.zarr", ws / "damaged_sim.zarr")
        next((ws / "damaged_sim.zarr" / "S").glob("[0-9]*")).unlink()
    with pytest.raises(fl.FiberlabError) as e:
        call(ws)
    assert len(str(e.value).splitlines()) == 1 and str(e.value).strip(), str(e.value)


def test_an_rgb_fiber_of_equal_channels_still_renders_and_evaluates():
    """Negative control of the repeated-mu_a rule: only a result indexed by mu_a needs distinct values."""
    m = fl.models.get("nonsep", fl.Fiber(beta=0.2, mu_a=(0.0, 0.0, 0.0)))
    F = m.Float
    wi = (F(0.3), F(0.954), F(0.0))
    wo = (F(-0.2), F(-0.843), F(0.5))
    vals = [np.asarray(v) for v in m.eval(wi, wo)]
    assert len(vals) == 3 and all(np.isfinite(v).all() and (v > 0).all() for v in vals)
    assert vals[0].tolist() == vals[1].tolist() == vals[2].tolist()


#: a bad argument of each command, and the heavy modules its error must not wait for
FAST_ERRORS = {
    "simulate": ["simulate", "--eta", "-1", "-o", "x.zarr"],
    "model": ["model", "nonsep", "--eta", "-1", "-o", "x.zarr"],
    "show": ["show", "nothere.zarr", "-o", "x.png"],
    "compare": ["compare", "nothere.zarr", "-o", "x.png"],
    "sample-study": ["sample-study", "--samples", "0", "-o", "x.png"],
    "bench": ["bench", "everything"],
    "suite run": ["suite", "run", "--beta", "-1", "--store", "s.zarr"],
    "suite status": ["suite", "status", "nothere.zarr"],
    "suite verify": ["suite", "verify", "nothere.zarr"],
    "suite report": ["suite", "report", "nothere.zarr", "-o", "rep"],
}
HEAVY = ("xarray", "pandas", "matplotlib", "mitsuba", "dask", "distributed", "zarr")


@pytest.mark.parametrize("args", list(FAST_ERRORS.values()), ids=list(FAST_ERRORS))
def test_a_bad_argument_is_refused_before_the_heavy_imports(args, tmp_path):
    """The one-line error of a command that has done no work comes before xarray, matplotlib,
    Mitsuba or Dask are imported (a fifth of a second to a second each on this machine, and
    several seconds under load): its cost is Python, typer and Dr.Jit's start."""
    code = ("import sys, contextlib, io\nfrom fiberlab import cli\n"
            "with contextlib.redirect_stderr(io.StringIO()): rc = cli.run(sys.argv[1:])\n"
            f"print(rc, [m for m in {HEAVY!r} if m in sys.modules])")
    r = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert r.stdout.split(None, 1) == ["2", "[]\n"], (args, r.stdout, r.stderr)
