"""Preview of the procedural hair (matplotlib, not Mitsuba): docs/img/hair_geometry.png.

    PYTHONPATH=src python scripts/hair_preview.py [-o docs/img/hair_geometry.png]
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
import numpy as np  # noqa: E402

from fiberlab.render import hair_ball, hair_patch  # noqa: E402
from fiberlab.render.hair_geometry import rotation_x  # noqa: E402


def draw(ax, strands, title, view=(0.35, 0.5)):
    """Orthographic side view, rotated about y by view[0] and tilted by view[1] (radians);
    strands drawn back to front so nearer hair covers farther hair."""
    a, b = view
    ry = np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
    m = rotation_x(b) @ ry
    p = strands.points.astype(np.float64) @ m.T
    segs, depth, shade = [], [], []
    for i in range(strands.num_strands):
        q = p[strands.offsets[i]:strands.offsets[i + 1]]
        segs.append(q[:, :2])
        depth.append(q[:, 2].mean())
        shade.append(0.25 + 0.6 * (i * 0.618 % 1.0))
    order = np.argsort(depth)
    cmap = plt.get_cmap("copper")
    lc = LineCollection([segs[i] for i in order], colors=[cmap(shade[i]) for i in order], linewidths=0.5)
    ax.add_collection(lc)
    ax.autoscale()
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=9)
    ax.axis("off")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("-o", "--output", default="docs/img/hair_geometry.png")
    out = Path(ap.parse_args().output)
    fig, axes = plt.subplots(1, 4, figsize=(12, 3.6), dpi=80)
    draw(axes[0], hair_patch("straight", strands=600, size=(1.0, 0.3), seed=1).transform(rotation_x(math.pi)),
         'hair_patch("straight") hung down')
    draw(axes[1], hair_patch("wavy", strands=600, size=(1.0, 0.3), seed=1).transform(rotation_x(math.pi)),
         'hair_patch("wavy") hung down')
    draw(axes[2], hair_patch("curly", strands=400, size=(1.0, 0.3), seed=1), 'hair_patch("curly")')
    draw(axes[3], hair_ball("curly", strands=800, radius=0.4, length=0.5, points=24, curl_radius=0.03,
                            curl_pitch=0.09, droop=0.6, seed=1), 'hair_ball("curly", droop=0.6)')
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    print(out)


if __name__ == "__main__":
    main()
