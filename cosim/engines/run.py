"""One run of an engine: what every engine and `build_result` take.

A `Run` binds the compiled system to one schedule, one time span and one full initial
state (circuit and mechanism). Both fidelities start from ``Run.x0``, so a comparison
gives them the same start by construction; nothing is attached to the frozen `System`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from cosim.compiled import CompiledSystem, compile_system
from cosim.errors import ParameterError
from cosim.inputs import Schedule
from cosim.parameters import check_value
from cosim.system import System

__all__ = ["Run", "make_run"]


@dataclass(frozen=True)
class Run:
    """A compiled system, its commands, its span [s] and its initial state [SI].

    Attributes
    ----------
    system : System
        The system the tables were compiled from.
    compiled : CompiledSystem
        Its numeric model.
    schedule : Schedule
        Damper command and mechanism inputs over time.
    t_span : tuple of float
        ``(t0, t_end)`` [s].
    x0 : numpy.ndarray
        Initial state in ``compiled.state_names`` order [SI].
    """

    system: System
    compiled: CompiledSystem
    schedule: Schedule
    t_span: tuple[float, float]
    x0: np.ndarray

    def state(self, name: str) -> float:
        """Initial value of the state ``name`` [SI]."""
        return float(self.x0[self.compiled.state_names.index(name)])


def make_run(
    system: System,
    schedule: Schedule,
    t_span: tuple[float, float],
    initial_state: Mapping[str, float] | None = None,
) -> Run:
    """Bind ``system`` to a schedule, a span [s] and initial values by state name [SI].

    States not named start from the model's own initial values.
    """
    cs = compile_system(system)
    x0 = cs.x0.astype(float).copy()
    for name, value in (initial_state or {}).items():
        if name not in cs.state_names:
            raise ParameterError(
                f"initial_state {name!r} is unknown; accepted: {', '.join(cs.state_names)}"
            )
        x0[cs.state_names.index(name)] = check_value(f"initial_state[{name}]", value)
    x0.setflags(write=False)
    return Run(system, cs, schedule, (float(t_span[0]), float(t_span[1])), x0)
