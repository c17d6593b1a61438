"""Turn a switched model written in sympy into the model C file of the FMU runtime.

The runtime in ``fmu/runtime`` is model independent; ``model.h`` there states the
contract a model file fulfils. This module writes that file from a `SwitchedModelSpec`:
states, inputs, parameters and switches as sympy symbols, derivative and output
expressions (one list for all configurations, possibly using the switch symbols, or one
list per configuration), PWM gates whose edges are time events, and transitions whose
guards are event indicators.

The C code comes from the one printer, `cosim.codegen.c_expression`, after common-subexpression
elimination (`sympy.cse`); Jacobians for directional derivatives are differentiated
symbolically.

Example
-------
>>> import sympy as sp
>>> i, R, L, V, T, d, g = sp.symbols("i R L V T d g")
>>> spec = SwitchedModelSpec(
...     name="rl_pwm",
...     states=[State(i, 0.0, "A", "inductor current")],
...     derivatives=[(g * V - R * i) / L],
...     parameters=[Parameter(R, 10.0, "Ohm", lower=0.0, lower_open=True),
...                 Parameter(L, 1e-2, "H", lower=0.0, lower_open=True),
...                 Parameter(V, 12.0, "V"), Parameter(T, 1e-3, "s", lower=0.0, lower_open=True)],
...     inputs=[Input(d, 0.5, "1", lower=0.0, upper=1.0, sampled=True)],
...     switches=[Switch("gate", g, gate=PwmGate(period=T, on=0, off=d * T))],
...     sample_period=T,
... )
>>> code = generate_model_c(spec).code
"""

from __future__ import annotations

import hashlib
import itertools
import math
import re
import uuid
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal

import sympy as sp

from cosim.codegen import c_expression
from cosim.parameters import Parameter as _Parameter
from cosim.parameters import in_range, range_text

__all__ = [
    "Parameter",
    "Input",
    "State",
    "Output",
    "PwmGate",
    "Switch",
    "Transition",
    "DefaultExperiment",
    "SwitchedModelSpec",
    "VariableInfo",
    "GeneratedModel",
    "Interface",
    "variable_table",
    "generate_model_c",
    "c_check_parameter",
    "c_expression",
    "c_assignments",
]

Interface = Literal["me", "cs", "both"]

#: Expression per configuration: keys are tuples of mode indices (or mode names), one
#: entry per switch in the order of `SwitchedModelSpec.switches`.
PerConfiguration = Mapping[tuple, sp.Expr]

_C_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
_BNAME = r"(?:[A-Za-z_][A-Za-z0-9_]*|'(?:[^'\\]|\\.)+')"
_STRUCTURED_NAME = re.compile(
    rf"{_BNAME}(?:\[\d+(?:,\d+)*\])?(?:\.{_BNAME}(?:\[\d+(?:,\d+)*\])?)*\Z"
)


def _check_name(name: str, what: str) -> None:
    if not isinstance(name, str) or not _STRUCTURED_NAME.match(name):
        raise ValueError(
            f"{what} name {name!r} is not a valid FMI structured name "
            "(dot-separated identifiers such as 'damper.resistance')"
        )


# ---- model description dataclasses ------------------------------------------------------


def Parameter(
    symbol: sp.Symbol,
    start: float,
    unit: str = "",
    description: str = "",
    lower: float = -math.inf,
    upper: float = math.inf,
    lower_open: bool = False,
    upper_open: bool = False,
    name: str | None = None,
) -> _Parameter:
    """A parameter (``causality="parameter"``, ``variability="fixed"``) of a model spec.

    It is the `cosim.parameters.Parameter` of the symbol: named, ranged and checked as
    every parameter of cosim.

    Parameters
    ----------
    symbol : sympy.Symbol
        Symbol used in the expressions.
    start : float
        Default value.
    unit : str
        Unit, e.g. ``"Ohm"``; ``""`` for none.
    description : str
        One-line description.
    lower, upper : float
        Admissible range; the FMU refuses (fmi2Error/fmi3Error, logged with the name) a
        value outside of it.
    lower_open, upper_open : bool
        Whether the bound itself is excluded.
    name : str or None
        FMI variable name (default: the symbol name).

    Raises
    ------
    cosim.errors.ParameterError
        If ``start`` is not finite or outside the range.
    """
    return _Parameter(
        name or symbol.name,
        start,
        unit,
        description,
        lower=lower,
        upper=upper,
        lower_open=lower_open,
        upper_open=upper_open,
        symbol=symbol,
    )


@dataclass(frozen=True)
class _Variable:
    """What inputs and states share: symbol, start value, unit, description; the subclass
    adds its fields and ``name`` (the FMI variable name, default: the symbol name)."""

    symbol: sp.Symbol
    start: float
    unit: str = ""
    description: str = ""

    @property
    def variable_name(self) -> str:
        """FMI variable name."""
        return self.name or self.symbol.name  # type: ignore[attr-defined]


@dataclass(frozen=True)
class Input(_Variable):
    """A continuous input (``causality="input"``).

    Parameters
    ----------
    symbol, start, unit, description, lower, upper, lower_open, upper_open, name
        As for `Parameter`.
    sampled : bool
        A held command: the value set by the importer reaches the model only at the
        sample instants of `SwitchedModelSpec.sample_period` (e.g. a PWM duty latched at
        each period start). PWM gate timing may depend on sampled inputs only.
    """

    lower: float = -math.inf
    upper: float = math.inf
    lower_open: bool = False
    upper_open: bool = False
    name: str | None = None
    sampled: bool = False


@dataclass(frozen=True)
class State(_Variable):
    """A continuous state (local variable with a ``der(...)`` companion).

    Parameters
    ----------
    symbol : sympy.Symbol
        Symbol used in the expressions.
    start : float
        Initial value (settable before initialization).
    unit, description : str
        Unit and description.
    nominal : float
        Magnitude used for error control (absolute tolerance = tolerance * nominal).
    name : str or None
        FMI variable name (default: the symbol name).
    """

    nominal: float = 1.0
    name: str | None = None


@dataclass(frozen=True)
class Output:
    """An output: one expression, or one expression per configuration.

    Parameters
    ----------
    name : str
        FMI variable name.
    expr : sympy.Expr or mapping
        Expression in states, inputs, parameters, switch symbols and time, or a mapping
        from configuration (tuple of modes) to expression.
    unit, description : str
        Unit and description.
    """

    name: str
    expr: sp.Expr | PerConfiguration
    unit: str = ""
    description: str = ""


@dataclass(frozen=True)
class PwmGate:
    """Schedule of a time-driven switch: on while ``(t - phase) mod period`` is in ``[on, off)``.

    Parameters
    ----------
    period : sympy.Expr
        Carrier period [s]; parameters only.
    on, off : sympy.Expr
        Switch-on and switch-off offsets within the period [s]; parameters and sampled
        inputs only. They are clipped to ``[0, period]`` with ``off >= on`` (e.g. an
        edge-aligned duty ``d``: ``on=0, off=d*period``).
    phase : sympy.Expr
        Carrier offset [s]; parameters only.
    """

    period: sp.Expr
    on: sp.Expr
    off: sp.Expr
    phase: sp.Expr = sp.Integer(0)


@dataclass(frozen=True)
class Switch:
    """A discrete switch: a mode index in ``0 .. len(modes) - 1``.

    Parameters
    ----------
    name : str
        Name (the FMU exposes the mode as the Integer variable ``mode.<name>``).
    symbol : sympy.Symbol
        Symbol standing for the mode index in expressions.
    modes : tuple of str
        Mode names, e.g. ``("off", "on")``.
    start : int
        Mode before initialization; the runtime settles the modes at initialization.
    gate : PwmGate or None
        If given, the switch is time driven (two modes: 0 off, 1 on).
    description : str
        Description.
    """

    name: str
    symbol: sp.Symbol
    modes: tuple[str, ...] = ("off", "on")
    start: int = 0
    gate: PwmGate | None = None
    description: str = ""


@dataclass(frozen=True)
class Transition:
    """A state-driven commutation: ``switch`` leaves ``source`` for ``target`` when ``guard < 0``.

    Parameters
    ----------
    switch : str
        Name of the switch.
    source, target : int or str
        Modes (index or name).
    guard : sympy.Expr
        Continuous function, >= 0 while the switch may stay in ``source`` (e.g. for a
        diode that is off: ``V_f - v_diode``; on: ``i_diode``). It is the event indicator.
    nominal : float
        Typical magnitude of the guard; the runtime's hysteresis is 1e-9 * nominal.
    name : str or None
        Name of the event indicator variable (default ``<switch>_<source>_to_<target>``).
    """

    switch: str
    source: int | str
    target: int | str
    guard: sp.Expr
    nominal: float = 1.0
    name: str | None = None


@dataclass(frozen=True)
class DefaultExperiment:
    """``DefaultExperiment`` of the model description (all optional)."""

    start_time: float | None = None
    stop_time: float | None = None
    tolerance: float | None = None
    step_size: float | None = None


@dataclass(frozen=True)
class SwitchedModelSpec:
    """A piecewise-affine switched model, ready to become an FMU.

    Parameters
    ----------
    name : str
        Model identifier (a C identifier; the binary is ``<name>.so``).
    states : sequence of State
        Continuous states.
    derivatives : sequence of sympy.Expr, or mapping
        ``dx/dt`` per state, either one list valid in every configuration (using the
        switch symbols) or a mapping from configuration tuple to such a list.
    inputs, parameters : sequences of Input, cosim.parameters.Parameter (see `Parameter`)
        Inputs and parameters.
    outputs : sequence of Output
        Outputs.
    switches : sequence of Switch
        Discrete switches (time-driven gates and state-driven ones).
    transitions : sequence of Transition
        Commutations of the state-driven switches.
    time : sympy.Symbol
        The time symbol used in expressions.
    sample_period, sample_phase : sympy.Expr or None
        Sample clock of the sampled inputs (parameters only).
    description : str
        Model description.
    default_experiment : DefaultExperiment or None
        Suggested experiment.
    """

    name: str
    states: Sequence[State]
    derivatives: Sequence[sp.Expr] | Mapping[tuple, Sequence[sp.Expr]]
    inputs: Sequence[Input] = ()
    parameters: Sequence[_Parameter] = ()
    outputs: Sequence[Output] = ()
    switches: Sequence[Switch] = ()
    transitions: Sequence[Transition] = ()
    time: sp.Symbol = field(default_factory=lambda: sp.Symbol("t"))
    sample_period: sp.Expr | None = None
    sample_phase: sp.Expr = sp.Integer(0)
    description: str = ""
    default_experiment: DefaultExperiment | None = None

    def __post_init__(self) -> None:
        _validate(self)

    # -- derived information --------------------------------------------------------------

    @property
    def configurations(self) -> list[tuple[int, ...]]:
        """All configurations (tuples of mode indices), first switch fastest."""
        ranges = [range(len(s.modes)) for s in self.switches]
        return [tuple(reversed(c)) for c in itertools.product(*reversed(ranges))]

    def mode_index(self, switch: Switch, mode: int | str) -> int:
        """Index of ``mode`` (index or name) of ``switch``."""
        if isinstance(mode, str):
            if mode not in switch.modes:
                raise ValueError(
                    f"switch {switch.name!r} has no mode {mode!r}; modes: {list(switch.modes)}"
                )
            return switch.modes.index(mode)
        if not 0 <= int(mode) < len(switch.modes):
            raise ValueError(
                f"switch {switch.name!r} has no mode {mode}; modes 0..{len(switch.modes) - 1}"
            )
        return int(mode)

    def configuration_key(self, key: tuple) -> tuple[int, ...]:
        """Normalize a configuration key (mode indices or names) to mode indices."""
        if not isinstance(key, tuple) or len(key) != len(self.switches):
            raise ValueError(
                f"configuration key {key!r} must be a tuple with one mode per switch "
                f"({[s.name for s in self.switches]})"
            )
        return tuple(self.mode_index(s, m) for s, m in zip(self.switches, key, strict=True))


def _free_symbols(expr: object) -> set[sp.Symbol]:
    return set(sp.sympify(expr).free_symbols)


class _Claims:
    """The variable names and symbols of a spec seen so far, and who claimed each."""

    def __init__(self, time: sp.Symbol) -> None:
        self.names: dict[str, str] = {"time": "the independent variable"}
        self.symbols: dict[sp.Symbol, str] = {time: "time"}

    def name(self, name: str, what: str) -> None:
        _check_name(name, what)
        if name in self.names:
            raise ValueError(
                f"variable name {name!r} of {what} is already used by {self.names[name]}"
            )
        self.names[name] = what

    def symbol(self, symbol: sp.Symbol, what: str) -> None:
        if not isinstance(symbol, sp.Symbol):
            raise ValueError(f"{what}: {symbol!r} is not a sympy Symbol")
        if symbol in self.symbols:
            raise ValueError(f"symbol {symbol} of {what} is already used by {self.symbols[symbol]}")
        self.symbols[symbol] = what


def _check_symbols(expr: object, allowed: set[sp.Symbol], what: str) -> None:
    extra = _free_symbols(expr) - allowed
    if extra:
        raise ValueError(f"{what} uses unknown or inadmissible symbols {sorted(map(str, extra))}")


def _validate(spec: SwitchedModelSpec) -> None:
    if not _C_IDENTIFIER.match(spec.name):
        raise ValueError(f"model name {spec.name!r} must be a C identifier")
    if len(spec.states) == 0 and len(spec.outputs) == 0:
        raise ValueError(f"model {spec.name!r} has neither states nor outputs")
    claims = _Claims(spec.time)
    _validate_variables(spec, claims)
    _validate_switches(spec, claims)
    everything = set(claims.symbols)
    _validate_timing(spec)
    _validate_expressions(spec, everything)
    _validate_transitions(spec, claims, everything)


def _validate_variables(spec: SwitchedModelSpec, claims: _Claims) -> None:
    """Parameters, inputs, states and outputs: names, symbols, start values, nominals."""
    for p in spec.parameters:  # a Parameter checks its value itself
        what = f"parameter {p.name!r}"
        claims.name(p.name, what)
        claims.symbol(p.symbol, what)
    for u in spec.inputs:
        what = f"input {u.variable_name!r}"
        claims.name(u.variable_name, what)
        claims.symbol(u.symbol, what)
        bounds = (u.lower, u.upper, u.lower_open, u.upper_open)
        if not math.isfinite(u.start) or not in_range(u.start, *bounds):
            accepted = range_text(*bounds, u.unit, open_at_infinity=True)
            raise ValueError(f"{what}: start value {u.start!r} is outside {accepted}")
    for x in spec.states:
        what = f"state {x.variable_name!r}"
        claims.name(x.variable_name, what)
        claims.names[f"der({x.variable_name})"] = f"derivative of {what}"
        claims.symbol(x.symbol, what)
        if not math.isfinite(x.start):
            raise ValueError(f"{what}: start value {x.start!r} is not finite")
        if not (x.nominal > 0 and math.isfinite(x.nominal)):
            raise ValueError(f"{what}: nominal {x.nominal!r} must be positive")
    for y in spec.outputs:
        claims.name(y.name, f"output {y.name!r}")


def _validate_switches(spec: SwitchedModelSpec, claims: _Claims) -> None:
    switch_names: set[str] = set()
    for s in spec.switches:
        what = f"switch {s.name!r}"
        if s.name in switch_names:
            raise ValueError(f"{what} is defined twice")
        switch_names.add(s.name)
        claims.name(f"mode.{s.name}", what)
        claims.symbol(s.symbol, what)
        if len(s.modes) < 2 or len(set(s.modes)) != len(s.modes):
            raise ValueError(f"{what}: needs at least two distinct modes, got {s.modes!r}")
        if not 0 <= s.start < len(s.modes):
            raise ValueError(f"{what}: start mode {s.start} is not in 0..{len(s.modes) - 1}")
        if s.gate is not None and len(s.modes) != 2:
            raise ValueError(f"{what}: a PWM gate has exactly two modes (off, on)")


def _validate_timing(spec: SwitchedModelSpec) -> None:
    """The sample period and the PWM gates' times: parameters (and sampled inputs) only."""
    params = {p.symbol for p in spec.parameters}
    sampled = {u.symbol for u in spec.inputs if u.sampled}
    if any(u.sampled for u in spec.inputs) and spec.sample_period is None:
        raise ValueError("sampled inputs need a sample_period")
    if spec.sample_period is not None:
        _check_symbols(spec.sample_period, params, "sample_period (parameters only)")
        _check_symbols(spec.sample_phase, params, "sample_phase (parameters only)")
    for s in spec.switches:
        if s.gate is None:
            continue
        _check_symbols(s.gate.period, params, f"gate {s.name!r} period (parameters only)")
        _check_symbols(s.gate.phase, params, f"gate {s.name!r} phase (parameters only)")
        _check_symbols(
            s.gate.on, params | sampled, f"gate {s.name!r} on (parameters, sampled inputs)"
        )
        _check_symbols(
            s.gate.off, params | sampled, f"gate {s.name!r} off (parameters, sampled inputs)"
        )


def _validate_expressions(spec: SwitchedModelSpec, everything: set[sp.Symbol]) -> None:
    """Derivatives and outputs: one per configuration where given per configuration."""
    configurations = set(spec.configurations)

    def check_per_configuration(item: object, length: int | None, what: str) -> None:
        if isinstance(item, Mapping):
            keys = {spec.configuration_key(k) for k in item}
            missing = configurations - keys
            if missing:
                raise ValueError(f"{what}: configurations {sorted(missing)} are missing")
            for k, v in item.items():
                if length is not None and len(v) != length:
                    raise ValueError(f"{what}[{k}]: expected {length} expressions, got {len(v)}")
                for e in v if length is not None else [v]:
                    _check_symbols(e, everything, f"{what}[{k}]")
        else:
            if length is not None:
                if len(item) != length:
                    raise ValueError(f"{what}: expected {length} expressions, got {len(item)}")
                for e in item:
                    _check_symbols(e, everything, what)
            else:
                _check_symbols(item, everything, what)

    check_per_configuration(spec.derivatives, len(spec.states), "derivatives")
    for y in spec.outputs:
        check_per_configuration(y.expr, None, f"output {y.name!r}")


def _validate_transitions(
    spec: SwitchedModelSpec, claims: _Claims, everything: set[sp.Symbol]
) -> None:
    by_name = {s.name: s for s in spec.switches}
    for tr in spec.transitions:
        if tr.switch not in by_name:
            raise ValueError(f"transition on unknown switch {tr.switch!r}")
        sw = by_name[tr.switch]
        if sw.gate is not None:
            raise ValueError(f"switch {sw.name!r} is a PWM gate; it cannot have transitions")
        src = spec.mode_index(sw, tr.source)
        dst = spec.mode_index(sw, tr.target)
        if src == dst:
            raise ValueError(f"transition of {sw.name!r} from mode {src} to itself")
        _check_symbols(tr.guard, everything, f"guard of transition {sw.name} {src}->{dst}")
        if not (tr.nominal > 0 and math.isfinite(tr.nominal)):
            raise ValueError(f"transition of {sw.name!r}: nominal must be positive")
        claims.name(_indicator_name(spec, tr), f"event indicator of {sw.name}")


def _indicator_name(spec: SwitchedModelSpec, tr: Transition) -> str:
    if tr.name:
        return tr.name
    sw = next(s for s in spec.switches if s.name == tr.switch)
    src = sw.modes[spec.mode_index(sw, tr.source)]
    dst = sw.modes[spec.mode_index(sw, tr.target)]
    return f"indicator.{tr.switch}.{src}_to_{dst}"


# ---- variable table (shared with the model description) -----------------------------------


@dataclass(frozen=True)
class VariableInfo:
    """One exposed FMU variable; ``value_reference`` equals its position in the table."""

    name: str
    value_reference: int
    role: str  # time, parameter, input, output, state, derivative, indicator, mode
    index: int
    causality: str
    variability: str
    initial: str | None
    type: str  # "Real" or "Integer"
    unit: str
    description: str
    start: float | int | None = None
    nominal: float | None = None
    min: float | None = None
    max: float | None = None
    derivative_of: int | None = None  # value reference of the state
    # Value references of the knowns (states, inputs) a derivative or output depends on,
    # structurally; None: all of them (ModelStructure without a dependencies list).
    dependencies: tuple[int, ...] | None = None


def _derivative_unit(unit: str) -> str:
    if not unit or unit == "1":
        return "1/s"
    return f"{unit}/s"


def _bound(value: float) -> float | None:
    return value if math.isfinite(value) else None


def _bounds(
    start: float, lower: float, upper: float, lower_open: bool, upper_open: bool
) -> dict[str, float | None]:
    """``start``, ``min`` and ``max`` of a settable variable. FMI's min and max are
    inclusive: an open bound is declared as the next double inside it, so that the
    values in [min, max] are exactly those the FMU accepts."""
    if lower_open:
        lower = math.nextafter(lower, math.inf)
    if upper_open:
        upper = math.nextafter(upper, -math.inf)
    return {"start": float(start), "min": _bound(lower), "max": _bound(upper)}


#: FMI attributes of each role: causality, variability, initial, type (tunable parameters
#: differ in variability only).
_ROLE_ATTRIBUTES: dict[str, tuple[str, str, str | None, str]] = {
    "time": ("independent", "continuous", None, "Real"),
    "parameter": ("parameter", "fixed", "exact", "Real"),
    "input": ("input", "continuous", None, "Real"),
    "state": ("local", "continuous", "exact", "Real"),
    "derivative": ("local", "continuous", "calculated", "Real"),
    "output": ("output", "continuous", "calculated", "Real"),
    "indicator": ("local", "continuous", "calculated", "Real"),
    "mode": ("local", "discrete", "calculated", "Integer"),
}


class VariableTable:
    """Builds the variable table in value-reference order, ``time`` first.

    One method per role; the FMI attributes of a role (causality, variability, initial,
    type) come from one table, ``_ROLE_ATTRIBUTES``, so the exports cannot disagree on
    them.
    """

    def __init__(self) -> None:
        self.variables: list[VariableInfo] = []
        self._add("time", 0, "time", "s", "Simulation time")

    def _add(
        self, role: str, index: int, name: str, unit: str, description: str, **kw: object
    ) -> VariableInfo:
        causality, variability, initial, kind = _ROLE_ATTRIBUTES[role]
        kw.setdefault("variability", variability)
        kw.setdefault("initial", initial)
        info = VariableInfo(  # type: ignore[arg-type]
            name=name,
            role=role,
            index=index,
            causality=causality,
            type=kind,
            unit=unit,
            description=description,
            value_reference=len(self.variables),
            **kw,
        )
        self.variables.append(info)
        return info

    def parameter(
        self,
        index: int,
        name: str,
        unit: str,
        description: str,
        start: float,
        lower: float,
        upper: float,
        *,
        tunable: bool = False,
        lower_open: bool = False,
        upper_open: bool = False,
    ) -> VariableInfo:
        """A parameter (initial exact), ``fixed`` or ``tunable`` (bounds: `_bounds`)."""
        bounds = _bounds(start, lower, upper, lower_open, upper_open)
        variability = "tunable" if tunable else "fixed"
        return self._add(
            "parameter", index, name, unit, description, variability=variability, **bounds
        )

    def input(
        self,
        index: int,
        name: str,
        unit: str,
        description: str,
        start: float,
        lower: float,
        upper: float,
        *,
        lower_open: bool = False,
        upper_open: bool = False,
    ) -> VariableInfo:
        """A continuous Real input (bounds: `_bounds`)."""
        bounds = _bounds(start, lower, upper, lower_open, upper_open)
        return self._add("input", index, name, unit, description, **bounds)

    def state(
        self,
        index: int,
        name: str,
        unit: str,
        description: str,
        start: float,
        nominal: float,
        *,
        calculated: bool = False,
    ) -> VariableInfo:
        """A continuous state: initial exact from ``start``, or (``calculated``) computed
        by the FMU when initialization ends (no start value; an initial unknown)."""
        if calculated:
            return self._add(
                "state",
                index,
                name,
                unit,
                description,
                nominal=float(nominal),
                initial="calculated",
            )
        return self._add(
            "state", index, name, unit, description, start=float(start), nominal=float(nominal)
        )

    def derivative(self, index: int, state: VariableInfo, unit: str) -> VariableInfo:
        """The derivative of ``state``."""
        return self._add(
            "derivative",
            index,
            f"der({state.name})",
            unit,
            f"derivative of {state.name}",
            derivative_of=state.value_reference,
        )

    def output(self, index: int, name: str, unit: str, description: str) -> VariableInfo:
        """A continuous output."""
        return self._add("output", index, name, unit, description)

    def indicator(self, index: int, name: str, description: str) -> VariableInfo:
        """An event indicator (a local, dimensionless Real)."""
        return self._add("indicator", index, name, "", description)

    def mode(self, index: int, name: str, description: str) -> VariableInfo:
        """A switch mode (a local discrete Integer)."""
        return self._add("mode", index, name, "", description)


def variable_table(spec: SwitchedModelSpec) -> list[VariableInfo]:
    """All variables the FMU exposes, in value-reference order.

    Order: ``time`` (0), parameters, inputs, states, state derivatives, outputs, event
    indicators, switch modes.
    """
    table = VariableTable()
    for i, p in enumerate(spec.parameters):
        table.parameter(
            i,
            p.name,
            p.unit,
            p.description,
            p.value,
            p.lower,
            p.upper,
            lower_open=p.lower_open,
            upper_open=p.upper_open,
        )
    for i, u in enumerate(spec.inputs):
        desc = u.description
        if u.sampled:
            desc = (desc + "; " if desc else "") + "held: sampled at each sample instant"
        table.input(
            i,
            u.variable_name,
            u.unit,
            desc,
            u.start,
            u.lower,
            u.upper,
            lower_open=u.lower_open,
            upper_open=u.upper_open,
        )
    states = [
        table.state(i, x.variable_name, x.unit, x.description, x.start, x.nominal)
        for i, x in enumerate(spec.states)
    ]
    for i, x in enumerate(spec.states):
        table.derivative(i, states[i], _derivative_unit(x.unit))
    for i, y in enumerate(spec.outputs):
        table.output(i, y.name, y.unit, y.description)
    for j, tr in enumerate(spec.transitions):
        table.indicator(
            j,
            _indicator_name(spec, tr),
            f"event indicator: {tr.switch} {tr.source} -> {tr.target} when < 0 "
            "(guard plus hysteresis)",
        )
    for k, sw in enumerate(spec.switches):
        modes = ", ".join(f"{i} {m}" for i, m in enumerate(sw.modes))
        table.mode(
            k,
            f"mode.{sw.name}",
            (sw.description + "; " if sw.description else "") + f"mode: {modes}",
        )
    return table.variables


# ---- C printing ------------------------------------------------------------------------------


def c_assignments(
    targets: Sequence[str],
    exprs: Sequence[object],
    symbols: Mapping[sp.Symbol, str],
    *,
    indent: str = "    ",
    temp_prefix: str = "w",
    comments: Sequence[str] | None = None,
) -> str:
    """C statements assigning ``exprs`` to ``targets`` after common-subexpression elimination.

    Parameters
    ----------
    targets : sequence of str
        C lvalues, e.g. ``["dx[0]", "dx[1]"]``.
    exprs : sequence of sympy.Expr
        Expressions, one per target.
    symbols : mapping of sympy.Symbol to str
        C text for each symbol.
    indent : str
        Indentation of every line.
    temp_prefix : str
        Prefix of the ``const double`` temporaries.
    comments : sequence of str, optional
        A trailing comment per assignment.

    Returns
    -------
    str
        The statements, one per line.
    """
    if len(targets) != len(exprs):
        raise ValueError("targets and exprs differ in length")
    if not targets:
        return ""
    mapped = [sp.sympify(e).xreplace({s: sp.Symbol(c) for s, c in symbols.items()}) for e in exprs]
    replacements, reduced = sp.cse(mapped, symbols=sp.numbered_symbols(temp_prefix))
    lines = [
        f"{indent}const double {c_expression(t)} = {c_expression(v)};" for t, v in replacements
    ]
    for k, (target, value) in enumerate(zip(targets, reduced, strict=True)):
        comment = f" /* {comments[k]} */" if comments else ""
        lines.append(f"{indent}{target} = {c_expression(value)};{comment}")
    return "\n".join(lines)


def _c_string(text: str) -> str:
    out = []
    for byte in text.encode("utf-8"):
        ch = chr(byte)
        if ch in ('"', "\\"):
            out.append("\\" + ch)
        elif 32 <= byte < 127 and ch != "?":
            out.append(ch)
        else:
            out.append(f"\\{byte:03o}")
    return '"' + "".join(out) + '"'


def _c_double(value: float) -> str:
    if math.isnan(value):
        return "NAN"
    if math.isinf(value):
        return "INFINITY" if value > 0 else "-INFINITY"
    text = repr(float(value))
    return text


def _c_comment(text: str) -> str:
    return text.replace("*/", "* /")


# ---- code generation ------------------------------------------------------------------------


def c_array(ctype: str, name: str, values: list[str], dummy: str, storage: str = "") -> str:
    """A C array definition; an empty one holds ``dummy`` (C has no zero-size arrays)."""
    body = ", ".join(values) if values else f"{dummy} /* unused */"
    return f"{storage}const {ctype} {name}[{max(len(values), 1)}] = {{{body}}};"


def c_variable_table(variables: Sequence[VariableInfo]) -> list[str]:
    """Lines of the ``model_variables`` table of ``model.h``."""
    rows = [f"const ModelVariable model_variables[{len(variables)}] = {{"]
    for v in variables:
        start = v.start if v.start is not None else 0.0
        rows.append(
            f"    {{{_c_string(v.name)}, {v.value_reference}u, {_ROLE_ENUM[v.role]}, "
            f"{v.index}, {_CAUSALITY_ENUM[v.causality]}, {_VARIABILITY_ENUM[v.variability]}, "
            f"{'MODEL_TYPE_INTEGER' if v.type == 'Integer' else 'MODEL_TYPE_REAL'}, "
            f"{_c_string(v.unit)}, {_c_string(v.description)}, {_c_double(float(start))}}},"
        )
    return [*rows, "};"]


def c_switch_tables(
    state_nominals: list[str],
    indicator_nominals: list[str],
    sampled: Sequence[bool],
    switch_names: Sequence[str],
    switch_modes: Sequence[Sequence[str]],
    switch_start: Sequence[int],
    indicator_names: Sequence[str],
) -> list[str]:
    """Lines of the nominal, sampled-input, switch, mode and indicator tables of ``model.h``."""
    offsets = [str(sum(len(m) for m in switch_modes[:k])) for k in range(len(switch_modes))]
    return [
        c_array("double", "model_state_nominals", state_nominals, "1.0"),
        c_array("double", "model_indicator_nominals", indicator_nominals, "1.0"),
        c_array("int", "model_input_sampled", ["1" if s else "0" for s in sampled], "0"),
        c_array("int", "model_switch_n_modes", [str(len(m)) for m in switch_modes], "2"),
        c_array("int", "model_switch_start", [str(s) for s in switch_start], "0"),
        c_array("char *const", "model_switch_names", [_c_string(s) for s in switch_names], '""'),
        c_array("int", "model_switch_mode_offset", offsets, "0"),
        c_array(
            "char *const",
            "model_mode_names",
            [_c_string(m) for modes in switch_modes for m in modes],
            '""',
        ),
        c_array(
            "char *const", "model_indicator_names", [_c_string(s) for s in indicator_names], '""'
        ),
    ]


@dataclass(frozen=True)
class GeneratedModel:
    """Result of `generate_model_c`."""

    code: str
    token: str
    variables: list[VariableInfo]


_ROLE_ENUM = {
    "time": "MODEL_ROLE_TIME",
    "parameter": "MODEL_ROLE_PARAMETER",
    "input": "MODEL_ROLE_INPUT",
    "output": "MODEL_ROLE_OUTPUT",
    "state": "MODEL_ROLE_STATE",
    "derivative": "MODEL_ROLE_DERIVATIVE",
    "indicator": "MODEL_ROLE_INDICATOR",
    "mode": "MODEL_ROLE_MODE",
}
_CAUSALITY_ENUM = {
    "independent": "MODEL_CAUSALITY_INDEPENDENT",
    "parameter": "MODEL_CAUSALITY_PARAMETER",
    "input": "MODEL_CAUSALITY_INPUT",
    "output": "MODEL_CAUSALITY_OUTPUT",
    "local": "MODEL_CAUSALITY_LOCAL",
}
_VARIABILITY_ENUM = {
    "constant": "MODEL_VARIABILITY_CONSTANT",
    "fixed": "MODEL_VARIABILITY_FIXED",
    "tunable": "MODEL_VARIABILITY_TUNABLE",
    "discrete": "MODEL_VARIABILITY_DISCRETE",
    "continuous": "MODEL_VARIABILITY_CONTINUOUS",
}

_TOKEN_PLACEHOLDER = "@@INSTANTIATION_TOKEN@@"


class _Emitter:
    def __init__(self, spec: SwitchedModelSpec) -> None:
        self.spec = spec
        self.symbols: dict[sp.Symbol, str] = {spec.time: "t"}
        for i, p in enumerate(spec.parameters):
            self.symbols[p.symbol] = f"p[{i}]"
        for i, u in enumerate(spec.inputs):
            self.symbols[u.symbol] = f"u[{i}]"
        for i, x in enumerate(spec.states):
            self.symbols[x.symbol] = f"x[{i}]"
        for k, s in enumerate(spec.switches):
            self.symbols[s.symbol] = f"mode[{k}]"
        self.configurations = spec.configurations
        self.radix = [len(s.modes) for s in spec.switches]

    # -- helpers --------------------------------------------------------------------------

    def config_index(self, config: tuple[int, ...]) -> int:
        index = 0
        for k in reversed(range(len(config))):
            index = index * self.radix[k] + config[k]
        return index

    def fix_modes(self, expr: object, config: tuple[int, ...]) -> sp.Expr:
        return sp.sympify(expr).xreplace(
            {s.symbol: sp.Integer(m) for s, m in zip(self.spec.switches, config, strict=True)}
        )

    def per_configuration(
        self, items: Sequence[object]
    ) -> dict[tuple[int, ...] | None, list[sp.Expr]]:
        """Expressions per configuration (key None: one list for all)."""
        if not any(isinstance(it, Mapping) for it in items):
            return {None: [sp.sympify(it) for it in items]}
        result: dict[tuple[int, ...] | None, list[sp.Expr]] = {}
        normalized = []
        for it in items:
            if isinstance(it, Mapping):
                normalized.append({self.spec.configuration_key(k): v for k, v in it.items()})
            else:
                normalized.append(it)
        for c in self.configurations:
            result[c] = [
                self.fix_modes(it[c] if isinstance(it, dict) else it, c) for it in normalized
            ]
        return result

    def derivative_lists(self) -> dict[tuple[int, ...] | None, list[sp.Expr]]:
        d = self.spec.derivatives
        if isinstance(d, Mapping):
            items = {self.spec.configuration_key(k): list(v) for k, v in d.items()}
            return {c: [self.fix_modes(e, c) for e in items[c]] for c in self.configurations}
        return {None: [sp.sympify(e) for e in d]}

    def dispatch(
        self,
        lists: Mapping[tuple[int, ...] | None, list[sp.Expr]],
        body: Callable[[list[sp.Expr], str], str],
    ) -> str:
        """Code running ``body(exprs, indent)`` for the current configuration."""
        if None in lists:
            return body(lists[None], "    ") + "\n    return 0;"
        lines = ["    switch (configuration(mode)) {"]
        for c in self.configurations:
            modes = ", ".join(
                f"{s.name}={s.modes[m]}" for s, m in zip(self.spec.switches, c, strict=True)
            )
            lines.append(f"    case {self.config_index(c)}: {{ /* {_c_comment(modes)} */")
            text = body(lists[c], "        ")
            if text:
                lines.append(text)
            lines.append("        return 0;")
            lines.append("    }")
        lines.append("    default:")
        lines.append("        return -2;")
        lines.append("    }")
        return "\n".join(lines)

    # -- sections -------------------------------------------------------------------------

    def header(self, interface: Interface) -> str:
        spec = self.spec
        return f"""/*
 * Model {spec.name}: generated by cosim.fmu.generate -- do not edit.
 * {_c_comment(spec.description or "Switched model")}
 * Contract: model.h.
 */
#include <math.h>
#include <string.h>

#include "model.h"

const char model_identifier[] = {_c_string(spec.name)};
const char model_instantiation_token[] = "{_TOKEN_PLACEHOLDER}";
const int model_provides_model_exchange = {1 if interface in ("me", "both") else 0};
const int model_provides_co_simulation = {1 if interface in ("cs", "both") else 0};

const int model_n_states = {len(spec.states)};
const int model_n_outputs = {len(spec.outputs)};
const int model_n_inputs = {len(spec.inputs)};
const int model_n_params = {len(spec.parameters)};
const int model_n_switches = {len(spec.switches)};
const int model_n_indicators = {len(spec.transitions)};
const int model_workspace_doubles = 0;
const int model_stiff = 0;
const int model_exact = 0; /* integrated between events (no exact propagation) */
const int model_energy_states[1] = {{0}};
const int model_n_exact_fractions = 1;
const double model_exact_fractions[1] = {{1.0}};
const double model_exact_max_condition = 0.0;
const int model_n_period_means = 0;
const int model_period_mean_state[1] = {{0}};
const int model_period_mean_output[1] = {{0}};

int model_initialize(const double *p, const double *u, const int *mode, double t, double *x)
{{
    (void)p; (void)u; (void)mode; (void)t; (void)x;
    return 0;
}}
"""

    def tables(self, variables: list[VariableInfo]) -> str:
        spec = self.spec
        parts = [
            f"const int model_n_variables = {len(variables)};",
            *c_variable_table(variables),
            "",
            *c_switch_tables(
                [_c_double(x.nominal) for x in spec.states],
                [_c_double(t.nominal) for t in spec.transitions],
                [u.sampled for u in spec.inputs],
                [s.name for s in spec.switches],
                [s.modes for s in spec.switches],
                [s.start for s in spec.switches],
                [_indicator_name(spec, t) for t in spec.transitions],
            ),
        ]
        return "\n".join(parts) + "\n"

    def uses_configurations(self) -> bool:
        return isinstance(self.spec.derivatives, Mapping) or any(
            isinstance(y.expr, Mapping) for y in self.spec.outputs
        )

    def configuration_function(self) -> str:
        if not self.spec.switches or not self.uses_configurations():
            return ""
        terms = "mode[0]"
        stride = 1
        for k in range(1, len(self.spec.switches)):
            stride *= self.radix[k - 1]
            terms += f" + {stride} * mode[{k}]"
        return (
            "/* Index of the configuration, first switch fastest. */\n"
            "static int configuration(const int *mode)\n{\n"
            f"    return {terms};\n}}\n"
        )

    def derivatives(self) -> str:
        names = [f"der({x.variable_name})" for x in self.spec.states]
        return self._vector_function("model_derivatives", "dx", self.derivative_lists(), names)

    def outputs(self) -> str:
        lists = self.per_configuration([y.expr for y in self.spec.outputs])
        return self._vector_function(
            "model_outputs", "y", lists, [y.name for y in self.spec.outputs]
        )

    def _vector_function(self, function: str, target: str, lists, names: list[str]) -> str:
        """``int function(p, u, mode, t, x, target)`` filling ``target[i]`` per configuration."""

        def body(exprs: list[sp.Expr], indent: str) -> str:
            return c_assignments(
                [f"{target}[{i}]" for i in range(len(exprs))],
                exprs,
                self.symbols,
                indent=indent,
                comments=names,
            )

        align = " " * len(f"int {function}(")
        return (
            f"int {function}(const double *p, const double *u, const int *mode, double t,\n"
            f"{align}const double *x, double *{target})\n{{\n"
            f"    (void)p; (void)u; (void)mode; (void)t; (void)x; (void){target};\n"
            f"{self.dispatch(lists, body)}\n}}\n"
        )

    def indicators(self) -> str:
        spec = self.spec
        lines = [
            "int model_event_indicators(const double *p, const double *u, const int *mode,",
            "                           double t, const double *x, double *g)",
            "{",
            "    (void)p; (void)u; (void)mode; (void)t; (void)x; (void)g;",
        ]
        for j, tr in enumerate(spec.transitions):
            k = next(i for i, s in enumerate(spec.switches) if s.name == tr.switch)
            sw = spec.switches[k]
            src = spec.mode_index(sw, tr.source)
            guard = sp.sympify(tr.guard).xreplace({sw.symbol: sp.Integer(src)})
            lines.append(f"    /* {_c_comment(_indicator_name(spec, tr))} */")
            lines.append(f"    if (mode[{k}] == {src}) {{")
            lines.append(c_assignments([f"g[{j}]"], [guard], self.symbols, indent="        "))
            lines.append("    } else {")
            lines.append(f"        g[{j}] = 1.0;")
            lines.append("    }")
        lines.append("    return 0;")
        lines.append("}")
        return "\n".join(lines) + "\n"

    def gate_call(self, function: str, gate: PwmGate) -> str:
        args = ", ".join(
            c_expression(e, self.symbols) for e in (gate.period, gate.phase, gate.on, gate.off)
        )
        return f"{function}(t, {args})"

    def update_modes(self) -> str:
        spec = self.spec
        ns = max(len(spec.switches), 1)
        nz = max(len(spec.transitions), 1)
        lines = [
            "int model_update_modes(const double *p, const double *u, int *mode, double t,",
            "                       double *x, const double *band, int max_passes)",
            "{",
            f"    double g[{nz}];",
            f"    int next[{ns}];",
            "    int total = 0;",
            "    int pass;",
            "    int k;",
            "",
            "    (void)p; (void)u; (void)t; (void)x; (void)band; (void)g;",
            "    for (k = 0; k < model_n_switches; k++) {",
            "        if (mode[k] < 0 || mode[k] >= model_switch_n_modes[k]) {",
            "            return -2;",
            "        }",
            "    }",
            "    for (pass = 0; pass < max_passes; pass++) {",
            "        int changes = 0;",
            "        for (k = 0; k < model_n_switches; k++) {",
            "            next[k] = mode[k];",
            "        }",
        ]
        for k, s in enumerate(spec.switches):
            if s.gate is not None:
                lines.append(f"        next[{k}] = {self.gate_call('cosim_pwm_gate', s.gate)};")
        if spec.transitions:
            lines.append("        if (model_event_indicators(p, u, mode, t, x, g) != 0) {")
            lines.append("            return -3;")
            lines.append("        }")
        for j, tr in enumerate(spec.transitions):
            k = next(i for i, s in enumerate(spec.switches) if s.name == tr.switch)
            sw = spec.switches[k]
            src = spec.mode_index(sw, tr.source)
            dst = spec.mode_index(sw, tr.target)
            lines.append(
                f"        if (mode[{k}] == {src} && next[{k}] == {src} && g[{j}] < -band[{j}]) {{"
            )
            lines.append(f"            next[{k}] = {dst};")
            lines.append("        }")
        lines += [
            "        for (k = 0; k < model_n_switches; k++) {",
            "            if (next[k] != mode[k]) {",
            "                mode[k] = next[k];",
            "                changes++;",
            "            }",
            "        }",
            "        if (changes == 0) {",
            "            return total;",
            "        }",
            "        total += changes;",
            "    }",
            "    return -1;",
            "}",
        ]
        return "\n".join(lines) + "\n"

    def time_events(self) -> str:
        spec = self.spec
        lines = [
            "double model_next_time_event(const double *p, const double *u, double t)",
            "{",
            "    double next = INFINITY;",
            "    double edge;",
            "",
            "    (void)p; (void)u; (void)t; (void)edge;",
        ]
        for s in spec.switches:
            if s.gate is None:
                continue
            lines.append(
                f"    edge = {self.gate_call('cosim_pwm_next_edge', s.gate)}; /* {s.name} */"
            )
            lines.append("    if (edge < next) {")
            lines.append("        next = edge;")
            lines.append("    }")
        lines += ["    return next;", "}", ""]
        lines += ["double model_next_sample_time(const double *p, double t)", "{"]
        if spec.sample_period is None:
            lines += ["    (void)p; (void)t;", "    return INFINITY;"]
        else:
            period = c_expression(spec.sample_period, self.symbols)
            phase = c_expression(spec.sample_phase, self.symbols)
            lines.append(f"    return cosim_clock_next(t, {period}, {phase});")
        lines.append("}")
        return "\n".join(lines) + "\n"

    def jacobian(self) -> str:
        spec = self.spec
        xs = [x.symbol for x in spec.states]
        us = [u.symbol for u in spec.inputs]
        nx, nu, ny = len(xs), len(us), len(spec.outputs)
        f_lists = self.derivative_lists()
        y_lists = self.per_configuration([y.expr for y in spec.outputs])
        keys = [None] if (None in f_lists and None in y_lists) else self.configurations

        def pick(lists: Mapping, c: tuple[int, ...] | None) -> list[sp.Expr]:
            if None in lists:
                exprs = lists[None]
                return [self.fix_modes(e, c) for e in exprs] if c is not None else exprs
            return lists[c]

        def body(c: tuple[int, ...] | None, indent: str) -> str:
            f = pick(f_lists, c)
            y = pick(y_lists, c)
            targets: list[str] = []
            exprs: list[sp.Expr] = []
            blocks = [
                ("dfdx", f, xs, nx),
                ("dfdu", f, us, nu),
                ("dydx", y, xs, nx),
                ("dydu", y, us, nu),
            ]
            for name, rows, cols, ncols in blocks:
                for i, e in enumerate(rows):
                    for j, s in enumerate(cols):
                        d = sp.diff(e, s)
                        if d != 0:
                            targets.append(f"{name}[{i * ncols + j}]")
                            exprs.append(d)
            if not targets:
                return ""
            mapped = [e.xreplace({s: sp.Symbol(v) for s, v in self.symbols.items()}) for e in exprs]
            replacements, reduced = sp.cse(mapped, symbols=sp.numbered_symbols("w"))
            lines = [
                f"{indent}const double {c_expression(t)} = {c_expression(v)};"
                for t, v in replacements
            ]
            for target, value in zip(targets, reduced, strict=True):
                array = target.split("[", 1)[0]
                lines.append(f"{indent}if ({array} != NULL) {target} = {c_expression(value)};")
            return "\n".join(lines)

        lines = [
            "int model_jacobian(const double *p, const double *u, const int *mode, double t,",
            "                   const double *x, double *dfdx, double *dfdu, double *dydx,",
            "                   double *dydu)",
            "{",
            "    (void)p; (void)u; (void)mode; (void)t; (void)x;",
            f"    if (dfdx != NULL) memset(dfdx, 0, sizeof(double) * {nx * nx});",
            f"    if (dfdu != NULL) memset(dfdu, 0, sizeof(double) * {nx * nu});",
            f"    if (dydx != NULL) memset(dydx, 0, sizeof(double) * {ny * nx});",
            f"    if (dydu != NULL) memset(dydu, 0, sizeof(double) * {ny * nu});",
        ]
        if keys == [None]:
            text = body(None, "    ")
            if text:
                lines.append(text)
            lines.append("    return 0;")
        else:
            lines.append("    switch (configuration(mode)) {")
            for c in self.configurations:
                lines.append(f"    case {self.config_index(c)}: {{")
                text = body(c, "        ")
                if text:
                    lines.append(text)
                lines.append("        return 0;")
                lines.append("    }")
            lines += ["    default:", "        return -2;", "    }"]
        lines.append("}")
        return "\n".join(lines) + "\n"

    def check_parameter(self, variables: list[VariableInfo]) -> str:
        spec = self.spec
        ranges = []
        for v in variables:
            if v.role in ("parameter", "input"):
                item = (spec.parameters if v.role == "parameter" else spec.inputs)[v.index]
                bounds = (item.lower, item.upper, item.lower_open, item.upper_open)
                ranges.append((v.value_reference, v.name, *bounds, item.unit))
        return c_check_parameter(ranges)


def c_check_parameter(ranges: Sequence[tuple[int, str, float, float, bool, bool, str]]) -> str:
    """C: ``model_check_parameter`` (model.h), the range check of settable variables.

    Parameters
    ----------
    ranges : sequence of tuple
        ``(value reference, name, lower, upper, lower_open, upper_open, unit)`` of each
        parameter and input; one without a finite bound is not checked.

    Returns
    -------
    str
        The C function; a refused value gets the range as text (`range_text`, infinite
        bounds open).
    """
    lines = [
        "int model_check_parameter(int vr, double value, const char **message)",
        "{",
        "    switch (vr) {",
    ]
    for vr, name, lower, upper, lower_open, upper_open, unit in ranges:
        conditions = []
        if math.isfinite(lower):
            conditions.append(f"value {'>' if lower_open else '>='} {_c_double(lower)}")
        if math.isfinite(upper):
            conditions.append(f"value {'<' if upper_open else '<='} {_c_double(upper)}")
        if not conditions:
            continue
        text = range_text(lower, upper, lower_open, upper_open, unit, open_at_infinity=True)
        lines += [
            f"    case {vr}: /* {_c_comment(name)} */",
            f"        if (!({' && '.join(conditions)})) {{",
            f"            *message = {_c_string(text)};",
            "            return 1;",
            "        }",
            "        return 0;",
        ]
    lines += [
        "    default:",
        "        (void)value;",
        "        (void)message;",
        "        return 0;",
        "    }",
        "}",
    ]
    return "\n".join(lines) + "\n"


def generate_model_c(spec: SwitchedModelSpec, *, interface: Interface = "both") -> GeneratedModel:
    """Write the model C file for ``spec``.

    Parameters
    ----------
    spec : SwitchedModelSpec
        The model.
    interface : {"me", "cs", "both"}
        FMI interfaces the FMU declares (the binary refuses the others).

    Returns
    -------
    GeneratedModel
        The C code, its instantiation token (a UUID derived from the code) and the
        variable table.
    """
    if interface not in ("me", "cs", "both"):
        raise ValueError(f"interface = {interface!r}; accepted: 'me', 'cs', 'both'")
    emitter = _Emitter(spec)
    variables = variable_table(spec)
    sections = [
        emitter.header(interface),
        emitter.tables(variables),
        emitter.configuration_function(),
        emitter.derivatives(),
        emitter.outputs(),
        emitter.indicators(),
        emitter.update_modes(),
        emitter.time_events(),
        emitter.jacobian(),
        emitter.check_parameter(variables),
    ]
    code = "\n".join(s for s in sections if s)
    digest = hashlib.sha256(code.encode("utf-8")).digest()
    token = "{" + str(uuid.UUID(bytes=digest[:16], version=5)) + "}"
    return GeneratedModel(
        code=code.replace(_TOKEN_PLACEHOLDER, token), token=token, variables=variables
    )
