"""The variable table shared by the generated C and the model description: one `VariableInfo`
per FMU variable, in value-reference order (`VariableTable`, `variable_table`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from .spec import SwitchedModelSpec, _indicator_name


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


def bounds(
    start: float, lower: float, upper: float, lower_open: bool = False, upper_open: bool = False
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
        bounds: dict[str, float | None],
        *,
        tunable: bool = False,
    ) -> VariableInfo:
        """A parameter (initial exact), ``fixed`` or ``tunable``; ``bounds`` from `bounds`."""
        variability = "tunable" if tunable else "fixed"
        return self._add(
            "parameter", index, name, unit, description, variability=variability, **bounds
        )

    def input(
        self, index: int, name: str, unit: str, description: str, bounds: dict[str, float | None]
    ) -> VariableInfo:
        """A continuous Real input; ``bounds`` from `bounds`."""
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
        table.parameter(i, p.name, p.unit, p.description, _range_of(p.value, p))
    for i, u in enumerate(spec.inputs):
        desc = u.description
        if u.sampled:
            desc = (desc + "; " if desc else "") + "held: sampled at each sample instant"
        table.input(i, u.variable_name, u.unit, desc, _range_of(u.start, u))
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


def _range_of(start: float, item) -> dict[str, float | None]:
    """`bounds` of a spec's parameter or input (its lower, upper and open flags)."""
    return bounds(start, item.lower, item.upper, item.lower_open, item.upper_open)
