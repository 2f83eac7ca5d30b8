"""``make demo`` (``python -m fiberlab.tools.demo``): the main job on defaults.

Simulates the paper's Fig. 2 setting (η = 1.55, β = 0.08, α = ±4°, θi = 0.5, 10⁷ rays), writes the
simulations and their lat-long pictures to ``demo/``, and — for every analytic model that is
available — the side-by-side comparison with its error numbers, and a small hair render.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

from rich.console import Console

import fiberlab as fl
from fiberlab.analysis.figures import show
from fiberlab.progress import progress_bar

console = Console()


def main(out_dir: str = "demo", rays: int = 10_000_000) -> int:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for alpha_deg in (4.0, -4.0):
        fib = fl.Fiber(eta=1.55, beta=0.08, alpha=fl.deg(alpha_deg), mu_a=[0.0, 0.25])
        tag = f"fig2_alpha{alpha_deg:+.0f}"
        with progress_bar(f"simulate α={alpha_deg:+.0f}°") as bar:
            task = bar.add_task("sim", total=rays)
            sim = fl.simulate(fib, 0.5, rays=rays, seed=0,
                              progress=lambda d, t: bar.update(task, completed=d))
        written.append(fl.save(sim, out / f"{tag}.zarr", overwrite=True))     # `make demo` regenerates demo/
        written.append(show(sim, out / f"{tag}.png"))
        e = sim["energy"].isel(mu_a=0)
        console.print(f"α={alpha_deg:+.0f}°: {rays / sim.attrs['seconds'] / 1e6:.1f} M paths/s; energy "
                      + " ".join(f"{l}={float(e.sel(lobe=l)):.4f}" for l in sim.lobe.values)
                      + f" loss={float(sim['loss'].isel(mu_a=0)):.4f}")
        written += _compare_models(sim, out, tag)
    written += _render_hair(out)
    console.print("\n[bold]demo written:[/bold]")
    for p in written:
        console.print(f"  {p}")
    return 0


def _compare_models(sim, out: Path, tag: str) -> list:
    """Side-by-side MC | models with per-lobe errors."""
    from fiberlab.analysis.compare import compare_figure

    path, table = compare_figure(sim, out / f"{tag}_compare.png")
    console.print(table)
    return [path]


def _render_hair(out: Path) -> list:
    """A small path-traced ball of hair (128 x 128, 64 spp, sky + area light) with Mitsuba's hair
    (chiang2016) and with the non-separable model's plugin."""
    from fiberlab.render import scenes

    written = []
    for model in ("chiang2016", "nonsep"):
        t0 = time.time()
        path, _ = scenes.render_file(out / f"hair_ball_{model}.png", "ball", model, "env+area", spp=64, seed=0,
                                     res=(128, 128), strands=3000)
        console.print(f"render {model}: ball of 3000 strands, 128x128, 64 spp in {time.time() - t0:.1f} s")
        written.append(path)
    return written


if __name__ == "__main__":
    t0 = time.time()
    rc = main(sys.argv[1] if len(sys.argv) > 1 else "demo")
    console.print(f"({time.time() - t0:.0f} s)")
    sys.exit(rc)
