"""Named physical parameters with units, sources and admissible ranges.

A parameter is validated where it enters (at construction of an element, mechanism or
system, and when a user overrides it); the error names it, its value and the accepted
range in one line.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

from cosim.errors import ParameterError

__all__ = ["Parameter", "check_value", "in_range", "range_text"]


def range_text(
    lower: float,
    upper: float,
    lower_open: bool = False,
    upper_open: bool = False,
    unit: str = "",
    *,
    open_at_infinity: bool = False,
) -> str:
    """An admissible range as text, e.g. ``"(0, inf] Ω"`` (no unit shown for ``"1"``).

    Parameters
    ----------
    lower, upper : float
        Bounds of the range.
    lower_open, upper_open : bool
        Whether the bound itself is excluded.
    unit : str
        Unit symbol appended to the range.
    open_at_infinity : bool
        Write an infinite bound as excluded (``"(0, inf)"``), as the FMU's messages do;
        by default a bound is written as given.
    """
    left = "(" if lower_open or (open_at_infinity and math.isinf(lower)) else "["
    right = ")" if upper_open or (open_at_infinity and math.isinf(upper)) else "]"
    text = f"{left}{lower:g}, {upper:g}{right}"
    return f"{text} {unit}" if unit and unit != "1" else text


def in_range(
    value: float,
    lower: float,
    upper: float,
    lower_open: bool = False,
    upper_open: bool = False,
) -> bool:
    """Whether ``value`` lies in the range ``lower``..``upper`` (bounds as `range_text`)."""
    below = value <= lower if lower_open else value < lower
    above = value >= upper if upper_open else value > upper
    return not (below or above)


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
    rng = range_text(lower, upper, lower_open, upper_open, unit)
    try:
        x = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ParameterError(f"{name} = {value!r} is not a number; accepted: {rng}") from None
    if not math.isfinite(x):
        raise ParameterError(f"{name} = {x} is not finite; accepted: {rng}")
    if not in_range(x, lower, upper, lower_open, upper_open):
        raise ParameterError(f"{name} = {x:g} is out of range; accepted: {rng}")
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
    symbol : sympy.Symbol or None
        The symbol that stands for the parameter in a model's expressions, where the model
        names it (an FMU model spec, `fmu.Parameter`); None otherwise.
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
    symbol: Any = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "value", self.check(self.value))

    def check(self, value: object) -> float:
        """Validate a candidate value for this parameter and return it as float [SI].

        ``value`` may carry a unit: a text such as ``"0.5 mH"`` or an `SIValue`
        (`cosim.units.parse_value`); it is converted to `unit`, and a unit of another
        dimension is refused naming the parameter. A plain number is in `unit`.
        """
        if isinstance(value, str) or hasattr(value, "given"):
            from cosim.units import to_unit

            value = to_unit(value, self.unit, self.name)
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
        return replace(self, value=self.check(value))

    @property
    def range_text(self) -> str:
        """The admissible range as text, e.g. ``"(0, inf)"``."""
        return range_text(self.lower, self.upper, self.lower_open, self.upper_open)
