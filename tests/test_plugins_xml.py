"""The Mitsuba XML example of docs/plugins.md loads as written (mi.load_string after
fiberlab.mitsuba.register()) and renders a finite, lit image."""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

DOC = Path(__file__).resolve().parents[1] / "docs" / "plugins.md"


def xml_blocks() -> list[str]:
    return re.findall(r"```xml\n(.*?)```", DOC.read_text(encoding="utf-8"), flags=re.S)


def test_the_doc_has_one_scene_with_a_fiberlab_bsdf():
    blocks = xml_blocks()
    assert len(blocks) == 1
    assert '<bsdf type="fiberlab_nonsep">' in blocks[0] and blocks[0].lstrip().startswith("<scene")


def test_the_xml_example_loads_and_renders():
    mi = pytest.importorskip("mitsuba")
    import fiberlab.mitsuba

    mi.set_variant("llvm_ad_rgb")
    fiberlab.mitsuba.register()
    scene = mi.load_string(xml_blocks()[0])                  # Mitsuba's default (parallel) loader
    bsdfs = [s.bsdf() for s in scene.shapes()]
    assert any("fiberlab_nonsep" in str(type(b)).lower() or "fiberbsdf" in str(type(b)).lower()
               or "fiberlab" in str(b).lower() for b in bsdfs), [str(b)[:80] for b in bsdfs]
    img = np.array(mi.render(scene, seed=0))
    assert img.shape[:2] == (16, 16) and np.isfinite(img).all() and (img >= 0).all()
    centre, corner = img[6:10, 6:10, :3].mean(), img[:2, :2, :3].mean()
    assert centre > 0 and abs(corner - 1.0) < 0.05         # the fiber is lit; the background is the white sky
    assert abs(centre - corner) > 1e-3                     # the fiber is there, not the sky
