"""RK4 discretisation and direct shooting.

Oracles: central finite differences of the discrete map, the exact Taylor form of RK4
on linear systems, its fifth-order local error, and the discrete Riccati solution.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg

from cosim.optimal import QuadraticCost, direct_shooting, rk4_discretize

# Damped pendulum: mass 1.2 kg, length 0.8 m, viscous damping 0.15 N m s/rad, torque u (N m).
MASS, LENGTH, DAMPING, GRAVITY = 1.2, 0.8, 0.15, 9.81
INERTIA = MASS * LENGTH**2


def pendulum_f(x, u):
    theta, omega = x
    return np.array(
        [omega, (u[0] - DAMPING * omega - MASS * GRAVITY * LENGTH * np.sin(theta)) / INERTIA]
    )


def pendulum_f_x(x, u):
    theta, _ = x
    return np.array(
        [[0.0, 1.0], [-MASS * GRAVITY * LENGTH * np.cos(theta) / INERTIA, -DAMPING / INERTIA]]
    )


def pendulum_f_u(x, u):
    return np.array([[0.0], [1.0 / INERTIA]])


def test_rk4_jacobians_match_central_differences_on_a_pendulum():
    step = rk4_discretize(pendulum_f, pendulum_f_x, pendulum_f_u, dt=0.05)
    rng = np.random.default_rng(42)
    h = 1e-6
    for _ in range(20):
        x = rng.uniform([-np.pi, -6.0], [np.pi, 6.0])
        u = rng.uniform(-3.0, 3.0, size=1)
        _, jac_x, jac_u = step(x, u, 0)
        fd_x = np.column_stack(
            [(step(x + h * e, u, 0)[0] - step(x - h * e, u, 0)[0]) / (2 * h) for e in np.eye(2)]
        )
        fd_u = (step(x, u + h, 0)[0] - step(x, u - h, 0)[0])[:, None] / (2 * h)
        np.testing.assert_allclose(jac_x, fd_x, rtol=1e-6, atol=1e-6 * np.max(np.abs(fd_x)))
        np.testing.assert_allclose(jac_u, fd_u, rtol=1e-6, atol=1e-6 * np.max(np.abs(fd_u)))


def test_rk4_on_a_linear_system_is_the_fourth_order_taylor_polynomial():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(3, 3))
    B = rng.normal(size=(3, 2))
    dt = 0.07
    step = rk4_discretize(lambda x, u: A @ x + B @ u, lambda x, u: A, lambda x, u: B, dt)
    x = rng.normal(size=3)
    u = rng.normal(size=2)
    x_next, jac_x, jac_u = step(x, u, 0)
    # For dx/dt = Ax + Bu with u held, RK4 is exactly sum_{j<=4} (A dt)^j / j! on x and
    # sum_{j=1..4} A^(j-1) dt^j / j! on Bu.
    powers = [np.linalg.matrix_power(A, j) for j in range(5)]
    a_d = sum(powers[j] * dt**j / math.factorial(j) for j in range(5))
    b_d = sum(powers[j - 1] * dt**j / math.factorial(j) for j in range(1, 5)) @ B
    np.testing.assert_allclose(jac_x, a_d, rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(jac_u, b_d, rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(x_next, a_d @ x + b_d @ u, rtol=1e-13, atol=1e-14)


def test_rk4_local_error_is_fifth_order():
    # Harmonic oscillator (omega = 2 rad/s); the exact one-step map is expm(A dt).
    A = np.array([[0.0, 1.0], [-4.0, 0.0]])
    step = rk4_discretize(lambda x, u: A @ x, lambda x, u: A, lambda x, u: np.zeros((2, 1)), 0.1)
    half = rk4_discretize(lambda x, u: A @ x, lambda x, u: A, lambda x, u: np.zeros((2, 1)), 0.05)
    x = np.array([1.0, 0.0])
    u = np.zeros(1)
    err_full = np.linalg.norm(step(x, u, 0)[0] - scipy.linalg.expm(0.1 * A) @ x)
    err_half = np.linalg.norm(half(x, u, 0)[0] - scipy.linalg.expm(0.05 * A) @ x)
    assert err_full / err_half == pytest.approx(32.0, rel=0.05)


def test_direct_shooting_adjoint_gradient_matches_finite_differences():
    step = rk4_discretize(pendulum_f, pendulum_f_x, pendulum_f_u, dt=0.1)
    cost = QuadraticCost(
        np.diag([0.3, 0.05]), 0.2 * np.eye(1), np.diag([20.0, 2.0]), x_final_ref=[np.pi, 0.0]
    )
    rng = np.random.default_rng(1)
    u0 = rng.uniform(-1.0, 1.0, size=(15, 1))
    x0 = np.array([0.1, 0.0])
    # One L-BFGS-B iteration leaves a non-stationary point with a sizeable gradient.
    res = direct_shooting(step, cost, x0, u0, u_lower=-5.0, u_upper=5.0, max_iterations=1)

    def total_cost(u):
        x, total = x0.copy(), 0.0
        for k in range(u.shape[0]):
            total += cost.running(x, u[k], k)
            x = step(x, u[k], k)[0]
        return total + cost.final(x)

    u = np.array(res.u)
    assert total_cost(u) == pytest.approx(res.cost, rel=1e-13)
    h = 1e-6
    fd = np.zeros_like(u)
    for k in range(u.shape[0]):
        e = np.zeros_like(u)
        e[k, 0] = h
        fd[k, 0] = (total_cost(u + e) - total_cost(u - e)) / (2 * h)
    assert np.max(np.abs(fd)) > 1e-2
    np.testing.assert_allclose(res.gradient, fd, rtol=1e-6, atol=1e-7 * np.max(np.abs(fd)))


def test_direct_shooting_reproduces_the_riccati_solution():
    A = np.array([[1.0, 0.1], [0.0, 1.0]])  # double integrator, dt = 0.1 s
    B = np.array([[0.005], [0.1]])
    Q, R, Qf = np.diag([1.0, 0.1]), np.array([[0.01]]), np.diag([10.0, 1.0])
    horizon = 30
    P, gains = Qf, []
    for _ in range(horizon):
        K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        gains.append(K)
        P = Q + A.T @ P @ (A - B @ K)
    gains.reverse()
    x = np.array([1.0, -0.5])
    u_ref = []
    for K in gains:
        u_ref.append(-K @ x)
        x = A @ x + B @ u_ref[-1]
    res = direct_shooting(
        lambda x, u, k: (A @ x + B @ u, A, B),
        QuadraticCost(Q, R, Qf),
        [1.0, -0.5],
        np.zeros((horizon, 1)),
        u_lower=None,
        u_upper=None,
    )
    assert res.converged
    np.testing.assert_allclose(res.u, np.array(u_ref), atol=1e-6)
    assert res.projected_gradient_norm < 1e-6


@pytest.mark.parametrize(
    ("args", "name"),
    [
        ((pendulum_f, pendulum_f_x, pendulum_f_u, 0.0), "dt"),
        ((pendulum_f, pendulum_f_x, pendulum_f_u, -0.1), "dt"),
        ((pendulum_f, pendulum_f_x, pendulum_f_u, float("nan")), "dt"),
        ((None, pendulum_f_x, pendulum_f_u, 0.1), "f"),
        ((pendulum_f, 3.0, pendulum_f_u, 0.1), "f_x"),
    ],
)
def test_rk4_bad_input_raises_value_error_naming_the_argument(args, name):
    with pytest.raises(ValueError, match=rf"\b{name}\b") as info:
        rk4_discretize(*args)
    assert "\n" not in str(info.value)


def test_direct_shooting_bad_input_raises_value_error():
    step = rk4_discretize(pendulum_f, pendulum_f_x, pendulum_f_u, dt=0.1)
    cost = QuadraticCost(np.eye(2), np.eye(1), np.eye(2))
    with pytest.raises(ValueError, match="u_init"):
        direct_shooting(step, cost, [0.0, 0.0], np.full((5, 1), 2.0), u_lower=-1, u_upper=1)
    with pytest.raises(ValueError, match="x0"):
        direct_shooting(step, cost, [np.nan, 0.0], np.zeros((5, 1)), u_lower=-1, u_upper=1)
    with pytest.raises(TypeError):
        direct_shooting(step, cost, [0.0, 0.0], np.zeros((5, 1)), u_lower=-1, u_upper=1, tol=1)
