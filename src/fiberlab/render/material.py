"""One hair material as renderers spell it, and the fiber it is.

:class:`HairMaterial` is what the Mitsuba plugins, ``fiberlab render`` and the scenes take: the
fiber's parameters in Mitsuba's units (``alpha`` in degrees, as ``hair``'s ``scale_tilt``; the
absorption per unit radius as an RGB ``sigma_a`` or as melanin concentrations) with Mitsuba's
``hair`` defaults, and the microfacet distribution. :meth:`HairMaterial.fiber` is the
:class:`~fiberlab.Fiber` it describes, and the Fiber's own checks are the material's (one set of
rules for eta, beta, alpha, the absorption and the distribution); a model's own requirements (eta
> 1, beta > 0) are the model's. A model's options are not part of the material: they are declared by
the model (:mod:`fiberlab.models.options`) and passed beside it.

No Mitsuba here: the scenes, the CLI and the plugins share this module.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from ..errors import FiberlabError
from ..fiber import Fiber, check_aspect, finite_number
from ..microfacets import DISTRIBUTIONS

__all__ = ["HairMaterial", "check_cross_section", "EUMELANIN_SIGMA_A", "PHEOMELANIN_SIGMA_A", "sigma_a_from_melanin", "MATERIAL_KEYS",
           "material_table"]

#: absorption per unit radius per unit concentration (d'Eon et al. 2011 / pbrt-v4 / Mitsuba ``hair``)
EUMELANIN_SIGMA_A = (0.419, 0.697, 1.37)
PHEOMELANIN_SIGMA_A = (0.187, 0.4, 1.05)

#: the parameter names of a material in a Mitsuba BSDF (what the plugins read as the material)
MATERIAL_KEYS = ("eta", "beta", "alpha", "sigma_a", "eumelanin", "pheomelanin", "aspect_ratio")


def sigma_a_from_melanin(eumelanin: float, pheomelanin: float) -> tuple[float, float, float]:
    """sigma_a (RGB, per unit radius) of a fiber with these pigment concentrations."""
    if eumelanin < 0 or pheomelanin < 0 or not (math.isfinite(eumelanin) and math.isfinite(pheomelanin)):
        raise FiberlabError(f"melanin concentrations must be finite and >= 0, got {eumelanin}, {pheomelanin}")
    return tuple(eumelanin * e + pheomelanin * p for e, p in zip(EUMELANIN_SIGMA_A, PHEOMELANIN_SIGMA_A))


def _number(name: str, value) -> float:
    """:func:`~fiberlab.fiber.finite_number`, refusing a bool (a Mitsuba or dict parameter of the wrong type)."""
    if isinstance(value, bool):
        raise FiberlabError(f"{name} must be a number, got {value!r}")
    return finite_number(name, value)


def _rgb(value) -> tuple[float, float, float]:
    """sigma_a as three floats: a number, three numbers, a Mitsuba colour, or a scene dict's
    ``{"type": "rgb", "value": ...}``."""
    if isinstance(value, dict):
        if value.get("type") != "rgb" or "value" not in value:
            raise FiberlabError(f"sigma_a must be an rgb value, got {value!r}")
        value = value["value"]
    try:
        rgb = [float(value)] * 3 if isinstance(value, (int, float)) else [float(x) for x in value]
    except (TypeError, ValueError):
        raise FiberlabError(f"sigma_a must be three numbers, got {value!r}") from None
    if len(rgb) != 3:
        raise FiberlabError(f"sigma_a must be three numbers, got {value!r}")
    return tuple(rgb)


@dataclass(frozen=True)
class HairMaterial:
    """A hair material (module docstring).

    ===========  =========  ====================================================================
    eta          1.55       index of refraction of the fiber (keratin)
    beta         0.3        Beckmann roughness, the RMS slope of the surface (as everywhere in
                            fiberlab; ``chiang2016``'s pbrt roughnesses are derived from it)
    alpha_deg    2.0        scale tilt in degrees (Mitsuba's ``scale_tilt`` default)
    eumelanin    1.3        melanin concentrations, defaults as Mitsuba's ``hair`` (dark brown:
    pheomelanin  0.2        sigma_a = 1.3 (0.419, 0.697, 1.37) + 0.2 (0.187, 0.4, 1.05) per unit
                            radius); 0.8 and 0 is the medium brown of the docs' gallery
    sigma_a      None       RGB absorption per unit fiber radius; replaces the melanins if given
    microfacets  beckmann   the microfacet distribution (``beckmann`` or ``ggx``; the models that
                            read it declare it as an option)
    aspect_ratio 1.0        minor / major axis of the cross-section (docs/elliptical.md): a model of
                            elliptical fibers renders it, fiberlab2026 as the twisting fiber's
                            orientation average, huang2022 at a random orientation per curve
                            segment (a strand that twists); the round models take 1 only
    ===========  =========  ====================================================================
    """

    eta: float = 1.55
    beta: float = 0.3
    alpha_deg: float = 2.0
    eumelanin: float = 1.3
    pheomelanin: float = 0.2
    sigma_a: tuple[float, float, float] | None = None
    microfacets: str = DISTRIBUTIONS[0]
    aspect_ratio: float = 1.0

    def __post_init__(self):
        for name in ("eta", "beta", "alpha_deg", "eumelanin", "pheomelanin", "aspect_ratio"):
            object.__setattr__(self, name, _number(name, getattr(self, name)))
        if self.eumelanin < 0 or self.pheomelanin < 0:
            raise FiberlabError(f"melanin concentrations must be >= 0, got {self.eumelanin}, {self.pheomelanin}")
        if self.sigma_a is not None:
            object.__setattr__(self, "sigma_a", _rgb(self.sigma_a))
        fiber = self.fiber()                      # the Fiber's rules are the material's
        object.__setattr__(self, "microfacets", fiber.microfacets)

    @classmethod
    def from_mapping(cls, props, rgb_of=_rgb) -> "HairMaterial":
        """The material of a BSDF's parameters: ``props`` has ``in`` and ``get`` (Mitsuba's
        ``Properties`` or a scene dict); ``rgb_of`` reads a given ``sigma_a`` value."""
        kw = {}
        for key, attr in (("eta", "eta"), ("beta", "beta"), ("alpha", "alpha_deg"), ("aspect_ratio", "aspect_ratio")):
            if key in props:
                kw[attr] = _number(key, props.get(key))
        if "sigma_a" in props:
            if "eumelanin" in props or "pheomelanin" in props:
                raise FiberlabError("give either sigma_a or eumelanin/pheomelanin, not both")
            kw["sigma_a"] = tuple(rgb_of(props.get("sigma_a")))
        for key in ("eumelanin", "pheomelanin"):
            if key in props:
                kw[key] = _number(key, props.get(key))
        if "microfacets" in props:
            kw["microfacets"] = props.get("microfacets")
            if not isinstance(kw["microfacets"], str):
                raise FiberlabError(f"microfacets must be a string, got {kw['microfacets']!r}")
        return cls(**kw)

    def sigma_a_rgb(self) -> tuple[float, float, float]:
        """The absorption per unit radius, RGB (from the melanins unless ``sigma_a`` is given)."""
        return self.sigma_a if self.sigma_a is not None else sigma_a_from_melanin(self.eumelanin, self.pheomelanin)

    def fiber(self) -> Fiber:
        """The :class:`~fiberlab.Fiber` of this material (alpha in radians, three channels)."""
        return Fiber(eta=self.eta, beta=self.beta, alpha=math.radians(self.alpha_deg), mu_a=list(self.sigma_a_rgb()),
                     microfacets=self.microfacets, aspect=check_aspect(self.aspect_ratio, "aspect_ratio"))

    def absorption_props(self) -> dict:
        """Mitsuba's way of giving the absorption: ``sigma_a`` as an RGB, or the two melanins."""
        if self.sigma_a is not None:
            return {"sigma_a": {"type": "rgb", "value": list(self.sigma_a)}}
        return {"eumelanin": float(self.eumelanin), "pheomelanin": float(self.pheomelanin)}

    def bsdf_props(self) -> dict:
        """The material as a fiberlab BSDF's parameters (``microfacets`` only where not the default)."""
        d = {"eta": float(self.eta), "beta": float(self.beta), "alpha": float(self.alpha_deg), **self.absorption_props()}
        if self.microfacets != DISTRIBUTIONS[0]:
            d["microfacets"] = self.microfacets
        if self.aspect_ratio != 1.0:
            d["aspect_ratio"] = float(self.aspect_ratio)
        return d

    def melanin_props(self) -> dict:
        """The melanins (or sigma_a), for labels."""
        return ({"sigma_a": self.sigma_a} if self.sigma_a is not None
                else {"eumelanin": self.eumelanin, "pheomelanin": self.pheomelanin})


def check_cross_section(model_name: str, material: HairMaterial) -> None:
    """FiberlabError unless ``model_name`` renders ``material``'s cross-section: an aspect_ratio
    other than 1 needs a model of elliptical fibers (``FiberModel.elliptical_fibers``)."""
    from .. import models

    if material.aspect_ratio != 1.0 and not models.model_class(model_name).elliptical_fibers:
        elliptical = [n for n in models.names() if models.model_class(n).elliptical_fibers]
        raise FiberlabError(f"aspect_ratio {material.aspect_ratio:g}: {model_name} renders round fibers (models of "
                            f"elliptical ones: {', '.join(elliptical)})")


def material_table() -> list[tuple[str, str, str, str]]:
    """(parameter, type, default, meaning) of a material in a fiberlab BSDF (docs/plugins.md)."""
    m = HairMaterial()
    return [
        ("eta", "float", f"{m.eta:g}", "relative index of refraction of the fiber"),
        ("beta", "float", f"{m.beta:g}", "Beckmann roughness (RMS slope) of the fiber surface"),
        ("alpha", "float", f"{m.alpha_deg:g}", "scale tilt in degrees (as hair's scale_tilt)"),
        ("sigma_a", "rgb", "none", "absorption per unit fiber radius (replaces the melanins)"),
        ("eumelanin", "float", f"{m.eumelanin:g}", "eumelanin concentration: sigma_a += eu (0.419, 0.697, 1.37)"),
        ("pheomelanin", "float", f"{m.pheomelanin:g}", "pheomelanin concentration: sigma_a += pheo (0.187, 0.4, 1.05)"),
        ("aspect_ratio", "float", f"{m.aspect_ratio:g}", "minor / major axis of the cross-section; < 1: an "
                                                          "elliptical fiber (fiberlab2026: twisting; huang2022: "
                                                          "oriented per curve segment)"),
    ]
