"""Mitsuba 3 curve files (``bsplinecurve`` and ``linearcurve`` shapes) from and to :class:`Strands`.

The format (Mitsuba 3's ``src/shapes/bsplinecurve.cpp`` / ``linearcurve.cpp``, read there): plain
text, one control point per line as four numbers ``x y z radius`` (parsed as float32; lines of
1024+ characters are refused), an empty line between curves; a ``bsplinecurve`` curve needs >= 4
control points (m points make m - 3 uniform cubic B-spline segments), a ``linearcurve`` curve
>= 2 (m - 1 segments joined by spheres, with spherical end caps). Radii are not changed by the
shape's ``to_world`` (scale them with :meth:`Strands.transform` instead). Mitsuba's bounding box
is that of the control points grown by their radii.

End points of B-splines: a uniform cubic B-spline does not pass through its control points;
segment i runs from (P[i] + 4 P[i+1] + P[i+2]) / 6 to the next such blend, so writing a strand's
points as control points would start the rendered hair about one segment above its root and
shrink its curls. :func:`bspline_control_points` therefore writes n + 2 control points for a
strand of n points, chosen so the spline *interpolates* every point with natural ends:

    P[-1] = 2 P[0] - P[1],   P[n] = 2 P[n-1] - P[n-2]        (zero second derivative at the ends)
    P[i-1] + 4 P[i] + P[i+1] = 6 Q[i]  for 0 < i < n-1,  P[0] = Q[0],  P[n-1] = Q[n-1]

(one banded solve for all strands). The rendered strand starts exactly at its root, ends at its
tip, passes through every point, has n - 1 segments, and the radius is interpolated the same way
(control radii clamped at >= 0, which only matters for a radius falling steeply to 0 at a tip).
Reading a ``bsplinecurve`` file returns the curve at its knots, the exact inverse: m control
points give the m - 2 points (P[i] + 4 P[i+1] + P[i+2]) / 6.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from scipy.linalg import solve_banded

from ..errors import FiberlabError
from .hair_geometry import Strands

KINDS = ("bspline", "linear")
_SHAPE_TYPE = {"bspline": "bsplinecurve", "linear": "linearcurve"}
_MIN_CONTROL = {"bspline": 4, "linear": 2}


def _kind(kind: str) -> str:
    if kind not in KINDS:
        raise FiberlabError(f"curve kind must be one of {', '.join(KINDS)}, got {kind!r}")
    return kind


def bspline_control_points(strands: Strands) -> tuple[np.ndarray, np.ndarray]:
    """Control points of interpolating cubic B-splines for every strand (see the module text).

    Returns (control (N + 2 S, 4) float64 rows ``x y z radius``, counts (S,) = strand counts + 2).
    """
    q = np.concatenate([strands.points.astype(np.float64), strands.radius.astype(np.float64)[:, None]], axis=1)
    n_pts = len(q)
    first = strands.offsets[:-1]
    last = strands.offsets[1:] - 1
    interior = np.ones(n_pts, dtype=bool)
    interior[first] = False
    interior[last] = False
    # Banded form for solve_banded((1, 1)): row 0 = superdiagonal A[j, j+1] stored at column j+1,
    # row 1 = diagonal, row 2 = subdiagonal A[j, j-1] stored at column j-1.
    ab = np.zeros((3, n_pts))
    ab[1] = np.where(interior, 4.0, 1.0)
    ab[0, 1:] = interior[:-1]
    ab[2, :-1] = interior[1:]
    rhs = np.where(interior[:, None], 6.0 * q, q)
    p = solve_banded((1, 1), ab, rhs, check_finite=False)
    # Phantom end points, reflected through the end points.
    before = 2.0 * p[first] - p[first + 1]
    after = 2.0 * p[last] - p[last - 1]
    counts = strands.counts + 2
    out = np.empty((n_pts + 2 * strands.num_strands, 4))
    starts = strands.offsets[:-1] + 2 * np.arange(strands.num_strands)
    mask = np.ones(len(out), dtype=bool)
    mask[starts] = False
    mask[starts + counts - 1] = False
    out[starts] = before
    out[starts + counts - 1] = after
    out[mask] = p
    out[:, 3] = np.maximum(out[:, 3], 0.0)
    return out, counts


def write_curves(path, strands: Strands, kind: str = "bspline") -> Path:
    """Write ``strands`` as a Mitsuba curve file for the ``bsplinecurve`` (default; control
    points that make the spline pass through every strand point) or ``linearcurve`` shape.
    Returns the path."""
    kind = _kind(kind)
    if not isinstance(strands, Strands):
        raise FiberlabError(f"write_curves needs Strands, got {type(strands).__name__}")
    path = Path(path)
    if not path.parent.is_dir():
        raise FiberlabError(f"cannot write {path}: directory {path.parent} does not exist")
    if kind == "bspline":
        rows, counts = bspline_control_points(strands)
    else:
        rows = np.concatenate([strands.points, strands.radius[:, None]], axis=1).astype(np.float64)
        counts = strands.counts
    # float32 written with 9 significant digits reads back bit-exactly (Mitsuba parses float32).
    rows = rows.astype(np.float32).astype(np.float64)
    offs = np.concatenate([[0], np.cumsum(counts)])
    formats: dict[int, str] = {}
    blocks = []
    for i, c in enumerate(counts.tolist()):
        fmt = formats.get(c)
        if fmt is None:
            fmt = formats[c] = "%.9g %.9g %.9g %.9g\n" * c
        blocks.append(fmt % tuple(rows[offs[i]:offs[i + 1]].ravel().tolist()))
    tmp = path.with_name(path.name + ".part")
    try:
        tmp.write_text("\n".join(blocks), encoding="ascii")
        os.replace(tmp, path)
    except OSError as e:
        raise FiberlabError(f"cannot write {path}: {e.strerror or e}") from None
    return path


def read_curves(path, kind: str = "bspline") -> Strands:
    """Read a Mitsuba curve file. ``kind="linear"``: the control points are the strand points;
    ``kind="bspline"``: the strands are the B-spline curves at their knots (see the module text),
    so a file from :func:`write_curves` reads back as the strands it was written from."""
    kind = _kind(kind)
    path = Path(path)
    try:
        text = path.read_text(encoding="ascii")
    except FileNotFoundError:
        raise FiberlabError(f"no such curve file: {path}") from None
    except (OSError, UnicodeDecodeError) as e:
        raise FiberlabError(f"cannot read curve file {path}: {e}") from None
    values: list[str] = []
    counts: list[int] = []
    current = 0
    for lineno, line in enumerate(text.split("\n"), start=1):
        if len(line) >= 1023:
            raise FiberlabError(f"{path}:{lineno}: line too long ({len(line)} characters; Mitsuba refuses >= 1024)")
        tokens = line.split()
        if not tokens:
            if current:
                counts.append(current)
                current = 0
            continue
        if len(tokens) != 4:
            raise FiberlabError(f"{path}:{lineno}: expected 4 numbers 'x y z radius', got {len(tokens)} fields")
        values.extend(tokens)
        current += 1
    if current:
        counts.append(current)
    if not counts:
        raise FiberlabError(f"{path}: no control points (empty curve file)")
    short = [i for i, c in enumerate(counts) if c < _MIN_CONTROL[kind]]
    if short:
        raise FiberlabError(f"{path}: curve {short[0]} has {counts[short[0]]} control points; "
                            f"a {_SHAPE_TYPE[kind]} needs >= {_MIN_CONTROL[kind]}")
    try:
        rows = np.array(values, dtype=np.float64).reshape(-1, 4)
    except ValueError:
        bad = next(v for v in values if not _is_number(v))
        raise FiberlabError(f"{path}: {bad!r} is not a number") from None
    if not np.all(np.isfinite(rows)):
        j = int(np.argmax(~np.all(np.isfinite(rows), axis=1)))
        raise FiberlabError(f"{path}: control point {j} is not finite: {rows[j].tolist()}")
    cnt = np.asarray(counts, dtype=np.int64)
    if kind == "linear":
        return Strands(rows[:, :3], np.maximum(rows[:, 3], 0.0), cnt)
    offs = np.concatenate([[0], np.cumsum(cnt)])
    # Knot i of a curve: (C[i] + 4 C[i+1] + C[i+2]) / 6, for i = 0 .. m-3 within the curve.
    valid = np.ones(len(rows) - 2, dtype=bool)
    for e in offs[1:-1]:
        valid[e - 2:e] = False          # windows that straddle two curves
    q = (rows[:-2] + 4.0 * rows[1:-1] + rows[2:]) / 6.0
    q = q[valid]
    return Strands(q[:, :3], np.maximum(q[:, 3], 0.0), cnt - 2)


def _is_number(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def curve_shape(strands: Strands, path, kind: str = "bspline", **props) -> dict:
    """Write the curve file and return the Mitsuba shape dict for it, e.g.
    ``{"type": "bsplinecurve", "filename": "/.../hair.txt", "bsdf": {...}}`` (``props`` are added)."""
    p = write_curves(path, strands, kind)
    return {"type": _SHAPE_TYPE[kind], "filename": str(p.resolve()), **props}
