"""Reading the fields of a model file: tables, names, numbers and their units.

`FieldReader` holds what every section of `cosim.models.files` reads with: the file's
parameter values so far, and one-line errors that name the file and the field.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

import sympy as sp
from cosim.models import components
from cosim.models.expressions import CONSTANTS, FUNCTIONS, parse_expression

from cosim.errors import ModelFileError, ParameterError, UnitError
from cosim.units import (
    dimension_text,
    expression_unit,
    factor_to,
    parse_unit,
    si_unit,
)

__all__ = ["FieldReader", "RESERVED", "TAU_DAMPER"]


#: Torque of the coupled motors in a shaft equation [N·m].
TAU_DAMPER = "tau_damper"


#: Names a model file may not give to a parameter, state or input: the time ``t`` [s],
#: the motor torque, the shaft direction (±1), the damper command, functions, constants.
RESERVED = frozenset({"t", TAU_DAMPER, "direction", "u", *FUNCTIONS, *CONSTANTS})


def is_plain_number(obj: Any) -> bool:
    """A TOML number or a text that is only a number (``"0.5"``): given in the unit."""
    if isinstance(obj, bool):
        return False
    if isinstance(obj, int | float):
        return True
    try:
        float(obj)
    except (TypeError, ValueError):
        return False
    return True


class FieldReader:
    """The file's data, its parameters read so far, and the readers of its fields."""

    def __init__(
        self, data: dict[str, Any], source: str, overrides: Mapping[str, float] | None = None
    ) -> None:
        self.data = data
        self.src = source
        self.overrides = dict(overrides or {})
        self.values: dict[str, float] = {}
        self.params: dict[str, dict[str, Any]] = {}

    # -- helpers ----------------------------------------------------------------------------
    def err(self, field: str, msg: str) -> ModelFileError:
        return ModelFileError(f"{self.src}: {field}: {msg}")

    def where(self, field: str) -> str:
        return f"{self.src}: {field}"

    def table(self, obj: Any, field: str, allowed: tuple[str, ...], required=()) -> dict:
        if not isinstance(obj, dict):
            raise self.err(field, f"expected a table, not {type(obj).__name__}")
        for k in obj:
            if k not in allowed:
                raise self.err(
                    f"{field}.{k}" if field else k,
                    f"unknown key {k!r}; accepted: {', '.join(allowed)}",
                )
        for k in required:
            if k not in obj:
                raise self.err(field or k, f"missing key {k!r}")
        return obj

    def text(self, obj: Any, field: str, choices: tuple[str, ...] | None = None) -> str:
        if not isinstance(obj, str):
            raise self.err(field, f"expected text, not {obj!r}")
        if choices is not None and obj not in choices:
            raise self.err(field, f"{obj!r} is not accepted; accepted: {', '.join(choices)}")
        return obj

    def ident(self, obj: Any, field: str) -> str:
        s = self.text(obj, field)
        if not s.isidentifier() or s.startswith("__") or s.endswith("__"):
            raise self.err(field, f"{s!r} must be a plain identifier (letters, digits, _)")
        return s

    def node(self, obj: Any, field: str) -> str:
        s = self.text(obj, field)
        if not s or not all(c.isascii() and (c.isalnum() or c == "_") for c in s):
            raise self.err(field, f"node name {s!r} must be letters, digits and _")
        return s

    def fresh(self, obj: Any, field: str, taken: set[str]) -> str:
        """A new name for a parameter, state or input: an identifier, not reserved."""
        name = self.ident(obj, field)
        if name in RESERVED:
            raise self.err(field, f"{name!r} is reserved; choose another name")
        if name in taken:
            raise self.err(field, f"{name!r} is already a parameter, state or input name")
        return name

    def number(self, obj: Any, field: str, *, time: bool = False) -> float | sp.Expr:
        """A numeric field: a number or an expression of the parameters (and of ``t``)."""
        names: dict[str, sp.Basic] = {k: sp.Float(v) for k, v in self.values.items()}
        if time:
            names["t"] = components.T
        expr = parse_expression(obj, names, where=self.where(field))
        if time and expr.free_symbols:
            return expr
        try:
            # Evaluate at 30 digits and round once to the nearest double.
            val = complex(expr.evalf(30))
        except (TypeError, ValueError):
            raise self.err(field, f"{obj!r} does not evaluate to a number") from None
        if val.imag != 0 or not math.isfinite(val.real):
            raise self.err(field, f"{obj!r} = {val} is not a finite real number")
        return float(val.real)

    # -- units (cosim.units has the rules) --------------------------------------------------
    def units(self, fn: Callable[..., Any], *args: Any, field: str) -> Any:
        """``fn(*args)`` of `cosim.units`, its error prefixed with the file and field."""
        try:
            return fn(*args)
        except ParameterError as exc:
            raise UnitError(f"{self.src}: {field}: {exc}") from None

    def declared_unit(self, spec: dict, field: str) -> tuple[str, str, float]:
        """A parameter's unit as written (``""``: none), its SI unit and the factor to it.

        Without ``unit`` the value is SI and dimensionless as far as the file says (the
        rule of `cosim.units`): it is checked against no field.
        """
        if "unit" not in spec:
            return "", "1", 1.0
        given = self.text(spec["unit"], f"{field}.unit")
        si = self.units(si_unit, given, field=f"{field}.unit")
        return given, si, self.units(factor_to, given, si, field, field=f"{field}.unit")

    def expression_in_si(self, obj: Any, field: str, given: str, si: str, factor: float) -> None:
        """An expression's value is computed from SI values: its unit must be SI, of the
        dimension the expression has."""
        if factor != 1.0:
            raise UnitError(
                f"{self.src}: {field}: an expression is evaluated in SI; write unit = "
                f"{si!r} instead of {given!r}"
            )
        if given:
            self.check_unit(obj, field, si)

    def unit_of(self, obj: Any, field: str) -> Any:
        """The pint unit of a numeric field from its parameters' units; None if unknown
        (a number, or a parameter declared without a unit)."""
        if not isinstance(obj, str) or is_plain_number(obj):
            return None
        symbols = {k: sp.Symbol(k) for k in self.values}
        expr = parse_expression(obj, symbols, where=self.where(field))
        if not expr.free_symbols:
            return None  # numbers only: SI, as a plain number
        declared = {symbols[k]: p["unit"] for k, p in self.params.items() if p["given"]}
        return self.units(expression_unit, expr, declared, field=field)

    def check_unit(self, obj: Any, field: str, unit: str) -> None:
        """Refuse a field whose parameters' units give another dimension than ``unit``."""
        got = self.unit_of(obj, field)
        if got is None or got.dimensionality == parse_unit(unit).dimensionality:
            return
        name = obj.strip()
        what = (
            f"parameter {name} is in {self.params[name]['given']!r}"
            if name in self.params
            else f"{name!r} is in {got:~P}"
        )
        raise UnitError(
            f"{self.src}: {field}: {what}, of the wrong dimension: expected {unit} "
            f"({dimension_text(unit)})"
        )
