"""Building blocks of the config schemas: quantities with units and a strict base model.

A quantity field accepts a plain number (SI) or ``"<number> <unit>"`` and converts it with
:func:`rths.units.parse_quantity`; a wrong unit becomes a validation error on that field.
"""

from __future__ import annotations

from typing import Annotated, Any

from pydantic import BaseModel, BeforeValidator, ConfigDict

from rths.errors import ConfigError
from rths.units import parse_quantity

__all__ = [
    "Area",
    "Damping",
    "Density",
    "Force",
    "Inertia",
    "Length",
    "Mass",
    "Pressure",
    "Stiffness",
    "StrictModel",
    "Time",
    "Volume",
    "quantity",
]


def quantity(dimension: str) -> BeforeValidator:
    """A pydantic validator converting a number or ``"<number> <unit>"`` of ``dimension``."""

    def convert(value: Any) -> float:
        try:
            return parse_quantity(value, dimension)
        except ConfigError as exc:
            raise ValueError(exc.message + (f" ({exc.hint})" if exc.hint else "")) from None

    return BeforeValidator(convert)


Length = Annotated[float, quantity("length")]
Mass = Annotated[float, quantity("mass")]
Force = Annotated[float, quantity("force")]
Stiffness = Annotated[float, quantity("stiffness")]
Damping = Annotated[float, quantity("damping")]
Density = Annotated[float, quantity("density")]
Inertia = Annotated[float, quantity("inertia")]
Pressure = Annotated[float, quantity("pressure")]
Area = Annotated[float, quantity("area")]
Volume = Annotated[float, quantity("volume")]
Time = Annotated[float, quantity("time")]


class StrictModel(BaseModel):
    """Frozen model that refuses unknown fields (a misspelt key is an error, not ignored)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
