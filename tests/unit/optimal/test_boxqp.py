"""Box-constrained QP: oracles are active-set enumeration, scipy's BVLS and the KKT test."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from cosim.optimal import BoxQPStatus, box_qp


def _objective(H, g, x):
    return 0.5 * x @ H @ x + g @ x


def _enumerate_active_sets(H, g, lower, upper):
    """Exact minimiser: try every (lower, free, upper) assignment, keep the best feasible.

    The true minimiser is the face minimiser of its own active set, so it is among the
    candidates; every other feasible candidate has an objective at least as large.
    """
    n = g.size
    best_x, best_value = None, np.inf
    for pattern in itertools.product((-1, 0, 1), repeat=n):
        pattern = np.array(pattern)
        x = np.where(pattern < 0, lower, np.where(pattern > 0, upper, 0.0))
        free = pattern == 0
        if np.any(~np.isfinite(x[~free])):
            continue
        if np.any(free):
            rhs = -(g[free] + H[np.ix_(free, ~free)] @ x[~free])
            x[free] = np.linalg.solve(H[np.ix_(free, free)], rhs)
        if np.all(x >= lower - 1e-12) and np.all(x <= upper + 1e-12):
            value = _objective(H, g, x)
            if value < best_value:
                best_x, best_value = x, value
    return best_x


def _random_problem(rng, n):
    """H = A'A (positive definite), g = -A'b, so the QP is also a least-squares problem."""
    A = rng.normal(size=(n + 2, n))
    b = 3.0 * rng.normal(size=n + 2)
    lower = rng.uniform(-1.5, 0.0, n)
    upper = lower + rng.uniform(0.0, 2.0, n)
    return A, b, A.T @ A, -A.T @ b, lower, upper


def _assert_kkt(H, g, lower, upper, x, tol):
    grad = H @ x + g
    assert np.all(x >= lower) and np.all(x <= upper)
    at_lower = x <= lower
    at_upper = x >= upper
    interior = ~(at_lower | at_upper)
    scale = 1.0 + np.max(np.abs(g))
    assert np.all(np.abs(grad[interior]) <= tol * scale)
    # At a bound the multiplier must have the sign that holds x against it.
    assert np.all(grad[at_lower] >= -tol * scale)
    assert np.all(grad[at_upper] <= tol * scale)


def test_matches_enumeration_and_bvls_on_random_problems():
    rng = np.random.default_rng(20140531)
    worst_enum = worst_bvls = 0.0
    n_active = 0
    for _ in range(300):
        n = int(rng.integers(1, 6))
        A, b, H, g, lower, upper = _random_problem(rng, n)
        res = box_qp(H, g, lower, upper)
        assert res.success, res.status
        exact = _enumerate_active_sets(H, g, lower, upper)
        bvls = lsq_linear(A, b, bounds=(lower, upper), method="bvls", tol=1e-15).x
        worst_enum = max(worst_enum, np.max(np.abs(res.x - exact)))
        worst_bvls = max(worst_bvls, np.max(np.abs(res.x - bvls)))
        _assert_kkt(H, g, lower, upper, res.x, 1e-9)
        n_active += int(np.sum(res.clamped))
    assert worst_enum < 1e-9
    assert worst_bvls < 1e-8
    assert n_active > 100  # the sample really exercises the bounds


def test_clamped_mask_and_cholesky_factor():
    rng = np.random.default_rng(7)
    for _ in range(50):
        _, _, H, g, lower, upper = _random_problem(rng, 4)
        res = box_qp(H, g, lower, upper)
        grad = H @ res.x + g
        expected = ((res.x == lower) & (grad > 0)) | ((res.x == upper) & (grad < 0))
        np.testing.assert_array_equal(res.clamped, expected)
        np.testing.assert_array_equal(res.free, ~expected)
        free = res.free
        L = res.cholesky_free
        assert L.shape == (free.sum(), free.sum())
        if free.any():
            assert np.allclose(np.triu(L, 1), 0.0)
            np.testing.assert_allclose(L @ L.T, H[np.ix_(free, free)], rtol=1e-12, atol=1e-12)
        assert res.value == pytest.approx(_objective(H, g, res.x), rel=1e-12, abs=1e-12)


def test_infinite_bounds_return_the_newton_point():
    rng = np.random.default_rng(3)
    _, _, H, g, _, _ = _random_problem(rng, 5)
    res = box_qp(H, g, -np.inf, np.inf)
    assert res.status == BoxQPStatus.UNCONSTRAINED_NEWTON
    np.testing.assert_allclose(res.x, np.linalg.solve(H, -g), rtol=1e-12, atol=1e-12)
    assert not res.clamped.any()


def test_one_sided_bounds():
    rng = np.random.default_rng(11)
    for _ in range(50):
        A, b, H, g, lower, _ = _random_problem(rng, 3)
        upper = np.full(3, np.inf)
        res = box_qp(H, g, lower, upper)
        bvls = lsq_linear(A, b, bounds=(lower, upper), method="bvls", tol=1e-15).x
        np.testing.assert_allclose(res.x, bvls, atol=1e-8)
        _assert_kkt(H, g, lower, upper, res.x, 1e-9)


def test_warm_start_at_the_solution_stops_at_once():
    rng = np.random.default_rng(5)
    # Find a problem whose solution has a mixed active set.
    while True:
        _, _, H, g, lower, upper = _random_problem(rng, 5)
        cold = box_qp(H, g, lower, upper)
        if 0 < cold.clamped.sum() < 5 and cold.iterations >= 2:
            break
    warm = box_qp(H, g, lower, upper, cold.x)
    assert warm.iterations == 1
    assert warm.status == BoxQPStatus.SMALL_GRADIENT
    np.testing.assert_allclose(warm.x, cold.x, atol=1e-12)
    # A warm start outside the box is projected first.
    far = box_qp(H, g, lower, upper, cold.x + 100.0)
    np.testing.assert_allclose(far.x, cold.x, atol=1e-9)


def test_all_clamped():
    H = np.array([[2.0, 0.5], [0.5, 1.0]])
    g = np.array([-100.0, 100.0])  # pushes x0 up and x1 down, beyond both bounds
    res = box_qp(H, g, [-1.0, -1.0], [1.0, 1.0])
    assert res.status == BoxQPStatus.ALL_CLAMPED
    np.testing.assert_array_equal(res.x, [1.0, -1.0])
    assert res.clamped.all()
    assert res.cholesky_free.shape == (0, 0)


def test_indefinite_hessian_is_reported():
    H = np.array([[1.0, 0.0], [0.0, -1.0]])
    res = box_qp(H, np.array([0.1, 0.1]), [-1.0, -1.0], [1.0, 1.0])
    assert res.status == BoxQPStatus.HESSIAN_NOT_POSITIVE_DEFINITE
    assert not res.success
    assert np.all(res.x >= -1.0) and np.all(res.x <= 1.0)


def test_equal_bounds_fix_the_variable():
    H = np.array([[2.0, 1.0], [1.0, 2.0]])
    g = np.array([1.0, -3.0])
    res = box_qp(H, g, [0.25, -5.0], [0.25, 5.0])
    assert res.x[0] == 0.25
    # x1 minimises 0.5*2*x1^2 + (1*0.25 - 3) x1 with x0 fixed.
    assert res.x[1] == pytest.approx((3.0 - 0.25) / 2.0, rel=1e-12)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"H": np.eye(2), "g": np.zeros(2), "lower": [1.0, 0.0], "upper": [0.0, 1.0]}, "lower"),
        ({"H": np.eye(3), "g": np.zeros(2), "lower": -1.0, "upper": 1.0}, "H"),
        ({"H": np.eye(2), "g": np.zeros((2, 1)), "lower": -1.0, "upper": 1.0}, "g"),
        ({"H": np.eye(2), "g": [np.nan, 0.0], "lower": -1.0, "upper": 1.0}, "g"),
        ({"H": np.eye(2), "g": np.zeros(2), "lower": [np.nan, 0.0], "upper": 1.0}, "lower"),
        ({"H": np.eye(2), "g": np.zeros(2), "lower": -1.0, "upper": [1.0, 1.0, 1.0]}, "upper"),
        ({"H": [[1.0, np.inf], [0.0, 1.0]], "g": np.zeros(2), "lower": -1.0, "upper": 1.0}, "H"),
        (
            {"H": np.eye(2), "g": np.zeros(2), "lower": -1.0, "upper": 1.0, "x0": [0.0]},
            "x0",
        ),
    ],
)
def test_bad_input_raises_value_error_naming_the_argument(kwargs, name):
    with pytest.raises(ValueError, match=name) as info:
        box_qp(**kwargs)
    assert "\n" not in str(info.value)
