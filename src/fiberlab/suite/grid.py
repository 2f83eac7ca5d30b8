"""The validation suite's parameter grid: which fibers and incidences are simulated.

A :class:`SuiteGrid` holds five sorted axes — eta, beta, alpha (radians), theta_i, mu_a — and the
fibers' microfacet distribution (Beckmann, the paper's, or GGX: :data:`GGX`). One *task*
is one trace (eta, beta, alpha, theta_i) that tallies every mu_a from the same paths, so the paper's
grid (:data:`PAPER`) is 2·10·5·11 = 1100 tasks and 15 400 simulations.

    grid = load_grid("paper")                     # or "ggx", or a .toml / .yaml file
    grid = grid.subset(beta=[0.04], theta_i=[0.5, 1.0])
    for task in grid.tasks(): task.seeds          # two seeds, one per independent half

An elliptical grid (:data:`ELLIPTICAL`, ``--grid elliptical``) has two more task axes in front,
``aspect`` (minor / major axis) and ``phi_i`` (the light's azimuth from the major axis, radians; the
uniform orientation of a twisting fiber is the value :data:`UNIFORM_PHI_I`, +inf, which keeps the
axis sorted floats and prints as "uniform"): its tasks are (aspect, phi_i, eta, beta, alpha,
theta_i). A round grid (aspect 1 and phi_i 0 alone) keeps the four axes, its store layout and its
seeds as before ellipses existed.

A grid file (TOML or YAML) names any of ``eta``, ``beta``, ``alpha_deg``, ``theta_i``, ``mu_a``,
``microfacets``, ``aspect`` and ``phi_i`` (numbers or "uniform"); a missing key takes the paper's
values (aspect 1, phi_i 0). Every value is validated by :class:`fiberlab.fiber.Fiber` and
:func:`fiberlab.fiber.check_theta`, so a bad grid fails before anything is simulated.

Seeds derive from the task's coordinate *values* (a hash of their float64 bit patterns), never from
indices or run order: the same (eta, beta, alpha, theta_i) gives the same numbers in any grid, in any
order, on any number of machines.
"""
from __future__ import annotations

import hashlib
import itertools
import json
import math
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator, Mapping, Sequence

from ..errors import FiberlabError
from ..fiber import UNIFORM_ORIENTATION, Fiber, as_mu_a, check_aspect, check_theta, deg
from ..microfacets import DISTRIBUTIONS, check_distribution

#: the task axes, in the order of the store's dimensions (mu_a is tallied inside a task)
TASK_AXES = ("eta", "beta", "alpha", "theta_i")
AXES = TASK_AXES + ("mu_a",)
#: the cross-section's axes of an elliptical grid, in front of TASK_AXES
SHAPE_AXES = ("aspect", "phi_i")
ELLIPTICAL_TASK_AXES = SHAPE_AXES + TASK_AXES
#: the phi_i of the uniform orientation (the twisting fiber) on a grid's phi_i axis
UNIFORM_PHI_I = math.inf


def task_axes_of(grid: Mapping) -> tuple[str, ...]:
    """The task axes of a grid given as its JSON table (a store's ``grid`` attribute)."""
    return ELLIPTICAL_TASK_AXES if "aspect" in grid else TASK_AXES


def orientation(phi_i: float):
    """A grid's phi_i value as :func:`fiberlab.simulate` takes it (the number, or "uniform")."""
    return UNIFORM_ORIENTATION if phi_i == UNIFORM_PHI_I else float(phi_i)


def phi_i_label(phi_i: float) -> str:
    return "uniform" if phi_i == UNIFORM_PHI_I else f"{phi_i:.4g}"


def describe_coords(coords: Mapping[str, float]) -> str:
    """A task's coordinates (:attr:`Task.coords`, or a marker's) in words, alpha in degrees."""
    c = coords
    head = f"aspect={c['aspect']:g} phi_i={phi_i_label(c['phi_i'])} " if "aspect" in c else ""
    return (f"{head}eta={c['eta']:g} beta={c['beta']:g} alpha={math.degrees(c['alpha']):+g}° "
            f"theta_i={c['theta_i']:g}")

#: the paper's §2.1 grid, with alpha in degrees as the paper gives it
PAPER_VALUES = {
    "eta": (1.55 / 1.33, 1.55),
    "beta": (0.0025, 0.005, 0.01, 0.02, 0.03, 0.04, 0.06, 0.08, 0.15, 0.3),
    "alpha_deg": (-4.0, -2.0, 0.0, 2.0, 4.0),
    "theta_i": (0.0, 0.25, 0.5, 0.75, 1.0, 1.1, 1.2, 1.3, 1.4, 1.5, 1.55),
    "mu_a": (0.0, 0.003, 0.006, 0.015, 0.03, 0.06, 0.12, 0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0),
}
FILE_KEYS = ("eta", "beta", "alpha_deg", "theta_i", "mu_a", "microfacets", "aspect", "phi_i")
#: the microfacet distribution of a grid that names none (the paper's)
DEFAULT_MICROFACETS = DISTRIBUTIONS[0]


def _axis(name: str, values) -> tuple[float, ...]:
    """A sorted tuple of distinct finite floats, each one valid for its parameter."""
    if isinstance(values, (str, bytes)) or not isinstance(values, Iterable):
        values = [values]
    vals = []
    for v in values:
        if isinstance(v, (bool, str, bytes)):   # a quoted "0.1" in a grid file is a typo, not a number
            raise FiberlabError(f"{name}: expected numbers, got {v!r}")
        try:
            f = float(v)
        except (TypeError, ValueError):
            raise FiberlabError(f"{name}: expected numbers, got {v!r}") from None
        if not math.isfinite(f) and not (name == "phi_i" and f == UNIFORM_PHI_I):
            raise FiberlabError(f"{name}: values must be finite, got {v!r}")
        vals.append(f)
    if not vals:
        raise FiberlabError(f"{name}: the axis has no values")
    if len(set(vals)) != len(vals):
        dup = sorted(v for v in set(vals) if vals.count(v) > 1)
        raise FiberlabError(f"{name}: duplicate value {dup[0]!r}")
    out = tuple(sorted(vals))
    for v in out:                       # the library's own validation, one parameter at a time
        if name == "eta":
            Fiber(eta=v)
        elif name == "beta":
            Fiber(beta=v)
        elif name == "alpha":
            Fiber(alpha=v)
        elif name == "theta_i":
            check_theta("theta_i", v)
        elif name == "aspect":
            check_aspect(v)
    if name == "mu_a":
        as_mu_a(out)
    return out


def task_seed(coords: Mapping[str, float], half: int) -> int:
    """The seed of one half (0 or 1) of the task at ``coords`` (eta, beta, alpha, theta_i; an
    elliptical task's also aspect and phi_i, under their own prefix).

    SHA-256 of the coordinates' float64 bit patterns and the half number, folded to 63 bits: a
    function of the values alone (not of indices, grid or order), so a task re-run anywhere gives
    the same paths; the two halves of a task are independent streams."""
    if "aspect" in coords:
        key = b"fiberlab-suite-elliptical-v1" + struct.pack(
            "<6dB", *(float(coords[a]) for a in ELLIPTICAL_TASK_AXES), int(half))
    else:
        key = b"fiberlab-suite-v1" + struct.pack("<4dB", *(float(coords[a]) for a in TASK_AXES), int(half))
    return int.from_bytes(hashlib.sha256(key).digest()[:8], "little") >> 1


@dataclass(frozen=True)
class Task:
    """One trace of the suite: its position in the grid and its coordinate values."""

    index: tuple[int, ...]                    # into the task axes: (aspect, phi_i,) eta, beta, alpha, theta_i
    eta: float
    beta: float
    alpha: float
    theta_i: float
    microfacets: str = DEFAULT_MICROFACETS
    aspect: float = 1.0
    phi_i: float = 0.0                        # UNIFORM_PHI_I: the uniform orientation

    @property
    def axes(self) -> tuple[str, ...]:
        """The task axes of its grid (an elliptical grid's task has six indices)."""
        return ELLIPTICAL_TASK_AXES if len(self.index) == len(ELLIPTICAL_TASK_AXES) else TASK_AXES

    @property
    def coords(self) -> dict[str, float]:
        return {a: getattr(self, a) for a in self.axes}

    @property
    def orientation(self):
        """phi_i as :func:`fiberlab.simulate` takes it."""
        return orientation(self.phi_i)

    @property
    def key(self) -> str:
        """The marker name: ``<ie>-<ib>-<ia>-<it>`` (an elliptical grid's ``<ic>-<io>-<ie>-<ib>-<ia>-<it>``)."""
        return "-".join(str(i) for i in self.index)

    @property
    def seeds(self) -> tuple[int, int]:
        """Seeds of the two independent halves."""
        return task_seed(self.coords, 0), task_seed(self.coords, 1)

    def fiber(self) -> Fiber:
        return Fiber(eta=self.eta, beta=self.beta, alpha=self.alpha, microfacets=self.microfacets, aspect=self.aspect)

    def describe(self) -> str:
        tail = "" if self.microfacets == DEFAULT_MICROFACETS else f" {self.microfacets}"
        return describe_coords(self.coords) + tail


@dataclass(frozen=True)
class SuiteGrid:
    """The suite's five axes, sorted ascending; alpha in radians; and the fibers' microfacet
    distribution (the same for every task: seeds depend on the axes' values only). Validated on
    construction."""

    eta: tuple[float, ...]
    beta: tuple[float, ...]
    alpha: tuple[float, ...]
    theta_i: tuple[float, ...]
    mu_a: tuple[float, ...]
    microfacets: str = DEFAULT_MICROFACETS
    aspect: tuple[float, ...] = (1.0,)
    phi_i: tuple[float, ...] = (0.0,)

    def __post_init__(self):
        for name in AXES + SHAPE_AXES:
            object.__setattr__(self, name, _axis(name, getattr(self, name)))
        object.__setattr__(self, "microfacets", check_distribution(self.microfacets))

    @property
    def is_elliptical(self) -> bool:
        """Whether the grid has cross-section axes (any aspect or phi_i but the round fiber's 1 and 0)."""
        return self.aspect != (1.0,) or self.phi_i != (0.0,)

    @property
    def task_axes(self) -> tuple[str, ...]:
        return ELLIPTICAL_TASK_AXES if self.is_elliptical else TASK_AXES

    @property
    def shape(self) -> tuple[int, ...]:
        """Number of values on each task axis."""
        return tuple(len(getattr(self, a)) for a in self.task_axes)

    @property
    def n_tasks(self) -> int:
        return math.prod(self.shape)

    def tasks(self) -> Iterator[Task]:
        """Every task, in grid order (the first axis slowest, theta_i fastest)."""
        for index in itertools.product(*(range(n) for n in self.shape)):
            yield self.task(index)

    def task(self, index: Sequence[int]) -> Task:
        index = tuple(int(i) for i in index)
        axes = self.task_axes
        if len(index) != len(axes):
            raise FiberlabError(f"task index {index} does not have one entry per task axis ({', '.join(axes)})")
        for i, n, a in zip(index, self.shape, axes):
            if not 0 <= i < n:
                raise FiberlabError(f"task index {index} is outside the grid ({a} has {n} values)")
        v = {a: getattr(self, a)[i] for a, i in zip(axes, index)}
        return Task(index, v["eta"], v["beta"], v["alpha"], v["theta_i"], self.microfacets,
                    v.get("aspect", 1.0), v.get("phi_i", 0.0))

    def nearest_task(self, eta: float, beta: float, alpha: float, theta_i: float, aspect: float = 1.0,
                     phi_i: float = 0.0) -> Task:
        """The task whose coordinates are nearest to these on each axis (alpha in radians; the
        uniform orientation is nearest only to itself)."""
        want = dict(eta=eta, beta=beta, alpha=alpha, theta_i=theta_i, aspect=aspect, phi_i=phi_i)

        def distance(a, v):
            return 0.0 if v == want[a] else abs(v - want[a]) if math.isfinite(v - want[a]) else math.inf
        index = [min(range(len(getattr(self, a))), key=lambda i: distance(a, getattr(self, a)[i]))
                 for a in self.task_axes]
        return self.task(index)

    def subset(self, **axes) -> "SuiteGrid":
        """This grid with some axes replaced (``alpha`` in radians or ``alpha_deg`` in degrees) and,
        with ``microfacets``, another distribution; ``None`` keeps an axis."""
        microfacets = axes.pop("microfacets", None) or self.microfacets
        if axes.get("phi_i") is not None:
            axes["phi_i"] = phi_i_values(axes["phi_i"])
        if "alpha_deg" in axes:
            if axes.get("alpha") is not None:
                raise FiberlabError("give alpha or alpha_deg, not both")
            a = axes.pop("alpha_deg")
            axes["alpha"] = None if a is None else [deg(x) for x in _axis("alpha_deg", a)]
        unknown = set(axes) - set(AXES + SHAPE_AXES)
        if unknown:
            raise FiberlabError(f"unknown grid axis {sorted(unknown)[0]!r}; axes: {', '.join(AXES + SHAPE_AXES)}, "
                                "alpha_deg")
        values = {a: getattr(self, a) for a in AXES + SHAPE_AXES}
        values.update({k: v for k, v in axes.items() if v is not None})
        return SuiteGrid(**values, microfacets=microfacets)

    def to_json(self) -> str:
        """Canonical JSON (float reprs round-trip exactly): the grid's identity in a store. The
        paper's distribution is implied, so a Beckmann grid's identity has only the five axes, and a
        round grid's has no aspect or phi_i (the uniform orientation is written Infinity)."""
        d = {a: list(getattr(self, a)) for a in AXES + (SHAPE_AXES if self.is_elliptical else ())}
        if self.microfacets != DEFAULT_MICROFACETS:
            d["microfacets"] = self.microfacets
        return json.dumps(d, sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> "SuiteGrid":
        d = json.loads(text)
        shape = {a: d[a] for a in SHAPE_AXES if a in d}
        return cls(**{a: d[a] for a in AXES}, microfacets=d.get("microfacets", DEFAULT_MICROFACETS), **shape)


def phi_i_values(values) -> list:
    """A phi_i axis from numbers and "uniform" (the uniform orientation, UNIFORM_PHI_I)."""
    if isinstance(values, (str, bytes)) or not isinstance(values, Iterable):
        values = [values]
    out = []
    for v in values:
        if isinstance(v, str) and v.strip().lower() == "uniform":
            out.append(UNIFORM_PHI_I)
        elif isinstance(v, float) and v == UNIFORM_PHI_I:
            out.append(v)
        else:
            if isinstance(v, str):
                raise FiberlabError(f"phi_i: expected numbers or 'uniform', got {v!r}")
            out.append(v)
    return out


def from_values(values: Mapping[str, object], source: str = "grid") -> SuiteGrid:
    """A grid from file-style keys (eta, beta, alpha_deg, theta_i, mu_a, microfacets); missing keys
    take the paper's values."""
    unknown = set(values) - set(FILE_KEYS)
    if unknown:
        raise FiberlabError(f"{source}: unknown key {sorted(unknown)[0]!r}; allowed: {', '.join(FILE_KEYS)}")
    v = {k: values.get(k, PAPER_VALUES[k]) for k in FILE_KEYS if k in PAPER_VALUES}
    try:
        alpha = [deg(x) for x in _axis("alpha_deg", v["alpha_deg"])]
        return SuiteGrid(eta=v["eta"], beta=v["beta"], alpha=alpha, theta_i=v["theta_i"], mu_a=v["mu_a"],
                         microfacets=values.get("microfacets", DEFAULT_MICROFACETS),
                         aspect=values.get("aspect", (1.0,)), phi_i=phi_i_values(values.get("phi_i", (0.0,))))
    except FiberlabError as e:
        raise FiberlabError(f"{source}: {e}") from None


#: the paper's §2.1 grid: 1100 traces, 15 400 simulations
PAPER = from_values({}, "paper")
#: the paper's theta_i x beta x alpha for GGX fibers at eta 1.55 and three absorptions: 550 traces
GGX = from_values({"eta": [1.55], "mu_a": [0.0, 0.25, 1.0], "microfacets": "ggx"}, "ggx")
#: elliptical fibers: aspect 1, 0.85, 0.7, 0.55 x phi_i 0, pi/4, pi/2, uniform x a thinned paper grid
#: (eta 1.55; beta 0.02, 0.08, 0.3; alpha -2, +2 deg; theta_i 0.25, 0.75, 1.2; mu_a 0, 0.25, 1):
#: 288 traces (docs/elliptical.md)
ELLIPTICAL = from_values({"aspect": [1.0, 0.85, 0.7, 0.55], "phi_i": [0.0, math.pi / 4, math.pi / 2, "uniform"],
                          "eta": [1.55], "beta": [0.02, 0.08, 0.3], "alpha_deg": [-2.0, 2.0],
                          "theta_i": [0.25, 0.75, 1.2], "mu_a": [0.0, 0.25, 1.0]}, "elliptical")
#: the grids `--grid` names
NAMED = {"paper": PAPER, "ggx": GGX, "elliptical": ELLIPTICAL}


def load_grid(spec: str | Path) -> SuiteGrid:
    """A named grid (:data:`NAMED`: ``"paper"``, ``"ggx"``) or the path of a TOML (.toml) or YAML
    (.yaml, .yml) grid file."""
    if str(spec) in NAMED:
        return NAMED[str(spec)]
    path = Path(spec)
    if not path.is_file():
        raise FiberlabError(f"--grid: {spec!r} is neither a named grid ({', '.join(NAMED)}) nor a grid file")
    text = path.read_text()
    suffix = path.suffix.lower()
    try:
        if suffix == ".toml":
            try:
                import tomllib
            except ModuleNotFoundError:  # Python 3.10
                import tomli as tomllib

            data = tomllib.loads(text)
        elif suffix in (".yaml", ".yml"):
            import yaml

            data = yaml.safe_load(text)
        else:
            raise FiberlabError(f"{path}: grid files are .toml or .yaml, got {suffix or 'no suffix'!r}")
    except FiberlabError:
        raise
    except Exception as e:  # syntax errors of either format: say where
        raise FiberlabError(f"{path}: cannot parse ({type(e).__name__}: {e})".replace("\n", " ")) from None
    if not isinstance(data, dict):
        raise FiberlabError(f"{path}: expected a table of axes ({', '.join(FILE_KEYS)})")
    if not data:                        # missing keys take the paper's values: an empty file is not a grid
        raise FiberlabError(f"{path}: the grid file names no axis ({', '.join(FILE_KEYS)}); for the paper's "
                            "whole grid use --grid paper")
    return from_values(data, str(path))


def parse_axis(text: str, name: str) -> list[float]:
    """A comma-separated CLI list; a value may be a quotient such as ``1.55/1.33``."""
    out = []
    for part in str(text).replace(";", ",").split(","):
        part = part.strip()
        if not part:
            continue
        try:
            if "/" in part:
                num, _, den = part.partition("/")
                out.append(float(num) / float(den))
            else:
                out.append(float(part))
        except (ValueError, ZeroDivisionError):
            raise FiberlabError(f"{name}: expected comma-separated numbers (a/b allowed), got {part!r}") from None
    if not out:
        raise FiberlabError(f"{name}: expected at least one number")
    return out


__all__ = ["SuiteGrid", "Task", "PAPER", "GGX", "ELLIPTICAL", "NAMED", "DEFAULT_MICROFACETS", "PAPER_VALUES",
           "TASK_AXES", "AXES", "SHAPE_AXES", "ELLIPTICAL_TASK_AXES", "UNIFORM_PHI_I", "task_axes_of", "orientation",
           "phi_i_label", "phi_i_values", "describe_coords", "load_grid", "from_values", "task_seed", "parse_axis"]
