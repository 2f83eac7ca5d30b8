"""Renders for docs/rendering.md: every scene under the sky (env) and the key light (area), and the
paper's Fig. 8 layout. ``PYTHONPATH=src python scripts/render_gallery.py [docs/img]``."""
import sys
import time
from pathlib import Path

import numpy as np

import fiberlab  # noqa: F401
from fiberlab.render import scenes as S

out = Path(sys.argv[1] if len(sys.argv) > 1 else "docs/img")
out.mkdir(parents=True, exist_ok=True)
res, spp = (160, 160), 64
# the docs' gallery material: medium brown (HairMaterial's default is Mitsuba's hair default, 1.3 / 0.2)
material = S.HairMaterial(eumelanin=0.8, pheomelanin=0.0)
tiles = []
for scene in S.SCENES:
    row = []
    for light in ("env", "area"):
        t0 = time.time()
        img = S.render(S.load_scene(scene, "chiang2016", light, res=res, material=material), spp, seed=0)
        print(f"{scene} {light}: {time.time() - t0:.1f} s", flush=True)
        row.append(S.to_srgb8(img))
    tiles.append(np.concatenate(row, axis=1))
gallery = np.concatenate([np.concatenate(tiles[:2], axis=1), np.concatenate(tiles[2:], axis=1)], axis=0)
from PIL import Image  # noqa: E402

# 256 adaptive colours keep the doc image under 200 KB (the full-colour PNG is ~330 KB)
Image.fromarray(gallery).quantize(256, dither=Image.Dither.FLOYDSTEINBERG).save(out / "render_scenes.png", optimize=True)
models = S.COMPARE_MODELS
panels = S.compare_panels("wavy", models, ("env", "area"), spp=spp, seed=0, res=res, material=material)
labels = {(l, m): S.compare_label(m, l, material, spp) for l in ("env", "area") for m in models}
S.write_compare(out / "render_fig8.png", panels, models, ("env", "area"), labels=labels)
print("wrote", out / "render_scenes.png", out / "render_fig8.png")
