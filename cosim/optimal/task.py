"""A reaching task of the paper's evaluation: target, horizon, cost weights, inputs."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

from cosim.errors import ParameterError
from cosim.system import System

__all__ = ["Task", "paper_task"]


@dataclass(frozen=True)
class Task:
    """A reaching task and its cost (paper eq. cost-function).

    Parameters
    ----------
    target : float
        Target joint angle q* [rad].
    t_final : float
        Horizon t_f [s].
    weights : tuple of float
        ``(w1, w2, w3, w4)``: tracking [1/(rad²·s)], equilibrium command [1/(rad²·s)],
        stiffness command [1/(u2-unit²·s)] and regeneration [1/J] weights.
    control_rate : float
        Rate at which the commands are updated and the dynamics discretised [Hz].
    fixed_inputs : mapping
        Mechanism inputs held constant (name -> value, in the input's unit).
    optimised_inputs : tuple of str
        Mechanism inputs the optimiser chooses (the damper command ``u`` is added for the
        schemes that optimise it).
    initial_guess : mapping
        Initial command of every optimised input (including ``u``).
    critical_stiffness : float or None
        Stiffness of the critically damped case [N·m/rad] (pendulum: 100), or None for
        the state-dependent ``d = 2 sqrt(k m)`` with optimised stiffness commands.
    critical_damping : float or None
        Damping of the critically damped case [N·m·s/rad] (pendulum: 20).
    """

    target: float
    t_final: float
    weights: tuple[float, float, float, float]
    control_rate: float = 50.0
    fixed_inputs: Mapping[str, float] = field(default_factory=dict)
    optimised_inputs: tuple[str, ...] = ()
    initial_guess: Mapping[str, float] = field(default_factory=dict)
    critical_stiffness: float | None = None
    critical_damping: float | None = None

    @property
    def steps(self) -> int:
        """Number of control intervals N [1]."""
        return int(round(self.t_final * self.control_rate))

    @property
    def dt(self) -> float:
        """Control interval [s]."""
        return 1.0 / self.control_rate


def paper_task(system: System) -> Task:
    """The paper's reaching task for one of its systems.

    Parameters
    ----------
    system : System
        ``pendulum_ideal_via`` or ``maccepa_vd`` (either damper variant).

    Returns
    -------
    Task
        Target, horizon, weights and the inputs held or optimised (see module docstring).
    """
    if system.name == "pendulum_ideal_via":
        return Task(
            target=math.pi / 3,
            t_final=1.0,  # not stated in the paper: "reaching within a second"
            weights=(1000.0, 1.0, 1.0, 0.01),
            fixed_inputs={"u1": math.pi / 3},
            optimised_inputs=("u2",),
            initial_guess={"u2": 0.5, "u": 0.5},
            critical_stiffness=100.0,
            critical_damping=20.0,
        )
    if system.name == "maccepa_vd":
        return Task(
            target=math.pi / 4,
            t_final=2.0,
            weights=(1e3, 1e-4, 1e-4, 1e-6),
            fixed_inputs={"tau_ext": 0.0},
            optimised_inputs=("u1", "u2"),
            initial_guess={"u1": math.pi / 4, "u2": math.pi / 6, "u": 0.5},
        )
    raise ParameterError(
        f"system = {system.name!r} has no paper reaching task; accepted: "
        "pendulum_ideal_via, maccepa_vd (or pass task=Task(...))"
    )
