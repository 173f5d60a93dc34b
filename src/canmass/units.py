"""Unit strings of DBC signals and config entries, and their conversion to SI.

Inside canmass every quantity is SI: m/s, m/s², N·m, rad/s, K, Pa. A role's value is
``(decoded * scale + offset)`` in the role's unit, then ``si = value * factor + shift``.
"""

from __future__ import annotations

import math
from typing import NamedTuple


class UnitConversion(NamedTuple):
    """``si = value * factor + shift``, and the SI unit it yields."""

    factor: float
    shift: float
    si_unit: str


_G = 9.80665

_UNITS: dict[str, UnitConversion] = {}


def _add(names: str, factor: float, shift: float, si: str) -> None:
    for name in names.split():
        _UNITS[name.lower()] = UnitConversion(factor, shift, si)


_add("m/s mps m/sec", 1.0, 0.0, "m/s")
_add("km/h kph kmh km/hr kmph", 1.0 / 3.6, 0.0, "m/s")
_add("mph mi/h", 0.44704, 0.0, "m/s")
_add("m/s^2 m/s2 m/s/s m/s² mps2 m/sec^2", 1.0, 0.0, "m/s^2")
_add("g", _G, 0.0, "m/s^2")
_add("mg", _G / 1000.0, 0.0, "m/s^2")
_add("nm n.m n*m n·m newton-meter", 1.0, 0.0, "N*m")
_add("knm", 1000.0, 0.0, "N*m")
_add("lbft lb-ft lb.ft ft-lb ft.lb", 1.3558179483314004, 0.0, "N*m")
_add("rad/s", 1.0, 0.0, "rad/s")
_add("rpm 1/min u/min min-1 rev/min", 2.0 * math.pi / 60.0, 0.0, "rad/s")
_add("deg/s °/s degree/s degrees/s dps deg/sec", math.pi / 180.0, 0.0, "rad/s")
_add("k kelvin", 1.0, 0.0, "K")
_add("degc °c c deg_c celsius degrees_c", 1.0, 273.15, "K")
_add("degf °f f fahrenheit", 5.0 / 9.0, 273.15 - 32.0 * 5.0 / 9.0, "K")
_add("pa", 1.0, 0.0, "Pa")
_add("hpa mbar", 100.0, 0.0, "Pa")
_add("kpa", 1000.0, 0.0, "Pa")
_add("bar", 1.0e5, 0.0, "Pa")
_add("psi", 6894.757293168361, 0.0, "Pa")
_add("m", 1.0, 0.0, "m")
_add("kg", 1.0, 0.0, "kg")
_add("n", 1.0, 0.0, "N")
_add("% pct percent", 0.01, 0.0, "1")
# Dimensionless: flags, gears, counters.
_add("- 1 none bool boolean", 1.0, 0.0, "1")
_UNITS[""] = UnitConversion(1.0, 0.0, "1")


def conversion(unit: str | None) -> UnitConversion:
    """Return the conversion of ``unit`` to SI; raise ``KeyError`` naming it if unknown."""
    key = (unit or "").strip().lower().replace(" ", "")
    try:
        return _UNITS[key]
    except KeyError:
        raise KeyError(f"unknown unit {unit!r}; known: {', '.join(known_units())}") from None


def known_units() -> list[str]:
    """The unit strings canmass understands (lower case)."""
    return sorted(k for k in _UNITS if k)
