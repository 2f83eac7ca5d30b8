"""The paper's Fig. 6 and its convergence claim ("2 iterations on average, at most 8").

``fiberlab sample-study`` renders, per θ_i, the evaluated model and the distributions sampled after
1, 2, 3, 4, 5 and 10 fixed-point iterations (splatted with the paper's weights A(p,h)/P(p|h), as the
paper's figures are), and tabulates the mean and maximum number of iterations until θ_r changes by
less than a tolerance, over the paper's β grid.
"""
from __future__ import annotations

import math
from typing import Callable

import numpy as np

from ..fiber import Fiber
from ..frame import angles
from ..grid import LatLong

PAPER_BETAS = (0.0025, 0.005, 0.01, 0.02, 0.03, 0.04, 0.06, 0.08, 0.15, 0.3)
PAPER_THETAS = (0.0, 0.25, 0.5, 0.75, 1.0, 1.1, 1.2, 1.3, 1.4, 1.5, 1.55)
FIG6_THETAS = (0.0, 0.5, 1.0, 1.2)
FIG6_ITERATIONS = (1, 2, 3, 4, 5, 10)


def _incident(model, theta_i, n):
    F = model.Float
    return (F(np.full(n, math.sin(theta_i))), F(np.full(n, math.cos(theta_i))), F(np.zeros(n)))


def _uniforms(model, n, seed):
    rng = np.random.default_rng(seed)
    return [model.Float(rng.random(n, dtype=np.float32)) for _ in range(6)]


def splat(model, theta_i, iterations, n, res=(200, 100), seed=0, weights="paper") -> np.ndarray:
    """Monte Carlo estimate of S on the lat-long grid from ``n`` samples."""
    from ..sampling.fixed_point import sample

    g = LatLong(*res)
    wo, w, _ = sample(model, _incident(model, theta_i, n), _uniforms(model, n, seed), iterations=iterations,
                      weights=weights, stop=False, scheme="fixed_point")      # exactly `iterations` updates, as in the paper's figure
    to, po = angles(*wo)
    H, _, _ = np.histogram2d(np.asarray(to), np.asarray(po), bins=[g.theta_edges, g.phi_edges],
                             weights=np.asarray(w[0], dtype=np.float64))
    return H / (n * g.solid_angle[:, None])


def convergence(model_factory, betas=PAPER_BETAS, thetas=PAPER_THETAS, n=10_000, cap=32, tol=1e-4, seed=0,
                progress: Callable[[int, int], None] | None = None):
    """{(β, θ_i): (mean, max) iterations until |Δθ_r| < tol} (cap: counted as cap when not reached).
    ``progress(done, total)`` is called after every (β, θ_i)."""
    from ..sampling.fixed_point import sample

    out = {}
    total = len(betas) * len(thetas)
    for beta in betas:
        model = model_factory(beta)
        for theta_i in thetas:
            _, _, _, info = sample(model, _incident(model, theta_i, n), _uniforms(model, n, seed),
                                   iterations=cap, tolerance=tol, return_info=True, scheme="fixed_point")
            c = np.asarray(info["converged_at"])
            out[(beta, theta_i)] = (float(c.mean()), int(c.max()))
            if progress is not None:
                progress(len(out), total)
    return out


def figure6(path, beta=0.04, n=100_000, eta=1.55, seed=0, res=(200, 100),
            progress: Callable[[int, int], None] | None = None):
    """Write the Fig. 6 layout to ``path`` (.png, .pdf, .svg; its directory must exist; an existing
    picture is replaced, atomically). ``progress(done, total)`` is called after every panel."""
    import matplotlib.pyplot as plt

    from .. import models
    from .figures import FIGURE_SUFFIXES, check_output, colorbar, draw_latlong, label_axes, write_figure

    check_output(path, FIGURE_SUFFIXES, overwrite=True, what="figure")      # before the work, not after
    model = models.get("nonsep", Fiber(eta=eta, beta=beta, alpha=0.0), max_order=5)
    cols = ["eval"] + [f"{k} it." for k in FIG6_ITERATIONS]
    total = len(FIG6_THETAS) * len(cols)
    fig, axes = plt.subplots(len(FIG6_THETAS), len(cols), figsize=(1.95 * len(cols) + 0.9, 1.35 * len(FIG6_THETAS) + 0.7),
                             squeeze=False, constrained_layout=True)
    done = 0
    for r, theta_i in enumerate(FIG6_THETAS):
        ev = model.image(theta_i, resolution=res, supersample=2)["S"].isel(mu_a=0).sum("lobe").values
        vmax = float(np.nanmax(ev))
        for c, name in enumerate(cols):
            img = ev if c == 0 else splat(model, theta_i, FIG6_ITERATIONS[c - 1], n, res, seed)
            im = draw_latlong(axes[r, c], img, vmax, 0.5, f"θi={theta_i:g}: {name}" if c == 0 else name, fontsize=6)
            done += 1
            if progress is not None:
                progress(done, total)
        colorbar(fig, im, axes[r, :], label="S [1/sr]", fontsize=6)     # the row's scale: the eval's max
    label_axes(axes, fontsize=6)
    fig.suptitle(f"nonsep sampled vs evaluated (β={beta:g}, α=0, η={eta:g}, {n:.0e} samples; θi in radians; "
                 "colour S^0.5, one scale per row)", fontsize=9)
    return write_figure(fig, path)


def format_convergence(table) -> str:
    betas = sorted({b for b, _ in table})
    thetas = sorted({t for _, t in table})
    lines = ["iterations to converge (|Δθr| < 1e-4): mean / max", "β \\ θi   " + " ".join(f"{t:>9g}" for t in thetas)]
    for b in betas:
        lines.append(f"{b:<8g} " + " ".join(f"{table[(b, t)][0]:5.2f}/{table[(b, t)][1]:<3d}" for t in thetas))
    means = [v[0] for v in table.values()]
    lines.append(f"overall mean {np.mean(means):.2f}, max {max(v[1] for v in table.values())}")
    return "\n".join(lines)
