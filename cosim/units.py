"""Units given by a user: parsed and converted to SI by `pint`, the one home of that rule.

Model files (``{ value = 0.5, unit = "mH" }``), ``--param NAME=VALUE[unit]`` on the
command line and the columns of experiment files all come here. A value is converted to
the SI unit of the quantity it sets (`cosim.parameters.Parameter.unit`), and a unit of
another dimension is refused in one line naming the parameter, the given unit and the
expected dimension.

The rule for a number without a unit: **it is in SI**, the unit of the quantity it sets
(``--param R_l=50`` is 50 Ω; a model file's parameter without ``unit`` takes the SI unit
of the field it is used in, or ``"1"`` where none is known).

Radians are dimensionless (as in SI and in pint): ``rpm`` converts to rad/s and ``deg``
to rad, and a dimensionless number is accepted for an angle. Units with an offset (°C)
are refused: every quantity here is a difference or an absolute in a linear scale.

`pint` is imported on first use (about 0.1-0.2 s), so the command line starts without it.
"""

from __future__ import annotations

import functools
import math
import re
from typing import Any

from cosim.errors import ParameterError, UnitError

__all__ = [
    "SIValue",
    "registry",
    "parse_unit",
    "si_unit",
    "factor_to",
    "convert",
    "parse_value",
    "to_unit",
    "same_dimension",
    "dimension_text",
]

#: SI units as cosim writes them, most common first: the label `si_unit` gives a unit of
#: the same dimension (and the same power of radians, which pint counts as dimensionless).
PREFERRED_SI = (
    "1",
    "rad",
    "rad/s",
    "rad/s²",
    "s",
    "Hz",
    "A",
    "V",
    "Ω",
    "H",
    "F",
    "W",
    "N·m",
    "J",
    "N",
    "kg",
    "m",
    "m/s",
    "kg·m²",
    "N·m/A",
    "V·s/rad",
    "N·m·s/rad",
    "N·m/rad",
    "N/m",
    "s/rad",
    "W·s²/rad²",
    "A/V²",
)

# A number, then optionally a unit: "0.5 mH", "0.5mH", "-3e-2 V", "50".
_NUMBER = re.compile(r"^\s*([+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|[+-]?inf|nan)\s*(.*?)\s*$")
# Spellings pint's parser does not take, mapped to ones it does.
_SPELLINGS = (("·", "*"), ("⋅", "*"), ("²", "**2"), ("³", "**3"), ("⁻¹", "**-1"), ("μ", "µ"))


class SIValue(float):
    """A number already converted to SI, remembering the unit it was given in.

    `cosim.parameters.Parameter.check` compares its dimension with the parameter's: a
    value in ``mH`` given for a resistance is refused there, where the parameter is known.

    Parameters
    ----------
    value : float
        The value in SI (the coherent SI unit of ``given``'s dimension).
    given : str
        The unit as the user wrote it (``"mH"``).
    """

    given: str

    def __new__(cls, value: float, given: str) -> SIValue:
        obj = super().__new__(cls, value)
        obj.given = given
        return obj

    def __reduce__(self):  # pickles to worker processes with its unit
        return (SIValue, (float(self), self.given))

    def __repr__(self) -> str:
        return f"{float(self)!r} (given in {self.given})"


@functools.cache
def registry() -> Any:
    """The one `pint.UnitRegistry` of cosim (built on first use)."""
    import pint

    ureg = pint.UnitRegistry()
    # Ω is pint's symbol for ohm; "Ohm" and "kOhm" as datasheets write them.
    ureg.define("Ohm = ohm")
    return ureg


def _spelled(text: str) -> str:
    for a, b in _SPELLINGS:
        text = text.replace(a, b)
    return text.strip()


@functools.cache
def parse_unit(text: str) -> Any:
    """The pint unit of ``text`` (``"mH"``, ``"kΩ"``, ``"N·m/A"``, ``"1"``).

    Raises
    ------
    ParameterError
        If ``text`` is not a unit pint knows (one line naming it).
    """
    if not isinstance(text, str):
        raise UnitError(f"unit {text!r} is not text")
    spelled = _spelled(text)
    if spelled in ("", "1", "-"):
        return registry().dimensionless
    import pint

    try:
        unit = registry().parse_units(spelled)
    except (pint.errors.UndefinedUnitError, pint.errors.DefinitionSyntaxError, AttributeError):
        raise UnitError(f"unit {text!r} is unknown (not a unit pint knows)") from None
    except Exception as exc:  # pint raises its parser's errors for text like "m//s"
        raise UnitError(f"unit {text!r} cannot be read ({type(exc).__name__})") from None
    return unit


def _radians(unit: Any) -> float:
    """Power of radians in ``unit`` after reduction to base units (rpm: 1, Hz: 0)."""
    base = registry().Quantity(1.0, unit).to_base_units().units
    return float(dict(base._units).get("radian", 0.0))


def _unprefixed(unit: Any) -> dict[str, float]:
    """``unit`` as {name without prefix: power}: mN·m -> {newton: 1, meter: 1}."""
    ureg = registry()
    out: dict[str, float] = {}
    for name, power in dict(unit._units).items():
        stem = ureg.parse_unit_name(name)
        key = stem[0][1] if stem else name
        out[key] = out.get(key, 0.0) + float(power)
    return out


def _offset(unit: Any) -> bool:
    try:
        return registry().Quantity(0.0, unit).to_base_units().magnitude != 0.0
    except Exception:  # pint refuses arithmetic on some offset units: treat as offset
        return True


def _named(unit: str, name: str) -> Any:
    """`parse_unit`, its error naming ``name``."""
    try:
        return parse_unit(unit)
    except ParameterError as exc:
        raise UnitError(f"{name}: {exc}") from None


def dimension_text(unit: str) -> str:
    """The dimension of ``unit`` in words pint uses, e.g. ``"[length] ** 2 * [mass] / ..."``."""
    dim = parse_unit(unit).dimensionality
    return str(dim) if dim else "dimensionless"


def same_dimension(a: str, b: str) -> bool:
    """Whether units ``a`` and ``b`` measure the same quantity (radians dimensionless)."""
    return parse_unit(a).dimensionality == parse_unit(b).dimensionality


@functools.cache
def si_unit(unit: str) -> str:
    """cosim's SI label of the dimension of ``unit``: ``"mH"`` -> ``"H"``, ``"rpm"`` ->
    ``"rad/s"``; a dimension not in `PREFERRED_SI` is written in base units."""
    u = parse_unit(unit)
    rad = _radians(u)
    matches = [
        c
        for c in PREFERRED_SI
        if parse_unit(c).dimensionality == u.dimensionality and _radians(parse_unit(c)) == rad
    ]
    # J and N·m share a dimension: keep the one the user wrote, without its prefix.
    for cand in matches:
        if _unprefixed(parse_unit(cand)) == _unprefixed(u):
            return cand
    if matches:
        return matches[0]
    return f"{registry().Quantity(1.0, u).to_base_units().units:~P}" or "1"


@functools.cache
def factor_to(given: str, target: str, name: str = "value") -> float:
    """The factor from unit ``given`` to unit ``target`` (``factor_to("mH", "H")`` = 1e-3).

    Raises
    ------
    ParameterError
        One line naming ``name``, the given unit and the expected dimension, if the two
        differ in dimension, or if ``given`` has an offset (°C).
    """
    g, t = _named(given, name), parse_unit(target)
    if g.dimensionality != t.dimensionality:
        raise UnitError(
            f"{name}: unit {given!r} has the wrong dimension: expected {target} "
            f"({dimension_text(target)}), got {dimension_text(given)}"
        )
    if _offset(g) or _offset(t):
        raise UnitError(f"{name}: unit {given!r} has an offset; give a linear unit")
    return float(registry().Quantity(1.0, g).to(t).magnitude)


def convert(value: float, given: str | None, target: str, name: str = "value") -> float:
    """``value`` [``given``] in unit ``target``; ``given`` None or ``""``: already in it."""
    if given is None or given == "" or given == target:
        return float(value)
    return float(value) * factor_to(given, target, name)


def parse_value(text: object, name: str = "value", target: str | None = None) -> float:
    """A number with an optional unit, ``"0.5 mH"``, ``"0.5mH"``, ``"50"``, ``"2 kohm"``.

    Parameters
    ----------
    text : str or number
        The value as given; a number or a text without a unit is SI.
    name : str
        Named in every error message (``"--param damper.inductance"``).
    target : str, optional
        SI unit of the quantity it sets: the value is converted to it and a unit of
        another dimension refused. Without it the value is converted to the coherent SI
        unit of its own dimension and returned as an `SIValue`, checked when the
        quantity is known (`cosim.parameters.Parameter.check`).

    Raises
    ------
    ParameterError
        One line: not a number, an unknown unit, or the wrong dimension.
    """
    if isinstance(text, int | float) and not isinstance(text, bool):
        return float(text)
    if not isinstance(text, str):
        raise ParameterError(f"{name} = {text!r} is not a number")
    m = _NUMBER.match(text)
    if m is None:
        raise ParameterError(f"{name} = {text!r} is not a number (with an optional unit)")
    number, unit = float(m.group(1)), m.group(2)
    if not unit:
        return number
    if target is not None:
        return convert(number, unit, target, name)
    _named(unit, name)
    si = si_unit(unit)
    value = number * factor_to(unit, si, name) if math.isfinite(number) else number
    return SIValue(value, unit)


def to_unit(value: object, unit: str, name: str) -> object:
    """A value for a quantity in ``unit``: text with a unit or an `SIValue` converted to
    ``unit`` (refused if of another dimension); a number or a text without a unit is
    returned as a number, anything else as it is (for the caller's own message)."""
    if isinstance(value, SIValue):
        return float(value) * factor_to(si_unit(value.given), unit, name)
    if isinstance(value, str):
        if _NUMBER.match(value) is None:
            return value  # not a number: check_value names it
        return parse_value(value, name, unit)
    return value


class _Unknown(Exception):
    """A symbol of the expression has no declared unit: its dimension cannot be told."""


def expression_unit(expr: Any, units: dict[Any, str]) -> Any | None:
    """The unit of a sympy expression whose symbols have units, or None if one has none.

    Parameters
    ----------
    expr : sympy.Expr
        The expression (``R_l / (R_m + R_l)``).
    units : dict
        Symbol -> its unit text (SI).

    Raises
    ------
    ParameterError
        If terms of different dimensions are added, or a function such as ``exp`` is
        applied to a dimensional quantity (one line, the caller adds where).
    """
    try:
        return _unit_of(expr, units)
    except _Unknown:
        return None


def _unit_of(e: Any, units: dict[Any, str]) -> Any:
    import sympy as sp

    one = registry().dimensionless
    if e.is_Number or e in (sp.pi, sp.E):
        return one
    if e.is_Symbol:
        if e not in units:
            raise _Unknown
        return parse_unit(units[e])
    if e.is_Mul:
        out = one
        for a in e.args:
            out = out * _unit_of(a, units)
        return out
    if e.is_Pow:
        base, exp = e.args
        if exp.is_Number:
            return _unit_of(base, units) ** float(exp)
        _dimensionless(exp, units, "an exponent")
        _dimensionless(base, units, "the base of a symbolic power")
        return one
    if e.is_Add or isinstance(e, sp.Min | sp.Max):
        parts = [_unit_of(a, units) for a in e.args]
        dims = {p.dimensionality for p in parts}
        if len(dims) > 1:
            shown = ", ".join(sorted({f"{p:~P}" or "1" for p in parts}))
            raise UnitError(f"{e} adds or compares quantities of different units ({shown})")
        return parts[0]
    if isinstance(e, sp.Abs):
        return _unit_of(e.args[0], units)
    if isinstance(e, sp.atan2):
        y, x = (_unit_of(a, units) for a in e.args)
        if y.dimensionality != x.dimensionality:
            raise UnitError(f"{e}: atan2 of quantities of different units")
        return one
    if isinstance(e, sp.Function):
        for a in e.args:
            _dimensionless(a, units, f"the argument of {e.func}")
        return one
    raise _Unknown


def _dimensionless(e: Any, units: dict[Any, str], what: str) -> None:
    u = _unit_of(e, units)
    if u.dimensionality:
        raise UnitError(f"{what} must be dimensionless; {e} is in {u:~P}")
