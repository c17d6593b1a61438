"""Model files: a `System` described as data (TOML), loaded without running any code.

A model file names its parameters (value, unit, source, range), lists the circuit's
elements from `cosim.models.components` on named nodes, states the mechanism's equations
as text, and sets the PWM carrier, the control map and the damper. Equations are parsed
by `parse_expression`, which walks the tree built by ``ast.parse(mode="eval")`` — a parse
that never executes anything — accepting only numbers, known names, ``+ - * / **``, unary
signs and calls to a fixed table of functions, and builds sympy objects directly.
``sympify`` and ``parse_expr`` are never used: they call ``eval``.

Layout (every section is described in ``models/examples/test_rig.toml``)::

    format = 1
    [system]        name, description, u (default damper command [1])
    [parameters]    NAME = {value, unit, source, range = [lower, upper], description}
    [ratings.NAME]  MOSFET datasheet figures (see `MosfetRatings`), beside the presets
                    IRF520, IRF9520, NEAR_IDEAL_SWITCH
    [circuit]       ground = [...]; [[circuit.elements]] type, name, nodes, fields
    [mechanism]     name, states, inputs, shaft, equations, work, dissipation, stored,
                    signals (and shaft_inertia / shaft_torque when the shaft has no
                    inertia of its own)
    [pwm]           frequency [Hz], resolution_bits, alignment, dead_time [s]
    [control]       scheme, u_r, alpha
    [damper]        motor, storage, gate_logic

Numeric fields take a number or an expression of the file's parameters
(``"R_l / (R_m + R_l)"``). In the mechanism, the shaft state's equation may contain
``tau_damper``, the torque of the coupled motors on the shaft [N·m]; cosim splits it into
the shaft inertia and the mechanism's own torque, and adds the motors' torque, reflected
inertia and friction itself.
"""

from __future__ import annotations

import ast
import math
import random
import tomllib
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import sympy as sp
from cosim.models import components, dampers

from cosim.circuit import Circuit, Element
from cosim.control import PWM, ControlMap
from cosim.errors import CosimError, ModelFileError, ParameterError, UnitError
from cosim.mechanism import InputSpec, Mechanism
from cosim.parameters import Parameter
from cosim.system import Damper, System
from cosim.units import (
    dimension_text,
    expression_unit,
    factor_to,
    parse_unit,
    si_unit,
    to_unit,
)

__all__ = [
    "load",
    "loads",
    "declared_parameters",
    "parse_expression",
    "FUNCTIONS",
    "MAX_LENGTH",
    "MAX_DEPTH",
]

#: The only functions an expression may call (sympy's of the same name), with their
#: accepted numbers of arguments.
_CALLABLE = "sin cos tan exp log sqrt tanh atan2 Abs sign Min Max".split()
_ARITIES = {"atan2": (2, 2), "Min": (2, 8), "Max": (2, 8)}  # the others take one
FUNCTIONS: dict[str, tuple[Any, int, int]] = {
    name: (getattr(sp, name), *_ARITIES.get(name, (1, 1))) for name in _CALLABLE
}
CONSTANTS = {"pi": sp.pi}
#: Longest expression accepted [characters]; deepest tree and bracket nesting accepted.
MAX_LENGTH = 2000
MAX_DEPTH = 48
#: Largest exponent applied to a number: keeps ``9**9**9`` from computing for hours.
MAX_NUMERIC_EXPONENT = 1024

_BINOPS = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/", ast.Pow: "**"}
_ACCEPTED = "numbers, names, + - * / **, unary - and calls to " + ", ".join(FUNCTIONS)
#: Torque of the coupled motors in a shaft equation [N·m].
TAU_DAMPER = "tau_damper"
FORMAT = 1
#: Names a model file may not give to a parameter, state or input: the time ``t`` [s],
#: the motor torque, the shaft direction (±1), the damper command, functions, constants.
RESERVED = frozenset({"t", TAU_DAMPER, "direction", "u", *FUNCTIONS, *CONSTANTS})


def _token(text: str, node: ast.AST) -> str:
    seg = ast.get_source_segment(text, node) or type(node).__name__
    return seg if len(seg) <= 60 else seg[:57] + "..."


def parse_expression(text: object, names: Mapping[str, sp.Basic], *, where: str) -> sp.Expr:
    """Parse an arithmetic expression into sympy without evaluating any Python.

    Parameters
    ----------
    text : str or number
        The expression, e.g. ``"(k*(u1 - q) - b*q_dot + tau_damper)/m"``; an int or
        float is taken as a number.
    names : mapping
        Name -> sympy object each accepted name stands for; any other name is refused.
    where : str
        ``"<file>: <field>"``, the start of every error message.

    Raises
    ------
    ModelFileError
        One line naming ``where`` and the offending token: attributes, subscripts,
        lambdas, comprehensions, strings, dunder or unknown names, unknown functions,
        keyword arguments, over-long input or too deep nesting.
    """
    if isinstance(text, bool):
        raise ModelFileError(f"{where}: {text!r} is a boolean, not an expression")
    if isinstance(text, int | float):
        if not math.isfinite(text):
            raise ModelFileError(f"{where}: {text!r} is not a finite number")
        return sp.Integer(text) if isinstance(text, int) else sp.Float(text)
    if not isinstance(text, str):
        raise ModelFileError(f"{where}: expected a number or an expression string, not {text!r}")
    if len(text) > MAX_LENGTH:
        raise ModelFileError(
            f"{where}: expression of {len(text)} characters is too long (accepted: at most "
            f"{MAX_LENGTH})"
        )
    # Brackets leave no node in the tree: count their nesting before the parser sees them.
    depth = deepest = 0
    for ch in text:
        if ch in "([{":
            depth += 1
            deepest = max(deepest, depth)
        elif ch in ")]}":
            depth -= 1
    if deepest > MAX_DEPTH:
        raise ModelFileError(
            f"{where}: brackets nested {deepest} deep (accepted: at most {MAX_DEPTH})"
        )
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except (SyntaxError, ValueError, MemoryError, RecursionError) as exc:
        msg = getattr(exc, "msg", None) or type(exc).__name__
        raise ModelFileError(f"{where}: {text!r} is not an expression ({msg})") from None
    return _Builder(text.strip(), names, where).build(tree.body, 0)


class _Builder:
    """Turns a whitelisted expression tree into sympy, refusing everything else."""

    def __init__(self, text: str, names: Mapping[str, sp.Basic], where: str) -> None:
        self.text = text
        self.names = names
        self.where = where

    def fail(self, what: str, node: ast.AST, hint: str = "") -> ModelFileError:
        tail = hint or f"accepted: {_ACCEPTED}"
        return ModelFileError(f"{self.where}: {what} {_token(self.text, node)!r} ({tail})")

    def build(self, node: ast.AST, depth: int) -> sp.Expr:
        if depth > MAX_DEPTH:
            raise self.fail("expression nested too deep at", node, f"at most {MAX_DEPTH} levels")
        if isinstance(node, ast.Constant):
            v = node.value
            if isinstance(v, str | bytes):
                raise self.fail("string", node, "a model file's expressions hold no text")
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise self.fail("constant", node, "accepted: int or float numbers")
            if isinstance(v, float) and not math.isfinite(v):
                raise self.fail("non-finite number", node)
            return sp.Integer(v) if isinstance(v, int) else sp.Float(v)
        if isinstance(node, ast.Name):
            return self.name(node)
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub | ast.UAdd):
            arg = self.build(node.operand, depth + 1)
            return -arg if isinstance(node.op, ast.USub) else arg
        if isinstance(node, ast.BinOp) and type(node.op) in _BINOPS:
            a = self.build(node.left, depth + 1)
            b = self.build(node.right, depth + 1)
            op = type(node.op)
            if op is ast.Add:
                return a + b
            if op is ast.Sub:
                return a - b
            if op is ast.Mult:
                return a * b
            if op is ast.Div:
                if b == 0:
                    raise self.fail("division by zero in", node, "divide by a non-zero value")
                return a / b
            if a.is_Number and b.is_Number and abs(b) > MAX_NUMERIC_EXPONENT:
                raise self.fail(
                    "numeric power", node, f"exponents of numbers at most {MAX_NUMERIC_EXPONENT}"
                )
            return a**b
        if isinstance(node, ast.Call):
            return self.call(node, depth)
        kinds = {
            ast.Attribute: "attribute access",
            ast.Subscript: "subscript",
            ast.Lambda: "lambda",
            ast.ListComp: "comprehension",
            ast.SetComp: "comprehension",
            ast.DictComp: "comprehension",
            ast.GeneratorExp: "comprehension",
            ast.JoinedStr: "string",
            ast.Compare: "comparison",
            ast.BoolOp: "boolean operator",
            ast.IfExp: "conditional",
            ast.NamedExpr: "assignment",
        }
        what = next((w for k, w in kinds.items() if isinstance(node, k)), None)
        if what is None:
            op = getattr(node, "op", None)
            what = f"operator {type(op).__name__}" if op is not None else type(node).__name__
        raise self.fail(f"{what}", node)

    def name(self, node: ast.Name) -> sp.Expr:
        n = node.id
        if n.startswith("__") or n.endswith("__"):
            raise self.fail("dunder name", node, "names may not start or end with '__'")
        if n in self.names:
            return self.names[n]  # type: ignore[return-value]
        if n in CONSTANTS:
            return CONSTANTS[n]
        if n in FUNCTIONS:
            raise self.fail("function used without a call:", node, f"write {n}(...)")
        known = ", ".join(sorted(self.names)) or "none"
        raise self.fail("unknown name", node, f"accepted names: {known}, pi")

    def call(self, node: ast.Call, depth: int) -> sp.Expr:
        f = node.func
        if not isinstance(f, ast.Name) or f.id not in FUNCTIONS:
            if isinstance(f, ast.Name) and (f.id.startswith("__") or f.id.endswith("__")):
                raise self.fail("call of dunder name", f, f"accepted functions: {_fnames()}")
            raise self.fail("call of", f, f"accepted functions: {_fnames()}")
        if node.keywords:
            raise self.fail("keyword argument in", node, "arguments are positional")
        if any(isinstance(a, ast.Starred) for a in node.args):
            raise self.fail("starred argument in", node, "arguments are positional")
        fn, lo, hi = FUNCTIONS[f.id]
        if not lo <= len(node.args) <= hi:
            want = f"{lo}" if lo == hi else f"{lo} to {hi}"
            raise self.fail(f"{f.id} with {len(node.args)} arguments:", node, f"takes {want}")
        return fn(*(self.build(a, depth + 1) for a in node.args))


def _fnames() -> str:
    return ", ".join(FUNCTIONS)


# -- the loader ----------------------------------------------------------------------------
_PRESETS = {
    "IRF520": dampers.IRF520,
    "IRF9520": dampers.IRF9520,
    "NEAR_IDEAL_SWITCH": dampers.NEAR_IDEAL_SWITCH,
}
#: ``[damper] gate_logic``: "hybrid_bridge" (the paper's, kept for existing files) or any
#: named gate logic of the bridge (`cosim.models.dampers.GATE_LOGICS`).
_GATE_LOGIC = {"hybrid_bridge": dampers.bridge_gate_logic, **dampers.GATE_LOGICS}
_RATING_FIELDS = (
    "on_resistance",
    "breakdown_voltage",
    "body_diode_voltage",
    "body_diode_resistance",
    "avalanche_resistance",
    "off_resistance",
    "saturation_current",  # optional conduction limit [A] (gate drive), see `Mosfet`
    "saturation_resistance",  # its output resistance [Ω]
)
#: SI unit of each rating field (`MosfetRatings`).
_RATING_UNITS = dict(zip(_RATING_FIELDS, ("Ω", "V", "V", "Ω", "Ω", "Ω", "A", "Ω"), strict=True))

#: Element type -> (class, node names, numeric fields, text fields). Numeric fields take a
#: number or an expression of the parameters; ``ratings`` names a MOSFET type.
_ELEMENTS: dict[str, tuple[type, tuple[str, ...], tuple[str, ...], tuple[str, ...]]] = {
    "Resistor": (components.Resistor, ("pos", "neg"), ("resistance",), ("role", "source")),
    "Inductor": (components.Inductor, ("pos", "neg"), ("inductance", "initial_current"), ()),
    "Capacitor": (components.Capacitor, ("pos", "neg"), ("capacitance", "initial_voltage"), ()),
    "VoltageSource": (components.VoltageSource, ("pos", "neg"), ("voltage",), ()),
    "Diode": (
        components.Diode,
        ("anode", "cathode"),
        ("forward_voltage", "on_resistance", "off_resistance"),
        ("role", "source"),
    ),
    "Mosfet": (components.Mosfet, ("drain", "source"), (), ("gate", "ratings", "polarity")),
    "BidirectionalSwitch": (components.BidirectionalSwitch, ("a", "b"), (), ("gate", "ratings")),
    "DCMotor": (
        components.DCMotor,
        ("pos", "neg"),
        (
            "resistance",
            "inductance",
            "torque_constant",
            "gear_ratio",
            "gear_efficiency",
            "rotor_inertia",
            "coulomb_friction",
            "viscous_friction",
        ),
        ("mode", "source"),
    ),
    "Battery": (
        components.Battery,
        ("pos", "neg"),
        ("open_circuit_voltage", "internal_resistance"),
        ("source",),
    ),
    "Supercapacitor": (
        components.Supercapacitor,
        ("pos", "neg"),
        ("capacitance", "esr", "initial_voltage"),
        ("source",),
    ),
}
#: Fields of the fixed-function elements that take the time symbol ``t`` [s].
_TIME_FIELDS = {("VoltageSource", "voltage")}


def load(path: str | Path, *, parameters: Mapping[str, float] | None = None) -> System:
    """Read a model file (TOML) and build its `System`; nothing in the file is executed.

    Parameters
    ----------
    path : str or pathlib.Path
        The ``.toml`` file.
    parameters : mapping, optional
        New values of parameters the file's ``[parameters]`` table declares [their
        units]; checked against the declared ranges, set before anything uses them.

    Raises
    ------
    ModelFileError
        One line naming the file, the field and the offending value or token.
    """
    return loads(_read(path), source=str(path), parameters=parameters)


def loads(
    text: str, *, source: str = "<string>", parameters: Mapping[str, float] | None = None
) -> System:
    """Build a `System` from the text of a model file; see `load`.

    Parameters
    ----------
    text : str
        TOML text of the model file.
    source : str
        Name of the file, used in error messages.
    parameters : mapping, optional
        New values of declared parameters (see `load`).
    """
    return _Loader(_parse(text, source), source, parameters).system()


def declared_parameters(path: str | Path) -> dict[str, dict[str, Any]]:
    """The parameters a model file declares: name -> value, unit, range, source, description.

    ``value`` is in SI and ``unit`` is its SI unit (a value given as ``0.5 mH`` is 0.0005
    H); ``given`` is the value as the file writes it (``"0.5 mH"``) where its unit is not
    SI, else ``""``. ``range`` is the text of the admissible interval (``"[0, inf]"``) [SI];
    values of expressions are evaluated.
    """
    loader = _Loader(_parse(_read(path), str(path)), str(path))
    section = loader.data.get("parameters", {})
    loader.parameters(section)
    return {
        name: {
            "value": loader.values[name],
            "unit": info["unit"],
            "range": Parameter(
                name, loader.values[name], info["unit"], lower=info["lower"], upper=info["upper"]
            ).range_text,
            "source": info["source"],
            "description": info["description"],
            # As written in the file, when that is not SI: "0.5 mH".
            "given": _as_given(loader.values[name], info),
        }
        for name, info in loader.params.items()
    }


def _read(path: str | Path) -> str:
    p = Path(path)
    try:
        return p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ModelFileError(f"{p}: cannot read the model file ({exc.strerror})") from None
    except UnicodeDecodeError:
        raise ModelFileError(f"{p}: the model file is not UTF-8 text") from None


def _parse(text: str, source: str) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ModelFileError(f"{source}: not valid TOML ({exc})") from None


class _Loader:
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

    # -- sections ---------------------------------------------------------------------------
    def system(self) -> System:
        d = self.table(
            self.data,
            "",
            (
                "format",
                "system",
                "parameters",
                "ratings",
                "circuit",
                "mechanism",
                "pwm",
                "control",
                "damper",
            ),
            ("format", "system", "circuit", "mechanism", "pwm", "control", "damper"),
        )
        if d["format"] != FORMAT:
            raise self.err("format", f"{d['format']!r} is not supported; accepted: {FORMAT}")
        head = self.table(d["system"], "system", ("name", "description", "u"), ("name",))
        name = self.ident(head["name"], "system.name")
        description = self.text(head.get("description", ""), "system.description")
        self.parameters(d.get("parameters", {}))
        ratings = self.ratings(d.get("ratings", {}))
        circuit = self.circuit(d["circuit"], ratings)
        mechanism = self.mechanism(d["mechanism"])
        pwm = self.pwm(d["pwm"])
        control = self.control(d["control"])
        damper = self.damper(d["damper"], circuit, control)
        u = self.number(head.get("u", 0.5), "system.u")
        if not 0.0 <= u <= 1.0:
            raise self.err("system.u", f"{u:g} is out of range; accepted: [0, 1]")
        return System(
            name=name,
            description=description,
            circuit=circuit,
            mechanism=mechanism,
            damper=damper,
            pwm=pwm,
            u=float(u),
        )

    def parameters(self, section: Any) -> None:
        self.table(section, "parameters", tuple(section) if isinstance(section, dict) else ())
        unknown = sorted(set(self.overrides) - set(section))
        if unknown:
            raise ModelFileError(
                f"{self.src}: parameter {unknown[0]!r} is not declared; accepted: "
                + ", ".join(section)
            )
        for pname, spec in section.items():
            field = f"parameters.{pname}"
            self.fresh(pname, field, set())
            if not isinstance(spec, dict):
                spec = {"value": spec}
            self.table(spec, field, ("value", "unit", "source", "range", "description"), ("value",))
            given, si, factor = self.declared_unit(spec, field)
            value = self.number(spec["value"], f"{field}.value")
            if _is_number(spec["value"]):
                value *= factor
            else:
                self.expression_in_si(spec["value"], f"{field}.value", given, si, factor)
            if pname in self.overrides:
                value = self.units(to_unit, self.overrides[pname], si, pname, field=field)
            lower, upper = -math.inf, math.inf
            if "range" in spec:
                rng = spec["range"]
                if not isinstance(rng, list) or len(rng) != 2:
                    raise self.err(f"{field}.range", f"{rng!r} must be [lower, upper]")
                # The range is in the parameter's unit, like its value.
                lower, upper = (
                    _bound(self, rng[0], f"{field}.range") * factor,
                    _bound(self, rng[1], f"{field}.range") * factor,
                )
            try:
                Parameter(pname, value, si, lower=lower, upper=upper)
            except CosimError as exc:
                raise self.err(field, str(exc)) from None
            self.values[pname] = float(value)
            self.params[pname] = {
                "unit": si,
                "given": given,
                "factor": factor,
                "source": self.text(spec.get("source", ""), f"{field}.source"),
                "description": self.text(spec.get("description", ""), f"{field}.description"),
                "lower": lower,
                "upper": upper,
            }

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
        if not isinstance(obj, str) or _is_number(obj):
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

    def ratings(self, section: Any) -> dict[str, components.MosfetRatings]:
        out = dict(_PRESETS)
        self.table(section, "ratings", tuple(section) if isinstance(section, dict) else ())
        for rname, spec in section.items():
            field = f"ratings.{rname}"
            self.ident(rname, field)
            self.table(spec, field, (*_RATING_FIELDS, "source"), _RATING_FIELDS[:4])
            kw = {k: self.number(spec[k], f"{field}.{k}") for k in _RATING_FIELDS if k in spec}
            for k in kw:
                self.check_unit(spec[k], f"{field}.{k}", _RATING_UNITS[k])
            for k, v in kw.items():
                if v <= 0 and k != "body_diode_voltage":
                    raise self.err(f"{field}.{k}", f"{v:g} is out of range; accepted: (0, inf)")
            out[rname] = components.MosfetRatings(
                **kw, source=self.text(spec.get("source", ""), f"{field}.source")
            )
        return out

    def circuit(self, section: Any, ratings: dict) -> Circuit:
        self.table(section, "circuit", ("ground", "elements"), ("ground", "elements"))
        ground = section["ground"]
        if not isinstance(ground, list) or not ground:
            raise self.err("circuit.ground", "must be a non-empty list of node names")
        ground = tuple(self.node(g, "circuit.ground") for g in ground)
        items = section["elements"]
        if not isinstance(items, list) or not items:
            raise self.err("circuit.elements", "must be a non-empty array of tables")
        built: list[tuple[str, Element]] = []
        bridges: list[tuple[int, dict, str]] = []
        for k, spec in enumerate(items):
            field = f"circuit.elements[{k}]"
            if not isinstance(spec, dict) or "type" not in spec:
                raise self.err(field, "each element needs a 'type'")
            kind = self.text(spec["type"], f"{field}.type", (*_ELEMENTS, "HybridBridge"))
            if kind == "HybridBridge":
                self.table(spec, field, ("type", "motor", "storage", "s12", "s34"))
                bridges.append((len(built), spec, field))
                built.append(("", None))  # type: ignore[arg-type]
                continue
            built.append((field, self.element(kind, spec, field, ratings)))
        by_name = {e.name: (f, e) for f, e in built if e is not None}
        taken: set[str] = set()
        expansions: dict[int, list[Element]] = {}
        for slot, spec, field in bridges:
            motor = self._ref(spec, "motor", field, by_name, components.DCMotor)
            store = self._ref(spec, "storage", field, by_name, Element)
            s12 = self._rating(spec.get("s12", "IRF520"), f"{field}.s12", ratings)
            s34 = self._rating(spec.get("s34", "IRF9520"), f"{field}.s34", ratings)
            try:
                expansions[slot] = dampers.hybrid_bridge(motor, store, s12=s12, s34=s34)
            except ValueError as exc:
                raise self.err(field, str(exc)) from None
            taken |= {motor.name, store.name}
        # The bridge stands where it is listed, with its motor and storage inside it.
        elements: list[Element] = []
        for slot, (_f, e) in enumerate(built):
            if slot in expansions:
                elements.extend(expansions[slot])
            elif e.name not in taken:
                elements.append(e)
        try:
            return Circuit(elements, ground=ground)
        except CosimError as exc:
            raise self.err("circuit", str(exc)) from None

    def _ref(self, spec: dict, key: str, field: str, by_name: dict, cls: type) -> Any:
        if key not in spec:
            raise self.err(field, f"missing key {key!r}")
        name = self.text(spec[key], f"{field}.{key}")
        if name not in by_name or not isinstance(by_name[name][1], cls):
            raise self.err(
                f"{field}.{key}", f"{name!r} is not a {cls.__name__} element of this circuit"
            )
        return by_name[name][1]

    def _rating(self, obj: Any, field: str, ratings: dict) -> components.MosfetRatings:
        return ratings[self.text(obj, field, tuple(ratings))]

    def element(self, kind: str, spec: dict, field: str, ratings: dict) -> Element:
        cls, node_names, numeric, texts = _ELEMENTS[kind]
        self.table(spec, field, ("type", "name", "nodes", *numeric, *texts), ("name", "nodes"))
        # Element names end up in symbol names: identifiers only.
        name = self.ident(spec["name"], f"{field}.name")
        nodes = spec["nodes"]
        if not isinstance(nodes, list) or len(nodes) != len(node_names):
            raise self.err(
                f"{field}.nodes", f"{nodes!r} must list {len(node_names)} nodes: {node_names}"
            )
        nodes = [self.node(n, f"{field}.nodes") for n in nodes]
        kw: dict[str, Any] = {}
        for k in numeric:
            if k in spec:
                kw[k] = self.number(spec[k], f"{field}.{k}", time=(kind, k) in _TIME_FIELDS)
        for k in texts:
            if k in spec:
                if k == "ratings":
                    kw[k] = self._rating(spec[k], f"{field}.{k}", ratings)
                elif k == "gate":
                    kw[k] = self.ident(spec[k], f"{field}.{k}")
                else:
                    kw[k] = self.text(spec[k], f"{field}.{k}")
        if "source" in texts and "source" not in kw:
            kw["source"] = self._sources(spec, numeric)
        args: list[Any] = [name, *nodes]
        if kind == "Resistor":
            args.append(kw.pop("resistance", None))
        elif kind in ("Inductor", "Capacitor", "VoltageSource"):
            key = {"Inductor": "inductance", "Capacitor": "capacitance"}.get(kind, "voltage")
            args.append(kw.pop(key, None))
        elif kind in ("Mosfet", "BidirectionalSwitch"):
            for k in ("gate", "ratings"):
                if k not in kw:
                    raise self.err(field, f"missing key {k!r}")
                args.append(kw.pop(k))
        if any(a is None for a in args):
            raise self.err(field, f"a {kind} needs its {numeric[0]}")
        try:
            element = cls(*args, **kw)
        except TypeError as exc:
            raise self.err(field, f"incomplete {kind}: {exc}") from None
        except CosimError as exc:
            raise self.err(field, str(exc)) from None
        # Each field is one of the element's parameters, whose unit the element declares.
        declared = getattr(element, "_params", {})
        for k in numeric:
            if k in spec and k in declared:
                self.check_unit(spec[k], f"{field}.{k}", declared[k].unit)
        return element

    def _sources(self, spec: dict, numeric: tuple[str, ...]) -> str:
        # An element without its own `source` cites its parameters' sources.
        out: list[str] = []
        for k in numeric:
            v = spec.get(k)
            if isinstance(v, str) and v.strip() in self.params:
                s = self.params[v.strip()]["source"]
                if s and s not in out:
                    out.append(s)
        return "; ".join(out)

    def mechanism(self, section: Any) -> Mechanism:
        f = "mechanism"
        self.table(
            section,
            f,
            (
                "name",
                "states",
                "inputs",
                "shaft",
                "parameters",
                "equations",
                "shaft_inertia",
                "shaft_torque",
                "work",
                "dissipation",
                "stored",
                "signals",
            ),
            ("name", "states", "shaft", "equations"),
        )
        mname = self.ident(section["name"], f"{f}.name")
        states = section["states"]
        if not isinstance(states, list) or not states:
            raise self.err(f"{f}.states", "must be a non-empty array of {name, unit, initial}")
        sym: dict[str, sp.Basic] = {}
        order, units, initial = self._mechanism_states(states, f, mname, sym)
        inputs = self._mechanism_inputs(section, f, sym, mname)
        # Parameters become mechanism parameters "<mechanism>.<name>" so they can be
        # overridden like any other; `parameters` adds ones no equation mentions.
        used = self._listed_parameters(section, f)
        used += [i.delay.split(".", 1)[1] for i in inputs if i.delay]
        psym = {p: sp.Symbol(f"{mname}.{p}", real=True) for p in self.values}
        direction = sp.Symbol(f"{mname}.direction", real=True)
        names = {**psym, **sym, "direction": direction}

        def expr(obj: Any, field: str, *, tau: bool = False) -> sp.Expr:
            e = parse_expression(obj, {**names, TAU_DAMPER: _TAU} if tau else names, where=field)
            for s in e.free_symbols:
                base = str(s).split(".", 1)[-1]
                if s in psym.values() and base not in used:
                    used.append(base)
            return e

        state_names = [str(s).split(".", 1)[1] for s in order]
        shaft_name = self.text(section["shaft"], f"{f}.shaft", tuple(state_names))
        shaft = sym[shaft_name]
        eqs = self.table(section["equations"], f"{f}.equations", tuple(state_names))
        rhs: dict[sp.Symbol, sp.Expr] = {}
        for sname in state_names:
            if sname == shaft_name:
                continue
            if sname not in eqs:
                raise self.err(f"{f}.equations", f"missing the equation of state {sname!r}")
            rhs[sym[sname]] = expr(eqs[sname], self.where(f"{f}.equations.{sname}"))
        inertia, torque = self._mechanism_shaft(
            section, f, eqs.get(shaft_name), shaft_name, expr, set(psym.values())
        )
        terms, signals = self._mechanism_terms(section, f, expr)
        parameters = self._mechanism_parameters(mname, used)
        mech = Mechanism(
            name=mname,
            states=order,
            units=units,
            shaft_speed=shaft,
            shaft_inertia=inertia,
            shaft_torque=torque,
            rhs=rhs,
            inputs=inputs,
            parameters=parameters,
            work=terms["work"],
            dissipation=terms["dissipation"],
            stored=terms["stored"],
            signals=signals,
            initial=initial,
        )
        self._check_ledger(mech, f)
        return mech

    def _listed_parameters(self, section: Any, f: str) -> list[str]:
        """The file's parameters that ``parameters`` names for the mechanism (ones no
        equation mentions)."""
        listed = section.get("parameters", [])
        if not isinstance(listed, list):
            raise self.err(f"{f}.parameters", "must be a list of parameter names")
        for pn in listed:
            if self.text(pn, f"{f}.parameters") not in self.values:
                raise self.err(f"{f}.parameters", f"{pn!r} is not a parameter of this file")
        return list(listed)

    def _mechanism_shaft(
        self, section: Any, f: str, equation: Any, shaft_name: str, expr, parameters: set
    ) -> tuple[sp.Expr, sp.Expr]:
        """Inertia [kg·m²] and torque [N·m] of the shaft: split from its equation, or as
        ``shaft_inertia`` and ``shaft_torque`` (either, not both)."""
        if equation is not None:
            if "shaft_inertia" in section or "shaft_torque" in section:
                raise self.err(
                    f"{f}.equations.{shaft_name}",
                    "give either the shaft equation or shaft_inertia and shaft_torque, not both",
                )
            return self._split_shaft(
                expr(equation, self.where(f"{f}.equations.{shaft_name}"), tau=True),
                f"{f}.equations.{shaft_name}",
                parameters,
            )
        if "shaft_inertia" not in section or "shaft_torque" not in section:
            raise self.err(
                f"{f}.equations",
                f"missing the equation of the shaft state {shaft_name!r} (or "
                "shaft_inertia and shaft_torque)",
            )
        inertia = expr(section["shaft_inertia"], self.where(f"{f}.shaft_inertia"))
        if inertia.free_symbols - parameters:
            raise self.err(f"{f}.shaft_inertia", "must depend on parameters only")
        return inertia, expr(section["shaft_torque"], self.where(f"{f}.shaft_torque"))

    def _mechanism_states(
        self, states: list, f: str, mname: str, sym: dict[str, sp.Basic]
    ) -> tuple[list[sp.Symbol], dict[sp.Symbol, str], dict[sp.Symbol, float]]:
        """The states in order, their units and initial values (``sym`` gains their names)."""
        order: list[sp.Symbol] = []
        units: dict[sp.Symbol, str] = {}
        initial: dict[sp.Symbol, float] = {}
        for k, st in enumerate(states):
            sf = f"{f}.states[{k}]"
            self.table(st, sf, ("name", "unit", "initial"), ("name", "unit"))
            sname = self.fresh(st["name"], f"{sf}.name", {*sym, *self.values})
            s = sp.Symbol(f"{mname}.{sname}", real=True)
            sym[sname] = s
            order.append(s)
            units[s] = self.text(st["unit"], f"{sf}.unit")
            initial[s] = float(self.number(st.get("initial", 0.0), f"{sf}.initial"))
        return order, units, initial

    def _mechanism_inputs(
        self, section: Any, f: str, sym: dict[str, sp.Basic], mname: str
    ) -> list[InputSpec]:
        """The mechanism's inputs with checked ranges and defaults (``sym`` gains them);
        ``delay`` names the file parameter that is the input's dead time [s]."""
        inputs: list[InputSpec] = []
        if not isinstance(section.get("inputs", []), list):
            raise self.err(f"{f}.inputs", "must be an array of {name, range, unit, default}")
        for k, spec in enumerate(section.get("inputs", [])):
            inf = f"{f}.inputs[{k}]"
            self.table(
                spec,
                inf,
                ("name", "range", "unit", "description", "default", "delay"),
                ("name", "range"),
            )
            iname = self.fresh(spec["name"], f"{inf}.name", {*sym, *self.values})
            rng = spec["range"]
            if not isinstance(rng, list) or len(rng) != 2:
                raise self.err(f"{inf}.range", f"{rng!r} must be [lower, upper]")
            lo, hi = (float(self.number(r, f"{inf}.range")) for r in rng)
            if not lo <= hi:
                raise self.err(f"{inf}.range", f"[{lo:g}, {hi:g}] is empty")
            default = float(self.number(spec.get("default", lo), f"{inf}.default"))
            if not lo <= default <= hi:
                raise self.err(f"{inf}.default", f"{default:g} is outside [{lo:g}, {hi:g}]")
            inputs.append(
                InputSpec(
                    iname,
                    lo,
                    hi,
                    self.text(spec.get("unit", "1"), f"{inf}.unit"),
                    self.text(spec.get("description", ""), f"{inf}.description"),
                    default,
                    delay=self._delay(spec, inf, mname),
                )
            )
            sym[iname] = inputs[-1].symbol
        return inputs

    def _mechanism_terms(
        self, section: Any, f: str, expr: Callable[..., sp.Expr]
    ) -> tuple[dict[str, dict[str, sp.Expr]], dict[str, tuple[sp.Expr, str]]]:
        """The ledger terms (work, dissipation, stored) and the extra signals."""
        terms: dict[str, dict[str, sp.Expr]] = {}
        for part in ("work", "dissipation", "stored"):
            sec = section.get(part, {})
            self.table(sec, f"{f}.{part}", tuple(sec) if isinstance(sec, dict) else ())
            terms[part] = {
                self.ident(k, f"{f}.{part}.{k}"): expr(v, self.where(f"{f}.{part}.{k}"))
                for k, v in sec.items()
            }
        signals: dict[str, tuple[sp.Expr, str]] = {}
        sig = section.get("signals", {})
        self.table(sig, f"{f}.signals", tuple(sig) if isinstance(sig, dict) else ())
        for k, spec in sig.items():
            sf = f"{f}.signals.{k}"
            self.ident(k, sf)
            self.table(spec, sf, ("expression", "unit"), ("expression",))
            signals[k] = (
                expr(spec["expression"], self.where(f"{sf}.expression")),
                self.text(spec.get("unit", "1"), f"{sf}.unit"),
            )
        return terms, signals

    def _delay(self, spec: dict, inf: str, mname: str) -> str:
        """``<mechanism>.<parameter>`` of an input's ``delay``, or "" (none)."""
        if "delay" not in spec:
            return ""
        name = self.text(spec["delay"], f"{inf}.delay", tuple(self.values))
        return f"{mname}.{name}"

    def _mechanism_parameters(self, mname: str, used: list[str]) -> list[Parameter]:
        """The file's parameters the mechanism uses, as ``<mechanism>.<name>``, file order."""
        parameters = []
        for pn in (p for p in self.values if p in used):
            meta = self.params[pn]
            parameters.append(
                Parameter(
                    f"{mname}.{pn}",
                    self.values[pn],
                    meta["unit"],
                    meta["description"],
                    meta["source"],
                    meta["lower"],
                    meta["upper"],
                )
            )
        return parameters

    def _split_shaft(self, e: sp.Expr, field: str, params: set) -> tuple[sp.Expr, sp.Expr]:
        # f = (τ_own + τ_damper) / I: I = 1 / (∂f/∂τ_damper), τ_own = f(τ_damper = 0) · I.
        if _TAU not in e.free_symbols:
            raise self.err(field, f"the shaft equation must contain {TAU_DAMPER} (motor torque)")
        c = sp.diff(e, _TAU)
        if c.free_symbols - params or c == 0:
            raise self.err(
                field,
                f"the shaft equation must be linear in {TAU_DAMPER} with a constant factor "
                "1/inertia",
            )
        inertia = 1 / c
        return inertia, sp.expand(e.subs(_TAU, 0) * inertia)

    def _check_ledger(self, mech: Mechanism, field: str) -> None:
        """Refuse a mechanism whose ledger cannot close.

        Along the dynamics, d(stored)/dt must equal work − dissipation + τ_damper·ω
        identically (with no inertia of its own the shaft passes its torque on, so work
        − dissipation = τ_own·ω). Checked at random states, inputs and torques.
        """
        vals = {sp.Symbol(p.name, real=True): p.value for p in mech.parameters}
        inertia = sp.sympify(mech.shaft_inertia).subs(vals)
        if inertia.free_symbols or not float(inertia) >= 0:
            raise self.err(f"{field}.shaft_inertia", f"{inertia} is not a constant >= 0 kg·m²")
        zero = sp.Integer(0)
        work = sum(mech.work.values(), zero)
        diss = sum(mech.dissipation.values(), zero)
        if float(inertia) > 0:
            tau = sp.Symbol("__tau", real=True)
            stored = sum(mech.stored.values(), zero)
            accel = (mech.shaft_torque + tau) / mech.shaft_inertia
            flows = {s: accel if s == mech.shaft_speed else mech.rhs[s] for s in mech.states}
            dE = sum((sp.diff(stored, s) * flows[s] for s in mech.states), zero)
            parts = [dE, -work, diss, -tau * mech.shaft_speed]
        else:
            parts = [work, -diss, -mech.shaft_torque * mech.shaft_speed]
        parts = [sp.sympify(e).subs(vals) for e in parts]
        free = sorted(set().union(*(e.free_symbols for e in parts)), key=str)
        fn = sp.lambdify(free, parts, "math")
        rng = random.Random(2026)
        for _ in range(6):
            point = [
                rng.choice((-1.0, 1.0)) if s == mech.direction else rng.uniform(-1.3, 1.3)
                for s in free
            ]
            try:
                terms = [float(x) for x in fn(*point)]
            except (ValueError, ZeroDivisionError, OverflowError, TypeError):
                continue
            if abs(sum(terms)) > 1e-9 * max(sum(abs(x) for x in terms), 1e-300):
                raise self.err(
                    field,
                    "the energy terms do not balance: d(stored)/dt - (work - dissipation + "
                    f"tau_damper*shaft) = {sum(terms):.3g} W at a test point (state every "
                    "work, dissipation and stored term of the equations)",
                )

    def pwm(self, section: Any) -> PWM:
        f = "pwm"
        self.table(
            section, f, ("frequency", "resolution_bits", "alignment", "dead_time"), ("frequency",)
        )
        bits = section.get("resolution_bits")
        if bits is not None and (isinstance(bits, bool) or not isinstance(bits, int)):
            raise self.err(f"{f}.resolution_bits", f"{bits!r} must be an integer")
        self.check_unit(section["frequency"], f"{f}.frequency", "Hz")
        self.check_unit(section.get("dead_time", 0.0), f"{f}.dead_time", "s")
        try:
            return PWM(
                float(self.number(section["frequency"], f"{f}.frequency")),
                resolution_bits=bits,
                alignment=self.text(section.get("alignment", "edge"), f"{f}.alignment"),
                dead_time=float(self.number(section.get("dead_time", 0.0), f"{f}.dead_time")),
            )
        except CosimError as exc:
            raise self.err(f, str(exc)) from None

    def control(self, section: Any) -> ControlMap:
        f = "control"
        self.table(section, f, ("scheme", "u_r", "alpha"), ("scheme",))
        try:
            return ControlMap(
                self.text(section["scheme"], f"{f}.scheme"),
                float(self.number(section.get("u_r", 0.5), f"{f}.u_r")),
                float(self.number(section.get("alpha", 0.5), f"{f}.alpha")),
            )
        except CosimError as exc:
            raise self.err(f, str(exc)) from None

    def damper(self, section: Any, circuit: Circuit, control: ControlMap) -> Damper:
        f = "damper"
        self.table(section, f, ("motor", "storage", "gate_logic"), ("motor", "storage"))
        elems = circuit.element_map
        motor = self.text(section["motor"], f"{f}.motor")
        if not isinstance(elems.get(motor), components.DCMotor):
            raise self.err(f"{f}.motor", f"{motor!r} is not a DCMotor of the circuit")
        storage = self.text(section["storage"], f"{f}.storage")
        if storage not in elems:
            raise self.err(f"{f}.storage", f"{storage!r} is not an element of the circuit")
        logic = self.text(
            section.get("gate_logic", "hybrid_bridge"), f"{f}.gate_logic", tuple(_GATE_LOGIC)
        )
        return Damper(motor, storage, control, _GATE_LOGIC[logic])


_TAU = sp.Symbol(TAU_DAMPER, real=True)


def _as_given(value: float, info: Mapping[str, Any]) -> str:
    if not info["given"] or info["factor"] == 1.0:
        return ""
    return f"{value / info['factor']:.12g} {info['given']}"


def _is_number(obj: Any) -> bool:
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


def _bound(loader: _Loader, obj: Any, field: str) -> float:
    if isinstance(obj, float) and math.isinf(obj):
        return obj
    return float(loader.number(obj, field))


def is_override_file(path: str | Path) -> bool:
    """Whether ``path`` is an override file (``system = ...``, no ``format``): a fitted
    model, as `cosim calibrate` writes it (`cosim.models.load_override_file` reads it)."""
    import tomllib

    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError):
        return False
    # A model file has a [system] table; an override file names its base system.
    return isinstance(data.get("system"), str) and "format" not in data
