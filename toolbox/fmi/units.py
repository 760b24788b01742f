"""FMI unit definitions from Modelica unit strings: one parser for every FMU of the project.

A unit string is Modelica's syntax (``"N.m"``, ``"m/s2"``, ``"rev/min"``,
``"N.min2/rev2"``); :func:`unit_definition` turns it into a factor and the
exponents of the SI base units (rad counts as a base unit, as FMI allows), and
:func:`unit_definitions_xml` into the ``<UnitDefinitions>`` element of a model
description (FMI 2.0 and 3.0 write it alike).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from xml.sax.saxutils import quoteattr

__all__ = ["unit_definition", "unit_definitions_xml"]

#: Modelica unit symbols -> (factor, SI base-unit exponents), for UnitDefinitions.
_UNIT_SYMBOLS: Mapping[str, tuple[float, Mapping[str, int]]] = {
    "m": (1.0, {"m": 1}),
    "s": (1.0, {"s": 1}),
    "kg": (1.0, {"kg": 1}),
    "g": (1e-3, {"kg": 1}),
    "N": (1.0, {"kg": 1, "m": 1, "s": -2}),
    "W": (1.0, {"kg": 1, "m": 2, "s": -3}),
    "J": (1.0, {"kg": 1, "m": 2, "s": -2}),
    "rad": (1.0, {"rad": 1}),
    "deg": (math.pi / 180.0, {"rad": 1}),
    "rev": (2.0 * math.pi, {"rad": 1}),
    "min": (60.0, {"s": 1}),
    "h": (3600.0, {"s": 1}),
    "1": (1.0, {}),
}
_BASE_ORDER = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")
_FACTOR = re.compile(r"([A-Za-z]+|1)(-?\d+)?\Z")


def unit_definition(unit: str) -> tuple[float, dict[str, int]] | None:
    """(factor, base exponents) of a Modelica unit string such as ``"N.m"``, ``"m/s2"``,
    ``"rev/min"``, ``"N.min2/rev2"``; None if a symbol is unknown (the unit is then
    declared without a BaseUnit)."""

    def product(text: str, sign: int, acc: list) -> bool:
        for part in text.split("."):
            m = _FACTOR.match(part)
            if not m or m.group(1) not in _UNIT_SYMBOLS:
                return False
            k = sign * int(m.group(2) or 1)
            factor, base = _UNIT_SYMBOLS[m.group(1)]
            acc[0] *= factor ** k
            for b, e in base.items():
                acc[1][b] = acc[1].get(b, 0) + e * k
        return True

    num, _, den = unit.partition("/")
    den = den[1:-1] if den.startswith("(") and den.endswith(")") else den
    acc: list = [1.0, {}]
    if not product(num, 1, acc) or (den and not product(den, -1, acc)):
        return None
    return acc[0], {b: e for b, e in acc[1].items() if e}


def unit_definitions_xml(units: Sequence[str]) -> str:
    """The ``<UnitDefinitions>`` element (indented two spaces) declaring ``units``, each
    with its BaseUnit exponents and factor (a unit of unknown symbols without one)."""
    lines = ["  <UnitDefinitions>"]
    for unit in units:
        d = unit_definition(unit)
        if d is None:
            lines.append(f"    <Unit name={quoteattr(unit)}/>")
            continue
        factor, base = d
        attrs = "".join(f' {b}="{base[b]}"' for b in _BASE_ORDER if b in base)
        if factor != 1.0:
            attrs += f' factor="{factor!r}"'
        lines.append(f"    <Unit name={quoteattr(unit)}><BaseUnit{attrs}/></Unit>")
    lines.append("  </UnitDefinitions>")
    return "\n".join(lines)
