"""A system: circuit + mechanism + how they couple + the damper's control, immutable.

Systems are built by the factories in `cosim.models.paper` (or a user's copy of one).
`System.with_parameters` returns a new system with validated overrides; every engine,
export and study reads the parameter values from `System.values`.
"""

from __future__ import annotations

import difflib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import TypeVar

import sympy as sp

from cosim.circuit import Circuit
from cosim.control import MAX_FREQUENCY, PWM, ControlMap
from cosim.errors import ParameterError
from cosim.mechanism import InputSpec, Mechanism
from cosim.parameters import Parameter

T = TypeVar("T")

__all__ = ["System", "Damper"]

#: Gate logic: (D_r, D_d, direction ±1, scheme) -> duty per gate name.
GateLogic = Callable[[float, float, int, str], dict[str, float]]


@dataclass(frozen=True)
class Damper:
    """The damper part of a system: which motor brakes, where the energy goes, how.

    Parameters
    ----------
    motor : str
        Name of the damper DC motor element.
    storage : str
        Name of the element that receives the regenerated energy (load or storage).
    control : ControlMap
        The ``u -> (D_r, D_d)`` map.
    gate_logic : callable
        ``(D_r, D_d, direction, scheme) -> {gate: duty}``: the bridge's bidirectional
        role swap.
    """

    motor: str
    storage: str
    control: ControlMap
    gate_logic: GateLogic

    @property
    def gate_logic_name(self) -> str:
        """Name of the gate logic (``"paper"`` for the paper's; ``"custom"`` if unnamed)."""
        return getattr(self.gate_logic, "name", "custom")

    def gate_duties(self, u: float, direction: int) -> dict[str, float]:
        """Duty of every gate for command ``u`` and shaft direction ±1."""
        dr, dd = self.control.duties(u)
        return self.gate_logic(dr, dd, direction, self.control.scheme)


@dataclass(frozen=True)
class System:
    """Circuit, mechanism, couplings and parameters of one actuator set-up.

    Parameters
    ----------
    name : str
        System name (``"test_rig"``).
    description : str
        One paragraph for ``cosim models``.
    circuit : Circuit
        The netlist, motors included.
    mechanism : Mechanism
        The link dynamics; every `DCMotor` of the circuit drives its shaft.
    damper : Damper
        The damper motor, its storage and control.
    pwm : PWM
        The carrier of the damper gates.
    u : float
        Default damper command [1].
    extra_parameters : tuple of Parameter
        System-level parameters (PWM frequency, u_r) for listings and overrides.
    overrides : mapping
        Parameter values that differ from the elements' defaults.
    """

    name: str
    description: str
    circuit: Circuit
    mechanism: Mechanism
    damper: Damper
    pwm: PWM
    u: float = 0.5
    overrides: Mapping[str, float] = field(default_factory=dict)

    # -- parameters --------------------------------------------------------------
    @property
    def motors(self) -> list:
        """The DC motor elements of the circuit, in netlist order."""
        # Marked by the element class (`Element.is_motor`): the core knows no model library.
        return [e for e in self.circuit.elements if getattr(e, "is_motor", False)]

    def _system_parameters(self) -> list[Parameter]:
        src_pwm = "paper §Experiment (Arduino Mega 2560 pins 5, 6: 490.2 Hz)"
        return [
            Parameter(
                "pwm.frequency",
                self.pwm.frequency,
                "Hz",
                "PWM carrier frequency",
                src_pwm,
                0.0,
                MAX_FREQUENCY,
                lower_open=True,
            ),
            Parameter(
                "control.u_r",
                self.damper.control.u_r,
                "1",
                "hybrid map hand-over point u_r",
                "paper §Control modes (0.5)",
                0.0,
                1.0,
                lower_open=True,
                upper_open=True,
            ),
        ]

    @property
    def parameters(self) -> dict[str, Parameter]:
        """Every parameter by full name, with current values, units and sources."""
        out: dict[str, Parameter] = {}
        for e in self.circuit.elements:
            for p in e.parameters():
                out[p.name] = p
        for p in self.mechanism.parameters:
            out[p.name] = p
        for p in self._system_parameters():
            out[p.name] = p
        for name, value in self.overrides.items():
            out[name] = out[name].with_value(value)
        return out

    @property
    def values(self) -> dict[sp.Symbol, float]:
        """Parameter symbol -> value [SI], for the engines."""
        return {sp.Symbol(n, real=True): p.value for n, p in self.parameters.items()}

    def value(self, name: str) -> float:
        """One parameter's value by full name [SI]."""
        return self.parameters[self._resolve(name)].value

    def _resolve(self, name: str) -> str:
        params = self.parameters
        if name in params:
            return name
        close = difflib.get_close_matches(name, list(params), n=3)
        hint = f"; did you mean {', '.join(close)}?" if close else ""
        raise ParameterError(
            f"parameter {name!r} is unknown for system {self.name!r}{hint} "
            "(`cosim models` lists them)"
        )

    def with_parameters(
        self, overrides: Mapping[str, object] | None = None, **kw: object
    ) -> System:
        """A copy with some parameters changed (validated against their ranges).

        Parameters
        ----------
        overrides : mapping
            Full parameter name -> value [SI].
        **kw
            The same, for names that are Python identifiers.
        """
        merged = dict(self.overrides)
        params = self.parameters
        for name, value in {**(overrides or {}), **kw}.items():
            full = self._resolve(name)
            merged[full] = params[full].check(value)
        pwm, damper = self.pwm, self.damper
        if "pwm.frequency" in merged:
            pwm = replace(pwm, frequency=merged["pwm.frequency"])
        if "control.u_r" in merged:
            damper = replace(damper, control=replace(damper.control, u_r=merged["control.u_r"]))
        return replace(self, overrides=merged, pwm=pwm, damper=damper)

    def with_scheme(self, scheme: str) -> System:
        """A copy whose damper uses another scheme (dynamic, regenerative, hybrid, smooth)."""
        ctrl = replace(self.damper.control, scheme=scheme)
        return replace(self, damper=replace(self.damper, control=ctrl))

    def with_gate_logic(self, name: str | GateLogic) -> System:
        """A copy whose damper bridge uses the gate logic ``name``.

        Parameters
        ----------
        name : str or callable
            A gate logic, or the name of a variant of the current one (for the model
            library's bridges one of `cosim.models.dampers.GATE_LOGICS`: ``paper``,
            ``isolated_dynamic``, ``freewheel``, ``regen_floor``, ``diode_s34``); the
            netlist is unchanged.
        """
        if callable(name):
            logic = name
        else:
            # The current logic names its siblings (`GateTable.variant`): the core does
            # not import the model library that defines them.
            variant = getattr(self.damper.gate_logic, "variant", None)
            if variant is None:
                raise ParameterError(
                    f"gate logic {name!r}: the damper's gate logic "
                    f"({self.damper.gate_logic_name}) has no named variants"
                )
            logic = variant(name)
        return replace(self, damper=replace(self.damper, gate_logic=logic))

    def with_pwm(self, **kw: object) -> System:
        """A copy with other PWM settings (frequency [Hz], resolution_bits, alignment, ...)."""
        pwm = replace(self.pwm, **kw)  # type: ignore[arg-type]
        merged = dict(self.overrides)
        merged["pwm.frequency"] = pwm.frequency
        return replace(self, pwm=pwm, overrides=merged)

    def derived(self, key: str, build: Callable[[System], T]) -> T:
        """What ``build(self)`` makes, made once per system object and kept on it (a
        compiled model, a cycle model): a frozen system never changes, so neither can
        what is derived from it."""
        made = self.__dict__.get(key)
        if made is None:
            made = build(self)
            object.__setattr__(self, key, made)
        return made

    # -- inputs ------------------------------------------------------------------
    @property
    def inputs(self) -> list[InputSpec]:
        """Mechanism inputs then the damper command ``u``."""
        return [*self.mechanism.inputs, InputSpec("u", 0.0, 1.0, "1", "damper command", self.u)]

    def input_defaults(self) -> dict[str, float]:
        """Default value of every input."""
        return {i.name: i.default for i in self.inputs}
