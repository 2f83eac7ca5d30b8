"""Lat-long pictures of scattering functions, laid out like the paper's figures:
theta_o vertical (+pi/2 at the top), phi horizontal from -pi to pi."""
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

EXTENT = (-math.pi, math.pi, -math.pi / 2, math.pi / 2)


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
    if mu_a is not None:
        parts.append(f"μa={mu_a:.3g}")
    return "  ".join(parts)


def draw_latlong(ax, image: np.ndarray, vmax: float, gamma: float = 0.5, label: str | None = None):
    """One lat-long panel (image: (theta_o, phi) with theta_o ascending)."""
    im = ax.imshow(np.asarray(image), origin="lower", extent=EXTENT, aspect="auto", cmap="inferno",
                   norm=PowerNorm(gamma, vmin=0.0, vmax=max(vmax, 1e-30)), interpolation="nearest")
    ax.set_xticks([-math.pi, 0, math.pi], ["−π", "0", "π"])
    ax.set_yticks([-math.pi / 2, 0, math.pi / 2], ["−π/2", "0", "π/2"])
    if label:
        ax.set_title(label, fontsize=9)
    return im


def show(ds: xr.Dataset, path, mu_a: float | None = None, gamma: float = 0.5) -> Path:
    """Write a PNG with one panel per lobe and the sum, sharing one colour scale per panel row."""
    if "S" not in ds:
        raise FiberlabError("dataset has no 'S' variable (not a fiberlab simulation or model image)")
    S = ds["S"]
    if "mu_a" in S.dims:
        mu = float(ds.mu_a.values[0]) if mu_a is None else float(mu_a)
        S = S.sel(mu_a=mu, method="nearest")
        mu = float(S.mu_a)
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
            e = float(e.sel(mu_a=mu, method="nearest")) if "mu_a" in e.dims else float(e)
            label = f"{name}  (energy {e:.3g})"
        im = draw_latlong(ax, img, vmax, gamma, label)
        fig.colorbar(im, ax=ax, shrink=0.8, label="S [1/sr]" if name == "sum" else None)
    axes[0].set_ylabel("θo")
    for ax in axes:
        ax.set_xlabel("φ")
    fig.suptitle(title_of(ds, mu) + f"   (colour: S^{gamma:g})", fontsize=10)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
