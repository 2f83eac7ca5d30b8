"""A model's options, declared once: name, type, default, allowed values and a one-line doc.

Every model class lists its :class:`Option` entries in ``options``. Everything that takes options
from a user reads that declaration: :func:`fiberlab.models.get` (checks them), the Mitsuba plugins
(their parameters and parameter table, :mod:`fiberlab.render.plugins`), ``fiberlab model`` /
``fiberlab render`` (``--option name=value``) and ``fiberlab models`` (the table). This module
imports nothing heavy, so that listing and checking options costs no Dr.Jit start-up.

``applies`` says where the value goes: ``"model"`` (a keyword of the model's constructor),
``"sample"`` (a keyword of its ``sample``, e.g. the fixed-point sampler's ``iterations``) or
``"fiber"`` (a property of the :class:`~fiberlab.Fiber` the model reads, e.g. ``microfacets``:
given to the Fiber, listed here so that the plugins accept it). ``plugin``: whether the Mitsuba
plugin exposes it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import FiberlabError

__all__ = ["Option", "check_options", "option_table"]

_KINDS = {int: "integer", float: "number", str: "string", bool: "boolean"}
_NONE_WORDS = ("none", "auto")


@dataclass(frozen=True)
class Option:
    """One option of a model (module docstring)."""

    name: str
    kind: type
    default: object
    doc: str
    choices: tuple | None = None
    low: float | None = None           # inclusive bounds (numbers)
    high: float | None = None
    low_open: bool = False             # the low bound is excluded
    optional: bool = False             # None allowed (its meaning in ``doc``)
    applies: str = "model"
    plugin: bool = True
    also: tuple = ()                   # other types taken as they are (a table object beside its file name)

    def check(self, value):
        """``value`` checked and converted (FiberlabError, one line, if it is not allowed)."""
        if self.also and isinstance(value, self.also):
            return value
        if value is None:
            if self.optional:
                return None
            raise FiberlabError(f"{self.name} must be given ({self.allowed()}), got None")
        k = self.kind
        if k is bool:
            if not isinstance(value, (bool, np.bool_)):
                raise FiberlabError(f"{self.name} must be true or false, got {value!r}")
            return bool(value)
        if k is str:
            if not isinstance(value, str):
                raise FiberlabError(f"{self.name} must be a string ({self.allowed()}), got {value!r}")
            v = value
        elif isinstance(value, bool):
            raise FiberlabError(f"{self.name} must be {_KINDS[k]} ({self.allowed()}), got {value!r}")
        else:
            try:
                x = float(value)
            except (TypeError, ValueError):
                raise FiberlabError(f"{self.name} must be {'an' if k is int else 'a'} {_KINDS[k]} "
                                    f"({self.allowed()}), got {value!r}") from None
            if not math.isfinite(x) or (k is int and x != int(x)):
                raise FiberlabError(f"{self.name} must be {'an' if k is int else 'a'} {_KINDS[k]} "
                                    f"({self.allowed()}), got {value!r}")
            v = int(x) if k is int else x
            below = self.low is not None and (v <= self.low if self.low_open else v < self.low)
            above = self.high is not None and v > self.high
            if below or above:
                raise FiberlabError(f"{self.name} must be {self.allowed()}, got {value!r}")
        if self.choices is not None and v not in self.choices:
            raise FiberlabError(f"{self.name} must be one of {', '.join(map(str, self.choices))}, got {value!r}")
        return v

    def parse(self, text: str):
        """The value of a command-line string (``--option name=text``), checked."""
        t = text.strip()
        if self.optional and t.lower() in _NONE_WORDS:
            return None
        if self.kind is bool:
            words = {"true": True, "1": True, "yes": True, "false": False, "0": False, "no": False}
            if t.lower() not in words:
                raise FiberlabError(f"{self.name} must be true or false, got {text!r}")
            return words[t.lower()]
        if self.kind is str:
            return self.check(t)
        try:
            x = float(t)
        except ValueError:
            raise FiberlabError(f"{self.name} must be {'an' if self.kind is int else 'a'} {_KINDS[self.kind]} "
                                f"({self.allowed()}), got {text!r}") from None
        return self.check(int(x) if self.kind is int and math.isfinite(x) and x == int(x) else x)

    def allowed(self) -> str:
        """The allowed values in words ("in [2, 2000]", "one of derived, printed")."""
        if self.choices is not None:
            text = "one of " + ", ".join(map(str, self.choices))
        elif self.kind in (int, float) and self.low is not None and self.high is not None:
            text = f"in {'(' if self.low_open else '['}{self.low:g}, {self.high:g}]"
        elif self.kind in (int, float) and self.low is not None:
            text = f"{'>' if self.low_open else '>='} {self.low:g}"
        elif self.kind in (int, float) and self.high is not None:
            text = f"<= {self.high:g}"
        else:
            text = _KINDS[self.kind]
        return text + (" or none" if self.optional else "")


def check_options(model: str, declared, given: dict, applies=("model",)) -> dict:
    """``given`` {name: value} checked against the declared options of ``model`` that apply to
    ``applies`` (one of "model", "sample", "fiber", or several; an unknown name is a FiberlabError
    naming the model's options)."""
    applies = (applies,) if isinstance(applies, str) else tuple(applies)
    table = {o.name: o for o in declared if o.applies in applies}
    out = {}
    for name, value in given.items():
        if name not in table:
            have = ", ".join(table) or "none"
            raise FiberlabError(f"model {model!r} has no option {name!r} (its options: {have})")
        out[name] = table[name].check(value)
    return out


def option_table(declared, plugin_only: bool = False) -> list[tuple[str, str, str, str]]:
    """(name, type, default, doc) rows of the declared options (the docs' and ``fiberlab models``'
    tables)."""
    rows = []
    for o in declared:
        if plugin_only and not o.plugin:
            continue
        default = "none" if o.default is None else (str(o.default).lower() if o.kind is bool else str(o.default))
        allowed = o.allowed()
        rows.append((o.name, _KINDS[o.kind], default, o.doc if allowed == _KINDS[o.kind] else f"{o.doc} ({allowed})"))
    return rows
