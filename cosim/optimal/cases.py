"""The paper's optimal-reaching evaluations: five damping cases per system, by iLQR.

Wu & Howard, §Evaluation: a reaching task is solved by iLQR on the duty-cycle averaged
damper model for

* the simple pendulum with an ideal VIA (:func:`cosim.models.paper.pendulum_ideal_via`):
  reach ``q* = π/3`` from rest at ``q = 0``, ``u1 = π/3`` held, ``u2`` (stiffness) and
  the damper command ``u`` optimised at 50 Hz, weights ``w1 = 1000``, ``w2 = w3 = 1``,
  ``w4 = 0.01``.  The paper does not state ``t_f``; we use ``t_f = 1 s`` ("reaching
  within a second");
* the MACCEPA-VD (:func:`cosim.models.paper.maccepa_vd`, both damper variants): reach
  ``q* = π/4`` from ``x0 = 0`` in ``t_f = 2 s``, ``u1``, ``u2`` and ``u`` optimised,
  weights ``w1 = 1e3``, ``w2 = w3 = 1e-4``, ``w4 = 1e-6``.

The cost is ``J = ∫ w1 (q − q*)² + w2 (u1 − q*)² + w3 u2² − w4 P_rege dt`` (paper
eq. cost-function), sampled at the control instants (left rectangle rule, plus the
tracking term at ``t_f``).  The five cases (:data:`SCHEMES`):

``dynamic``, ``regenerative``, ``hybrid``
    Schemes 1-3 of the paper, the damper command optimised.
``fixed``
    Damping held at the maximum-regeneration level ``d = d̄2`` (``D_r = 1``,
    ``D_d = 0``), stiffness (and equilibrium) optimised.  The MACCEPA text says
    ``d = d̄1``, but at ``d̄1`` nothing is regenerated; ``d̄2`` is what the comparison
    needs, and what the pendulum section uses.
``critical``
    Pendulum: ``k = 100 N·m/rad`` and ``d = 20 N·m·s/rad`` held, nothing optimised.
    MACCEPA-VD: ``u1``, ``u2`` optimised while the damping follows
    ``d(t) = 2 sqrt(k(x) m)`` (Radulescu et al. 2012), sampled at each control instant
    and saturated at the damper's range ``[0, d̄3]``.

The optimiser's dynamics are derived from the one system definition: the mechanism's
compiled equations (:class:`cosim.compiled.CompiledSystem`), with the damper torque
``−d(D_r, D_d) q̇`` and ``P_rege`` from :func:`cosim.engines.averaged.derive_symbolic`, never
retyped.  The switches are ideal there (``zero_switch_resistance=True``, diode states
decided below their threshold), which is the paper's model of every scheme; replaying
the optimal commands through the full averaged and switched circuit
(:meth:`OptimalCase.replay`) shows what switch resistances, body diodes and PWM change.
Exact Jacobians of the RK4 step and exact cost derivatives come from sympy; they are
evaluated from C generated from the same expressions when gcc is available (about 16x
faster than lambdify, which remains the fallback and the tests' reference).  The hybrid
scheme's kinked map is solved by continuation from the smooth map's optimum.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.integrate import solve_ivp

from cosim.errors import ParameterError
from cosim.optimal.ilqr import ilqr
from cosim.optimal.plan_model import model_of
from cosim.optimal.plan_problem import PlanProblem
from cosim.optimal.task import Task, paper_task
from cosim.system import System

__all__ = [
    "SCHEMES",
    "MAPS",
    "SETTLING_BAND",
    "FIDELITIES",
    "OptimalCase",
    "optimize",
    "reaching_metrics",
]

FloatArray = NDArray[np.float64]

#: The five cases of the paper's evaluation.
SCHEMES = ("dynamic", "regenerative", "hybrid", "fixed", "critical")
#: u -> (D_r, D_d) maps for the hybrid scheme: the paper's piecewise one, or the smooth one.
MAPS = ("paper", "smooth")
#: Damper models a plan is optimised on: the paper's ideal-switch averaged one, or the
#: switched circuit's exact cycle averages (`cosim.optimal.cycle_plan`).
FIDELITIES = ("averaged", "cycle")
#: "Reached" means within this fraction of the target angle, to the end of the run.
SETTLING_BAND = 0.02


def reaching_metrics(
    t: FloatArray, q: FloatArray, target: float, *, band: float = SETTLING_BAND
) -> dict[str, float | None]:
    """Overshoot, time to target and final error of a joint trajectory.

    Parameters
    ----------
    t : ndarray
        Times [s].
    q : ndarray
        Joint angle [rad], ``q[0]`` the start.
    target : float
        Target angle q* [rad].
    band : float
        Reached means ``|q − q*| <= band |q*|`` from then to the end [1].

    Returns
    -------
    dict
        ``overshoot`` [rad] (beyond the target, away from the start, >= 0),
        ``time_to_target`` [s] (None if not within the band at the end),
        ``final_error`` [rad] (``|q(t_f) − q*|``).
    """
    t = np.asarray(t, dtype=float)
    q = np.asarray(q, dtype=float)
    sign = 1.0 if target >= q[0] else -1.0
    overshoot = max(0.0, float(np.max(sign * (q - target))))
    inside = np.abs(q - target) <= band * abs(target)
    if not inside[-1]:
        reach = None
    else:
        outside = np.nonzero(~inside)[0]
        reach = float(t[0]) if len(outside) == 0 else float(t[outside[-1] + 1])
    return {
        "overshoot": overshoot,
        "time_to_target": reach,
        "final_error": float(abs(q[-1] - target)),
    }


@dataclass(frozen=True)
class OptimalCase:
    """One optimised (or, for the pendulum's critical case, prescribed) reaching plan.

    Attributes
    ----------
    system : System
        The system as optimised (damper scheme set).
    scheme : str
        One of :data:`SCHEMES`.
    control_map : str
        ``"paper"`` or ``"smooth"`` (hybrid only).
    task : Task
        Target, horizon, weights.
    t : ndarray, shape (N + 1,)
        Control instants [s].
    x : ndarray, shape (N + 1, n)
        RK4 plan at the control instants (mechanism states, SI units).
    commands : dict
        Input name -> command held over each interval, shape (N,) (inputs' units).
    cost : float
        Total cost J of the plan [1].
    converged, iterations, reason, gradient_norm, cost_history, wall_time
        The iLQR record (``iterations = 0``, ``converged = True`` when nothing is
        optimised).
    optimised : bool
        False for the pendulum's prescribed critical case.
    dense : dict
        The plan integrated by DOP853 between the control instants (same model, same
        commands): ``t`` [s], ``x``, ``stiffness`` [N·m/rad], ``damping`` [N·m·s/rad],
        ``p_rege`` [W], and energies ``E``, ``E_rege``, ``E_damper``, ``E_friction`` [J].
    metrics : dict
        ``E``, ``E_rege``, ``E_net``, ``eta`` and :func:`reaching_metrics` of ``dense``.
    eta_bound : float
        ``α d̄2 / (d̄2 + b)``, the largest η viscous link friction b allows [1].
    d_bar : dict
        ``d_bar1``, ``d_bar2``, ``d_bar3`` [N·m·s/rad] and ``alpha`` [1] of the damper.
    """

    system: System
    scheme: str
    control_map: str
    task: Task
    t: FloatArray
    x: FloatArray
    commands: dict[str, FloatArray]
    cost: float
    converged: bool
    iterations: int
    reason: str
    gradient_norm: float
    cost_history: FloatArray
    wall_time: float
    optimised: bool
    dense: dict[str, FloatArray]
    metrics: dict[str, Any]
    eta_bound: float
    d_bar: dict[str, float]
    state_names: list[str]
    q_index: int = 0
    fidelity: str = "averaged"

    @property
    def label(self) -> str:
        """Short name for tables and legends (``hybrid``, ``hybrid (smooth map)``)."""
        return self.scheme + (" (smooth map)" if self.control_map == "smooth" else "")

    def to_dict(self) -> dict[str, Any]:
        """The JSON summary printed by ``cosim optimize --json``."""
        m = self.metrics
        return {
            "system": self.system.name,
            "scheme": self.scheme,
            "converged": bool(self.converged),
            "iterations": int(self.iterations),
            "cost": float(self.cost),
            "energy": {k: float(m[k]) for k in ("E", "E_rege", "E_net", "eta")},
            "overshoot": m["overshoot"],
            "time_to_target": m["time_to_target"],
            "final_error": m["final_error"],
            "map": self.control_map,
            "fidelity": self.fidelity,
            "f_pwm": float(self.system.pwm.frequency),
            "optimised": self.optimised,
            "reason": self.reason,
            "gradient_norm": float(self.gradient_norm),
            "wall_time": float(self.wall_time),
            "eta_bound": float(self.eta_bound),
            "target": float(self.task.target),
            "t_final": float(self.task.t_final),
            "weights": list(self.task.weights),
            "description": self.system.description,
        }

    def replay_system(self, f_pwm: float | None = None, gate_logic: str | None = None) -> System:
        """The system whose bridge realises this case's damper map.

        Parameters
        ----------
        f_pwm : float, optional
            PWM frequency [Hz] (default: the system's).
        gate_logic : str, optional
            Gate logic of the bridge (`cosim.models.dampers.GATE_LOGICS`; default the
            system's).
        """
        system = self.system
        if f_pwm is not None:
            system = system.with_parameters({"pwm.frequency": f_pwm})
        if gate_logic is not None:
            system = system.with_gate_logic(gate_logic)
        return system

    def replay(
        self,
        fidelity: str = "averaged",
        *,
        f_pwm: float | None = None,
        t_end: float | None = None,
        gate_logic: str | None = None,
        **simulate_kw: Any,
    ):
        """Run the plan's commands through the full circuit model.

        Parameters
        ----------
        fidelity : {"averaged", "switched"}
            Engine of :func:`cosim.simulate`.
        f_pwm : float, optional
            PWM frequency [Hz] (default: the system's).
        t_end : float, optional
            End of the replay [s] (default ``t_f``; shorter spans keep the switched
            engine quick).
        gate_logic : str, optional
            Gate logic of the bridge for the replay (default the system's).
        **simulate_kw
            Passed to :func:`cosim.simulate` (``rtol``, ``method``...).

        Returns
        -------
        tuple of (Result, dict)
            The run and its metrics (as :attr:`metrics`, plus ``max_q_deviation`` [rad]
            from the plan over the replayed span).
        """
        from cosim.simulation import simulate

        t_end = self.task.t_final if t_end is None else float(t_end)
        inputs = {k: v for k, v in self.commands.items() if k != "u"}
        res = simulate(
            self.replay_system(f_pwm, gate_logic),
            u=self.commands["u"],
            inputs=inputs,
            t_span=(0.0, t_end),
            fidelity=fidelity,
            control_rate=self.task.control_rate,
            **simulate_kw,
        )
        q = res[self.state_names[self.q_index]]
        led = res.ledger
        out: dict[str, Any] = {"E": led.E, "E_rege": led.E_rege, "E_net": led.E_net}
        out["eta"] = led.eta
        out.update(reaching_metrics(res.t, q, self.task.target))
        plan_q = np.interp(res.t, self.dense["t"], self.dense["x"][:, self.q_index])
        out["max_q_deviation"] = float(np.max(np.abs(q - plan_q)))
        out["t_end"] = t_end
        out["fidelity"] = fidelity
        out["f_pwm"] = res.parameters.get("pwm.frequency", self.system.pwm.frequency)
        out["residual"] = led.residual
        out["gate_logic"] = self.replay_system(None, gate_logic).damper.gate_logic_name
        return res, out


def integrate_plan(
    problem: PlanProblem, x_plan: FloatArray, V: FloatArray, samples: int = 20
) -> dict:
    """Integrate the plan's commands with DOP853 (ZOH), energies alongside."""
    model = problem.model
    n = model.n
    N = len(V)
    h = problem.dt
    ts, xs, es = [np.array([0.0])], [x_plan[:1]], [np.zeros((1, 5))]
    y = np.concatenate([x_plan[0], np.zeros(5)])
    for k in range(N):
        v = V[k]

        def rhs(_t, yy, v=v):
            x = yy[:n]
            return np.concatenate([model.f(x, v), model.powers(x, v)])

        ta, tb = k * h, (k + 1) * h
        te = np.clip(ta + h * np.arange(1, samples + 1) / samples, ta, tb)
        sol = solve_ivp(rhs, (ta, tb), y, method="DOP853", rtol=1e-10, atol=1e-12, t_eval=te)
        ts.append(sol.t)
        xs.append(sol.y[:n].T)
        es.append(sol.y[n:].T)
        y = sol.y[:, -1]
    t = np.concatenate(ts)
    x = np.vstack(xs)
    e = np.vstack(es)
    idx = np.minimum((t / h + 1e-9).astype(int), N - 1)
    vv = V[idx]
    return {
        "t": t,
        "x": x,
        "stiffness": np.array([model.stiffness(a, b) for a, b in zip(x, vv, strict=True)]),
        "damping": np.array([model.damping(a, b) for a, b in zip(x, vv, strict=True)]),
        "p_rege": np.array([model.p_rege(a, b) for a, b in zip(x, vv, strict=True)]),
        "E": e[:, 0],
        "E_rege": e[:, 1],
        "E_damper": e[:, 2],
        "E_friction": e[:, 3],
    }


def damper_scheme_of(scheme: str, control_map: str) -> str:
    """The damper scheme (`System.with_scheme`) that realises case ``scheme`` with map
    ``control_map``; an unknown scheme or map, or a smooth map off hybrid, is refused."""
    if control_map not in MAPS:
        raise ParameterError(f"map = {control_map!r} is unknown; accepted: {', '.join(MAPS)}")
    if scheme not in SCHEMES:
        raise ParameterError(f"scheme = {scheme!r} is unknown; accepted: {', '.join(SCHEMES)}")
    if control_map == "smooth":
        if scheme != "hybrid":
            raise ParameterError(
                f"map = 'smooth' applies to scheme 'hybrid' only; got scheme = {scheme!r}"
            )
        return "smooth"
    return scheme if scheme in ("dynamic", "regenerative") else "hybrid"


def optimize(
    system: System,
    *,
    scheme: str,
    control_map: str = "paper",
    task: Task | None = None,
    max_iterations: int = 300,
    tolerance: float = 1e-9,
    tol_grad: float = 1e-7,
    u_init: FloatArray | None = None,
    compiled: bool = True,
    continuation: bool = True,
    u_max: float | None = None,
    fidelity: str = "averaged",
) -> OptimalCase:
    """Optimise one case of the paper's reaching evaluation by control-limited iLQR.

    Parameters
    ----------
    system : System
        ``pendulum_ideal_via`` or ``maccepa_vd`` (any variant), or another one-damper
        system when ``task`` is given.
    scheme : {"dynamic", "regenerative", "hybrid", "fixed", "critical"}
        The case (see the module docstring).
    control_map : {"paper", "smooth"}
        The hybrid scheme's ``u -> (D_r, D_d)`` map: the paper's piecewise-linear one or
        the smooth one with the same ``d(u) = d̄3 u`` (:meth:`ControlMap.smooth_steepness`).
    task : Task, optional
        Default :func:`paper_task`.
    max_iterations : int
        iLQR iteration limit.
    tolerance : float
        iLQR relative cost-decrease tolerance [1].
    tol_grad : float
        iLQR projected-gradient tolerance [cost per control unit].
    u_init : ndarray, shape (N, m), optional
        Initial controls (default: the task's constant guess).
    continuation : bool
        For the hybrid scheme with the paper's (kinked) map and no ``u_init``: solve
        with the smooth map first and start from its optimum.  iLQR started cold on the
        kinked map stalls at a kink (relative-decrease stop, projected gradient ~0.5 on
        the pendulum); the continuation ends at a lower cost.
    compiled : bool
        Evaluate the RK4 step and cost expansions from C code generated from the same
        sympy expressions (gcc, falls back to lambdify without it); False: lambdify and
        :func:`cosim.optimal.rk4_discretize` only.
    u_max : float, optional
        Upper limit of the optimised damper command ``u`` [1], in (0, 1] (default 1).
        The paper's MACCEPA-VD hybrid case caps it at 0.8 (an authors' note in its
        source: with w4 = 1e-6 the optimum is otherwise the dynamic one).
    fidelity : {"averaged", "cycle"}
        The damper model planned on: the paper's ideal-switch averaged one, or the
        switched circuit's exact cycle averages at the system's PWM frequency
        (`cosim.optimal.cycle_plan`; no compiled C, Python RK4).

    Returns
    -------
    OptimalCase
        Plan, convergence record and metrics.

    Raises
    ------
    ParameterError
        (a ``ValueError``) For an unknown scheme or map, a smooth map on a scheme other
        than hybrid, or a system without a paper task.
    """
    damper_scheme = damper_scheme_of(scheme, control_map)
    if fidelity not in FIDELITIES:
        raise ParameterError(
            f"fidelity = {fidelity!r} is unknown for optimize; accepted: {', '.join(FIDELITIES)}"
        )
    if u_max is not None and not (0.0 < float(u_max) <= 1.0):
        raise ParameterError(f"u_max = {u_max!r}; accepted: 0 < u_max <= 1")
    task = paper_task(system) if task is None else task
    model = model_of(system, damper_scheme, task, compiled, fidelity)
    problem = PlanProblem(model, task, scheme)
    _cap_damper_command(problem, u_max)
    x0 = np.array([float(system.mechanism.initial.get(s, 0.0)) for s in model.states])
    warm, start = None, ""
    if continuation and u_init is None:
        settings = {
            "task": task,
            "max_iterations": max_iterations,
            "tolerance": tolerance,
            "tol_grad": tol_grad,
            "compiled": compiled,
            "u_max": u_max,
        }
        warm, start = _warm_start(system, scheme, control_map, fidelity, problem, settings)
    if warm is not None:
        names = model.input_names
        u_init = np.column_stack([warm.commands[names[i]] for i in problem.controls])
    z, record = _solve(problem, x0, u_init, max_iterations, tolerance, tol_grad)
    if warm is not None:
        record["wall_time"] += warm.wall_time
        record["reason"] += f" (started from {start}, {warm.iterations} iterations)"
    return _case(problem, control_map, x0, z, record)


def _warm_start(
    system: System,
    scheme: str,
    control_map: str,
    fidelity: str,
    problem: PlanProblem,
    settings: dict[str, Any],
) -> tuple[OptimalCase | None, str]:
    """The case a continuation starts from, and its words for the record (None, "": none).

    A cycle plan continues from the averaged plan of the same case (model continuation:
    the averaged optimum, itself from the smooth map, costs seconds in compiled C; the
    cycle model's Python steps cost about 0.3 s an iteration). The hybrid scheme's
    kinked paper map continues from the smooth map's optimum. ``settings`` are the
    optimiser's keywords shared by the case and its start.
    """
    if fidelity == "cycle" and problem.m:
        warm = optimize(system, scheme=scheme, control_map=control_map, **settings)
        return warm, "the averaged model's optimum"
    if scheme == "hybrid" and control_map == "paper":
        warm = optimize(
            system, scheme="hybrid", control_map="smooth", fidelity=fidelity, **settings
        )
        return warm, "the smooth map's optimum"
    return None, ""


def _cap_damper_command(problem: PlanProblem, u_max: float | None) -> None:
    """Lower the upper bound of the damper command ``u`` to ``u_max`` [1] (None: keep)."""
    if u_max is not None and problem.u_index in problem.controls:
        j = problem.controls.index(problem.u_index)
        problem.upper[j] = min(problem.upper[j], float(u_max))


def _solve(
    problem: PlanProblem,
    x0: FloatArray,
    u_init: FloatArray | None,
    max_iterations: int,
    tolerance: float,
    tol_grad: float,
) -> tuple[FloatArray, dict[str, Any]]:
    """The optimised controls ``(N, m)`` and the iLQR record (nothing to do when m = 0).

    ``u_init`` None starts from the task's constant guess; it is clipped to the bounds.
    """
    N = problem.task.steps
    if not problem.m:
        return np.zeros((N, 0)), {
            "converged": True,
            "iterations": 0,
            "reason": "prescribed commands (nothing optimised)",
            "gradient_norm": 0.0,
            "cost_history": np.zeros(0),
            "wall_time": 0.0,
        }
    names = problem.model.input_names
    if u_init is None:
        guess = np.array([problem.task.initial_guess[names[i]] for i in problem.controls])
        u_init = np.tile(guess, (N, 1))
    u_init = np.clip(u_init, problem.lower, problem.upper)
    sol = ilqr(
        problem.dynamics,
        problem,
        x0,
        u_init,
        u_lower=problem.lower,
        u_upper=problem.upper,
        max_iterations=max_iterations,
        tolerance=tolerance,
        tol_grad=tol_grad,
    )
    return np.array(sol.u), {
        "converged": sol.converged,
        "iterations": sol.iterations,
        "reason": sol.reason,
        "gradient_norm": sol.gradient_norm,
        "cost_history": np.array(sol.cost_history),
        "wall_time": sol.wall_time,
    }


def _case(
    problem: PlanProblem,
    control_map: str,
    x0: FloatArray,
    z: FloatArray,
    record: dict[str, Any],
) -> OptimalCase:
    """The `OptimalCase` of controls ``z`` from ``x0``: rollout, metrics and ``record``.

    The record's last cost becomes the rollout's (the optimiser's own may differ by
    round-off).
    """
    model, task = problem.model, problem.task
    x, V, cost = problem.rollout(x0, z)
    if problem.m:
        record["cost_history"] = np.append(record["cost_history"][:-1], cost)
    return OptimalCase(
        system=model.system,
        scheme=problem.scheme,
        control_map=control_map,
        task=task,
        t=np.arange(task.steps + 1) * task.dt,
        x=x,
        commands={name: V[:, i].copy() for i, name in enumerate(model.input_names)},
        cost=float(cost),
        optimised=bool(problem.m),
        **_plan_metrics(problem, x, V),
        state_names=[str(s) for s in model.states],
        q_index=model.q_index,
        fidelity=model.fidelity,
        **record,
    )


def _plan_metrics(problem: PlanProblem, x: FloatArray, V: FloatArray) -> dict[str, Any]:
    """The plan's dense evaluation, energies [J], efficiency, reaching metrics and d̄'s.

    The keywords ``dense``, ``metrics``, ``eta_bound`` and ``d_bar`` of `OptimalCase`.
    """
    model, task = problem.model, problem.task
    dense = integrate_plan(problem, x, V)
    E, E_rege = float(dense["E"][-1]), float(dense["E_rege"][-1])
    metrics: dict[str, Any] = {
        "E": E,
        "E_rege": E_rege,
        "E_net": E - E_rege,
        "eta": E_rege / E if E != 0 else 0.0,
    }
    metrics.update(reaching_metrics(dense["t"], dense["x"][:, model.q_index], task.target))
    b = model.friction_coefficient
    d_bar = {
        "d_bar1": model.d_bar1,
        "d_bar2": model.d_bar2,
        "d_bar3": float(model.d_breaks[-1]),
        "alpha": model.alpha,
        "friction": b,
    }
    return {
        "dense": dense,
        "metrics": metrics,
        "eta_bound": model.alpha * model.d_bar2 / (model.d_bar2 + b),
        "d_bar": d_bar,
    }
