"""Unit handling for configs: SI inside, explicit units accepted at the edges.

Configs may give a quantity as a plain number (taken in the SI unit of the field) or as a
string with a unit, e.g. ``"18 in"``, ``"75 lbf/in"``, ``"0.5 in"``, ``"7850 kg/m^3"``.
Only the units below are known; anything else is a :class:`~rths.errors.ConfigError`.
"""

from __future__ import annotations

import re

from rths.errors import ConfigError

__all__ = ["INCH", "LBF", "LBM", "parse_quantity"]

INCH = 0.0254  #: metres per inch
LBF = 4.4482216152605  #: newtons per pound-force
LBM = 0.45359237  #: kilograms per pound-mass

# unit string -> (factor to SI, SI dimension name)
_UNITS: dict[str, tuple[float, str]] = {
    "m": (1.0, "length"),
    "mm": (1e-3, "length"),
    "cm": (1e-2, "length"),
    "in": (INCH, "length"),
    "ft": (12 * INCH, "length"),
    "kg": (1.0, "mass"),
    "g": (1e-3, "mass"),
    "lb": (LBM, "mass"),
    "lbm": (LBM, "mass"),
    "n": (1.0, "force"),
    "lbf": (LBF, "force"),
    "n/m": (1.0, "stiffness"),
    "kn/m": (1e3, "stiffness"),
    "n/mm": (1e3, "stiffness"),
    "lbf/in": (LBF / INCH, "stiffness"),
    "n*s/m": (1.0, "damping"),
    "n s/m": (1.0, "damping"),
    "lbf*s/in": (LBF / INCH, "damping"),
    "kg/m^3": (1.0, "density"),
    "kg/m3": (1.0, "density"),
    "lb/in^3": (LBM / INCH**3, "density"),
    "kg*m^2": (1.0, "inertia"),
    "kg m^2": (1.0, "inertia"),
    "hz": (1.0, "frequency"),
    "s": (1.0, "time"),
    "ms": (1e-3, "time"),
    "deg": (3.141592653589793 / 180.0, "angle"),
    "rad": (1.0, "angle"),
    "pa": (1.0, "pressure"),
    "mpa": (1e6, "pressure"),
    "psi": (LBF / INCH**2, "pressure"),
    "m^2": (1.0, "area"),
    "in^2": (INCH**2, "area"),
    "m^3": (1.0, "volume"),
    "in^3": (INCH**3, "volume"),
}

_NUMBER_UNIT = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(.*?)\s*$")


def parse_quantity(value: float | int | str, dimension: str, where: str = "") -> float:
    """Convert a config value to SI.

    Parameters
    ----------
    value : float, int or str
        A number (already SI) or ``"<number> <unit>"``.
    dimension : str
        The expected dimension (``"length"``, ``"mass"``, ``"stiffness"``, ...); a unit of
        another dimension is an error.
    where : str
        Field path used in error messages.

    Returns
    -------
    float
        The value in SI units.

    Examples
    --------
    >>> round(parse_quantity("18 in", "length"), 4)
    0.4572
    """
    if isinstance(value, bool):
        raise ConfigError(f"expected a {dimension}, got a boolean", where=where)
    if isinstance(value, int | float):
        return float(value)
    if not isinstance(value, str):
        raise ConfigError(f"expected a number or '<number> <unit>', got {value!r}", where=where)
    match = _NUMBER_UNIT.match(value)
    if not match:
        raise ConfigError(f"cannot read {value!r} as '<number> <unit>'", where=where)
    number, unit = float(match.group(1)), match.group(2).strip().lower()
    if not unit:
        return number
    if unit not in _UNITS:
        known = sorted(u for u, (_, d) in _UNITS.items() if d == dimension)
        raise ConfigError(
            f"unknown unit {unit!r}", where=where, hint=f"use one of {', '.join(known)}"
        )
    factor, dim = _UNITS[unit]
    if dim != dimension:
        raise ConfigError(f"unit {unit!r} is a {dim}, expected a {dimension}", where=where)
    return number * factor
