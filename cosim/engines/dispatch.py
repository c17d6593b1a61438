"""Which engine runs a simulation: the fidelity list and the one dispatch.

`cosim.simulate` (the front door, `cosim.simulation`) and every engine that needs whole
runs of another (the periodic-steady-state search) call `simulate` here, so a fidelity
is added in one place.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from cosim.engines.run import make_run
from cosim.errors import ParameterError
from cosim.inputs import Command, make_schedule
from cosim.parameters import check_value
from cosim.result import Result
from cosim.system import System

__all__ = ["simulate", "FIDELITIES", "check_fidelity"]

FIDELITIES = ("switched", "averaged", "cycle")


def check_fidelity(fidelity: str) -> str:
    """``fidelity`` if it is one of `FIDELITIES`; `ParameterError` names it otherwise."""
    if fidelity not in FIDELITIES:
        raise ParameterError(
            f"fidelity = {fidelity!r} is unknown; accepted: {', '.join(FIDELITIES)}"
        )
    return fidelity


def simulate(
    system: System,
    *,
    u: Command | None = None,
    inputs: Mapping[str, Command] | None = None,
    t_span: tuple[float, float] = (0.0, 1.0),
    fidelity: str = "switched",
    control_rate: float = 50.0,
    initial_state: Mapping[str, float] | None = None,
    rtol: float | None = None,
    atol: float | None = None,
    method: str = "auto",
    t_eval: Sequence[float] | np.ndarray | None = None,
    max_step: float | None = None,
) -> Result:
    """Simulate a system at one fidelity.

    Parameters
    ----------
    system : System
        The system (see `cosim.models.paper`).
    u : float, sequence or callable, optional
        Damper command in [0, 1] (default: the system's).
    inputs : mapping, optional
        Mechanism inputs by name (``u1``, ``u2``, ``tau_ext``).
    t_span : tuple of float
        ``(t0, t_end)`` [s], ``t_end > t0``.
    fidelity : {"switched", "averaged", "cycle"}
        PWM-resolved circuit, the duty-cycle averaged (L -> 0) model of the paper, or
        the slow states driven by the switched circuit's exact cycle averages
        (`cosim.engines.cycle`; its ``stats["error_estimate"]`` says how far to trust it).
    control_rate : float
        Update rate of sequence / callable commands [Hz].
    initial_state : mapping, optional
        Initial values by state name (``"shaft.speed"``) [SI].
    rtol, atol : float, optional
        Tolerances of SciPy's integrator.
    method : {"auto", "exact", "solve_ivp"}
        Switched engine propagator: exact piecewise-affine propagation (systems affine
        in every configuration) or ``solve_ivp`` (any system); ``auto`` picks.
    t_eval : array_like, optional
        Output instants [s], strictly increasing, inside ``t_span``: the result holds
        exactly these rows, each the exact state there (switched engine).
    max_step : float, optional
        Largest spacing of the output rows [s]. Default of the switched engine: at least
        20 rows per PWM period and one at every edge and event.
    """
    check_fidelity(fidelity)
    if len(t_span) != 2:
        raise ParameterError(f"t_span = {t_span!r} must be (t0, t_end) [s]")
    t0 = check_value("t0", t_span[0], unit="s")
    t1 = check_value("t_end", t_span[1], t0, lower_open=True, unit="s")
    schedule = make_schedule(system, (t0, t1), u=u, inputs=inputs, control_rate=control_rate)
    run = make_run(system, schedule, (t0, t1), initial_state, t_eval=t_eval, max_step=max_step)
    if fidelity == "averaged":
        from cosim.engines.averaged import simulate_averaged

        if run.t_eval is not None:
            raise ParameterError("t_eval is not available for fidelity = 'averaged' yet")
        kw = {} if max_step is None else {"max_step": run.max_step}
        return simulate_averaged(run, rtol=rtol or 1e-9, atol=atol or 1e-12, **kw)
    if fidelity == "cycle":
        from cosim.engines.cycle_run import simulate_cycle

        if run.t_eval is not None:
            raise ParameterError("t_eval is not available for fidelity = 'cycle' yet")
        return simulate_cycle(run, rtol=rtol or 1e-6, atol=atol or 1e-9)
    from cosim.engines.switched import simulate_switched

    return simulate_switched(run, rtol=rtol or 1e-8, atol=atol or 1e-11, method=method)
