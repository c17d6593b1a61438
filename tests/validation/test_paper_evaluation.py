"""The paper's §Evaluation reproduced: optimal reaching with the five damping cases.

Oracles: convergence and KKT-type checks of iLQR, an independent L-BFGS-B
direct-shooting optimum over the same control sequence, the physical bound on η set by
viscous link friction, the inclusion of the schemes' admissible sets (hybrid can do what
dynamic and regenerative braking can, with at least as much regeneration), and the
full circuit model (averaged engine; one short switched replay).

The MACCEPA-VD cases take 10-60 s each today, so only one runs here; `cosim reproduce`
runs all ten (see its summary for their convergence).
"""

from __future__ import annotations

import numpy as np
import pytest
from cosim.models import paper

from cosim.errors import ParameterError
from cosim.optimal import cases, direct_shooting
from cosim.optimal.plan_model import model_of
from cosim.optimal.plan_problem import PlanProblem
from cosim.optimal.task import paper_task

pytestmark = pytest.mark.slow  # left out by `make check`


@pytest.fixture(scope="module")
def pendulum():
    return paper.pendulum_ideal_via()


@pytest.fixture(scope="module")
def pendulum_cases(pendulum):
    return {s: cases.optimize(pendulum, scheme=s) for s in cases.SCHEMES}


def _within_limits(case):
    for spec in case.system.inputs:
        cmd = case.commands.get(spec.name)
        if cmd is not None:
            assert np.all(cmd >= spec.lower) and np.all(cmd <= spec.upper), spec.name


def test_every_pendulum_case_converges(pendulum_cases):
    for scheme, c in pendulum_cases.items():
        assert c.converged, (scheme, c.reason)
        if c.optimised:
            assert c.iterations >= 1
            assert np.all(np.diff(c.cost_history[:-1]) <= 1e-12)  # accepted steps descend


def test_control_limits_are_never_violated(pendulum_cases):
    for c in pendulum_cases.values():
        _within_limits(c)
        assert np.allclose(c.commands["u1"], np.pi / 3)  # the paper holds u1 = q*


def test_eta_never_exceeds_the_friction_bound(pendulum_cases):
    # P_rege <= α d̄2/(d̄2 + b) · (d + b) q̇² and E >= ∫ (d + b) q̇² dt from rest.
    for c in pendulum_cases.values():
        assert c.eta_bound == pytest.approx(0.5 * 25.0 / (25.0 + 0.01))
        assert 0.0 <= c.metrics["eta"] <= c.eta_bound + 1e-9
    assert pendulum_cases["dynamic"].metrics["E_rege"] == 0.0


def test_fixed_case_sits_at_the_maximum_regeneration_level(pendulum_cases):
    c = pendulum_cases["fixed"]
    assert np.allclose(c.dense["damping"], c.d_bar["d_bar2"])
    assert np.all(c.commands["u"] == 0.5)


def test_hybrid_is_at_least_as_good_as_dynamic_and_regenerative(pendulum_cases):
    # Its admissible damping covers both, with P_rege at least theirs at equal damping.
    J = {s: c.cost for s, c in pendulum_cases.items()}
    assert J["hybrid"] <= J["dynamic"] * (1 + 1e-4)
    assert J["hybrid"] <= J["regenerative"] * (1 + 1e-4)
    # Reaching accuracy: every optimised case ends within 2 % of q*.
    for s in ("dynamic", "regenerative", "hybrid", "fixed"):
        assert pendulum_cases[s].metrics["time_to_target"] is not None


def test_ilqr_agrees_with_direct_shooting(pendulum):
    task = paper_task(pendulum)
    model = model_of(pendulum, "regenerative", task)
    problem = PlanProblem(model, task, "regenerative")
    ilqr_case = cases.optimize(pendulum, scheme="regenerative", tolerance=1e-10, tol_grad=1e-6)
    z0 = np.tile([0.5, 0.5], (task.steps, 1))
    shot = direct_shooting(
        problem.dynamics,
        problem,
        np.zeros(2),
        z0,
        u_lower=problem.lower,
        u_upper=problem.upper,
        ftol=1e-13,
        gtol=1e-8,
    )
    assert shot.cost == pytest.approx(ilqr_case.cost, rel=2e-5)
    assert np.max(np.abs(shot.x[:, 0] - ilqr_case.x[:, 0])) < 5e-3


def test_smooth_map_converges_to_a_comparable_optimum(pendulum, pendulum_cases):
    smooth = cases.optimize(pendulum, scheme="hybrid", control_map="smooth")
    assert smooth.converged
    _within_limits(smooth)
    # Same d(u) = d̄3 u, different P_rege(u): the optima differ only in the w4 term.
    assert smooth.cost == pytest.approx(pendulum_cases["hybrid"].cost, rel=2e-2)
    assert smooth.metrics["eta"] <= smooth.eta_bound


def test_plan_holds_in_the_averaged_circuit_model(pendulum_cases):
    # The full netlist (1 mΩ switches, body diodes), averaged: the plan must carry over.
    c = pendulum_cases["hybrid"]
    res, m = c.replay("averaged")
    assert m["max_q_deviation"] < 5e-3
    assert m["E_rege"] == pytest.approx(c.metrics["E_rege"], rel=2e-2)
    assert m["E"] == pytest.approx(c.metrics["E"], rel=2e-2)
    assert abs(m["residual"]) < 1e-6 * m["E"]


def test_switched_replay_short_span_at_arduino_rate(pendulum_cases):
    # 98 PWM periods; a longer span (the whole 1 s) is the `--replay` path.
    c = pendulum_cases["hybrid"]
    res, m = c.replay("switched", f_pwm=490.2, t_end=0.2)
    assert res.fidelity == "switched"
    plan_q = np.interp(res.t, c.dense["t"], c.dense["x"][:, 0])
    assert np.max(np.abs(res["link.q"] - plan_q)) < 0.05
    assert m["E_rege"] > 0 and m["eta"] <= c.eta_bound
    assert abs(m["residual"]) < 1e-3 * m["E"]


def test_one_maccepa_case_converges_within_its_bound():
    system = paper.maccepa_vd(variant="strong")
    c = cases.optimize(system, scheme="regenerative", tolerance=1e-6)
    assert c.converged
    _within_limits(c)
    assert 0.0 < c.metrics["eta"] <= c.eta_bound
    # The servos start at rest and the joint must move towards q* = π/4.
    assert c.metrics["final_error"] < 0.02 * np.pi / 4


def test_command_cap_bounds_the_hybrid_plan_and_keeps_it_optimal(pendulum, pendulum_cases):
    """u_max limits the damper command (the paper caps the MACCEPA-VD's at 0.8): the capped
    plan stays within it and costs no less than the uncapped optimum (a smaller feasible
    set); a cap outside (0, 1] is refused by name."""
    capped = cases.optimize(pendulum, scheme="hybrid", u_max=0.6)
    assert capped.converged
    assert capped.commands["u"].max() <= 0.6 + 1e-12
    free = pendulum_cases["hybrid"]
    assert capped.cost >= free.cost * (1 - 1e-6)
    with pytest.raises(ParameterError, match="u_max"):
        cases.optimize(pendulum, scheme="hybrid", u_max=1.5)
