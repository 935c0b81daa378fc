"""Declared parameters: each scenario field carries a :class:`Spec` (kind, unit, range, meaning).

The scenario sections (:class:`~dahl_gym.params.FrictionEffects`,
:class:`~dahl_gym.params.RippleEffects`, :class:`~dahl_gym.params.ModelMismatch`,
:class:`~dahl_gym.sensing.SensingParams`, :class:`~dahl_gym.actuation.ActuationParams`)
declare every field with :func:`spec_field`; one :class:`Spec` then drives validation,
scenario files, randomization (:mod:`dahl_gym.scenarios`) and the docs
(``docs/scenarios.md``). :class:`~dahl_gym.params.PlantParams` checks its LuGre terms
with the same Specs, so a value the plant accepts is one a scenario file accepts.

This module depends on numpy only, so every component module can declare its section.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar

import numpy as np


class ParameterError(ValueError):
    """A scenario parameter with an unknown name, a wrong type or an out-of-range value.

    The message starts with the dotted key (``friction.static_ratio: ...``).
    """


#: Kinds of declared fields: a float, a per-joint pair of floats, an integer, a per-joint
#: pair of integers, a per-joint pair of floats or None, one of a fixed set of strings.
FIELD_KINDS = ("float", "pair", "int", "int_pair", "pair_or_none", "choice")


@dataclass(frozen=True)
class Spec:
    """What a scenario field may hold: kind, unit, meaning and the allowed interval.

    ``low``/``high`` bound every entry (``strict`` makes the bound exclusive). ``log``
    fields are drawn log-uniformly when randomized; ``randomizable=False`` fields cannot be.
    """

    kind: str
    unit: str
    doc: str
    low: float = -math.inf
    high: float = math.inf
    low_strict: bool = False
    high_strict: bool = False
    choices: tuple[str, ...] = ()
    log: bool = False
    randomizable: bool = True

    @property
    def is_pair(self) -> bool:
        return self.kind in ("pair", "int_pair", "pair_or_none")

    @property
    def is_integer(self) -> bool:
        return self.kind in ("int", "int_pair")

    def interval(self) -> str:
        """The allowed interval as text, e.g. ``>= 1``, ``in (-1, 1)``."""
        lo = None if self.low == -math.inf else f"{self.low:g}"
        hi = None if self.high == math.inf else f"{self.high:g}"
        if lo is not None and hi is not None:
            return (
                f"in {'(' if self.low_strict else '['}{lo}, {hi}{')' if self.high_strict else ']'}"
            )
        if lo is not None:
            return f"{'>' if self.low_strict else '>='} {lo}"
        if hi is not None:
            return f"{'<' if self.high_strict else '<='} {hi}"
        return "finite"

    def check(self, key: str, value: Any):
        """Return ``value`` normalised (float, int, tuple of two, str or None) or raise
        :class:`ParameterError` naming ``key``."""
        if self.kind == "choice":
            if not isinstance(value, str) or value not in self.choices:
                raise ParameterError(
                    f"{key}: must be one of {', '.join(map(repr, self.choices))}, got {value!r}"
                )
            return value
        if self.kind == "pair_or_none" and value is None:
            return None
        if self.is_pair:
            entries = [value, value] if _is_number(value) else value
            if isinstance(entries, (str, bytes, dict)) or not hasattr(entries, "__len__"):
                raise ParameterError(
                    f"{key}: expected a number or a pair [joint 1, joint 2] ({self.unit}), got {value!r}"
                )
            entries = list(entries)
            if len(entries) != 2:
                raise ParameterError(
                    f"{key}: expected 2 entries (joint 1, joint 2), got {len(entries)}: {value!r}"
                )
            return tuple(self._scalar(key, v) for v in entries)
        return self._scalar(key, value)

    def _scalar(self, key: str, value: Any):
        if not _is_number(value):
            what = "an integer" if self.is_integer else "a number"
            raise ParameterError(
                f"{key}: expected {what} ({self.unit}), got {value!r} ({type(value).__name__})"
            )
        number = float(value)
        if not math.isfinite(number):
            raise ParameterError(f"{key}: must be finite, got {value!r}")
        if self.is_integer:
            if not number.is_integer():
                raise ParameterError(f"{key}: expected an integer ({self.unit}), got {value!r}")
            number = int(number)
        low_bad = number <= self.low if self.low_strict else number < self.low
        high_bad = number >= self.high if self.high_strict else number > self.high
        if low_bad or high_bad:
            raise ParameterError(f"{key}: must be {self.interval()} ({self.unit}), got {value!r}")
        return number


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(
        value, (bool, np.bool_)
    )


def parse_interval(text: str) -> dict[str, Any]:
    """The bounds of an interval written as in mathematics, ``[0, 1)``, ``(0, inf)``,
    ``(-1, 10]`` (``[``/``]``: the bound is allowed, ``(``/``)``: excluded), as
    :class:`Spec`'s ``low``, ``high``, ``low_strict``, ``high_strict`` (an infinite end bounds
    nothing: the values are finite)."""
    opening, closing = text[:1], text[-1:]
    ends = text[1:-1].split(",")
    try:
        if opening not in "[(" or closing not in "])" or len(ends) != 2:
            raise ValueError
        low, high = (float(end) for end in ends)
    except ValueError:
        raise ValueError(f"not an interval like [0, 1) or (0, inf): {text!r}") from None
    return dict(
        low=low,
        high=high,
        low_strict=opening == "(" and math.isfinite(low),
        high_strict=closing == ")" and math.isfinite(high),
    )


def spec_field(
    default: Any, kind: str, unit: str, doc: str, within: str | None = None, **options: Any
) -> Any:
    """A dataclass field carrying its :class:`Spec` (see the section classes below):
    ``within`` is the interval every entry must lie in (:func:`parse_interval`; None: any
    finite value), ``options`` Spec's ``choices``, ``log`` and ``randomizable``."""
    if kind not in FIELD_KINDS:
        raise ValueError(f"unknown field kind {kind!r}")
    limits = {} if within is None else parse_interval(within)
    return field(default=default, metadata={"spec": Spec(kind, unit, doc, **limits, **options)})


def field_specs(section_class: type) -> dict[str, Spec]:
    """``{field name: Spec}`` of a section dataclass, in declaration order."""
    return {f.name: f.metadata["spec"] for f in fields(section_class) if "spec" in f.metadata}


def validate_section(section: Any) -> None:
    """Normalise and check every declared field of a frozen section (for ``__post_init__``)."""
    for name, spec in field_specs(type(section)).items():
        value = spec.check(f"{section.section}.{name}", getattr(section, name))
        object.__setattr__(section, name, value)


class Section:
    """Base of the scenario sections: frozen dataclasses whose fields are declared with
    :func:`spec_field` and normalised and checked once built (:func:`validate_section`).
    ``section`` is the name of the section in a scenario file."""

    section: ClassVar[str]

    def __post_init__(self) -> None:
        validate_section(self)


def section_to_dict(section: Any) -> dict[str, Any]:
    """Plain (JSON/YAML-ready) values of a section's declared fields."""
    return {
        name: list(v) if isinstance(v := getattr(section, name), tuple) else v
        for name in field_specs(type(section))
    }


__all__ = [
    "FIELD_KINDS",
    "ParameterError",
    "Section",
    "Spec",
    "field_specs",
    "section_to_dict",
    "parse_interval",
    "spec_field",
    "validate_section",
]
