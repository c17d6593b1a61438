"""The paper's reaching cases: model derivation, exact derivatives, metrics, bad input.

Oracles: `ControlMap.duties` (the one numeric definition of the u -> duty maps), central
finite differences, the lambdified model against the C-compiled one and against
`rk4_discretize`, the energy balance of the plan, and closed-form step responses for the
reaching metrics.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from cosim.models import paper

from cosim.control import ControlMap
from cosim.errors import ParameterError
from cosim.optimal import cases
from cosim.optimal.discretize import rk4_discretize
from cosim.optimal.plan_model import model_of
from cosim.optimal.plan_problem import PlanProblem
from cosim.optimal.task import paper_task


def _problem(system, scheme, control_map="paper", compiled=True):
    task = paper_task(system)
    model = model_of(system, cases.damper_scheme_of(scheme, control_map), task, compiled)
    return PlanProblem(model, task, scheme)


@pytest.fixture(scope="module")
def pendulum():
    return paper.pendulum_ideal_via()


@pytest.fixture(scope="module")
def maccepa():
    return paper.maccepa_vd(variant="strong")


def test_damping_is_the_papers_closed_form(pendulum):
    # d = d̄2 D_r + α d̄3 D_d with d̄3 = 50, d̄2 = 25, α = 0.5 (paper §Simple pendulum).
    p = _problem(pendulum, "hybrid")
    m = p.model
    assert m.d_bar1 == pytest.approx(50.0) and m.d_bar2 == pytest.approx(25.0)
    assert m.alpha == pytest.approx(0.5)
    x = np.array([0.3, 2.0])
    for u in (0.0, 0.2, 0.5, 0.8, 1.0):
        v = p.base.copy()
        v[p.u_index] = u
        assert m.damping(x, v) == pytest.approx(50.0 * u, abs=1e-9)  # d(u) = d̄3 u
        dr, dd = ControlMap("hybrid", 0.5).duties(u)
        assert m.p_rege(x, v) == pytest.approx(0.5 * 25.0 * 4.0 * (dr - dd), abs=1e-9)


def test_dynamic_scheme_regenerates_nothing(pendulum):
    p = _problem(pendulum, "dynamic")
    v = p.base.copy()
    v[p.u_index] = 0.7
    assert p.model.damping(np.array([0.1, 3.0]), v) == pytest.approx(0.7 * 50.0)
    assert p.model.p_rege(np.array([0.1, 3.0]), v) == 0.0


@pytest.mark.parametrize("system_name", ["pendulum", "maccepa"])
def test_compiled_step_and_cost_equal_the_lambdified_ones(system_name, request):
    system = request.getfixturevalue(system_name)
    fast = _problem(system, "hybrid", compiled=True)
    slow = _problem(system, "hybrid", compiled=False)
    assert fast.model.compiled is not None and slow.model.compiled is None
    ref = rk4_discretize(
        slow.model.f,
        lambda x, v: slow.model.f_jac(x, v)[1],
        lambda x, v: slow.model.f_jac(x, v)[2],
        slow.dt,
    )
    rng = np.random.default_rng(1)
    for _ in range(5):
        x = rng.normal(size=fast.model.n) * 0.5
        z = rng.uniform(fast.lower, fast.upper)
        v, _ = fast.full_inputs(x, z)
        for a, b in zip(fast._step(x, v), ref(x, v, 0), strict=True):
            assert np.allclose(a, b, rtol=1e-11, atol=1e-12)
        for a, b in zip(
            fast.model.cost_expansion(x, v), slow.model.cost_expansion(x, v), strict=True
        ):
            assert np.allclose(a, b, rtol=1e-11, atol=1e-12)


def _fd_check(problem, x, z, eps=1e-6):
    x1, fx, fz = problem.dynamics(x, z)
    e = problem.running_expansion(x, z, 0)
    for j in range(len(x)):
        d = np.zeros_like(x)
        d[j] = eps
        num = (problem.dynamics(x + d, z)[0] - problem.dynamics(x - d, z)[0]) / (2 * eps)
        assert np.allclose(fx[:, j], num, rtol=1e-5, atol=1e-7), (j, fx[:, j], num)
        lnum = (problem.running(x + d, z, 0) - problem.running(x - d, z, 0)) / (2 * eps)
        assert e.l_x[j] == pytest.approx(lnum, rel=1e-5, abs=1e-8)
    for j in range(len(z)):
        d = np.zeros_like(z)
        d[j] = eps
        num = (problem.dynamics(x, z + d)[0] - problem.dynamics(x, z - d)[0]) / (2 * eps)
        assert np.allclose(fz[:, j], num, rtol=1e-5, atol=1e-7)
        lnum = (problem.running(x, z + d, 0) - problem.running(x, z - d, 0)) / (2 * eps)
        assert e.l_u[j] == pytest.approx(lnum, rel=1e-5, abs=1e-8)


@pytest.mark.parametrize("scheme", ["dynamic", "regenerative", "hybrid", "fixed"])
def test_pendulum_derivatives_match_finite_differences(pendulum, scheme):
    p = _problem(pendulum, scheme)
    rng = np.random.default_rng(2)
    for _ in range(3):
        x = np.array([rng.uniform(0, 1.2), rng.uniform(-3, 3)])
        z = rng.uniform(p.lower, p.upper)
        if scheme == "hybrid":
            z[-1] = 0.5 + 0.3 * np.sign(z[-1] - 0.5) + 0.1 * z[-1]  # away from the kink
        _fd_check(p, x, z)


@pytest.mark.parametrize("scheme", ["hybrid", "critical"])
def test_maccepa_derivatives_match_finite_differences(maccepa, scheme):
    # The critical case's damping follows the state: its chain rule is checked too.
    p = _problem(maccepa, scheme, "smooth" if scheme == "hybrid" else "paper")
    x = np.array([0.3, 1.5, 0.9, 0.6, 0.5, -0.4])
    z = np.array([0.5, 0.7, 0.4][: p.m])
    _fd_check(p, x, z)


def test_smooth_hessian_matches_finite_differences(pendulum):
    p = _problem(pendulum, "hybrid", "smooth")
    x, z, eps = np.array([0.4, 2.0]), np.array([0.6, 0.3]), 1e-5
    e = p.running_expansion(x, z, 0)
    for j in range(2):
        d = np.zeros(2)
        d[j] = eps
        up = p.running_expansion(x, z + d, 0).l_u
        dn = p.running_expansion(x, z - d, 0).l_u
        assert np.allclose(e.l_uu[:, j], (up - dn) / (2 * eps), rtol=1e-5, atol=1e-9)


def test_critical_pendulum_holds_k_100_and_d_20(pendulum):
    c = cases.optimize(pendulum, scheme="critical")
    assert not c.optimised and c.converged and c.iterations == 0
    assert np.allclose(c.dense["stiffness"], 100.0) and np.allclose(c.dense["damping"], 20.0)
    # zeta = d / (2 sqrt(k m)) = 1: critically damped, so no overshoot of the step.
    assert c.metrics["overshoot"] < 1e-6


def test_plan_energy_balance(pendulum):
    # E (spring work) = kinetic energy at t_f + damper absorption + friction loss.
    c = cases.optimize(pendulum, scheme="regenerative", tolerance=1e-5)
    d = c.dense
    kinetic = 0.5 * 1.0 * d["x"][-1, 1] ** 2
    balance = d["E"][-1] - kinetic - d["E_damper"][-1] - d["E_friction"][-1]
    assert abs(balance) < 1e-7 * d["E"][-1]
    # Regeneration is a fraction α of the damper's share in the regenerative range.
    assert d["E_rege"][-1] == pytest.approx(0.5 * d["E_damper"][-1], rel=1e-7)


def test_reaching_metrics_closed_forms():
    t = np.linspace(0.0, 5.0, 50001)
    target = 1.0
    first = target * (1 - np.exp(-t / 0.5))
    m = cases.reaching_metrics(t, first, target)
    assert m["overshoot"] == 0.0
    assert m["time_to_target"] == pytest.approx(0.5 * math.log(50.0), abs=2e-4)
    zeta, wn = 0.3, 10.0
    wd = wn * math.sqrt(1 - zeta**2)
    phi = math.acos(zeta)
    q = target * (1 - np.exp(-zeta * wn * t) * np.sin(wd * t + phi) / math.sqrt(1 - zeta**2))
    m = cases.reaching_metrics(t, q, target)
    assert m["overshoot"] == pytest.approx(
        math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2)), rel=1e-6
    )
    assert m["final_error"] < 1e-6
    assert cases.reaching_metrics(t[:10], first[:10], target)["time_to_target"] is None


@pytest.mark.parametrize(
    "kw, words",
    [
        ({"scheme": "bogus"}, ["scheme", "bogus", "dynamic"]),
        ({"scheme": "dynamic", "control_map": "smooth"}, ["map", "hybrid", "dynamic"]),
        ({"scheme": "hybrid", "control_map": "curvy"}, ["map", "curvy", "paper"]),
    ],
)
def test_bad_options_are_one_line_errors(pendulum, kw, words):
    with pytest.raises(ParameterError) as err:
        cases.optimize(pendulum, **kw)
    msg = str(err.value)
    assert "\n" not in msg and all(w in msg for w in words)


def test_system_without_task_is_refused():
    with pytest.raises(ParameterError, match="test_rig"):
        paper_task(paper.test_rig())
