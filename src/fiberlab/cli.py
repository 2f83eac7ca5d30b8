"""The ``fiberlab`` command line (typer). Angles in degrees where the field uses degrees (--alpha-deg),
radians otherwise (--theta-i), as in the Python API.

Every command checks all of its inputs and outputs before it starts working (README "Outputs": no
directory is created, an existing output is replaced only with --overwrite, every write is atomic).
:func:`main` turns a :class:`FiberlabError` (and typer's own usage errors) into one line
``error: ...`` on stderr and exit code 2; any other exception is a bug and keeps its traceback.
"""
from __future__ import annotations

import functools
import math
import re
import sys
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console

from . import backend as _backend  # noqa: F401  (libLLVM selection before Dr.Jit loads)
from .errors import FiberlabError
from .outputs import FIGURE_SUFFIXES, STORE_SUFFIXES, TABLE_SUFFIXES, check_distinct, check_output
from .progress import callback, console, progress_bar
from .version import __version__

HELP = ("fiberlab: light scattering from fibers — simulate, model, compare, sample, render, validate.\n\n"
        "Outputs: the directory of an output must exist (none is created); an existing output is replaced "
        "only with --overwrite; every write is atomic. Bad input is one line 'error: ...' with exit code 2.")
app = typer.Typer(add_completion=True, no_args_is_help=True, help=HELP)

MICROFACETS_HELP = "microfacet distribution of the fiber surface: beckmann (the paper's) or ggx"
OVERWRITE_HELP = ("replace existing outputs (without it an existing output is an error and stays untouched; "
                  "output directories are never created)")


def _version(value: bool) -> None:
    if value:
        typer.echo(f"fiberlab {__version__}")
        raise typer.Exit(0)


@app.callback()
def _root(version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                       help="print the version (fiberlab X.Y.Z) and exit")):
    """fiberlab: light scattering from fibers — simulate, model, compare, sample, render, validate.

    Outputs: the directory of an output must exist (none is created); an existing output is replaced
    only with --overwrite; every write is atomic. Bad input is one line 'error: ...' with exit code 2.
    """


# -- parsing and checking the inputs ------------------------------------------------------------------
def parse_floats(text: str, name: str) -> list[float]:
    try:
        vals = [float(x) for x in str(text).replace(";", ",").split(",") if x.strip()]
    except ValueError:
        raise FiberlabError(f"{name}: expected comma-separated numbers, got {text!r}") from None
    if not vals:
        raise FiberlabError(f"{name}: expected at least one number")
    bad = [v for v in vals if not math.isfinite(v)]
    if bad:
        raise FiberlabError(f"{name}: values must be finite, got {bad[0]}")
    return vals


def parse_resolution(text: str) -> tuple[int, int]:
    from .fiber import check_resolution

    try:
        a, b = str(text).lower().split("x")
        res = int(a), int(b)
    except ValueError:
        raise FiberlabError(f"--resolution: expected N_PHIxN_THETA such as 400x100, got {text!r}") from None
    try:
        return check_resolution(res)
    except FiberlabError as e:
        raise FiberlabError(f"--resolution: {e}") from None


def parse_count(text: str, name: str) -> int:
    try:
        v = float(text)
    except ValueError:
        raise FiberlabError(f"{name}: expected a number such as 1e7, got {text!r}") from None
    if not math.isfinite(v) or v < 1 or v != int(v):
        raise FiberlabError(f"{name}: expected a positive whole number, got {text!r}")
    return int(v)


def finite(value: float, name: str, *, lo: float | None = None, hi: float | None = None,
           lo_open: bool = False) -> float:
    """A float option that must be finite (typer accepts 'nan' and 'inf') and within bounds."""
    if not math.isfinite(value):
        raise FiberlabError(f"{name} must be a finite number, got {value}")
    if lo is not None and (value < lo or (lo_open and value == lo)):
        raise FiberlabError(f"{name} must be {'>' if lo_open else '>='} {lo:g}, got {value:g}")
    if hi is not None and value > hi:
        raise FiberlabError(f"{name} must be <= {hi:g}, got {value:g}")
    return value


def positive_int(value: Optional[int], name: str, hi: int | None = None) -> Optional[int]:
    if value is not None and (value < 1 or (hi is not None and value > hi)):
        raise FiberlabError(f"{name} must be between 1 and {hi}, got {value}" if hi else f"{name} must be >= 1, got {value}")
    return value


def check_seed(seed: int) -> int:
    if not 0 <= seed < 2 ** 63:
        raise FiberlabError(f"--seed must be a non-negative integer below 2^63, got {seed}")
    return seed


def theta(value: float, name: str = "--theta-i") -> float:
    from .fiber import check_theta

    return check_theta(name.lstrip("-").replace("-", "_"), value)


ASPECT_HELP = ("minor / major axis of the fiber's cross-section, 0 < aspect <= 1 (1 = round; the round models "
               "ignore it, fiberlab2026 models the twisting fiber: docs/elliptical.md)")


def fiber_from(eta: float, beta: float, alpha_deg: float, mu_a: str, microfacets: str = "beckmann",
               aspect: float = 1.0):
    from .fiber import Fiber, check_aspect, deg

    finite(alpha_deg, "--alpha-deg")
    if abs(alpha_deg) >= 45:
        raise FiberlabError(f"--alpha-deg (scale tilt, degrees) must satisfy |alpha| < 45, got {alpha_deg:g}")
    return Fiber(eta=finite(eta, "--eta"), beta=finite(beta, "--beta"), alpha=deg(alpha_deg),
                 mu_a=parse_floats(mu_a, "--mu-a"), microfacets=microfacets_option(microfacets),
                 aspect=check_aspect(aspect, "--aspect"))


def phi_i_option(text: str):
    """``--phi-i``: radians from the major axis, or "uniform"."""
    from .fiber import check_phi_i

    try:
        value = float(text)
    except ValueError:
        value = text                        # "uniform", or check_phi_i's error
    return check_phi_i(value, "--phi-i")


def microfacets_option(text: str) -> str:
    """``--microfacets`` as a distribution name (fiberlab.microfacets.DISTRIBUTIONS)."""
    from .microfacets import check_distribution

    try:
        return check_distribution(text)
    except FiberlabError as e:
        raise FiberlabError(f"--{e}") from None


def _peek_kind(file: Path) -> Optional[str]:
    """The ``kind`` attribute of a Zarr directory without loading it (None if there is none)."""
    import json

    try:
        return json.loads((Path(file) / ".zattrs").read_text()).get("kind")
    except (OSError, ValueError, AttributeError):
        return None


def existing_input(file: Path, what: str = "file or directory") -> Path:
    """``file`` as a Path if it exists (a FiberlabError otherwise), checked before a command
    imports what reads it."""
    if not Path(file).exists():
        raise FiberlabError(f"{file}: no such {what}")
    return Path(file)


def input_dataset(file: Path, kind: str | None = None, command: str = ""):
    """A simulation or model image given on the command line, loaded (FiberlabError if missing,
    unreadable, or of another kind: a suite store is refused before it is read)."""
    from . import io

    existing_input(file)
    peek = _peek_kind(file) if Path(file).is_dir() else None
    if peek == "fiberlab-suite":
        raise FiberlabError(f"{file}: a suite store, not a simulation or model image (use `fiberlab suite report`)")
    ds = io.load(file)
    found = ds.attrs.get("kind", "model image" if "model" in ds.attrs else None)
    if kind is not None and found != kind:
        raise FiberlabError(f"{file}: not a {kind} ({found or 'no fiberlab kind'}); {command} needs the output of "
                            "`fiberlab simulate`")
    if found not in ("simulation", "model image") or "S" not in ds \
            or not {"lobe", "theta_o", "phi"} <= set(ds["S"].dims) <= {"lobe", "mu_a", "theta_o", "phi"}:
        raise FiberlabError(f"{file}: not a fiberlab simulation or model image")
    return ds


def check_mu_a(ds, mu_a: Optional[float], name: str = "--mu-a") -> Optional[float]:
    from .analysis.figures import pick_mu_a

    if mu_a is None:
        return None
    finite(mu_a, name)
    return pick_mu_a(ds, mu_a)


def _store_output(output: Path, overwrite: bool) -> Path:
    return check_output(output, STORE_SUFFIXES, overwrite=overwrite, what="--output")


def _figure_output(path: Path, overwrite: bool, what: str = "--output") -> Path:
    return check_output(path, FIGURE_SUFFIXES, overwrite=overwrite, what=what)


# -- commands ---------------------------------------------------------------------------------------
@app.command()
def simulate(
    eta: float = typer.Option(1.55, help="relative index of refraction (fiber / medium), > 0"),
    beta: float = typer.Option(0.04, help="microfacet roughness (Beckmann: RMS slope); 0 = smooth"),
    alpha_deg: float = typer.Option(0.0, "--alpha-deg", help="scale tilt in degrees, |alpha| < 45"),
    mu_a: str = typer.Option("0", "--mu-a", help="absorption per unit fiber radius, comma-separated list"),
    microfacets: str = typer.Option("beckmann", "--microfacets", help=MICROFACETS_HELP),
    theta_i: float = typer.Option(0.5, "--theta-i", help="incidence angle in radians, |theta_i| < pi/2"),
    aspect: float = typer.Option(1.0, "--aspect", help=ASPECT_HELP),
    phi_i: str = typer.Option("0", "--phi-i", help="incident azimuth from the major axis in radians, or 'uniform' "
                                                    "(a twisting fiber); a round fiber ignores it"),
    rays: str = typer.Option("1e7", help="number of paths, e.g. 1e7"),
    seed: int = typer.Option(0, help="random seed (the result is deterministic per seed)"),
    resolution: str = typer.Option("400x100", help="lat-long bins N_PHIxN_THETA"),
    backend: str = typer.Option("llvm", help="llvm, cuda or auto"),
    output: Path = typer.Option(..., "-o", "--output", help="output store: .zarr (directory) or .nc"),
    png: Optional[Path] = typer.Option(None, help="also write the lat-long picture here (.png, .pdf, .svg)"),
    overwrite: bool = typer.Option(False, "--overwrite", help=OVERWRITE_HELP),
):
    """Ground-truth Monte Carlo simulation of a rough dielectric fiber (the paper's §2.1), round or
    elliptical."""
    fib = fiber_from(eta, beta, alpha_deg, mu_a, microfacets, aspect)
    orientation = phi_i_option(phi_i)
    theta(theta_i)
    n = parse_count(rays, "--rays")
    res = parse_resolution(resolution)
    check_seed(seed)
    _backend.require(backend)
    _outputs(output, png, overwrite)
    from . import simulator             # (after the checks: a bad argument costs no xarray import)
    with progress_bar("simulate") as bar:
        task = bar.add_task("simulate", total=n)
        ds = simulator.simulate(fib, theta_i, rays=n, seed=seed, resolution=res, backend=backend,
                                progress=callback(bar, task), phi_i=orientation)
    e = ds["energy"].isel(mu_a=0)
    console.print(f"{ds.attrs['seconds']:.2f} s, {n / max(ds.attrs['seconds'], 1e-9) / 1e6:.1f} M paths/s")
    console.print("energy (μa=%g): " % float(ds.mu_a[0]) + "  ".join(f"{l}={float(e.sel(lobe=l)):.4f}" for l in ds.lobe.values)
                  + f"  loss={float(ds['loss'].isel(mu_a=0)):.4f}")
    write_dataset(ds, output, png, overwrite)


def _outputs(output: Path, png: Optional[Path], overwrite: bool) -> None:
    _store_output(output, overwrite)
    if png is not None:
        _figure_output(png, overwrite, what="--png")
    check_distinct(output, png)


def write_dataset(ds, output: Path, png: Optional[Path], overwrite: bool = False) -> None:
    """Save ``ds`` and, if asked, its lat-long picture (both checked by :func:`_outputs` before)."""
    from . import io
    from .analysis.figures import show as show_png

    io.save(ds, output, overwrite=overwrite)
    console.print(f"wrote {output}")
    if png:
        show_png(ds, png)
        console.print(f"wrote {png}")


@app.command()
def show(
    file: Path = typer.Argument(..., help="a simulation or model file (.zarr / .nc)"),
    output: Path = typer.Option(..., "-o", "--output", help="picture to write: .png, .pdf or .svg"),
    mu_a: Optional[float] = typer.Option(None, "--mu-a", help="which absorption value to show, one of the file's "
                                                                "(default: the first)"),
    gamma: float = typer.Option(0.5, help="display gamma (colour = S^gamma), > 0"),
    overwrite: bool = typer.Option(False, "--overwrite", help=OVERWRITE_HELP),
):
    """Lat-long images per lobe and their sum, θo vertical and φ horizontal, as in the paper."""
    finite(gamma, "--gamma", lo=0.0, lo_open=True, hi=10.0)
    _figure_output(output, overwrite)
    ds = input_dataset(file)
    from .analysis.figures import show as show_png      # (matplotlib: after the checks)

    mu = check_mu_a(ds, mu_a)
    show_png(ds, output, mu_a=mu, gamma=gamma)
    console.print(f"wrote {output}")


def model_options(name: str, pairs, what: str = "--option", applies=("model",)) -> dict:
    """``--option NAME=VALUE`` pairs of model ``name`` as {name: value}, each parsed and checked by
    the model's declared option (one-line errors naming the options it has)."""
    from .models import model_class

    declared = {o.name: o for o in model_class(name).options if o.applies in applies}
    out = {}
    for text in pairs or ():
        key, sep, value = str(text).partition("=")
        key = key.strip()
        if not sep or not key:
            raise FiberlabError(f"{what}: expected NAME=VALUE, got {text!r}")
        if key not in declared:
            raise FiberlabError(f"{what}: {name} has no option {key!r} (its options: {', '.join(declared) or 'none'}; "
                                "`fiberlab models` lists them)")
        if key in out:
            raise FiberlabError(f"{what}: {key} is given twice")
        out[key] = declared[key].parse(value)
    return out


OPTION_HELP = "a model option NAME=VALUE (repeatable; `fiberlab models` lists each model's)"


@app.command("models")
def list_models(
    name: Optional[str] = typer.Argument(None, help="one model (default: all)"),
):
    """The registered models and their options (name, type, default, meaning)."""
    from . import models
    from .models.options import option_table

    names = models.names() if name is None else [name]
    if name is not None:
        models.locate(name)
    for n in names:
        cls = models.model_class(n)
        # the docstring's first paragraph, without its pointers to the module's docstring
        doc = " ".join((cls.__doc__ or "").strip().split("\n\n")[0].split())
        doc = re.sub(r"\s*\(module docstring[^)]*\)", "", doc)
        plugin = f"Mitsuba plugin fiberlab_{n}" if cls.plugin else "rendered by Mitsuba's hair"
        print(f"{n}  {doc}  ({plugin})")
        for opt, kind, default, text in option_table(cls.options):
            print(f"    {opt:<20} {kind:<8} {default:<10} {text}")


@app.command()
def model(
    name: str = typer.Argument(..., help="a registered model (`fiberlab models` lists them)"),
    eta: float = typer.Option(1.55, help="relative index of refraction (fiber / medium); the models need > 1"),
    beta: float = typer.Option(0.04, help="microfacet roughness (Beckmann: RMS slope), > 0 for the models"),
    alpha_deg: float = typer.Option(0.0, "--alpha-deg", help="scale tilt in degrees, |alpha| < 45"),
    mu_a: str = typer.Option("0", "--mu-a", help="absorption per unit fiber radius, comma-separated list"),
    microfacets: str = typer.Option("beckmann", "--microfacets", help=MICROFACETS_HELP),
    aspect: float = typer.Option(1.0, "--aspect", help=ASPECT_HELP),
    theta_i: float = typer.Option(0.5, "--theta-i", help="incidence angle in radians, |theta_i| < pi/2"),
    phi_i: str = typer.Option("0", "--phi-i", help="an elliptical fiber's orientation, as `simulate`'s (read by "
                              "huang2022; the other models see phi_o - phi_i alone)"),
    resolution: str = typer.Option("400x100", help="lat-long bins N_PHIxN_THETA (as `simulate`)"),
    output: Path = typer.Option(..., "-o", "--output", help="output store: .zarr (directory) or .nc"),
    png: Optional[Path] = typer.Option(None, help="also write the lat-long picture here (.png, .pdf, .svg)"),
    option: Optional[list[str]] = typer.Option(None, "--option", "-O", help=OPTION_HELP),
    overwrite: bool = typer.Option(False, "--overwrite", help=OVERWRITE_HELP),
):
    """Evaluate an analytic model on the simulator's lat-long grid."""
    from . import models

    models.locate(name)
    fib = fiber_from(eta, beta, alpha_deg, mu_a, microfacets, aspect)
    options = model_options(name, option)
    theta(theta_i)
    orientation = phi_i_option(phi_i)
    res = parse_resolution(resolution)
    _outputs(output, png, overwrite)
    with progress_bar(f"model {name}", unit="images") as bar:
        task = bar.add_task("model", total=1)
        ds = models.get(name, fib, **options).image(theta_i, resolution=res, phi_i=orientation)
        bar.update(task, completed=1)
    write_dataset(ds, output, png, overwrite)


@app.command()
def compare(
    file: Path = typer.Argument(..., help="a simulation file (.zarr / .nc) from `fiberlab simulate`"),
    models: str = typer.Option("nonsep,deon2011,chiang2016", help="comma-separated model names: the suite's "
                               "(nonsep, nonsep_printed, deon2011, chiang2016, bestfit_separable, huang2022, fiberlab2026)"),
    output: Path = typer.Option(..., "-o", "--output", help="picture of the side-by-side comparison (.png, .pdf, .svg)"),
    table: Optional[Path] = typer.Option(None, "--table", help="also write every error measure per model and lobe "
                                         "(.csv or .json)"),
    mu_a: Optional[float] = typer.Option(None, "--mu-a", help="absorption value to compare, one of the file's "
                                                                "(default: the first)"),
    lobes: str = typer.Option("R,TT,TRT", help="comma-separated lobes to compare (R, TT, TRT, TRRT, rest)"),
    overwrite: bool = typer.Option(False, "--overwrite", help=OVERWRITE_HELP),
):
    """Each model against the simulation: per-lobe relative L1 errors (the suite's numbers) and MC | model | ... images."""
    _figure_output(output, overwrite)
    if table is not None:
        check_output(table, TABLE_SUFFIXES, overwrite=overwrite, what="--table")
        check_distinct(output, table)
    existing_input(file)
    from . import models as _models
    from .analysis.compare import compare_figure
    from .analysis.metrics import FITTED, model_spec, scored_models

    names = [m.strip() for m in models.split(",") if m.strip()]
    if not names:
        raise FiberlabError("--models: expected at least one model name")
    for n in names:
        if n not in scored_models():
            raise FiberlabError(f"--models: unknown model {n!r}; available: {', '.join(scored_models())}")
    if len(set(names)) != len(names):
        raise FiberlabError("--models: a model is given twice")
    lobe_list = [l.strip() for l in lobes.split(",") if l.strip()]
    ds = input_dataset(file, kind="simulation", command="compare")
    available = [str(l) for l in ds.lobe.values]
    if not lobe_list:
        raise FiberlabError("--lobes: expected at least one lobe")
    for l in lobe_list:
        if l not in available:
            raise FiberlabError(f"--lobes: unknown lobe {l!r}; available: {', '.join(available)}")
    if len(set(lobe_list)) != len(lobe_list):
        raise FiberlabError("--lobes: a lobe is given twice")
    mu = check_mu_a(ds, mu_a)
    for n in names:                   # a model that cannot represent this fiber fails before any image
        if n != FITTED:
            _models.get(model_spec(n)[0], _fiber_of(ds, mu), **model_spec(n)[1])
    with progress_bar("compare", unit="models") as bar:
        task = bar.add_task("compare", total=len(names))
        path, text = compare_figure(ds, output, models=names, mu_a=mu, lobes=lobe_list, progress=callback(bar, task),
                                    table_path=table)
    typer.echo(text)
    console.print(f"wrote {path}" + (f" and {table}" if table is not None else ""))


def _fiber_of(ds, mu):
    from .analysis.metrics import fiber_of

    return fiber_of(ds, [float(ds.mu_a.values[0]) if mu is None else mu])


@app.command("sample-study")
def sample_study(
    output: Path = typer.Option(Path("fig6.png"), "-o", "--output", help="picture in the layout of the paper's Fig. 6 "
                                                                         "(.png, .pdf, .svg)"),
    samples: str = typer.Option("1e5", help="samples per panel"),
    convergence_samples: str = typer.Option("1e4", help="samples per (beta, theta_i) of the convergence table"),
    cap: int = typer.Option(32, help="most iterations tried when measuring convergence (1-1000)"),
    overwrite: bool = typer.Option(False, "--overwrite", help=OVERWRITE_HELP),
):
    """The paper's Fig. 6 (eval, then 1, 2, 3, 4, 5, 10 iterations) and its convergence claim."""
    from . import models
    from .analysis import sample_study as ss
    from .fiber import Fiber

    _figure_output(output, overwrite)
    n = parse_count(samples, "--samples")
    n_conv = parse_count(convergence_samples, "--convergence-samples")
    positive_int(cap, "--cap", hi=1000)
    with progress_bar("Fig. 6", unit="panels") as bar:
        task = bar.add_task("Fig. 6", total=None)
        path = ss.figure6(output, n=n, progress=callback(bar, task))
    console.print(f"wrote {path}")
    with progress_bar("convergence", unit="(β, θi)") as bar:
        task = bar.add_task("convergence", total=None)
        table = ss.convergence(lambda b: models.get("nonsep", Fiber(eta=1.55, beta=b), max_order=5),
                               n=n_conv, cap=cap, progress=callback(bar, task))
    typer.echo(ss.format_convergence(table))


def parse_image_size(text: str) -> tuple[int, int]:
    try:
        a, b = str(text).lower().split("x")
        w, h = int(a), int(b)
    except ValueError:
        raise FiberlabError(f"--res: expected WIDTHxHEIGHT such as 256x256, got {text!r}") from None
    if w < 1 or h < 1:
        raise FiberlabError(f"--res: width and height must be >= 1, got {text!r}")
    if w * h > 16_000_000:
        raise FiberlabError(f"--res: {w}x{h} is too large (at most 16 M pixels)")
    return w, h


def _check_lights(text: str, name: str) -> str:
    from .render import scenes as sc

    parts = [p.strip() for p in str(text).split("+") if p.strip()]
    if not parts:
        raise FiberlabError(f"{name}: no light given; available: {', '.join(sc.LIGHTS)} (combine with +)")
    for p in parts:
        if p not in sc.LIGHTS:
            raise FiberlabError(f"{name}: unknown light {p!r}; available: {', '.join(sc.LIGHTS)} (combine with +)")
    if len(set(parts)) != len(parts):
        raise FiberlabError(f"{name}: a light is given twice in {text!r}")
    return text


@app.command()
def render(
    output: Path = typer.Option(..., "-o", "--output", help="image to write: .png (sRGB) or .exr (linear)"),
    scene: str = typer.Option("straight", help="straight, wavy, curly or ball (the framing, with --hair)"),
    model: str = typer.Option("nonsep", help="a registered model (fiberlab's plugin; chiang2016: Mitsuba's hair)"),
    light: str = typer.Option("env", help="env, area, point or constant; combine with +, e.g. env+area"),
    spp: int = typer.Option(64, help="samples per pixel"),
    res: str = typer.Option("256x256", help="image size WIDTHxHEIGHT"),
    strands: Optional[int] = typer.Option(None, help="number of strands (default: 2000, ball 3000)"),
    seed: int = typer.Option(0, help="seed of the hair geometry and of the render (deterministic per seed)"),
    max_depth: int = typer.Option(64, "--max-depth", help="longest light path (hair needs many bounces)"),
    hair: Optional[Path] = typer.Option(None, "--hair", help="render this Cem Yuksel .hair model instead"),
    hair_up: str = typer.Option("z", "--hair-up", help="up axis of the --hair model: z (Yuksel's models) or y"),
    hair_radius: Optional[float] = typer.Option(None, "--hair-radius", help="fiber radius for --hair, in the 2-unit box"),
    curve: str = typer.Option("bspline", help="curve shape: bspline (bsplinecurve) or linear (linearcurve)"),
    eta: float = typer.Option(1.55, help="index of refraction of the fiber, > 1"),
    beta: float = typer.Option(0.3, help="Beckmann roughness (RMS slope), > 0; chiang2016's pbrt roughnesses follow from it"),
    alpha_deg: float = typer.Option(2.0, "--alpha-deg", help="scale tilt in degrees"),
    eumelanin: float = typer.Option(1.3, help="eumelanin concentration (Mitsuba's hair default 1.3)"),
    pheomelanin: float = typer.Option(0.2, help="pheomelanin concentration (Mitsuba's hair default 0.2)"),
    sigma_a: Optional[str] = typer.Option(None, "--sigma-a", help="RGB absorption per unit radius r,g,b (replaces melanin)"),
    option: Optional[list[str]] = typer.Option(None, "--option", "-O", help=OPTION_HELP + "; with --compare, "
                                               "given to every column that has it"),
    microfacets: str = typer.Option("beckmann", "--microfacets", help="beckmann or ggx, for the models that take "
                                    "a distribution (huang2022, fiberlab2026)"),
    exposure: float = typer.Option(0.0, help="PNG only: scale by 2^exposure before sRGB"),
    compare_layout: bool = typer.Option(False, "--compare", help="the paper's Fig. 8 layout: previous model | nonsep, two lights"),
    models: Optional[str] = typer.Option(None, help="--compare: columns (default deon2011,nonsep; any model of `fiberlab models`; "
                                                    "MODEL@ASPECT on elliptical fibers, e.g. fiberlab2026,fiberlab2026@0.6)"),
    aspect: float = typer.Option(1.0, "--aspect", help="minor / major axis of the fibers' cross-section (fiberlab2026: "
                                                       "twisting elliptical fibers; the round models take 1 only)"),
    lights: str = typer.Option("env,area", help="--compare: rows, comma-separated (each may combine with +)"),
    overwrite: bool = typer.Option(False, "--overwrite", help=OVERWRITE_HELP),
):
    """Path-traced hair (Mitsuba 3, llvm_ad_rgb, NEE + MIS) with a fiber model; --compare for Fig. 8."""
    from .render import scenes as sc

    size = parse_image_size(res)
    if spp < 1:
        raise FiberlabError(f"--spp must be >= 1, got {spp}")
    positive_int(strands, "--strands", hi=10_000_000)
    positive_int(max_depth, "--max-depth", hi=100_000)
    check_seed(seed)
    finite(exposure, "--exposure", lo=-64, hi=64)
    if hair_radius is not None:
        finite(hair_radius, "--hair-radius", lo=0.0, lo_open=True)
    if curve not in sc.CURVES:
        raise FiberlabError(f"--curve: unknown curve kind {curve!r}; available: {', '.join(sc.CURVES)}")
    if hair_up not in ("y", "z"):
        raise FiberlabError(f"--hair-up must be 'y' or 'z', got {hair_up!r}")
    sig = None
    if sigma_a is not None:
        sig = parse_floats(sigma_a, "--sigma-a")
        if len(sig) == 1:
            sig = sig * 3
    material = sc.HairMaterial(eta=eta, beta=beta, alpha_deg=alpha_deg, eumelanin=eumelanin, pheomelanin=pheomelanin,
                               sigma_a=sig, microfacets=microfacets_option(microfacets), aspect_ratio=aspect)
    options = dict(material=material, strands=strands, res=size, max_depth=max_depth, curve=curve)
    render_options = lambda m: _render_options(sc, m, option, all_columns=compare_layout)  # noqa: E731
    if scene not in sc.SCENES:
        raise FiberlabError(f"--scene: unknown scene {scene!r}; available: {', '.join(sc.SCENES)}")
    check_output(output, (".png",) if compare_layout else (".png", ".exr"), overwrite=overwrite, what="--output")
    if compare_layout:
        rows = tuple(_check_lights(l.strip(), "--lights") for l in lights.split(",") if l.strip())
        if not rows:
            raise FiberlabError("--lights: expected at least one light")
        if models is None:
            cols = sc.COMPARE_MODELS
        else:
            cols = tuple(m.strip() for m in models.split(",") if m.strip())
            if not cols:
                raise FiberlabError("--models: expected at least one model")
        for m in cols:
            if m.partition("@")[0].strip() not in sc.render_models():
                raise FiberlabError(f"--models: unknown model {m!r}; available: {', '.join(sc.render_models())} "
                                    "(model@ASPECT: on elliptical fibers)")
        column_options = {m: render_options(sc.compare_column(m, material)[0]) for m in cols}
        if option and not any(column_options.values()):
            raise FiberlabError(f"--option: no column takes {option[0].partition('=')[0]!r}")
        for m in cols:                                         # a bad material or option fails before any work
            sc.bsdf_dict(*sc.compare_column(m, material), column_options[m])
    else:
        _check_lights(light, "--light")
        if model not in sc.render_models():
            raise FiberlabError(f"--model: unknown model {model!r}; available: {', '.join(sc.render_models())}")
        options["model_options"] = render_options(model)
        sc.bsdf_dict(model, material, options["model_options"])    # a bad material or option fails before any work
    if hair is not None:
        options["hair"] = sc.hair_file_strands(hair, up=hair_up, radius=hair_radius)
    else:
        options["hair_seed"] = seed
    if compare_layout:
        with progress_bar("render --compare", unit="spp") as bar:
            task = bar.add_task("render", total=spp * len(set(cols)) * len(set(rows)))
            panels = sc.compare_panels(scene, cols, rows, spp=spp, seed=seed, progress=callback(bar, task),
                                       column_options=column_options, **options)
        labels = {(l, m): sc.compare_label(m, l, material, spp) for l in rows for m in cols}
        path = sc.write_compare(output, panels, cols, rows, labels=labels, exposure=exposure)
    else:
        with progress_bar(f"render {scene} {model} {light}", unit="spp") as bar:
            task = bar.add_task("render", total=spp)
            path, rgb = sc.render_file(output, scene, model, light, spp=spp, seed=seed, exposure=exposure,
                                       progress=callback(bar, task), **options)
    console.print(f"wrote {path}")


@app.command()
def table(
    name: str = typer.Argument("fiberlab2026", help="the model whose table to build (fiberlab2026)"),
    eta: float = typer.Option(1.55, help="relative index of refraction (fiber / medium), > 1"),
    beta: float = typer.Option(0.3, help="microfacet roughness (Beckmann: RMS slope), > 0"),
    alpha_deg: float = typer.Option(2.0, "--alpha-deg", help="scale tilt in degrees, |alpha| < 45"),
    mu_a: str = typer.Option("0.5447,0.9061,1.781", "--mu-a", help="absorption per unit fiber radius, comma-separated "
                             "(default: the bench material's RGB)"),
    microfacets: str = typer.Option("beckmann", "--microfacets", help=MICROFACETS_HELP),
    aspect: float = typer.Option(1.0, "--aspect", help=ASPECT_HELP),
    output: Path = typer.Option(..., "-o", "--output", help="the table file: .nc (netCDF) or .zarr"),
    cpp: Optional[Path] = typer.Option(None, "--cpp", help="also write the table file the C++ header's fiberlab2026 "
                                       "reads (.fl2026; docs/cpp.md)"),
    overwrite: bool = typer.Option(False, "--overwrite", help=OVERWRITE_HELP),
):
    """Measure a model's table with the simulator and write it (a model or plugin given the file starts
    without simulating)."""
    if name != "fiberlab2026":
        raise FiberlabError(f"only fiberlab2026 has a table to build, got {name!r}")
    fib = fiber_from(eta, beta, alpha_deg, mu_a, microfacets, aspect)
    if not (fib.eta > 1.0 and fib.beta > 0.0):
        raise FiberlabError(f"fiberlab2026 needs eta > 1 and beta > 0 (got eta = {fib.eta:g}, beta = {fib.beta:g})")
    check_output(output, STORE_SUFFIXES, overwrite=overwrite, what="--output")
    if cpp is not None:
        check_output(cpp, (".fl2026",), overwrite=overwrite, what="--cpp")
        if len(fib.mu_a) not in (1, 3):
            raise FiberlabError(f"--cpp: the C++ models take one or three mu_a values, got {len(fib.mu_a)}")
    from .io import save
    from .tables.fiberlab2026 import build_table

    with progress_bar("table fiberlab2026", unit="tables") as bar:
        task = bar.add_task("table", total=1)
        tab = build_table(fib)
        bar.update(task, completed=1)
    save(tab.to_dataset(), output, overwrite=overwrite)
    console.print(f"wrote {output} ({tab.theta.size} nodes, {tab.seconds:.1f} s of simulation)")
    if cpp is not None:
        from . import models
        from .cpp import export_tables

        export_tables(models.get("fiberlab2026", fib, dtype="float64", table=tab), cpp)
        console.print(f"wrote {cpp} (the C++ header's fiberlab2026 table, docs/cpp.md)")


def _render_options(sc, model: str, pairs, all_columns: bool = False) -> dict:
    """The ``--option`` pairs a rendered model takes: its plugin options (chiang2016: Mitsuba hair's
    beta_m, beta_n). With ``all_columns`` (--compare) a pair the model does not have is skipped."""
    from .models import model_class

    declared = [o.name for o in model_class(model).options
                if o.applies != "fiber" and (o.plugin or (model == sc.HAIR_MODEL and o.name in ("beta_m", "beta_n")))]
    if all_columns:
        pairs = [p for p in pairs or () if str(p).partition("=")[0].strip() in declared]
    return model_options(model, pairs, applies=("model", "sample")) if pairs else {}


@app.command()
def bench(
    what: str = typer.Argument("all", help="simulate, eval, sample, render, grid, table, cpp or all (all but grid)"),
    rays: str = typer.Option("2**23", help="paths per timed simulator run (a number such as 8e6, or 2**23)"),
):
    """Throughput benchmarks; every line ends with a ratio against a peer measured in the same run."""
    from .tools.bench import BENCHES, run

    if what != "all" and what not in BENCHES:
        raise FiberlabError(f"unknown benchmark {what!r}; available: {', '.join(BENCHES)} or all")
    if "**" in rays:
        base, _, exp = rays.partition("**")
        if not (base.strip().isdigit() and exp.strip().isdigit() and int(exp) < 64):
            raise FiberlabError(f"--rays: expected a number such as 1e7 or 2**23, got {rays!r}")
        rays = str(int(base) ** int(exp))
    n = parse_count(rays, "--rays")
    with progress_bar(f"bench {what}", unit="benchmarks") as bar:
        task = bar.add_task("bench", total=None)
        run(what, rays=n, out=Console(soft_wrap=True), progress=callback(bar, task))


# -- fiberlab suite ... ------------------------------------------------------------------------------
suite_app = typer.Typer(no_args_is_help=True,
                        help="The validation suite: the paper's grid simulated into a Zarr store, resumable, on Dask.")
app.add_typer(suite_app, name="suite")


@suite_app.command("run")
def suite_run(
    grid: str = typer.Option("paper", help="'paper', 'ggx', 'elliptical' or a grid file (.toml / .yaml: eta, beta, "
                                           "alpha_deg, theta_i, mu_a, microfacets, aspect, phi_i)"),
    store: Path = typer.Option(..., help="the suite store (.zarr directory); an existing one is resumed"),
    eta: Optional[str] = typer.Option(None, help="replace the eta axis: comma-separated, a/b allowed (1.55/1.33)"),
    beta: Optional[str] = typer.Option(None, help="replace the beta axis"),
    alpha_deg: Optional[str] = typer.Option(None, "--alpha-deg", help="replace the alpha axis (degrees)"),
    theta_i: Optional[str] = typer.Option(None, "--theta-i", help="replace the theta_i axis (radians)"),
    mu_a: Optional[str] = typer.Option(None, "--mu-a", help="replace the mu_a axis"),
    microfacets: Optional[str] = typer.Option(None, "--microfacets", help="replace the grid's microfacet "
                                              "distribution: beckmann (the paper's) or ggx"),
    aspect: Optional[str] = typer.Option(None, "--aspect", help="replace the aspect axis (minor / major axis, "
                                                                "0 < aspect <= 1): an elliptical grid"),
    phi_i: Optional[str] = typer.Option(None, "--phi-i", help="replace the phi_i axis (radians from the major axis; "
                                                              "'uniform': a twisting fiber)"),
    rays: str = typer.Option("1e7", help="paths per task (both halves together), e.g. 1e7"),
    scheduler: Optional[str] = typer.Option(None, help="tcp://HOST:PORT of an existing Dask cluster (default: a LocalCluster)"),
    workers: Optional[int] = typer.Option(None, help="LocalCluster workers (default: one per core)"),
    drjit_threads: Optional[int] = typer.Option(None, "--drjit-threads", help="Dr.Jit threads per worker (default: cores / workers locally)"),
    metrics: bool = typer.Option(True, "--metrics/--no-metrics", help="compute the model metrics (fiberlab.analysis.metrics)"),
    metrics_mu_a: Optional[str] = typer.Option(None, "--metrics-mu-a",
                                               help="compute the metrics at these mu_a only (default: all 14; docs/suite.md for the cost)"),
    max_supersample: Optional[int] = typer.Option(None, "--max-supersample",
                                                  help="cap the model images' sub-samples per bin and axis (default: 2-6 by lobe width)"),
    repair: bool = typer.Option(False, "--repair", help="recompute the done tasks whose chunks are damaged "
                                "(`suite verify` lists them); without it a damaged store is an error"),
):
    """Simulate every pending task of the grid into STORE (done tasks are skipped); exit 1 if any task failed."""
    from .fiber import UNIFORM_ORIENTATION
    from .suite import grid as sgrid

    g = sgrid.load_grid(grid)
    axes = {"eta": eta, "beta": beta, "alpha_deg": alpha_deg, "theta_i": theta_i, "mu_a": mu_a}
    g = g.subset(**{k: sgrid.parse_axis(v, "--" + k.replace("_", "-")) for k, v in axes.items() if v is not None})
    if aspect is not None:
        g = g.subset(aspect=sgrid.parse_axis(aspect, "--aspect"))
    if phi_i is not None:
        g = g.subset(phi_i=[p if p.strip().lower() == UNIFORM_ORIENTATION else sgrid.parse_axis(p, "--phi-i")[0]
                            for p in phi_i.split(",") if p.strip()] or sgrid.parse_axis("", "--phi-i"))
    if microfacets is not None:
        g = g.subset(microfacets=microfacets_option(microfacets))
    if drjit_threads is not None and drjit_threads < 1:
        raise FiberlabError(f"--drjit-threads must be >= 1, got {drjit_threads}")
    positive_int(workers, "--workers", hi=4096)
    from .suite.runner import check_scheduler, default_metrics, run_suite  # (xarray, Dask: after the checks)

    check_scheduler(scheduler)
    metrics_fn = default_metrics() if metrics else None
    if metrics_fn is not None and (max_supersample is not None or metrics_mu_a is not None):
        if max_supersample is not None and max_supersample < 1:
            raise FiberlabError(f"--max-supersample must be >= 1, got {max_supersample}")
        metrics_fn = functools.partial(metrics_fn, max_supersample=max_supersample,
                                       mu_a=None if metrics_mu_a is None else parse_floats(metrics_mu_a, "--metrics-mu-a"))
    n = parse_count(rays, "--rays")
    typer.echo(f"grid: {g.n_tasks} tasks ({' x '.join(f'{len(getattr(g, a))} {a}' for a in g.task_axes + ('mu_a',))}"
               f"{'' if g.microfacets == sgrid.DEFAULT_MICROFACETS else ', ' + g.microfacets}), "
               f"{n:.3g} rays per task -> {store}")
    # run_suite asks the scheduler first, then creates (or checks) the store, before any work
    report = run_suite(g, store, rays=n, scheduler=scheduler, workers=workers, metrics=metrics_fn,
                       drjit_threads=drjit_threads, repair=repair)
    repaired = f"{report.repaired} damaged recomputed, " if report.repaired else ""
    console.print(f"{report.ran} tasks simulated, {repaired}{report.skipped} already done, {report.metrics_filled} metrics "
                  f"filled, {len(report.failed)} failed in {report.seconds:.1f} s "
                  f"({report.workers} workers x {report.drjit_threads or 'default'} Dr.Jit threads)")
    for key, what, err in report.failed:
        console.print(f"[red]failed[/red] {key} ({what}): {err}")
    for key, what, err in report.metrics_failed:
        console.print(f"[red]metrics failed[/red] {key} ({what}): {err}")
    if not report.ok:
        raise typer.Exit(1)


@suite_app.command("status")
def suite_status(store: Path = typer.Argument(..., help="a suite store (.zarr directory from `fiberlab suite run`)")):
    """Done / pending / failed task counts, the failed tasks with their errors, and metrics coverage."""
    existing_input(store, "suite store")
    from .suite import store as sstore

    status = sstore.task_status(store)
    counts = {"done": 0, "pending": 0, "failed": 0, "damaged": 0}
    for m in status.values():
        counts[m.get("status", "pending") if m.get("status") in counts else "pending"] += 1
    with_metrics = sum(1 for m in status.values() if m.get("status") == "done" and m.get("metrics"))
    damaged = f", {counts['damaged']} damaged (`fiberlab suite run --repair` recomputes them)" \
        if counts["damaged"] else ""
    typer.echo(f"{store}: {len(status)} tasks, {sstore.store_rays(store):.3g} rays each: "
               f"{counts['done']} done ({with_metrics} with metrics), {counts['pending']} pending, "
               f"{counts['failed']} failed{damaged}")
    for key, m in status.items():
        if m.get("status") == "damaged":
            typer.echo(f"damaged {key} ({_task_text(m)}): {', '.join(m['damaged'])}")
        elif m.get("status") == "failed":
            typer.echo(f"failed {key} ({_task_text(m)}): {m.get('error')}")
        elif m.get("metrics_error"):
            typer.echo(f"metrics failed {key} ({_task_text(m)}): {m.get('metrics_error')}")


@suite_app.command("verify")
def suite_verify(store: Path = typer.Argument(..., help="a suite store (.zarr directory from `fiberlab suite run`)")):
    """Read every done task's chunks and compare them with the sizes and SHA-256 its marker recorded;
    list the damaged tasks (exit 1 if any; `suite run --repair` recomputes them)."""
    existing_input(store, "suite store")
    from .suite import store as sstore

    meta, bad = sstore.verify_store(store)
    status = sstore.task_status(store, check=False)
    done = sum(1 for m in status.values() if m.get("status") == "done")
    for rel in meta:
        typer.echo(f"damaged metadata {rel}: missing or not JSON (not repairable in place: run into a new --store)")
    for key, names in bad.items():
        typer.echo(f"damaged {key} ({_task_text(status[key])}): {', '.join(names)}")
    typer.echo(f"{store}: {done} done tasks checked, {len(bad)} damaged"
               + (f", {len(meta)} metadata files damaged" if meta else ""))
    if meta or bad:
        raise typer.Exit(1)


def _task_text(marker: dict) -> str:
    from .suite.grid import describe_coords

    c = marker.get("coords", {})
    try:
        return describe_coords(c)
    except (KeyError, TypeError, ValueError):
        return str(c)


@suite_app.command("report")
def suite_report(
    store: Path = typer.Argument(..., help="a suite store (.zarr directory from `fiberlab suite run`)"),
    output: Path = typer.Option(..., "-o", "--output", help="directory for index.html and its PNGs (its parent must exist)"),
    fig7_samples: str = typer.Option("1e6", "--fig7-samples", help="model.sample draws per Fig. 7 row"),
    overwrite: bool = typer.Option(False, "--overwrite", help="replace an existing non-empty output directory"),
):
    """Static HTML report: the paper's Figs. 2-5 and 7, error maps, headline table, provenance."""
    n = parse_count(fig7_samples, "--fig7-samples")
    check_output(output, overwrite=overwrite, what="--output", directory=True)
    existing_input(store, "suite store")
    from .suite.report import build_report, open_suite

    open_suite(store)                             # not a suite store: an error before anything is written
    with progress_bar("report", unit="steps") as bar:
        task = bar.add_task("report", total=None)
        page = build_report(store, output, progress=callback(bar, task), fig7_samples=n, overwrite=overwrite)
    console.print(f"wrote {page}")


# -- the entry point --------------------------------------------------------------------------------
def _exception_types(name: str) -> tuple[type, ...]:
    """typer's own usage-error class ``name`` (typer >= 0.24 vendors click as typer._click) and
    click's, whichever exist."""
    out = []
    for module in ("typer._click.exceptions", "click.exceptions", "typer.exceptions"):
        try:
            cls = getattr(__import__(module, fromlist=[name]), name, None)
        except ImportError:
            continue
        if isinstance(cls, type) and cls not in out:
            out.append(cls)
    return tuple(out)


_NO_ARGS = _exception_types("NoArgsIsHelpError")
_USAGE = _exception_types("ClickException")
_ABORT = _exception_types("Abort")


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _fail(message: str) -> int:
    sys.stdout.flush()
    sys.stderr.write(f"error: {_one_line(message)}\n")
    sys.stderr.flush()
    return 2


def run(argv: Optional[list[str]] = None) -> int:
    """Run the command line on ``argv`` (default: sys.argv[1:]); returns the exit code. Bad input,
    whether typer's (unknown option, not a number) or fiberlab's (FiberlabError), is one line
    ``error: ...`` on stderr and exit code 2; anything else propagates (a bug keeps its traceback)."""
    try:
        rv = app(args=argv, prog_name="fiberlab", standalone_mode=False)
    except FiberlabError as e:
        return _fail(str(e))
    except _NO_ARGS as e:
        typer.echo(e.ctx.get_help())
        return 0
    except _USAGE as e:
        hint = ""
        ctx = getattr(e, "ctx", None)
        if ctx is not None:
            hint = f" (see `{ctx.command_path} --help`)"
        return _fail(e.format_message() + hint)
    except _ABORT:
        sys.stderr.write("aborted\n")
        return 130
    except Exception as e:
        # Ctrl-C while Dr.Jit traces a symbolic loop: it re-raises the KeyboardInterrupt as the
        # cause of a RuntimeError, which typer does not recognise as an interrupt
        if not _interrupted(e):
            raise
        rv = 130
    if rv == 130:                       # typer's answer to Ctrl-C (KeyboardInterrupt)
        sys.stderr.write(INTERRUPTED + "\n")
    return rv if isinstance(rv, int) else 0


INTERRUPTED = "interrupted: nothing half-written is left (a suite run resumes where it stopped)"


def _interrupted(e: BaseException) -> bool:
    """Whether ``e`` is, or was caused by, a KeyboardInterrupt."""
    seen = set()
    while e is not None and id(e) not in seen:
        if isinstance(e, KeyboardInterrupt):
            return True
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return False


def main(argv: Optional[list[str]] = None) -> None:
    """The ``fiberlab`` console script (and ``python -m fiberlab.cli``)."""
    sys.exit(run(argv))


if __name__ == "__main__":
    main()
