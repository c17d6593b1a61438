"""Planning on the cycle model: the optimiser's damper is the cycle engine's.

Oracles: the right-hand side `cosim.engines.cycle.slow_rhs` that
``cosim.simulate(fidelity="cycle")`` integrates (values, and central finite differences
for the derivatives iLQR uses), the ledger's delivered branches read from
`CycleModel.columns` for P_rege, and replays of a plan through the cycle engine and the
switched circuit.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from cosim.models import paper
from cosim.models.paper import ARDUINO_PWM_HZ

from cosim.engines.cycle import slow_rhs
from cosim.errors import ParameterError
from cosim.optimal import cases
from cosim.optimal.plan_model import model_of
from cosim.optimal.plan_problem import PlanProblem
from cosim.optimal.task import Task, paper_task

# (speed [rad/s], command [1]) inside smooth cells: away from the isolated command nodes
# (0, the hybrid map's kink 0.5, 1), where the interpolant is one-sided by construction,
# and off the initial nodes (the cubic's second derivative jumps at a node).
POINTS = [(0.31, 0.23), (1.37, 0.37), (2.63, 0.67), (0.83, 0.87)]


@pytest.fixture(scope="module")
def problem():
    system = paper.pendulum_ideal_via(f_pwm=ARDUINO_PWM_HZ)
    task = paper_task(system)
    model = model_of(system, "hybrid", task, True, "cycle")
    return PlanProblem(model, task, "hybrid")


def _state(p, speed: float, q: float = 0.4) -> np.ndarray:
    x = np.zeros(p.model.n)
    x[p.model.q_index], x[p.model.shaft_index] = q, speed
    return x


def _inputs(p, u: float, u2: float = 0.6) -> np.ndarray:
    v = p.base.copy()
    v[p.u_index] = u
    v[p.model.input_names.index("u2")] = u2
    return v


def _engine_rhs(model, x: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The mechanical derivatives the cycle engine integrates at ``x`` and inputs ``v``."""
    cm = model.cycle.model
    cs = cm.cs
    X = cs.x0.astype(float).copy()
    for s, value in zip(model.states, x, strict=True):
        X[cs.state_names.index(str(s))] = value
    d = slow_rhs(cm, X, dict(zip(model.input_names, map(float, v), strict=True)))
    return np.array([d[cs.state_names.index(str(s))] for s in model.states])


@pytest.mark.parametrize(("speed", "u"), POINTS)
def test_dynamics_are_the_cycle_engines(problem, speed, u):
    m = problem.model
    x, v = _state(problem, speed), _inputs(problem, u)
    np.testing.assert_allclose(m.f(x, v), _engine_rhs(m, x, v), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize(("speed", "u"), POINTS)
def test_jacobians_match_finite_differences_of_the_engine(problem, speed, u):
    m = problem.model
    x, v = _state(problem, speed), _inputs(problem, u)
    _, jx, jv = m.f_jac(x, v)
    for j in range(m.n):
        h = 1e-6 * max(1.0, abs(x[j]))
        e = np.zeros(m.n)
        e[j] = h
        fd = (_engine_rhs(m, x + e, v) - _engine_rhs(m, x - e, v)) / (2 * h)
        np.testing.assert_allclose(jx[:, j], fd, rtol=1e-5, atol=1e-6 * np.abs(jx).max())
    for j in range(len(v)):
        h = 1e-7
        e = np.zeros(len(v))
        e[j] = h
        fd = (_engine_rhs(m, x, v + e) - _engine_rhs(m, x, v - e)) / (2 * h)
        np.testing.assert_allclose(jv[:, j], fd, rtol=1e-5, atol=1e-6 * np.abs(jv).max())


def _ledger_p_rege(model, speed: float, u: float) -> float:
    """P_rege as the ledger counts it: the storage's delivered branches' mean powers."""
    from cosim.ledger import delivered_branches

    cm = model.cycle.model
    X = cm.cs.x0.astype(float).copy()
    X[cm.cs.shaft_index] = speed
    p = cm.columns(X, u, 1 if speed >= 0 else -1)[cm.layout["p"]]
    branches = cm.cs.circuit.circuit.branches
    return float(sum(p[k] for k in delivered_branches(branches, model.system.damper.storage)))


@pytest.mark.parametrize(("speed", "u"), POINTS)
def test_cost_expansion_matches_finite_differences(problem, speed, u):
    m = problem.model
    x, v = _state(problem, speed), _inputs(problem, u)
    assert m.p_rege(x, v) == pytest.approx(_ledger_p_rege(m, speed, u), rel=1e-12)
    assert m.p_rege(x, v) > 0.0  # regenerating at these commands
    _, lx, lv, lxx, lvv, lvx = m.cost_expansion(x, v)
    for j in range(m.n):
        h = 1e-6 * max(1.0, abs(x[j]))
        e = np.zeros(m.n)
        e[j] = h
        fd = (m.cost_density(x + e, v) - m.cost_density(x - e, v)) / (2 * h)
        assert lx[j] == pytest.approx(fd, rel=1e-5, abs=1e-8)
        fd2 = (m.cost_expansion(x + e, v)[1] - m.cost_expansion(x - e, v)[1]) / (2 * h)
        np.testing.assert_allclose(lxx[:, j], fd2, rtol=1e-4, atol=1e-6 * np.abs(lxx).max())
        fd3 = (m.cost_expansion(x + e, v)[2] - m.cost_expansion(x - e, v)[2]) / (2 * h)
        np.testing.assert_allclose(lvx[:, j], fd3, rtol=1e-4, atol=1e-6 * np.abs(lvx).max())
    iu = problem.u_index
    h = 1e-7
    e = np.zeros(len(v))
    e[iu] = h
    fd = (m.cost_density(x, v + e) - m.cost_density(x, v - e)) / (2 * h)
    assert lv[iu] == pytest.approx(fd, rel=1e-5)
    fd2 = (m.cost_expansion(x, v + e)[2][iu] - m.cost_expansion(x, v - e)[2][iu]) / (2 * h)
    assert lvv[iu, iu] == pytest.approx(fd2, rel=1e-4, abs=1e-9)


def test_a_bound_command_has_its_one_sided_slope(problem):
    # u = 1 is an isolated node (duty exactly 1); the slope there is the piece's below it,
    # so a step off the bound is seen (a zero slope would pin iLQR to the bound).
    m = problem.model
    x = _state(problem, 1.0)
    below = m.f_jac(x, _inputs(problem, 1.0 - 1e-3))[2][:, problem.u_index]
    at = m.f_jac(x, _inputs(problem, 1.0))[2][:, problem.u_index]
    assert np.abs(at).max() > 0.0
    np.testing.assert_allclose(at, below, rtol=0.05)


@pytest.mark.slow  # a plan: the model's derivation, three iterations, two replays
def test_a_short_cycle_plan_is_what_the_cycle_engine_replays():
    system = paper.pendulum_ideal_via(f_pwm=ARDUINO_PWM_HZ)
    # Control instants on PWM period starts (a tenth of the carrier): the engines' latch
    # of every update to the next period start (`cosim.engines.cycle_run.latched`) is
    # then the identity, and the replay is the plan's own model.
    rate = ARDUINO_PWM_HZ / 10
    task = Task(**{**paper_task(system).__dict__, "t_final": 10 / rate, "control_rate": rate})
    case = cases.optimize(
        system, scheme="hybrid", task=task, fidelity="cycle", max_iterations=3, continuation=False
    )
    assert case.fidelity == "cycle" and case.to_dict()["f_pwm"] == ARDUINO_PWM_HZ
    _, m = case.replay("cycle")
    assert m["max_q_deviation"] <= 1e-4 * math.pi / 3
    assert m["E_rege"] == pytest.approx(case.metrics["E_rege"], rel=1e-4)
    assert m["eta"] == pytest.approx(case.metrics["eta"], rel=1e-4)


def test_unknown_fidelity_is_refused():
    with pytest.raises(ParameterError, match="fidelity"):
        cases.optimize(paper.pendulum_ideal_via(), scheme="hybrid", fidelity="switched")


@pytest.mark.slow
@pytest.mark.parametrize("f_pwm", [ARDUINO_PWM_HZ, 20e3])
@pytest.mark.parametrize("name", ["pendulum_ideal_via", "maccepa_vd"])
def test_a_cycle_plan_holds_on_the_switched_circuit(name, f_pwm):
    # Issue 19's done-when: final angle error <= 0.02 rad, eta within 1 point of the plan.
    if name == "pendulum_ideal_via":
        system, kw = paper.pendulum_ideal_via(f_pwm=f_pwm), {}
    else:
        system, kw = paper.maccepa_vd(f_pwm=f_pwm), {"u_max": 0.8}
    case = cases.optimize(system, scheme="hybrid", fidelity="cycle", **kw)
    _, m = case.replay("switched")
    assert m["final_error"] <= 0.02
    assert abs(m["eta"] - case.metrics["eta"]) <= 0.01
