"""Mechanisms: link dynamics stated symbolically, with one shaft port for the damper.

A mechanism gives its states, its inputs (with admissible ranges), the inertia of the
shaft coordinate and the torque on it from everything but the coupled motors, the
derivatives of its other states, and the terms of its energy ledger. The system adds the
motors' torque, reflected inertia and friction at the shaft.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import sympy as sp

from cosim.parameters import Parameter

__all__ = ["Mechanism", "InputSpec", "shaft_equation"]


@dataclass(frozen=True)
class InputSpec:
    """One command input of a mechanism or damper.

    Parameters
    ----------
    name : str
        Input name (``"u1"``).
    lower, upper : float
        Admissible range, in ``unit``.
    unit : str
        SI unit (``"rad"``, ``"1"``, ``"N·m"``).
    description : str
        What the input commands.
    default : float
        Value used when the user gives none.
    delay : str
        Name of a parameter [s] by which the input reaches the model late (a servo's
        dead time), applied where the schedule is built; ``""``: none.
    """

    name: str
    lower: float
    upper: float
    unit: str
    description: str
    default: float = 0.0
    delay: str = ""

    @property
    def symbol(self) -> sp.Symbol:
        """The input's sympy symbol."""
        return sp.Symbol(self.name, real=True)


@dataclass
class Mechanism:
    """Symbolic link dynamics with a shaft port.

    Parameters
    ----------
    name : str
        Mechanism name; its signals are ``"<name>.<state>"``.
    states : list of sympy.Symbol
        State symbols, in order (e.g. ``q``, ``q_dot``).
    units : dict
        Unit of each state.
    shaft_speed : sympy.Symbol
        The state that is the shaft speed [rad/s]; the motors couple here.
    shaft_inertia : sympy.Expr
        Inertia of the shaft coordinate without the motors [kg·m²].
    shaft_torque : sympy.Expr
        Torque on the shaft from the mechanism itself [N·m] (springs, friction, loads).
    rhs : dict
        Derivative of every other state.
    inputs : list of InputSpec
        Command inputs.
    parameters : list of Parameter
        Named parameters with values, units and sources.
    work : dict
        Power flows *into* the mechanism from actuators [W] (name -> expression).
    dissipation : dict
        Power dissipated in the mechanism [W] (friction).
    stored : dict
        Stored energies [J] (kinetic, potential).
    signals : dict
        Extra named outputs: name -> (expression, unit).
    initial : dict
        Initial state values (state symbol -> value).
    """

    name: str
    states: list[sp.Symbol]
    units: dict[sp.Symbol, str]
    shaft_speed: sp.Symbol
    shaft_inertia: sp.Expr
    shaft_torque: sp.Expr
    rhs: dict[sp.Symbol, sp.Expr]
    inputs: list[InputSpec] = field(default_factory=list)
    parameters: list[Parameter] = field(default_factory=list)
    work: dict[str, sp.Expr] = field(default_factory=dict)
    dissipation: dict[str, sp.Expr] = field(default_factory=dict)
    stored: dict[str, sp.Expr] = field(default_factory=dict)
    signals: dict[str, tuple[sp.Expr, str]] = field(default_factory=dict)
    initial: dict[sp.Symbol, float] = field(default_factory=dict)

    @property
    def direction(self) -> sp.Symbol:
        """Sign of the shaft speed (±1), a piecewise-constant symbol set by the engines."""
        return sp.Symbol(f"{self.name}.direction", real=True)

    def symbol(self, quantity: str) -> sp.Symbol:
        """Symbol of one of this mechanism's parameters."""
        return sp.Symbol(f"{self.name}.{quantity}", real=True)


def shaft_equation(
    mechanism: Mechanism, motors, currents, speed: sp.Expr, direction: sp.Expr
) -> tuple[sp.Expr, sp.Expr]:
    """The shaft's equation of motion, once for every engine and export.

    Returns ``(acceleration [rad/s²], inertia [kg·m²])``:
    ``(τ_mechanism + Σ τ_motor(i) − Σ τ_friction(ω, direction)) / (J_mechanism + Σ n² J)``,
    each motor's torque, friction and reflected inertia taken from the motor itself.
    """
    inertia = sp.sympify(mechanism.shaft_inertia) + sum(
        (m.reflected_inertia() for m in motors), sp.Integer(0)
    )
    torque = sum((m.torque(i) for m, i in zip(motors, currents, strict=True)), sp.Integer(0))
    friction = sum((m.friction_torque(speed, direction) for m in motors), sp.Integer(0))
    return (sp.sympify(mechanism.shaft_torque) + torque - friction) / inertia, inertia
