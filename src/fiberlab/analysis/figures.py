"""Lat-long pictures of scattering functions, laid out like the paper's figures:
theta_o vertical (+pi/2 at the top), phi horizontal from -pi to pi, both in radians (the axis labels
say so), with a colour bar for every colour scale."""
from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import xarray as xr  # noqa: E402
from matplotlib.colors import PowerNorm  # noqa: E402

from ..errors import FiberlabError  # noqa: E402
from ..outputs import FIGURE_SUFFIXES, check_output, save_figure  # noqa: E402

EXTENT = (-math.pi, math.pi, -math.pi / 2, math.pi / 2)
#: axis labels of every lat-long panel (angles in radians, ticks at multiples of pi/2 resp. pi/4)
PHI_LABEL = "φ = φo − φi [rad]"
THETA_LABEL = "θo [rad]"
#: relative tolerance of an absorption value asked for (``--mu-a``) against the stored ones
MU_A_RTOL = 1e-9


def pick_mu_a(ds: xr.Dataset, mu_a: float | None) -> float | None:
    """The stored absorption value equal to ``mu_a`` (to MU_A_RTOL relative; None: the first).
    A value that is not in ``ds`` is an error listing the values that are: never the nearest one."""
    if "mu_a" not in ds.coords:
        return None if mu_a is None else float(mu_a)
    values = [float(v) for v in np.atleast_1d(ds.mu_a.values)]
    if mu_a is None:
        return values[0]
    x = float(mu_a)
    for v in values:
        if math.isclose(v, x, rel_tol=MU_A_RTOL, abs_tol=1e-300):
            return v
    raise FiberlabError(f"mu_a = {x:g} is not in the data; available: {', '.join(f'{v:g}' for v in values)}")


def title_of(ds: xr.Dataset, mu_a: float | None = None) -> str:
    a = ds.attrs
    parts = []
    if "model" in a:
        parts.append(str(a["model"]))
    elif a.get("kind") == "simulation":
        parts.append(f"MC {a.get('rays', 0):.3g} rays")
    for key, label, fmt in (("eta", "η", "{:.4g}"), ("beta", "β", "{:.4g}"), ("theta_i", "θi", "{:.3g}")):
        if key in a:
            parts.append(f"{label}={fmt.format(float(a[key]))}")
    if "alpha" in a:
        parts.append(f"α={math.degrees(float(a['alpha'])):.3g}°")
    if float(a.get("aspect", 1.0)) != 1.0:
        ph = a.get("phi_i", 0.0)
        parts.append(f"aspect={float(a['aspect']):.3g}  φi=" + (str(ph) if isinstance(ph, str) else f"{float(ph):.3g}"))
    if mu_a is not None:
        parts.append(f"μa={mu_a:.3g}")
    return "  ".join(parts)


def draw_latlong(ax, image: np.ndarray, vmax: float, gamma: float = 0.5, label: str | None = None,
                 fontsize: float = 7):
    """One lat-long panel (image: (theta_o, phi) with theta_o ascending); returns the image for a
    colour bar."""
    im = ax.imshow(np.asarray(image), origin="lower", extent=EXTENT, aspect="auto", cmap="inferno",
                   norm=PowerNorm(gamma, vmin=0.0, vmax=max(vmax, 1e-30)), interpolation="nearest")
    ax.set_xticks([-math.pi, -math.pi / 2, 0, math.pi / 2, math.pi], ["−π", "−π/2", "0", "π/2", "π"])
    ax.set_yticks([-math.pi / 2, 0, math.pi / 2], ["−π/2", "0", "π/2"])
    ax.tick_params(labelsize=fontsize)
    if label:
        ax.set_title(label, fontsize=fontsize + 1.5)
    return im


def label_axes(axes, fontsize: float = 7) -> None:
    """φ / θo labels (with units) on the bottom row and left column of a grid of lat-long panels."""
    axes = np.atleast_2d(axes)
    for ax in axes[-1, :]:
        ax.set_xlabel(PHI_LABEL, fontsize=fontsize)
    for ax in axes[:, 0]:
        ax.set_ylabel(THETA_LABEL, fontsize=fontsize)


def colorbar(fig, im, axes, label: str = "S [1/sr]", fontsize: float = 7, **kw):
    """A colour bar for ``im`` next to ``axes`` (one panel or a row of them), labelled and legible."""
    cb = fig.colorbar(im, ax=axes, **{"shrink": 0.9, "pad": 0.01, "aspect": 12, **kw})
    cb.set_label(label, fontsize=fontsize)
    cb.ax.tick_params(labelsize=fontsize - 1)
    return cb


def show(ds: xr.Dataset, path, mu_a: float | None = None, gamma: float = 0.5) -> Path:
    """Write a PNG with one panel per lobe and the sum, sharing one colour scale per panel row."""
    if "S" not in ds:
        raise FiberlabError("dataset has no 'S' variable (not a fiberlab simulation or model image)")
    S = ds["S"]
    if "mu_a" in S.dims:
        mu = pick_mu_a(ds, mu_a)
        S = S.sel(mu_a=mu)
    else:
        mu = None
    lobes = [str(l) for l in ds.lobe.values]
    panels = [(l, S.sel(lobe=l).values) for l in lobes] + [("sum", S.sum("lobe").values)]
    fig, axes = plt.subplots(1, len(panels), figsize=(3.0 * len(panels), 3.1), constrained_layout=True)
    for ax, (name, img) in zip(axes, panels):
        vmax = float(np.nanmax(img)) if np.isfinite(img).any() else 1.0
        label = name
        if "energy" in ds and name != "sum":
            e = ds["energy"].sel(lobe=name)
            e = float(e.sel(mu_a=mu)) if "mu_a" in e.dims else float(e)
            label = f"{name}  (energy {e:.3g})"
        im = draw_latlong(ax, img, vmax, gamma, label, fontsize=8)
        colorbar(fig, im, ax, label="S [1/sr]", fontsize=8, shrink=0.8)
    label_axes(np.asarray(axes)[None, :], fontsize=8)
    fig.suptitle(title_of(ds, mu) + f"   (colour: S^{gamma:g}, its own scale per panel)", fontsize=10)
    return write_figure(fig, path)


def write_figure(fig, path, dpi: int = 110) -> Path:
    """Save and close ``fig``: atomically (temporary sibling, then rename); the directory must
    exist (.png, .pdf or .svg by the suffix). An existing picture is replaced."""
    path = check_output(path, FIGURE_SUFFIXES, overwrite=True, what="figure")
    try:
        return save_figure(fig, path, dpi=dpi)
    finally:
        plt.close(fig)
