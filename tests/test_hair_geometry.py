"""Hair geometry: procedural strands, Mitsuba curve files (checked by Mitsuba itself) and .hair files
(checked byte by byte with struct, independently of the reader)."""
from __future__ import annotations

import math
import struct
import time
import tracemalloc
import warnings

import numpy as np
import pytest
from hypothesis import given, settings, HealthCheck, strategies as st

import fiberlab  # noqa: F401  (selects libLLVM before Mitsuba loads)
from fiberlab.errors import FiberlabError
from fiberlab.render import (
    HairFile, StrandShape, Strands, bspline_control_points, curve_shape, hair_ball, hair_patch,
    read_curves, read_hair, read_hair_strands, write_curves, write_hair, write_hair_strands,
)
from fiberlab.render.hair_geometry import rotation_x

# No frizz, jitter or clumping: the shape parameters alone decide the geometry.
CLEAN = dict(frizz=0.0, length_jitter=0.0, direction_jitter=0.0, clump=0.0)


def bspline_eval(ctrl: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Uniform cubic B-spline through control rows ``ctrl`` (m, k) at global parameter u in
    [0, m - 3] (the textbook basis, written here independently of fiberlab.render.curves)."""
    i = np.clip(np.floor(u).astype(int), 0, len(ctrl) - 4)
    t = (u - i)[:, None]
    b0 = (1 - t) ** 3 / 6
    b1 = (3 * t ** 3 - 6 * t ** 2 + 4) / 6
    b2 = (-3 * t ** 3 + 3 * t ** 2 + 3 * t + 1) / 6
    b3 = t ** 3 / 6
    return b0 * ctrl[i] + b1 * ctrl[i + 1] + b2 * ctrl[i + 2] + b3 * ctrl[i + 3]


def parse_curve_file(path) -> list[np.ndarray]:
    """The curves of a Mitsuba curve file as (m, 4) arrays, parsed without fiberlab."""
    blocks = [b for b in path.read_text().split("\n\n") if b.strip()]
    return [np.array([[float(v) for v in line.split()] for line in b.strip().split("\n")]) for b in blocks]


# ---- generators ------------------------------------------------------------------------
@pytest.mark.parametrize("make", [hair_patch, hair_ball])
@pytest.mark.parametrize("style", ["straight", "wavy", "curly"])
def test_generators_are_deterministic_per_seed(make, style):
    a, b, c = make(style, strands=300, seed=7), make(style, strands=300, seed=7), make(style, strands=300, seed=8)
    assert np.array_equal(a.points, b.points) and np.array_equal(a.radius, b.radius)
    assert not np.allclose(a.points, c.points, atol=1e-3)


@pytest.mark.parametrize("style,points", [("straight", 16), ("wavy", 24), ("curly", 32)])
def test_counts_and_arc_length_as_requested(style, points):
    L = 0.8
    h = hair_patch(style, strands=500, guides=20, length=L, points=points, seed=2, **CLEAN)
    assert h.num_strands == 500 and h.num_points == 500 * points and np.all(h.counts == points)
    assert h.num_segments == 500 * (points - 1)
    # The polyline is a chord of the curve: at most L, and short by at most the chord error of
    # 8 points per curl turn (1 - sinc(pi/8) = 2.5 %).
    poly = h.lengths()
    assert np.all(poly <= L * (1 + 1e-5)) and np.all(poly >= L * 0.97)
    # The rendered B-spline through the points: its arc length is the requested length.
    ctrl, counts = bspline_control_points(h)
    offs = np.concatenate([[0], np.cumsum(counts)])
    for i in range(0, 500, 50):
        c = ctrl[offs[i]:offs[i + 1], :3]
        u = np.linspace(0, len(c) - 3, 4000)
        arc = np.sum(np.linalg.norm(np.diff(bspline_eval(c, u), axis=0), axis=1))
        assert arc == pytest.approx(L, rel=2e-3), (style, i, arc)   # measured <= 4e-4


def test_length_jitter_spreads_lengths_below_the_requested_length():
    h = hair_patch("straight", strands=400, length=1.0, length_jitter=0.2, frizz=0, seed=1)
    L = h.lengths()
    assert L.max() <= 1.0 + 1e-5 and L.min() >= 0.8 - 1e-3 and L.std() > 0.03


def test_curly_hair_has_the_requested_curl_radius_and_curvature():
    R, P = 0.05, 0.15
    shape = StrandShape(length=1.0, points=64, curl_radius=R, curl_pitch=P, **CLEAN)
    h = hair_patch(shape, strands=40, seed=4)
    for i in range(0, 40, 7):
        p = h.strand(i).astype(np.float64)
        # The helix axis is +y here (patch normal, no jitter): a least-squares circle through the
        # projection onto x-z has the curl radius.
        x, z = p[:, 0], p[:, 2]
        A = np.stack([x, z, np.ones_like(x)], axis=1)
        sol, *_ = np.linalg.lstsq(A, x ** 2 + z ** 2, rcond=None)
        radius = math.sqrt(sol[2] + (sol[0] / 2) ** 2 + (sol[1] / 2) ** 2)
        assert radius == pytest.approx(R, rel=0.01)
        # Curvature radius from circumcircles of consecutive points: a helix's is R (1 + (P/2piR)^2).
        a, b, c = p[:-2], p[1:-1], p[2:]
        ab, bc, ca = (np.linalg.norm(v, axis=1) for v in (b - a, c - b, a - c))
        area2 = np.linalg.norm(np.cross(b - a, c - a), axis=1)
        circum = ab * bc * ca / (2 * area2)
        expected = R * (1 + (P / (2 * math.pi * R)) ** 2)
        assert np.median(circum) == pytest.approx(expected, rel=0.02)
        # Climb per turn: the axial advance over the arc length of one turn is the pitch.
        turn = math.hypot(2 * math.pi * R, P)
        dy = np.interp(turn, np.linspace(0, 1, 64), p[:, 1]) - p[0, 1]
        assert dy == pytest.approx(P, rel=0.02)


def test_wavy_hair_has_the_requested_amplitude():
    A = 0.05
    h = hair_patch("wavy", strands=30, wave_amplitude=A, wave_frequency=2.0, points=48, seed=5, **CLEAN)
    for i in range(30):
        p = h.strand(i).astype(np.float64)
        lateral = p[:, [0, 2]] - p[0, [0, 2]]
        # Planar wave: the lateral offsets lie on one line; their extent is 2 A (two full waves).
        _, sv, vt = np.linalg.svd(lateral - lateral.mean(0))
        along = lateral @ vt[0]
        assert sv[1] < 1e-4 * sv[0] + 1e-6
        assert along.max() - along.min() == pytest.approx(2 * A, rel=0.03)


def test_roots_lie_on_the_patch_and_on_the_ball():
    w, d = 1.2, 0.4
    h = hair_patch("wavy", strands=800, size=(w, d), seed=3)
    r = h.roots
    assert np.all(np.abs(r[:, 1]) < 1e-6)
    assert np.all(np.abs(r[:, 0]) <= w / 2 + 1e-6) and np.all(np.abs(r[:, 2]) <= d / 2 + 1e-6)
    assert r[:, 0].max() - r[:, 0].min() > 0.9 * w       # spread over the whole patch
    R, cap = 0.7, 1.9
    b = hair_ball("curly", strands=800, radius=R, cap_angle=cap, seed=3)
    rr = np.linalg.norm(b.roots.astype(np.float64), axis=1)
    assert np.all(np.abs(rr - R) < 1e-5)
    polar = np.arccos(np.clip(b.roots[:, 1] / rr, -1, 1))
    assert polar.max() <= cap + 1e-5 and polar.max() > cap - 0.1
    # Strands leave the surface outward (straight, no jitter or droop: along the normal).
    s = hair_ball("straight", strands=200, radius=R, seed=1, **CLEAN)
    t = s.points[s.offsets[:-1] + 1] - s.roots
    cosang = np.sum(t * s.roots, axis=1) / (np.linalg.norm(t, axis=1) * R)
    assert np.all(cosang > 0.9999)


def test_children_follow_their_guide():
    # Two guides only: every child is a translated copy of its guide's shape (patch, no frizz).
    h = hair_patch("curly", strands=60, guides=2, seed=9, **CLEAN)
    rel = [h.strand(i) - h.strand(i)[0] for i in range(60)]
    same_as_guide = [min(np.abs(rel[i] - rel[g]).max() for g in (0, 1)) for i in range(60)]
    assert max(same_as_guide) < 1e-5
    assert np.abs(rel[0] - rel[1]).max() > 1e-2          # the two guides differ


def test_generation_is_fast_enough_for_a_benchmark_scene():
    t0 = time.perf_counter()
    h = hair_ball("curly", strands=3000, points=32, seed=0)
    dt = time.perf_counter() - t0
    assert h.num_strands == 3000
    assert dt < 3.0, f"3000 curly strands took {dt:.2f} s"   # ~0.3 s measured; 2 shared cores


@pytest.mark.parametrize("kwargs,needle", [
    (dict(strands=0), "strands"),
    (dict(points=1), "points"),
    (dict(length=-1), "length"),
    (dict(curl_radius=0.05, curl_pitch=0), "curl_pitch"),
    (dict(curl_radius=0.05, curl_pitch=0.05, points=8), "points >="),
    (dict(wobble=1), "unknown strand shape"),
    (dict(guides=10, strands=5), "guides"),
    (dict(size=(1, 0)), "size"),
])
def test_bad_generator_arguments_are_clear_errors(kwargs, needle):
    with pytest.raises(FiberlabError, match=needle):
        hair_patch("straight", **kwargs)
    with pytest.raises(FiberlabError, match="unknown hair style"):
        hair_patch("frizzy")


# ---- Strands -------------------------------------------------------------------------------
def test_strands_validation():
    p = np.zeros((4, 3))
    with pytest.raises(FiberlabError, match="at least one strand"):
        Strands(np.zeros((0, 3)), np.zeros(0), [])
    with pytest.raises(FiberlabError, match="finite"):
        Strands([[0, 0, 0], [np.nan, 0, 0]], 0.1, [2])
    with pytest.raises(FiberlabError, match="radius"):
        Strands(p, [0.1, -0.1, 0.1, 0.1], [2, 2])
    with pytest.raises(FiberlabError, match="add up"):
        Strands(p, 0.1, [2, 3])
    with pytest.raises(FiberlabError, match="radius has"):
        Strands(p, [0.1, 0.1], [2, 2])
    with pytest.raises(FiberlabError, match=">= 2 points"):
        Strands(p, 0.1, [1, 3])
    with pytest.raises(FiberlabError, match="shape"):
        Strands(np.zeros((4, 2)), 0.1, [4])
    with pytest.raises(FiberlabError, match="colour"):
        Strands(p, 0.1, [4], colour=np.zeros((3, 3)))


def test_strands_helpers():
    h = hair_patch("straight", strands=50, seed=0)
    g = hair_ball("wavy", strands=30, seed=0)
    both = Strands.concatenate([h, g])
    assert both.num_strands == 80 and np.array_equal(both.strand(50), g.strand(0))
    down = h.transform(rotation_x(math.pi))
    assert np.all(down.points[:, 1] <= 1e-6) and np.allclose(down.radius, h.radius)
    big = h.transform(np.eye(3) * 2.0, (1, 0, 0))
    assert np.allclose(big.radius, 2 * h.radius) and np.allclose(big.lengths(), 2 * h.lengths(), rtol=1e-5)
    fit = both.fit_to_box((0, 0, 0), (2, 1, 1))
    lo, hi = fit.bbox()
    assert np.all(lo >= -1e-5) and np.all(hi <= np.array([2, 1, 1]) + 1e-5)
    assert np.max(hi - lo - np.array([2, 1, 1])) > -1e-5      # touches the box in one dimension
    assert both.subset([0, 50]).num_points == h.counts[0] + g.counts[0]
    with pytest.raises(AttributeError):
        h.points = None
    with pytest.raises(ValueError):
        h.points[0, 0] = 1


# ---- Mitsuba curve files -------------------------------------------------------------------
@pytest.fixture(scope="module")
def mi():
    import mitsuba

    mitsuba.set_variant("llvm_ad_rgb")
    return mitsuba


@pytest.mark.parametrize("kind", ["bspline", "linear"])
def test_curve_file_round_trip_and_mitsuba_agrees(mi, tmp_path, kind):
    h = hair_ball("curly", strands=120, radius=0.5, seed=11)
    path = write_curves(tmp_path / f"h_{kind}.txt", h, kind)
    back = read_curves(path, kind)
    assert np.array_equal(back.counts, h.counts)
    assert np.abs(back.points - h.points).max() < 2e-6 and np.abs(back.radius - h.radius).max() < 2e-7
    shape = mi.load_dict({"type": f"{kind}curve", "filename": str(path)})
    assert shape.primitive_count() == h.num_segments
    bb = shape.bbox()
    got = np.array([list(bb.min), list(bb.max)])
    # Mitsuba bounds the control points grown by their radii: parse the file without fiberlab.
    rows = np.concatenate(parse_curve_file(path))
    assert len(parse_curve_file(path)) == h.num_strands
    want = np.array([(rows[:, :3] - rows[:, 3:]).min(0), (rows[:, :3] + rows[:, 3:]).max(0)])
    assert np.allclose(got, want, atol=1e-6)
    lo, hi = h.bbox()
    assert np.all(got[0] <= lo + 1e-6) and np.all(got[1] >= hi - 1e-6)


def test_bspline_file_passes_through_every_strand_point(tmp_path):
    h = hair_patch("curly", strands=10, seed=2)
    curves = parse_curve_file(write_curves(tmp_path / "c.txt", h))
    for i, c in enumerate(curves):
        assert len(c) == h.counts[i] + 2
        at_knots = bspline_eval(c, np.arange(len(c) - 2, dtype=float))
        assert np.abs(at_knots[:, :3] - h.strand(i)).max() < 1e-5
        assert np.abs(at_knots[:, 3] - h.radius[h.offsets[i]:h.offsets[i + 1]]).max() < 1e-6


def _cast(mi, scene, target, tangent):
    perp = np.cross(tangent, [0.31, 0.52, 0.79])
    perp /= np.linalg.norm(perp)
    o = target + 0.5 * perp
    si = scene.ray_intersect(mi.Ray3f(mi.Point3f(*map(float, o)), mi.Vector3f(*map(float, -perp))))
    return bool(si.is_valid()[0]), float(si.t[0]), np.cross(tangent, perp)


@pytest.mark.parametrize("kind", ["bspline", "linear"])
def test_rays_hit_the_rendered_strand_where_its_points_are(mi, tmp_path, kind):
    one = hair_patch("curly", strands=3, seed=5).subset([1])
    scene = mi.load_dict({"type": "scene", "hair": curve_shape(one, tmp_path / "one.txt", kind)})
    p, r = one.points.astype(np.float64), one.radius.astype(np.float64)
    for j in (3, 10, 17, len(p) - 2):
        t = p[j + 1] - p[j - 1]
        t /= np.linalg.norm(t)
        hit, dist, side = _cast(mi, scene, p[j], t)
        assert hit and dist == pytest.approx(0.5 - r[j], abs=2e-4 if kind == "bspline" else 1e-3)
        assert not _cast(mi, scene, p[j] + 3 * r[j] * side, t)[0]      # beside the strand: miss
    # A quarter segment from the root: the strand starts at its root.
    t = (p[1] - p[0]) / np.linalg.norm(p[1] - p[0])
    assert _cast(mi, scene, p[0] + 0.25 * (p[1] - p[0]), t)[0]


def test_strand_points_used_directly_as_bspline_control_points_miss_the_root(mi, tmp_path):
    """Why write_curves adds end points: the naive file's curve starts near the 2nd point."""
    one = hair_patch("straight", strands=1, points=8, seed=0, **CLEAN)
    p, r = one.points.astype(np.float64), one.radius
    naive = tmp_path / "naive.txt"
    naive.write_text("".join(f"{a:.9g} {b:.9g} {c:.9g} {d:.9g}\n" for (a, b, c), d in zip(p, r)))
    scene = mi.load_dict({"type": "scene", "hair": {"type": "bsplinecurve", "filename": str(naive)}})
    t = (p[1] - p[0]) / np.linalg.norm(p[1] - p[0])
    assert not _cast(mi, scene, p[0] + 0.25 * (p[1] - p[0]), t)[0]
    ours = mi.load_dict({"type": "scene", "hair": curve_shape(one, tmp_path / "ours.txt")})
    assert _cast(mi, ours, p[0] + 0.25 * (p[1] - p[0]), t)[0]


@pytest.mark.parametrize("text,kind,needle", [
    ("", "bspline", "empty"),
    ("0 0 0 1\n1 0 0 1\n2 0 0 1\n", "bspline", "needs >= 4"),
    ("0 0 0 1\n", "linear", "needs >= 2"),
    ("0 0 0 1\n1 0 0\n", "linear", "expected 4 numbers"),
    ("0 0 0 1\n1 0 x 1\n", "linear", "not a number"),
    ("0 0 0 1\n1 0 nan 1\n", "linear", "not finite"),
    ("0 0 0 1\n" + "1 " * 600 + "\n", "linear", "too long"),
])
def test_malformed_curve_files_are_clear_errors(tmp_path, text, kind, needle):
    p = tmp_path / "bad.txt"
    p.write_text(text)
    with pytest.raises(FiberlabError, match=needle):
        read_curves(p, kind)
    with pytest.raises(FiberlabError, match="no such"):
        read_curves(tmp_path / "missing.txt")
    with pytest.raises(FiberlabError, match="kind"):
        read_curves(p, "bezier")


# ---- .hair files -----------------------------------------------------------------------------
def _hair_with_flags(flags: int, rng) -> HairFile:
    seg = rng.integers(1, 6, 7).astype(np.uint16)
    n_pts = int(seg.sum()) + 7
    if not flags & 1:
        seg = None
        n_pts = 7 * 4
    return HairFile(
        hair_count=7, point_count=n_pts, default_segments=3,
        segments=seg,
        points=rng.normal(size=(n_pts, 3)).astype(np.float32) if flags & 2 else None,
        thickness=rng.uniform(0.01, 0.1, n_pts).astype(np.float32) if flags & 4 else None,
        transparency=rng.uniform(0, 1, n_pts).astype(np.float32) if flags & 8 else None,
        colors=rng.uniform(0, 1, (n_pts, 3)).astype(np.float32) if flags & 16 else None,
        default_thickness=0.25, default_transparency=0.125, default_color=(0.5, 0.25, 0.75),
        info=f"flags {flags}")


@pytest.mark.parametrize("flags", range(32))
def test_hair_round_trip_of_every_flag_combination(tmp_path, flags):
    hf = _hair_with_flags(flags, np.random.default_rng(flags))
    back = read_hair(write_hair(tmp_path / "x.hair", hf))
    assert back.arrays == flags
    for name in ("hair_count", "point_count", "default_segments", "default_thickness",
                 "default_transparency", "default_color", "info"):
        assert getattr(back, name) == getattr(hf, name), name
    for name in ("segments", "points", "thickness", "transparency", "colors"):
        a, b = getattr(hf, name), getattr(back, name)
        assert (a is None and b is None) or np.array_equal(a, b), name
    if flags & 2:
        s = back.to_strands()
        assert np.array_equal(s.counts, back.segment_counts() + 1)
        assert np.array_equal(s.radius, back.thickness_per_point() / 2)
    else:
        with pytest.raises(FiberlabError, match="no points"):
            back.to_strands()


def test_hair_defaults_used_when_arrays_are_absent(tmp_path):
    hf = _hair_with_flags(2, np.random.default_rng(0))      # points only
    back = read_hair(write_hair(tmp_path / "d.hair", hf))
    s = back.to_strands()
    assert np.all(s.counts == 4) and np.all(s.radius == np.float32(0.125))
    assert s.colour is None
    assert np.all(back.transparency_per_point() == np.float32(0.125))
    assert np.all(back.color_per_point() == np.float32([0.5, 0.25, 0.75]))
    assert read_hair_strands(tmp_path / "d.hair", radius=0.01).radius.max() == np.float32(0.01)


def test_hair_strands_round_trip(tmp_path):
    h = hair_patch("wavy", strands=40, seed=1)                 # equal counts, tapered radius
    back = read_hair_strands(write_hair_strands(tmp_path / "w.hair", h))
    assert np.array_equal(back.points, h.points) and np.array_equal(back.counts, h.counts)
    assert np.allclose(back.radius, h.radius, rtol=1e-7)
    mixed = Strands.concatenate([hair_patch("straight", strands=3, points=5, seed=0),
                                 hair_ball("curly", strands=2, points=40, seed=0)]).with_radius(0.02)
    mixed = Strands(mixed.points, mixed.radius, mixed.counts, colour=np.full((mixed.num_points, 3), 0.3))
    hf = HairFile.from_strands(mixed)
    assert hf.segments is not None and hf.thickness is None and hf.default_thickness == pytest.approx(0.04)
    back = read_hair_strands(write_hair(tmp_path / "m.hair", hf))
    assert np.array_equal(back.counts, mixed.counts) and np.allclose(back.colour, 0.3)
    assert np.allclose(back.radius, 0.02)


def test_hair_byte_layout_checked_with_struct(tmp_path):
    pts = np.array([[0, 0, 0], [0, 1, 0], [1, 0, 0], [1, 1, 0], [1, 2, 0]], dtype=np.float32)
    s = Strands(pts, [0.5, 0.25, 1.0, 0.5, 0.25], [2, 3], colour=np.tile([0.1, 0.2, 0.3], (5, 1)))
    raw = write_hair_strands(tmp_path / "l.hair", s, info="layout").read_bytes()
    assert raw[0:4] == b"HAIR"
    hair_count, point_count, bits, d_seg = struct.unpack_from("<4I", raw, 4)
    assert (hair_count, point_count) == (2, 5)
    assert bits == 1 | 2 | 4 | 16                      # segments, points, thickness, colours
    assert struct.unpack_from("<f", raw, 24) == (0.0,)  # default transparency
    assert raw[40:46] == b"layout" and raw[46:128] == b"\0" * 82
    o = 128
    assert struct.unpack_from("<2H", raw, o) == (1, 2)
    o += 4
    assert np.allclose(struct.unpack_from("<15f", raw, o), pts.ravel())
    o += 60
    assert np.allclose(struct.unpack_from("<5f", raw, o), [1.0, 0.5, 2.0, 1.0, 0.5])   # thickness = 2 r
    o += 20
    assert np.allclose(struct.unpack_from("<15f", raw, o), np.tile([0.1, 0.2, 0.3], 5))
    assert len(raw) == o + 60


def _valid_hair_bytes(tmp_path) -> bytes:
    return write_hair_strands(tmp_path / "v.hair", hair_patch("curly", strands=4, points=32, seed=0)).read_bytes()


def _header(raw: bytes, **fields) -> bytes:
    names = ["hair_count", "point_count", "arrays", "d_segments"]
    vals = list(struct.unpack_from("<4I", raw, 4))
    for k, v in fields.items():
        vals[names.index(k)] = v
    return raw[:4] + struct.pack("<4I", *vals) + raw[20:]


def test_malformed_hair_files_are_clear_errors(tmp_path):
    raw = _valid_hair_bytes(tmp_path)           # flags: points + thickness (equal counts)
    n_pts = struct.unpack_from("<I", raw, 8)[0]
    pts_at = 128

    def check(data: bytes, needle: str):
        p = tmp_path / "bad.hair"
        p.write_bytes(data)
        with pytest.raises(FiberlabError, match=needle), warnings.catch_warnings():
            warnings.simplefilter("ignore")          # trailing bytes of a shortened header
            read_hair(p).to_strands()

    check(b"HAIR" + b"\0" * 50, "truncated header")
    check(b"", "truncated header")
    check(b"RIAH" + raw[4:], "not a HAIR file")
    check(raw[:pts_at + 100], "truncated points")
    check(raw[:-4], "truncated thickness")
    check(_header(raw, point_count=n_pts + 1), "truncated|inconsistent")
    check(_header(raw, point_count=n_pts - 2)[:], "inconsistent")
    check(_header(raw, d_segments=30), "inconsistent")
    check(_header(raw, hair_count=0xFFFFFFFF), "absurd")
    check(_header(raw, point_count=0x80000000), "absurd")
    check(_header(raw, hair_count=0), "no strands")
    check(_header(raw, arrays=2 | 4 | 32), "unknown array flag")
    check(_header(raw, arrays=4), "no points")
    # Segments array whose sum disagrees with the point count.
    seg = np.full(4, 31, np.uint16)
    seg[0] = 30
    check(_header(raw, arrays=1 | 2 | 4)[:128] + seg.tobytes() + raw[128:], "inconsistent")
    nan = bytearray(raw)
    struct.pack_into("<f", nan, pts_at + 12 * 5 + 4, float("nan"))
    check(bytes(nan), "non-finite")
    neg = bytearray(raw)
    struct.pack_into("<f", neg, pts_at + 12 * n_pts + 8, -1.0)
    check(bytes(neg), "thickness must be >= 0")
    with pytest.raises(FiberlabError, match="no such"):
        read_hair(tmp_path / "missing.hair")


def test_lying_header_causes_no_large_allocation(tmp_path):
    raw = _valid_hair_bytes(tmp_path)
    p = tmp_path / "liar.hair"
    # 2^31 - 1 points with colours would be ~50 GB; the file is a few kB.
    p.write_bytes(_header(raw, point_count=2**31 - 1, arrays=2 | 4 | 8 | 16))
    tracemalloc.start()
    with pytest.raises(FiberlabError, match="truncated points"):
        read_hair(p)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 10 * 2**20


def test_trailing_bytes_warn_and_single_point_strands_are_dropped(tmp_path):
    raw = _valid_hair_bytes(tmp_path)
    p = tmp_path / "t.hair"
    p.write_bytes(raw + b"junk")
    with pytest.warns(UserWarning, match="4 bytes after"):
        read_hair(p)
    hf = HairFile(hair_count=3, point_count=6, segments=np.array([1, 0, 2], np.uint16),
                  points=np.arange(18, dtype=np.float32).reshape(6, 3))
    with pytest.warns(UserWarning, match="dropped 1 strand"):
        s = hf.to_strands()
    assert np.array_equal(s.counts, [2, 3]) and np.array_equal(s.points[2], [9, 10, 11])


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_corrupted_hair_bytes_never_crash(tmp_path, data):
    raw = bytearray(_valid_hair_bytes(tmp_path))
    for _ in range(data.draw(st.integers(1, 6))):
        i = data.draw(st.integers(0, min(len(raw) - 1, 400)))
        raw[i] = data.draw(st.integers(0, 255))
    cut = data.draw(st.integers(0, len(raw)))
    p = tmp_path / "fuzz.hair"
    p.write_bytes(bytes(raw[:cut]))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            read_hair(p).to_strands()
        except FiberlabError:
            pass


def test_few_guides_on_a_whole_ball_still_give_valid_strands():
    h = hair_ball("wavy", strands=400, guides=1, seed=0)
    assert h.num_strands == 400 and np.all(np.isfinite(h.points))
