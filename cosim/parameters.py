"""Named physical parameters with units, sources and admissible ranges.

A parameter is validated where it enters (at construction of an element, mechanism or
system, and when a user overrides it); the error names it, its value and the accepted
range in one line.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from cosim.errors import ParameterError

__all__ = ["Parameter", "check_value"]


def _fmt_range(lower: float, upper: float, lower_open: bool, upper_open: bool) -> str:
    left = "(" if lower_open else "["
    right = ")" if upper_open else "]"
    return f"{left}{lower:g}, {upper:g}{right}"


def check_value(
    name: str,
    value: object,
    lower: float = -math.inf,
    upper: float = math.inf,
    *,
    lower_open: bool = False,
    upper_open: bool = False,
    unit: str = "",
) -> float:
    """Return ``value`` as a float after checking it is finite and within range.

    Parameters
    ----------
    name : str
        Name used in the error message.
    value : object
        The value to check; must convert to a finite float.
    lower, upper : float
        Bounds of the accepted range.
    lower_open, upper_open : bool
        Whether the bound itself is excluded.
    unit : str
        Unit shown in the error message.

    Raises
    ------
    ParameterError
        If the value is not a real number, is NaN or infinite, or is out of range.
    """
    rng = _fmt_range(lower, upper, lower_open, upper_open)
    suffix = f" {unit}" if unit else ""
    try:
        x = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ParameterError(
            f"{name} = {value!r} is not a number; accepted: {rng}{suffix}"
        ) from None
    if not math.isfinite(x):
        raise ParameterError(f"{name} = {x} is not finite; accepted: {rng}{suffix}")
    below = x <= lower if lower_open else x < lower
    above = x >= upper if upper_open else x > upper
    if below or above:
        raise ParameterError(f"{name} = {x:g} is out of range; accepted: {rng}{suffix}")
    return x


@dataclass(frozen=True)
class Parameter:
    """One named parameter of a model.

    Parameters
    ----------
    name : str
        Full name, ``"<element>.<quantity>"`` (e.g. ``"damper.resistance"``).
    value : float
        Value in SI units.
    unit : str
        SI unit symbol (``"Ω"``, ``"H"``, ``"N·m/A"``; ``"1"`` for dimensionless).
    description : str
        What the parameter is.
    source : str
        Where the value comes from (paper section, datasheet, or a stated choice).
    lower, upper : float
        Admissible range.
    lower_open, upper_open : bool
        Whether the bounds are excluded.
    """

    name: str
    value: float
    unit: str
    description: str = ""
    source: str = ""
    lower: float = -math.inf
    upper: float = math.inf
    lower_open: bool = False
    upper_open: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "value", self.check(self.value))

    def check(self, value: object) -> float:
        """Validate a candidate value for this parameter and return it as float."""
        return check_value(
            self.name,
            value,
            self.lower,
            self.upper,
            lower_open=self.lower_open,
            upper_open=self.upper_open,
            unit=self.unit,
        )

    def with_value(self, value: object) -> Parameter:
        """Return a copy with another (validated) value."""
        return Parameter(
            self.name,
            self.check(value),
            self.unit,
            self.description,
            self.source,
            self.lower,
            self.upper,
            self.lower_open,
            self.upper_open,
        )

    @property
    def range_text(self) -> str:
        """The admissible range as text, e.g. ``"(0, inf)"``."""
        return _fmt_range(self.lower, self.upper, self.lower_open, self.upper_open)
