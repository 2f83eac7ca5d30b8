"""Rendering hair with the fiber models: hair geometry (procedural strands, Mitsuba curve files,
Cem Yuksel's .hair files); the Mitsuba plugins and scenes live beside it.

    from fiberlab.render import hair_patch, write_curves
    hair = hair_patch("wavy", strands=3000, seed=1)
    write_curves("hair.txt", hair)               # {"type": "bsplinecurve", "filename": "hair.txt"}
"""
from .hair_geometry import (
    STYLES,
    StrandShape,
    Strands,
    ball_roots,
    grow_strands,
    hair_ball,
    hair_patch,
    patch_roots,
    strand_shape,
)
from .curves import bspline_control_points, curve_shape, read_curves, write_curves
from .hairfile import HairFile, read_hair, read_hair_strands, write_hair, write_hair_strands

__all__ = [
    "STYLES", "StrandShape", "Strands", "ball_roots", "grow_strands", "hair_ball", "hair_patch",
    "patch_roots", "strand_shape",
    "bspline_control_points", "curve_shape", "read_curves", "write_curves",
    "HairFile", "read_hair", "read_hair_strands", "write_hair", "write_hair_strands",
]
