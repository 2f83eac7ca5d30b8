"""Cem Yuksel's HAIR binary format (http://www.cemyuksel.com/research/hairmodels/), read and written.

Layout implemented (little-endian, as cyHairFile writes it on x86; byte offsets):

    offset  size  type        field
         0     4  char[4]     signature, must be b"HAIR"
         4     4  uint32      hair_count   S (number of strands)
         8     4  uint32      point_count  N (number of points of all strands)
        12     4  uint32      arrays: bit flags of the arrays present
                              1 segments, 2 points, 4 thickness, 8 transparency, 16 colours
        16     4  uint32      default segment count (per strand, when no segments array)
        20     4  float32     default thickness (when no thickness array)
        24     4  float32     default transparency (when no transparency array)
        28    12  float32[3]  default colour RGB (when no colour array)
        40    88  char[88]    information string, NUL padded
       128                    then the present arrays, in this order:
                              segments      uint16[S]   segments (points - 1) of each strand
                              points        float32[3N] xyz, strand after strand, root to tip
                              thickness     float32[N]  per point
                              transparency  float32[N]  per point
                              colours       float32[3N] RGB per point

Strand i has segments[i] + 1 points, so sum(segments) + S = N (or S (default + 1) = N without the
segments array). Convention here: thickness is the fiber *diameter*, so radius = thickness / 2.
Transparency has no place in :class:`Strands` and is dropped by :meth:`HairFile.to_strands`.

The reader never trusts the header: it checks every array's extent against the file's size
before reading it (a lying header cannot cause a large allocation or a read past the end), checks
the counts against each other and the values for NaN, and raises a FiberlabError naming the
problem. Unknown flag bits (e.g. LuxRender's UV array, bit 32) are refused rather than guessed.
"""
from __future__ import annotations

import math
import os
import struct
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import FiberlabError
from .hair_geometry import Strands

SIGNATURE = b"HAIR"
HEADER = struct.Struct("<4sIIII f f 3f 88s")
assert HEADER.size == 128
INFO_SIZE = 88

SEGMENTS_BIT, POINTS_BIT, THICKNESS_BIT, TRANSPARENCY_BIT, COLORS_BIT = 1, 2, 4, 8, 16
KNOWN_BITS = SEGMENTS_BIT | POINTS_BIT | THICKNESS_BIT | TRANSPARENCY_BIT | COLORS_BIT
# (bit, attribute, dtype, values per entry, entries counted by "hair" or "point")
_ARRAYS = (
    (SEGMENTS_BIT, "segments", "<u2", 1, "hair"),
    (POINTS_BIT, "points", "<f4", 3, "point"),
    (THICKNESS_BIT, "thickness", "<f4", 1, "point"),
    (TRANSPARENCY_BIT, "transparency", "<f4", 1, "point"),
    (COLORS_BIT, "colors", "<f4", 3, "point"),
)
# Counts above this are not hair models (2^31 points is 24 GiB of positions): refuse, do not try.
MAX_COUNT = 2**31 - 1


@dataclass(frozen=True, eq=False)
class HairFile:
    """The contents of a HAIR file: header values plus whichever arrays are present (else None).

    Arrays: segments (S,) uint16, points (N, 3), thickness (N,), transparency (N,), colors (N, 3)
    float32. Use :meth:`segment_counts`, :meth:`thickness_per_point`, ... for values with the
    header defaults filled in, :meth:`to_strands` / :meth:`from_strands` to convert.
    """

    hair_count: int
    point_count: int
    segments: np.ndarray | None = None
    points: np.ndarray | None = None
    thickness: np.ndarray | None = None
    transparency: np.ndarray | None = None
    colors: np.ndarray | None = None
    default_segments: int = 0
    default_thickness: float = 1.0
    default_transparency: float = 0.0
    default_color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    info: str = ""

    def __post_init__(self):
        for name in ("hair_count", "point_count", "default_segments"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 0 <= v <= MAX_COUNT:
                raise FiberlabError(f"HAIR {name} must be an integer in [0, {MAX_COUNT}], got {v!r}")
            object.__setattr__(self, name, int(v))
        if self.hair_count == 0:
            raise FiberlabError("HAIR file has no strands (hair_count = 0)")
        if self.hair_count > self.point_count:
            raise FiberlabError(f"HAIR counts are inconsistent: {self.hair_count} strands but only "
                                f"{self.point_count} points (a strand has >= 1 point)")
        for bit, name, dtype, width, per in _ARRAYS:
            a = getattr(self, name)
            if a is None:
                continue
            n = self.hair_count if per == "hair" else self.point_count
            shape = (n,) if width == 1 else (n, width)
            try:
                arr = np.ascontiguousarray(a, dtype=np.dtype(dtype).newbyteorder("="))
            except (TypeError, ValueError, OverflowError):
                raise FiberlabError(f"HAIR {name} array must be numeric") from None
            if arr.shape != shape:
                raise FiberlabError(f"HAIR {name} array must have shape {shape}, got {arr.shape}")
            if name == "segments" and not np.array_equal(arr, np.asarray(a)):
                raise FiberlabError("HAIR segments must be integers in [0, 65535]")
            arr.flags.writeable = False
            object.__setattr__(self, name, arr)
        # Counts first: with a wrong count every later array is misaligned, and its values
        # (a "negative thickness") would only hide the real problem.
        counts = self.segment_counts()
        total = int(counts.sum()) + self.hair_count
        if total != self.point_count:
            src = "segments array" if self.segments is not None else f"default segment count {self.default_segments}"
            raise FiberlabError(f"HAIR counts are inconsistent: the {src} gives {total} points "
                                f"for {self.hair_count} strands, header says {self.point_count}")
        for name in ("points", "thickness", "transparency", "colors"):
            arr = getattr(self, name)
            if arr is None:
                continue
            if not np.all(np.isfinite(arr)):
                flat = np.flatnonzero(~np.isfinite(arr.reshape(len(arr), -1)).all(axis=1))
                raise FiberlabError(f"HAIR {name} array has non-finite values (entry {int(flat[0])})")
            if name == "thickness" and np.any(arr < 0):
                raise FiberlabError(f"HAIR thickness must be >= 0 (entry {int(np.argmax(arr < 0))} is negative)")
        if self.thickness is None and not (math.isfinite(self.default_thickness) and self.default_thickness >= 0):
            raise FiberlabError(f"HAIR default thickness must be finite and >= 0, got {self.default_thickness}")
        if self.transparency is None and not math.isfinite(self.default_transparency):
            raise FiberlabError("HAIR default transparency is not finite")
        col = tuple(float(c) for c in self.default_color)
        if len(col) != 3 or (self.colors is None and not all(math.isfinite(c) for c in col)):
            raise FiberlabError(f"HAIR default colour must be 3 finite numbers, got {self.default_color}")
        object.__setattr__(self, "default_color", col)
        object.__setattr__(self, "default_thickness", float(self.default_thickness))
        object.__setattr__(self, "default_transparency", float(self.default_transparency))
        info = self.info.decode("latin-1") if isinstance(self.info, bytes) else str(self.info)
        if len(info.encode("utf-8")) > INFO_SIZE:
            raise FiberlabError(f"HAIR info string must fit in {INFO_SIZE} bytes (UTF-8), got {len(info.encode())}")
        object.__setattr__(self, "info", info)

    @property
    def arrays(self) -> int:
        """The header's bit flags for the arrays present."""
        return sum(bit for bit, name, *_ in _ARRAYS if getattr(self, name) is not None)

    def segment_counts(self) -> np.ndarray:
        """Segments per strand (S,) int64: the array, or the default for every strand."""
        if self.segments is not None:
            return self.segments.astype(np.int64)
        return np.full(self.hair_count, self.default_segments, dtype=np.int64)

    def thickness_per_point(self) -> np.ndarray:
        return self.thickness if self.thickness is not None else np.full(self.point_count, self.default_thickness, np.float32)

    def transparency_per_point(self) -> np.ndarray:
        return (self.transparency if self.transparency is not None
                else np.full(self.point_count, self.default_transparency, np.float32))

    def color_per_point(self) -> np.ndarray:
        return self.colors if self.colors is not None else np.tile(np.float32(self.default_color), (self.point_count, 1))

    def to_strands(self, radius: float | None = None) -> Strands:
        """Strands with radius = thickness / 2 (or the given ``radius`` everywhere) and the colour
        array when present. Strands of a single point (0 segments) cannot be rendered as curves:
        they are dropped with a warning."""
        if self.points is None:
            raise FiberlabError("HAIR file has no points array (flag 2 unset): no geometry to convert")
        counts = self.segment_counts() + 1
        rad = self.thickness_per_point() * np.float32(0.5) if radius is None else np.float32(radius)
        colour = self.colors
        keep = counts >= 2
        if not np.all(keep):
            warnings.warn(f"HAIR file: dropped {int((~keep).sum())} strand(s) with a single point", stacklevel=2)
            if not np.any(keep):
                raise FiberlabError("HAIR file has only single-point strands: nothing to render")
            per_point = np.repeat(keep, counts)
            pts = self.points[per_point]
            rad = rad[per_point] if np.ndim(rad) else rad
            colour = None if colour is None else colour[per_point]
            return Strands(pts, rad, counts[keep], colour)
        return Strands(self.points, rad, counts, colour)

    @classmethod
    def from_strands(cls, strands: Strands, info: str = "written by fiberlab",
                     transparency: float = 0.0) -> "HairFile":
        """The HAIR contents for ``strands``: thickness = 2 radius; the segments and thickness
        arrays are replaced by header defaults when every strand (point) has the same value."""
        if not isinstance(strands, Strands):
            raise FiberlabError(f"from_strands needs Strands, got {type(strands).__name__}")
        if int(strands.counts.max()) > 65536:
            raise FiberlabError("HAIR stores segments as uint16: a strand may have at most 65536 points")
        seg = (strands.counts - 1).astype(np.uint16)
        uniform_seg = bool(np.all(seg == seg[0]))
        thick = strands.radius * np.float32(2.0)
        uniform_thick = bool(np.all(thick == thick[0]))
        return cls(
            hair_count=strands.num_strands, point_count=strands.num_points,
            segments=None if uniform_seg else seg, points=strands.points,
            thickness=None if uniform_thick else thick, colors=strands.colour,
            default_segments=int(seg[0]) if uniform_seg else 0,
            default_thickness=float(thick[0]) if uniform_thick else 1.0,
            default_transparency=float(transparency), info=info)


def write_hair(path, hair: HairFile) -> Path:
    """Write ``hair`` (a :class:`HairFile`) to ``path`` in the layout of the module text."""
    if not isinstance(hair, HairFile):
        raise FiberlabError(f"write_hair needs a HairFile, got {type(hair).__name__} (see HairFile.from_strands)")
    path = Path(path)
    header = HEADER.pack(SIGNATURE, hair.hair_count, hair.point_count, hair.arrays, hair.default_segments,
                         hair.default_thickness, hair.default_transparency, *hair.default_color,
                         hair.info.encode("utf-8").ljust(INFO_SIZE, b"\0"))
    tmp = path.with_name(path.name + ".part")
    try:
        with open(tmp, "wb") as f:
            f.write(header)
            for bit, name, dtype, *_ in _ARRAYS:
                a = getattr(hair, name)
                if a is not None:
                    f.write(np.ascontiguousarray(a, dtype=dtype).tobytes())
        os.replace(tmp, path)
    except OSError as e:
        raise FiberlabError(f"cannot write {path}: {e.strerror or e}") from None
    return path


def read_hair(path) -> HairFile:
    """Read a HAIR file, checking it (see the module text); FiberlabError on any malformation."""
    path = Path(path)
    try:
        f = open(path, "rb")
    except FileNotFoundError:
        raise FiberlabError(f"no such HAIR file: {path}") from None
    except OSError as e:
        raise FiberlabError(f"cannot open HAIR file {path}: {e.strerror or e}") from None
    with f:
        size = os.fstat(f.fileno()).st_size
        head = f.read(HEADER.size)
        if len(head) < HEADER.size:
            raise FiberlabError(f"{path}: truncated header ({len(head)} of {HEADER.size} bytes)")
        sig, n_hair, n_pts, bits, d_seg, d_thick, d_transp, r, g, b, info = HEADER.unpack(head)
        if sig != SIGNATURE:
            raise FiberlabError(f"{path}: not a HAIR file (signature {sig!r}, expected {SIGNATURE!r})")
        if bits & ~KNOWN_BITS:
            raise FiberlabError(f"{path}: unknown array flag bits 0x{bits & ~KNOWN_BITS:x} "
                                f"(known: 1 segments, 2 points, 4 thickness, 8 transparency, 16 colours)")
        for name, v in (("strand count", n_hair), ("point count", n_pts)):
            if v > MAX_COUNT:
                raise FiberlabError(f"{path}: absurd {name} {v} in the header (negative as int32 or > 2^31 - 1)")
        # Every array's extent, checked against the file size before anything is read.
        offset = HEADER.size
        extents = []
        for bit, name, dtype, width, per in _ARRAYS:
            if not bits & bit:
                continue
            n = (n_hair if per == "hair" else n_pts) * width
            nbytes = n * np.dtype(dtype).itemsize
            if offset + nbytes > size:
                raise FiberlabError(f"{path}: truncated {name} array: the header promises {nbytes} bytes at offset "
                                    f"{offset}, the file has {max(0, size - offset)} there")
            extents.append((name, dtype, width, n))
            offset += nbytes
        if offset < size:
            warnings.warn(f"{path}: {size - offset} bytes after the last array are ignored", stacklevel=2)
        arrays = {}
        for name, dtype, width, n in extents:
            a = np.fromfile(f, dtype=dtype, count=n)
            if a.size != n:  # the file shrank while we read it
                raise FiberlabError(f"{path}: truncated {name} array")
            arrays[name] = a if width == 1 else a.reshape(-1, width)
    text = info.split(b"\0", 1)[0].decode("utf-8", errors="replace")
    try:
        return HairFile(hair_count=n_hair, point_count=n_pts, default_segments=d_seg, default_thickness=d_thick,
                        default_transparency=d_transp, default_color=(r, g, b), info=text, **arrays)
    except FiberlabError as e:
        raise FiberlabError(f"{path}: {e}") from None


def read_hair_strands(path, radius: float | None = None) -> Strands:
    """Read a HAIR file straight into :class:`Strands` (see :meth:`HairFile.to_strands`)."""
    return read_hair(path).to_strands(radius)


def write_hair_strands(path, strands: Strands, info: str = "written by fiberlab") -> Path:
    """Write :class:`Strands` as a HAIR file (see :meth:`HairFile.from_strands`)."""
    return write_hair(path, HairFile.from_strands(strands, info=info))
