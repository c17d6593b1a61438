"""`SwitchedModelSpec`: a switched model written in sympy (states, inputs, parameters,
switches, PWM gates, transitions), and its validation."""

from __future__ import annotations

import itertools
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal

import sympy as sp

from cosim.parameters import Parameter as _Parameter
from cosim.parameters import in_range, range_text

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


@dataclass(frozen=True)
class DefaultExperiment:
    """``DefaultExperiment`` of the model description (all optional)."""

    start_time: float | None = None
    stop_time: float | None = None
    tolerance: float | None = None
    step_size: float | None = None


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
