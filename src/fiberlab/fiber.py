"""Fiber parameters: validated once, immutable afterwards."""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field
from typing import Iterable, Sequence

from .errors import FiberlabError
from .microfacets import DISTRIBUTIONS, check_distribution


def deg(x: float) -> float:
    """Degrees to radians (the Python API takes radians; the CLI takes degrees where the field does)."""
    return float(x) * math.pi / 180.0


#: the most rays one simulation supports
MAX_RAYS = 10 ** 12


def check_rays(rays, minimum: int = 1, why: str = "") -> int:
    """``rays`` as an int: a whole number >= ``minimum`` (``why`` says why, if not 1) and <= MAX_RAYS."""
    what = "rays must be a positive integer" if minimum == 1 else f"rays must be a whole number >= {minimum}{why}"
    try:
        r = float(rays)
    except (TypeError, ValueError):
        raise FiberlabError(f"{what}, got {rays!r}") from None
    if not math.isfinite(r) or r != int(r) or r < minimum:
        raise FiberlabError(f"{what}, got {rays!r}")
    if r > MAX_RAYS:
        raise FiberlabError(f"rays = {int(r)} is more than this simulator supports (1e12)")
    return int(r)


def finite_number(name: str, value) -> float:
    """``value`` as a finite float (FiberlabError, one line, if it is not a number or not finite)."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise FiberlabError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise FiberlabError(f"{name} must be finite, got {v}")
    return v


def as_mu_a(mu_a: float | Iterable[float]) -> tuple[float, ...]:
    """Normalise an absorption coefficient (scalar, RGB triple or list) to a tuple of floats >= 0."""
    if isinstance(mu_a, (str, bytes)):
        # a string is one value or a comma-separated list, never a sequence of characters
        text = mu_a.decode() if isinstance(mu_a, bytes) else mu_a
        parts = [x.strip() for x in text.split(",")]
        if not all(parts):
            raise FiberlabError(f"mu_a must be a number or a list of numbers, got {mu_a!r}")
        for x in parts:
            try:
                float(x)
            except ValueError:
                raise FiberlabError(f"mu_a must be a number or a list of numbers, got {mu_a!r}") from None
        values = parts
    elif isinstance(mu_a, numbers.Real):
        values = [mu_a]
    else:
        try:
            values = list(mu_a)
        except TypeError:
            raise FiberlabError(f"mu_a must be a number or a list of numbers, got {mu_a!r}") from None
    if not values:
        raise FiberlabError("mu_a must contain at least one value")
    out = tuple(finite_number("mu_a", v) for v in values)
    bad = [v for v in out if v < 0]
    if bad:
        raise FiberlabError(f"mu_a must be >= 0 (absorption per unit fiber radius), got {bad[0]}")
    return out


def distinct_mu_a(mus: tuple[float, ...]) -> tuple[float, ...]:
    """``mus`` unchanged if no value repeats, else a FiberlabError: a result indexed by mu_a (a
    simulation, a model image) cannot tell two equal coordinates apart. A Fiber may repeat values
    (an RGB triple of equal channels renders fine); only a Dataset along mu_a needs them distinct."""
    seen = set()
    for v in mus:
        if v in seen:
            raise FiberlabError(f"mu_a values must be distinct for a result indexed by mu_a; {v:g} is given twice")
        seen.add(v)
    return mus


@dataclass(frozen=True)
class Fiber:
    """A rough dielectric fiber.

    =========  ==================================================================================
    eta        relative index of refraction fiber/medium (hair in air 1.55, in water 1.55/1.33);
               any eta > 0 is physical for the simulator (eta = 1: index-matched)
    beta       microfacet roughness of the surface: Walter's alpha (for Beckmann the RMS slope
               alpha_b, the paper's beta); 0 = smooth
    alpha      tilt of the cuticle scales in **radians** (shading normal rotated toward +x); use
               ``fl.deg(-2)`` for degrees. (The CLI's ``--alpha-deg`` and the Mitsuba plugins'
               ``alpha`` take degrees, as Mitsuba's ``hair`` ``scale_tilt`` does.)
    mu_a       absorption coefficient(s) per unit fiber radius: scalar, RGB or a list
    microfacets  the microfacet distribution of the surface: "beckmann" (the paper's) or "ggx"
    aspect     minor / major axis of the cross-section, 0 < aspect <= 1: the ellipse
               y^2 + z^2 / aspect^2 = 1 (major semi-axis 1 along +y, the unit of every length and
               so of mu_a); 1 = the circle (docs/elliptical.md)
    =========  ==================================================================================
    """

    eta: float = 1.55
    beta: float = 0.04
    alpha: float = 0.0
    mu_a: tuple[float, ...] = field(default=(0.0,))
    microfacets: str = DISTRIBUTIONS[0]
    aspect: float = 1.0

    def __post_init__(self):
        eta = finite_number("eta", self.eta)
        if eta <= 0:
            raise FiberlabError(f"eta must be > 0 (relative index of refraction), got {eta}")
        beta = finite_number("beta", self.beta)
        if beta < 0:
            raise FiberlabError(f"beta must be >= 0 (microfacet roughness; 0 = smooth), got {beta}")
        if beta > 10:
            raise FiberlabError(f"beta = {beta} is not a fiber roughness (expected 0 <= beta <= 10)")
        alpha = finite_number("alpha", self.alpha)
        if abs(alpha) >= math.pi / 4:
            raise FiberlabError(f"alpha (scale tilt, radians) must satisfy |alpha| < pi/4, got {alpha}")
        object.__setattr__(self, "eta", eta)
        object.__setattr__(self, "beta", beta)
        object.__setattr__(self, "alpha", alpha)
        object.__setattr__(self, "mu_a", as_mu_a(self.mu_a))
        object.__setattr__(self, "microfacets", check_distribution(self.microfacets))
        object.__setattr__(self, "aspect", check_aspect(self.aspect))

    @property
    def is_round(self) -> bool:
        """Whether the cross-section is the circle (aspect 1)."""
        return self.aspect == 1.0

    def with_(self, **changes) -> "Fiber":
        """A copy with some parameters changed (validated again)."""
        d = dict(eta=self.eta, beta=self.beta, alpha=self.alpha, mu_a=self.mu_a, microfacets=self.microfacets,
                 aspect=self.aspect)
        d.update(changes)
        return Fiber(**d)


#: the smallest aspect ratio a Fiber takes: the ends of the major axis have the curvature radius
#: aspect^2 (0.0025 here), and flatter ribbons are neither hair nor tested with the float32 tracer
MIN_ASPECT = 0.05


def check_aspect(aspect, name: str = "aspect") -> float:
    """``aspect`` (minor / major axis of the cross-section) as a float in [MIN_ASPECT, 1]."""
    a = finite_number(name, aspect)
    if a <= 0 or a > 1:
        raise FiberlabError(f"{name} (minor / major axis of the cross-section) must satisfy 0 < {name} <= 1, got {a:g}")
    if a < MIN_ASPECT:
        raise FiberlabError(f"{name} = {a:g} is flatter than this simulator supports (>= {MIN_ASPECT})")
    return a


#: ``phi_i`` of a fiber whose orientation is uniformly distributed (a twisting fiber)
UNIFORM_ORIENTATION = "uniform"


def check_phi_i(phi_i, name: str = "phi_i"):
    """The incident azimuth from the major axis (radians, finite), or "uniform" (the average over
    a uniformly distributed orientation)."""
    if isinstance(phi_i, str):
        if phi_i.strip().lower() == UNIFORM_ORIENTATION:
            return UNIFORM_ORIENTATION
        raise FiberlabError(f"{name} must be an angle in radians or \"uniform\", got {phi_i!r}")
    return finite_number(name, phi_i)


def check_theta(name: str, theta: float, open_interval: bool = True) -> float:
    """Validate a longitudinal angle in radians."""
    t = finite_number(name, theta)
    limit = math.pi / 2
    if (open_interval and abs(t) >= limit) or abs(t) > limit:
        rel = "<" if open_interval else "<="
        raise FiberlabError(f"{name} must satisfy |{name}| {rel} pi/2 (radians), got {t}")
    return t


def check_resolution(resolution: Sequence[int]) -> tuple[int, int]:
    try:
        n_phi, n_theta = (int(resolution[0]), int(resolution[1]))
    except (TypeError, ValueError, IndexError):
        raise FiberlabError(f"resolution must be (n_phi, n_theta), got {resolution!r}") from None
    if n_phi <= 0 or n_theta <= 0:
        raise FiberlabError(f"resolution must be positive, got {resolution!r}")
    if n_phi * n_theta > 4_000_000:
        raise FiberlabError(f"resolution {n_phi}x{n_theta} is too large (at most 4 M bins)")
    return n_phi, n_theta
