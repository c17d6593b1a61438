"""η as a range: the CasADi transcription against sympy and the iLQR problem, the range
of the pendulum's near-optimal hybrid plans, bad input refused."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import sympy as sp

ca = pytest.importorskip("casadi")

from cosim.optimal.sensitivity import eta_range, to_casadi  # noqa: E402


def test_to_casadi_agrees_with_sympy():
    x, u = sp.symbols("x u", real=True)
    exprs = [
        sp.sin(x) * u**2 - sp.exp(-x) / (1 + u),
        sp.Piecewise((u / 0.5, u <= 0.5), (1, True)) * sp.tanh(x),
        sp.Min(sp.Max((u - 0.3) / 0.7, 0), 1) + sp.Abs(x) * sp.sqrt(1 + x**2),
    ]
    X, U = ca.SX.sym("x"), ca.SX.sym("u")
    for e in exprs:
        f = ca.Function("f", [X, U], [to_casadi(e, {x: X, u: U})])
        g = sp.lambdify((x, u), e)
        for xv, uv in ((0.3, 0.2), (-1.2, 0.7), (2.0, 0.5)):
            assert float(f(xv, uv)) == pytest.approx(float(g(xv, uv)), rel=1e-12)


def test_smoothed_kink_departs_by_the_smoothing_width():
    u = sp.Symbol("u", real=True)
    e = sp.Piecewise((u / 0.5, u <= 0.5), (1, True))
    U = ca.SX.sym("u")
    for eps in (1e-3, 1e-4):
        f = ca.Function("f", [U], [to_casadi(e, {u: U}, smoothing=eps)])
        grid = np.linspace(0, 1, 2001)
        err = max(abs(float(f(v)) - min(v / 0.5, 1.0)) for v in grid)
        assert err < 2 * eps / 0.5 and err > 0


@pytest.mark.slow
def test_eta_range_of_the_pendulum_hybrid_plans():
    import cosim.models.paper as paper

    from cosim.optimal.cases import optimize

    case = optimize(paper.pendulum_ideal_via(), scheme="hybrid")
    r = eta_range(case, 1e-3)
    lo, hi = r["eta_range"]
    assert r["verified"]
    assert lo <= case.metrics["eta"] <= hi
    for p in r["plans"].values():  # re-evaluated by the iLQR problem's own rollout
        assert p["cost"] <= (1 + 1e-3) * case.cost
    # An independent optimiser of the same discrete problem finds the same optimum.
    assert r["ipopt_cost"] == pytest.approx(case.cost, rel=1e-3)
    # The ill-conditioning: 0.1 % of cost spans many points of η.
    assert hi - lo > 0.05


@pytest.mark.parametrize(
    "args",
    [
        ["--scheme", "fixed", "--sensitivity"],
        ["--scheme", "hybrid", "--sensitivity", "--cost-tolerance", "2"],
        ["--scheme", "hybrid", "--cost-tolerance", "0.01"],
    ],
)
def test_bad_sensitivity_input_is_refused_before_any_computation(args):
    r = subprocess.run(
        [sys.executable, "-m", "cosim.cli", "optimize", "pendulum_ideal_via", *args],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1
