"""One run of an engine: what every engine and `build_result` take.

A `Run` binds the compiled system to one schedule, one time span and one full initial
state (circuit and mechanism). Both fidelities start from ``Run.x0``, so a comparison
gives them the same start by construction; nothing is attached to the frozen `System`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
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
        The system the tables were compiled from (its PWM carrier, damper and
        parameters are read by the engines too).
    compiled : CompiledSystem
        Its numeric model.
    schedule : Schedule
        Damper command and mechanism inputs over time.
    t_span : tuple of float
        ``(t0, t_end)`` [s].
    x0 : numpy.ndarray
        Initial state in ``compiled.state_names`` order [SI].
    t_eval : numpy.ndarray or None
        Output instants [s] (increasing, inside ``t_span``); ``None``: the engine's own.
    max_step : float or None
        Largest spacing of the output samples [s]; ``None``: the engine's default.
    """

    system: System
    compiled: CompiledSystem
    schedule: Schedule
    t_span: tuple[float, float]
    x0: np.ndarray
    t_eval: np.ndarray | None = None
    max_step: float | None = None

    def state(self, name: str) -> float:
        """Initial value of the state ``name`` [SI]."""
        return float(self.x0[self.compiled.state_names.index(name)])


def make_run(
    system: System,
    schedule: Schedule,
    t_span: tuple[float, float],
    initial_state: Mapping[str, float] | None = None,
    *,
    t_eval: Sequence[float] | np.ndarray | None = None,
    max_step: float | None = None,
) -> Run:
    """Bind ``system`` to a schedule, a span [s] and initial values by state name [SI].

    States not named start from the model's own initial values. ``t_eval`` [s]: output
    instants, increasing and inside ``t_span``; ``max_step`` [s]: largest output spacing.
    """
    t_eval, max_step = check_output(t_span, t_eval, max_step)
    cs = compile_system(system)
    x0 = cs.x0.astype(float).copy()
    for name, value in (initial_state or {}).items():
        if name not in cs.state_names:
            raise ParameterError(
                f"initial_state {name!r} is unknown; accepted: {', '.join(cs.state_names)}"
            )
        x0[cs.state_names.index(name)] = check_value(f"initial_state[{name}]", value)
    x0.setflags(write=False)
    return Run(system, cs, schedule, (float(t_span[0]), float(t_span[1])), x0, t_eval, max_step)


def check_output(
    t_span: tuple[float, float],
    t_eval: Sequence[float] | np.ndarray | None,
    max_step: float | None,
) -> tuple[np.ndarray | None, float | None]:
    """Validated ``(t_eval, max_step)``; a bad one is refused by name, before any work."""
    if max_step is not None:
        max_step = check_value("max_step", max_step, 0.0, lower_open=True, unit="s")
    if t_eval is None:
        return None, max_step
    try:
        te = np.array(t_eval, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ParameterError(f"t_eval = {t_eval!r} must be an array of times [s]") from None
    t0, t1 = t_span
    if not len(te) or not np.all(np.isfinite(te)):
        raise ParameterError("t_eval must be a non-empty array of finite times [s]")
    if np.any(np.diff(te) <= 0.0):
        raise ParameterError("t_eval must be strictly increasing [s]")
    if te[0] < t0 or te[-1] > t1:
        raise ParameterError(
            f"t_eval spans [{te[0]:.9g}, {te[-1]:.9g}] s; accepted: inside t_span "
            f"[{t0:.9g}, {t1:.9g}] s"
        )
    te.setflags(write=False)
    return te, max_step
