"""Control-limited iLQR.

Oracles: the finite-horizon discrete Riccati recursion (unconstrained LQ), the batch
bounded least-squares solution and KKT conditions (constrained LQ), and an independent
L-BFGS-B direct-shooting solve with finite-difference KKT checks (nonlinear pendulum).
"""

from __future__ import annotations

import dataclasses
import sys

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from cosim.optimal import (
    FinalCostExpansion,
    QuadraticCost,
    RunningCostExpansion,
    direct_shooting,
    ilqr,
    rk4_discretize,
)

ILQR_MODULE = sys.modules["cosim.optimal.ilqr"]


# --------------------------------------------------------------------------------------
# Linear-quadratic problems
# --------------------------------------------------------------------------------------


def _random_lq(seed, n=4, m=2):
    rng = np.random.default_rng(seed)
    A = np.eye(n) + 0.1 * rng.normal(size=(n, n))
    B = 0.2 * rng.normal(size=(n, m))
    Q = np.diag(rng.uniform(0.5, 2.0, n))
    R = np.diag(rng.uniform(0.1, 1.0, m))
    Qf = 5.0 * np.eye(n)
    S = 0.05 * rng.normal(size=(m, n))  # cross term exercises l_ux
    x0 = rng.normal(size=n)
    return A, B, Q, R, Qf, S, x0, rng


def _riccati(A, B, Q, R, Qf, S, x0, horizon):
    """Finite-horizon discrete Riccati recursion with cross term; u_k = -K_k x_k."""
    P = Qf
    gains = [None] * horizon
    for k in range(horizon - 1, -1, -1):
        K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A + S)
        gains[k] = K
        P = Q + A.T @ P @ A - (A.T @ P @ B + S.T) @ K
        P = 0.5 * (P + P.T)
    x = np.empty((horizon + 1, x0.size))
    u = np.empty((horizon, B.shape[1]))
    x[0] = x0
    for k in range(horizon):
        u[k] = -gains[k] @ x[k]
        x[k + 1] = A @ x[k] + B @ u[k]
    return x, u, np.array(gains)


def _linear(A, B):
    return lambda x, u, k: (A @ x + B @ u, A, B)


@pytest.mark.parametrize("bounds", [(None, None), (-1e3, 1e3)], ids=["unbounded", "loose"])
def test_unconstrained_lq_equals_the_riccati_solution(bounds):
    A, B, Q, R, Qf, S, x0, rng = _random_lq(1)
    horizon = 50
    x_ref, u_ref, K = _riccati(A, B, Q, R, Qf, S, x0, horizon)
    cost = QuadraticCost(Q, R, Qf, S=S)
    res = ilqr(
        _linear(A, B),
        cost,
        x0,
        rng.uniform(-0.5, 0.5, size=(horizon, 2)),  # any start: the LQ model is exact
        u_lower=bounds[0],
        u_upper=bounds[1],
        regularization_init=0.0,
    )
    assert res.converged
    assert 1 <= res.iterations <= 2
    np.testing.assert_allclose(res.u, u_ref, rtol=0, atol=1e-8)
    np.testing.assert_allclose(res.x, x_ref, rtol=0, atol=1e-8)
    # Unconstrained LQ gains do not depend on the trajectory: they are the Riccati gains.
    np.testing.assert_allclose(res.gains, -K, rtol=0, atol=1e-8)
    riccati_cost = sum(cost.running(x_ref[k], u_ref[k], k) for k in range(horizon))
    riccati_cost += cost.final(x_ref[-1])
    assert res.cost == pytest.approx(riccati_cost, rel=1e-12)


def test_default_regularisation_also_reaches_the_riccati_solution():
    A, B, Q, R, Qf, S, x0, _ = _random_lq(2)
    horizon = 40
    _, u_ref, _ = _riccati(A, B, Q, R, Qf, S, x0, horizon)
    res = ilqr(
        _linear(A, B),
        QuadraticCost(Q, R, Qf, S=S),
        x0,
        np.zeros((horizon, 2)),
        u_lower=None,
        u_upper=None,
        tolerance=0.0,
        tol_grad=1e-10,
    )
    assert res.converged and res.reason == ILQR_MODULE.REASON_GRADIENT
    np.testing.assert_allclose(res.u, u_ref, rtol=0, atol=1e-8)
    assert np.all(np.diff(res.cost_history) <= 0)


def _batch_lsq(A, B, Q, R, Qf, x0, x_target, horizon, lower, upper):
    """Constrained LQ tracking as one bounded least-squares problem, solved by BVLS.

    With x = Phi x0 + Gamma u stacked over the horizon, the cost is 0.5 ||M u - b||^2.
    Returns the optimal u (N, m) and (M, b) for the exact gradient M'(M u - b).
    """
    n, m = B.shape
    Phi = np.vstack([np.linalg.matrix_power(A, k) for k in range(horizon + 1)])
    Gamma = np.zeros(((horizon + 1) * n, horizon * m))
    for k in range(1, horizon + 1):
        for j in range(k):
            Gamma[k * n : (k + 1) * n, j * m : (j + 1) * m] = (
                np.linalg.matrix_power(A, k - 1 - j) @ B
            )
    weights = [np.linalg.cholesky(Q).T] * horizon + [np.linalg.cholesky(Qf).T]
    W = np.zeros(((horizon + 1) * n, (horizon + 1) * n))
    for k, w in enumerate(weights):
        W[k * n : (k + 1) * n, k * n : (k + 1) * n] = w
    Wr = np.kron(np.eye(horizon), np.linalg.cholesky(R).T)
    target = np.vstack([x_target] * horizon + [x_target]).ravel()
    M = np.vstack([W @ Gamma, Wr])
    b = np.concatenate([W @ (target - Phi @ x0), np.zeros(horizon * m)])
    sol = lsq_linear(M, b, bounds=(lower.ravel(), upper.ravel()), method="bvls", tol=1e-15)
    return sol.x.reshape(horizon, m), M, b


def test_tight_limits_are_respected_and_the_kkt_conditions_hold():
    # Cart (1 kg) on a frictionless rail, dt = 0.1 s, force limited to +-0.4 N (tight),
    # asked to move from rest at 0 m to rest at 1 m.
    dt, horizon = 0.1, 40
    A = np.array([[1.0, dt], [0.0, 1.0]])
    B = np.array([[0.5 * dt**2], [dt]])
    Q, R, Qf = np.diag([1.0, 0.1]), np.array([[0.01]]), np.diag([100.0, 10.0])
    target = np.array([1.0, 0.0])
    x0 = np.zeros(2)
    lower = np.full((horizon, 1), -0.4)
    upper = np.full((horizon, 1), 0.4)
    upper[25:] = 0.1  # time-varying limit as well
    cost = QuadraticCost(Q, R, Qf, x_ref=target, x_final_ref=target)
    res = ilqr(_linear(A, B), cost, x0, np.zeros((horizon, 1)), u_lower=lower, u_upper=upper)
    assert res.converged
    u = np.asarray(res.u)
    assert np.all(u >= lower) and np.all(u <= upper)  # every entry, no tolerance

    u_exact, M, b = _batch_lsq(A, B, Q, R, Qf, x0, target, horizon, lower, upper)
    at_bound = np.isclose(u_exact, lower, atol=1e-9) | np.isclose(u_exact, upper, atol=1e-9)
    assert 5 <= at_bound.sum() < horizon  # the limits really bind, but not everywhere
    np.testing.assert_allclose(u, u_exact, rtol=0, atol=1e-5)
    assert res.cost == pytest.approx(0.5 * np.sum((M @ u_exact.ravel() - b) ** 2), rel=1e-9)

    # KKT of the convex problem, with the gradient from the batch model (not from iLQR).
    grad = (M.T @ (M @ u.ravel() - b)).reshape(horizon, 1)
    scale = np.max(np.abs(grad))
    lo, hi = u <= lower, u >= upper
    free = ~(lo | hi)
    assert np.all(np.abs(grad[free]) <= 1e-6 * scale)
    assert np.all(grad[lo] >= -1e-6 * scale)  # multiplier of u >= lower is >= 0
    assert np.all(grad[hi] <= 1e-6 * scale)  # multiplier of u <= upper is >= 0
    assert np.sum(np.abs(grad[lo | hi]) > 1e-3 * scale) >= 3  # strictly active somewhere
    np.testing.assert_allclose(res.gradient, grad, rtol=0, atol=1e-9 * (1 + scale))


# --------------------------------------------------------------------------------------
# Nonlinear pendulum swing-up with a torque limit
# --------------------------------------------------------------------------------------

# Point mass 1 kg on a 1 m massless rod, viscous damping 0.1 N m s/rad, torque u (N m);
# the gravity torque peaks at 9.81 N m, so +-2.5 N m must pump energy over several swings.
MASS, LENGTH, DAMPING, GRAVITY = 1.0, 1.0, 0.1, 9.81
INERTIA = MASS * LENGTH**2
DT, HORIZON, TORQUE_MAX = 0.1, 50, 2.5
UPRIGHT = np.array([np.pi, 0.0])


def pendulum_f(x, u):
    return np.array(
        [x[1], (u[0] - DAMPING * x[1] - MASS * GRAVITY * LENGTH * np.sin(x[0])) / INERTIA]
    )


def pendulum_f_x(x, u):
    return np.array(
        [[0.0, 1.0], [-MASS * GRAVITY * LENGTH * np.cos(x[0]) / INERTIA, -DAMPING / INERTIA]]
    )


def pendulum_f_u(x, u):
    return np.array([[0.0], [1.0 / INERTIA]])


class EnergyAndEffortCost:
    """Custom (non-quadratic) cost through the protocol: torque effort, 1 - cos of the
    angle to upright, and a quadratic terminal cost on the upright state."""

    def __init__(self, effort=1.0, angle=0.2, final=(100.0, 10.0)):
        self.effort, self.angle = effort * DT, angle * DT
        self.Qf = np.diag(final)

    def running(self, x, u, k):
        return float(0.5 * self.effort * u @ u + self.angle * (1.0 + np.cos(x[0])))

    def running_expansion(self, x, u, k):
        hess = np.array([[-self.angle * np.cos(x[0]), 0.0], [0.0, 0.0]])
        return RunningCostExpansion(
            value=self.running(x, u, k),
            l_x=np.array([-self.angle * np.sin(x[0]), 0.0]),
            l_u=self.effort * u,
            # The angle term is not convex near the bottom: kept as is, the Q_uu
            # regularisation and the line search have to cope with it.
            l_xx=hess,
            l_uu=self.effort * np.eye(1),
            l_ux=np.zeros((1, 2)),
        )

    def final(self, x):
        d = x - UPRIGHT
        return float(0.5 * d @ self.Qf @ d)

    def final_expansion(self, x):
        d = x - UPRIGHT
        return FinalCostExpansion(value=self.final(x), l_x=self.Qf @ d, l_xx=self.Qf)


def _rk4_values_only(x, u):
    """Independent plain RK4 (no Jacobians) for the finite-difference gradient."""
    k1 = pendulum_f(x, u)
    k2 = pendulum_f(x + 0.5 * DT * k1, u)
    k3 = pendulum_f(x + 0.5 * DT * k2, u)
    k4 = pendulum_f(x + DT * k3, u)
    return x + DT / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


def _total_cost(cost, x0, u):
    x, total = np.array(x0, dtype=float), 0.0
    for k in range(u.shape[0]):
        total += cost.running(x, u[k], k)
        x = _rk4_values_only(x, u[k])
    return total + cost.final(x)


def _fd_gradient(cost, x0, u, h=1e-6):
    grad = np.zeros_like(u)
    for k in range(u.shape[0]):
        e = np.zeros_like(u)
        e[k, 0] = h
        grad[k, 0] = (_total_cost(cost, x0, u + e) - _total_cost(cost, x0, u - e)) / (2 * h)
    return grad


@pytest.fixture(scope="module")
def swing_up():
    step = rk4_discretize(pendulum_f, pendulum_f_x, pendulum_f_u, DT)
    cost = EnergyAndEffortCost()
    x0 = np.zeros(2)
    u0 = np.zeros((HORIZON, 1))
    opts = {"u_lower": -TORQUE_MAX, "u_upper": TORQUE_MAX}
    return (
        step,
        cost,
        x0,
        ilqr(step, cost, x0, u0, **opts),
        direct_shooting(step, cost, x0, u0, **opts),
    )


def test_pendulum_swing_up_agrees_with_direct_shooting(swing_up):
    _, _, _, res, shot = swing_up
    assert res.converged
    assert res.cost == pytest.approx(shot.cost, rel=1e-4)
    assert abs(res.x[-1, 0] - np.pi) < 0.2  # it did swing up
    u = np.asarray(res.u)
    assert np.all(u >= -TORQUE_MAX) and np.all(u <= TORQUE_MAX)
    clamped = np.abs(u) == TORQUE_MAX
    assert 0.2 < clamped.mean() < 0.95  # mixed active set: bang arcs and free arcs
    assert np.all(np.diff(res.cost_history) <= 0)


def test_pendulum_optimum_is_a_kkt_point(swing_up):
    _, cost, x0, res, _ = swing_up
    u = np.asarray(res.u)
    grad = _fd_gradient(cost, x0, u)
    np.testing.assert_allclose(res.gradient, grad, rtol=0, atol=1e-6 * np.max(np.abs(grad)))
    at_lower, at_upper = u <= -TORQUE_MAX, u >= TORQUE_MAX
    free = ~(at_lower | at_upper)
    scale = np.max(np.abs(grad))
    assert np.max(np.abs(grad[free])) < 1e-3 * scale
    assert np.all(grad[at_lower] > -1e-3 * scale)
    assert np.all(grad[at_upper] < 1e-3 * scale)


def test_result_is_consistent_and_frozen(swing_up):
    step, cost, x0, res, _ = swing_up
    assert res.x.shape == (HORIZON + 1, 2) and res.u.shape == (HORIZON, 1)
    assert res.gains.shape == (HORIZON, 1, 2)
    np.testing.assert_array_equal(res.x[0], x0)
    for k in range(HORIZON):  # the reported states are the rollout of the reported controls
        np.testing.assert_allclose(res.x[k + 1], step(res.x[k], res.u[k], k)[0], rtol=1e-14)
    assert res.cost == pytest.approx(_total_cost(cost, x0, np.asarray(res.u)), rel=1e-12)
    assert res.cost_history[-1] == res.cost
    assert res.wall_time > 0 and res.iterations >= 1
    assert res.gradient_norm < 1e-2
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.cost = 0.0
    with pytest.raises(ValueError):
        res.u[0, 0] = 0.0  # read-only array


def test_iteration_limit_is_reported():
    step = rk4_discretize(pendulum_f, pendulum_f_x, pendulum_f_u, DT)
    res = ilqr(
        step, EnergyAndEffortCost(), np.zeros(2), np.zeros((HORIZON, 1)),
        u_lower=-TORQUE_MAX, u_upper=TORQUE_MAX, max_iterations=2,
    )  # fmt: skip
    assert not res.converged
    assert res.reason == ILQR_MODULE.REASON_MAX_ITERATIONS
    assert res.iterations == 2
    assert res.cost < res.cost_history[0]


def test_all_controls_clamped_at_the_start_is_already_optimal():
    # A cart pushed hard towards a far target with a tiny force limit: the optimum is
    # full force throughout, which is the initial guess.
    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    B = np.array([[0.005], [0.1]])
    target = [100.0, 0.0]  # m, m/s
    Q = np.diag([1.0, 0.0])
    cost = QuadraticCost(Q, 1e-3 * np.eye(1), Q, x_ref=target, x_final_ref=target)
    u0 = np.full((20, 1), 0.01)
    res = ilqr(_linear(A, B), cost, [0.0, 0.0], u0, u_lower=-0.01, u_upper=0.01)
    assert res.converged and res.iterations == 0
    assert res.gradient_norm == 0.0
    np.testing.assert_array_equal(res.u, u0)


def test_regularisation_ceiling_is_reported():
    # A control cost concave in u makes Q_uu indefinite; with a low ceiling on mu the
    # solver must give up and say so.
    class Concave(QuadraticCost):
        def running_expansion(self, x, u, k):
            e = super().running_expansion(x, u, k)
            return dataclasses.replace(e, l_uu=-np.eye(1))

    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    B = np.array([[0.005], [0.1]])
    cost = Concave(np.eye(2), np.eye(1), np.eye(2))
    res = ilqr(
        _linear(A, B), cost, [1.0, 0.0], np.zeros((10, 1)),
        u_lower=None, u_upper=None, regularization_max=1e-3,
    )  # fmt: skip
    assert not res.converged
    assert res.reason == ILQR_MODULE.REASON_REGULARIZATION


# --------------------------------------------------------------------------------------
# Input validation
# --------------------------------------------------------------------------------------


def _ok_problem():
    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    B = np.array([[0.005], [0.1]])
    return {
        "dynamics": _linear(A, B),
        "cost": QuadraticCost(np.eye(2), np.eye(1), np.eye(2)),
        "x0": np.array([1.0, 0.0]),
        "u_init": np.zeros((10, 1)),
        "u_lower": -1.0,
        "u_upper": 1.0,
    }


@pytest.mark.parametrize(
    ("change", "name"),
    [
        ({"x0": np.array([np.nan, 0.0])}, "x0"),
        ({"x0": np.array([np.inf, 0.0])}, "x0"),
        ({"x0": np.zeros((2, 1))}, "x0"),
        ({"x0": ["a", "b"]}, "x0"),
        ({"x0": np.zeros(3)}, "dynamics"),
        ({"u_init": np.zeros(10)}, "u_init"),
        ({"u_init": np.full((10, 1), np.nan)}, "u_init"),
        ({"u_init": np.full((10, 1), 1.5)}, "u_init"),
        ({"u_init": np.zeros((10, 2))}, "dynamics"),
        ({"u_lower": 2.0}, "u_lower"),
        ({"u_lower": np.array([np.nan])}, "u_lower"),
        ({"u_upper": np.zeros((3, 1))}, "u_upper"),
        ({"cost": object()}, "cost"),
        ({"dynamics": lambda x, u, k: (np.zeros(3), np.eye(3), np.zeros((3, 1)))}, "dynamics"),
        ({"dynamics": lambda x, u, k: np.zeros(2)}, "dynamics"),
        ({"max_iterations": 0}, "max_iterations"),
        ({"max_iterations": 2.5}, "max_iterations"),
        ({"tolerance": -1.0}, "tolerance"),
        ({"tol_grad": np.nan}, "tol_grad"),
        ({"regularization_factor": 1.0}, "regularization_factor"),
        ({"alphas": [1.0, -0.5]}, "alphas"),
    ],
)
def test_bad_input_raises_value_error_naming_the_argument(change, name):
    problem = _ok_problem() | change
    with pytest.raises(ValueError, match=rf"\b{name}\b") as info:
        ilqr(**problem)
    assert "\n" not in str(info.value)


def test_error_message_carries_the_offending_value():
    problem = _ok_problem() | {"u_lower": np.array([0.5]), "u_upper": np.array([0.25])}
    with pytest.raises(ValueError, match=r"u_lower\[0, 0\]=0\.5 > u_upper\[0, 0\]=0\.25"):
        ilqr(**problem)
    u_init = np.zeros((10, 1))
    u_init[3, 0] = 7.0
    with pytest.raises(ValueError, match=r"u_init\[3, 0\]=7\.0"):
        ilqr(**(_ok_problem() | {"u_init": u_init}))


def test_unknown_or_positional_options_are_rejected():
    problem = _ok_problem()
    with pytest.raises(TypeError):
        ilqr(**problem, max_iter=10)
    with pytest.raises(TypeError):
        ilqr(problem["dynamics"], problem["cost"], problem["x0"], problem["u_init"], -1.0, 1.0)
