"""RK4 discretisation with exact Jacobians, and a direct-shooting cross-check.

:func:`rk4_discretize` turns continuous dynamics ``dx/dt = f(x, u)`` into the discrete
step ``x_{k+1} = F(x_k, u_k)`` of the classical fourth-order Runge-Kutta method with
the control held constant over the step (zero-order hold), together with the exact
Jacobians of ``F`` obtained by differentiating the four stages (chain rule), so they
are consistent with the discrete map to round-off, not just to ``O(dt^4)``.

:func:`direct_shooting` optimises the same control sequence with L-BFGS-B, the
gradient coming from the adjoint (a backward sweep through the same discrete
Jacobians).  It shares nothing with iLQR's backward pass, which makes it an independent
check of iLQR optima.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.optimize
from numpy.typing import ArrayLike, NDArray

from cosim.errors import ParameterError
from cosim.optimal.ilqr import (
    Dynamics,
    QuadraticizedCost,
    _checked_inputs,
    _first_step,
    _frozen,
    _projected_gradient_norm,
)

__all__ = ["ShootingResult", "direct_shooting", "rk4_discretize"]

FloatArray = NDArray[np.float64]
ContinuousField = Callable[[FloatArray, FloatArray], ArrayLike]


def rk4_discretize(
    f: ContinuousField,
    f_x: ContinuousField,
    f_u: ContinuousField,
    dt: float,
) -> Dynamics:
    """Discretise ``dx/dt = f(x, u)`` by one RK4 step of length ``dt`` per stage.

    Parameters
    ----------
    f : callable
        ``f(x, u) -> dx/dt``, shape (n,), in state units per second.
    f_x : callable
        ``f_x(x, u) -> df/dx``, shape (n, n) (exact Jacobian).
    f_u : callable
        ``f_u(x, u) -> df/du``, shape (n, m) (exact Jacobian).
    dt : float
        Step length (s), > 0.

    Returns
    -------
    Dynamics
        ``step(x, u, k) -> (x_next, F_x, F_u)``; ``k`` is ignored (time-invariant),
        ``u`` is held constant over the step.

    Raises
    ------
    ParameterError
        (a ``ValueError``) If ``dt`` is not a positive finite number or a callable is
        missing.
    """
    for name, fn in (("f", f), ("f_x", f_x), ("f_u", f_u)):
        if not callable(fn):
            raise ParameterError(f"{name} must be callable, got {type(fn).__name__}")
    if isinstance(dt, bool) or not np.isfinite(dt) or dt <= 0:
        raise ParameterError(f"dt must be a positive finite time step (s), got dt={dt!r}")
    h = float(dt)

    def step(x: FloatArray, u: FloatArray, k: int = 0) -> tuple[FloatArray, FloatArray, FloatArray]:
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        eye = np.eye(x.shape[0])
        # Stage k_i = f(x + c_i h k_{i-1}, u); its total derivatives follow by the chain
        # rule: dk_i/dx = f_x(.)(I + c_i h dk_{i-1}/dx), dk_i/du = f_x(.) c_i h dk_{i-1}/du
        # + f_u(.).
        k1 = np.asarray(f(x, u), dtype=float)
        a1 = np.asarray(f_x(x, u), dtype=float)
        b1 = np.asarray(f_u(x, u), dtype=float)

        x2 = x + 0.5 * h * k1
        k2 = np.asarray(f(x2, u), dtype=float)
        j2 = np.asarray(f_x(x2, u), dtype=float)
        a2 = j2 @ (eye + 0.5 * h * a1)
        b2 = 0.5 * h * (j2 @ b1) + np.asarray(f_u(x2, u), dtype=float)

        x3 = x + 0.5 * h * k2
        k3 = np.asarray(f(x3, u), dtype=float)
        j3 = np.asarray(f_x(x3, u), dtype=float)
        a3 = j3 @ (eye + 0.5 * h * a2)
        b3 = 0.5 * h * (j3 @ b2) + np.asarray(f_u(x3, u), dtype=float)

        x4 = x + h * k3
        k4 = np.asarray(f(x4, u), dtype=float)
        j4 = np.asarray(f_x(x4, u), dtype=float)
        a4 = j4 @ (eye + h * a3)
        b4 = h * (j4 @ b3) + np.asarray(f_u(x4, u), dtype=float)

        x_next = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        jac_x = eye + (h / 6.0) * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        jac_u = (h / 6.0) * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
        return x_next, jac_x, jac_u

    step.dt = h  # type: ignore[attr-defined]
    return step


@dataclass(frozen=True)
class ShootingResult:
    """Outcome of :func:`direct_shooting`; all arrays are read-only.

    Attributes
    ----------
    x : ndarray, shape (N + 1, n)
        State trajectory of the optimised controls.
    u : ndarray, shape (N, m)
        Optimised controls (inside the limits).
    cost : float
        Total cost.
    gradient : ndarray, shape (N, m)
        Adjoint gradient ``dJ/du`` at ``u``.
    projected_gradient_norm : float
        ``max |clip(u - gradient, u_lower, u_upper) - u|``, the measure of
        :attr:`cosim.optimal.ILQRResult.gradient_norm` (0 at a KKT point).
    iterations : int
        L-BFGS-B iterations.
    function_evaluations : int
        Cost-and-gradient evaluations.
    converged : bool
        L-BFGS-B's success flag.
    message : str
        L-BFGS-B's message.
    wall_time : float
        Wall-clock time (s).
    """

    x: FloatArray
    u: FloatArray
    cost: float
    gradient: FloatArray
    projected_gradient_norm: float
    iterations: int
    function_evaluations: int
    converged: bool
    message: str
    wall_time: float


def _cost_and_gradient(
    dynamics: Dynamics, cost: QuadraticizedCost, x0: FloatArray, u: FloatArray
) -> tuple[float, FloatArray, FloatArray]:
    """Total cost, adjoint gradient dJ/du (N, m) and trajectory (N+1, n)."""
    horizon, m = u.shape
    n = x0.shape[0]
    x = np.empty((horizon + 1, n))
    f_x = np.empty((horizon, n, n))
    f_u = np.empty((horizon, n, m))
    x[0] = x0
    total = 0.0
    for k in range(horizon):
        x[k + 1], f_x[k], f_u[k] = dynamics(x[k], u[k], k)
        if not np.all(np.isfinite(x[k + 1])):
            return np.inf, np.zeros((horizon, m)), x
    final = cost.final_expansion(x[horizon])
    total = final.value
    # Costate p_k = dJ/dx_k: p_N = l_f,x; p_k = l_x + F_x' p_{k+1}; dJ/du_k = l_u + F_u' p_{k+1}.
    p = np.asarray(final.l_x, dtype=float)
    grad = np.empty((horizon, m))
    for k in range(horizon - 1, -1, -1):
        e = cost.running_expansion(x[k], u[k], k)
        total += e.value
        grad[k] = e.l_u + f_u[k].T @ p
        p = e.l_x + f_x[k].T @ p
    return float(total), grad, x


def direct_shooting(
    dynamics: Dynamics,
    cost: QuadraticizedCost,
    x0: ArrayLike,
    u_init: ArrayLike,
    *,
    u_lower: ArrayLike | None,
    u_upper: ArrayLike | None,
    max_iterations: int = 5000,
    ftol: float = 1e-15,
    gtol: float = 1e-10,
    memory: int = 10,
) -> ShootingResult:
    """Minimise the same problem as :func:`ilqr` by single shooting with L-BFGS-B.

    Parameters
    ----------
    dynamics, cost, x0, u_init, u_lower, u_upper
        As for :func:`cosim.optimal.ilqr`.
    max_iterations : int, optional
        L-BFGS-B iteration limit.
    ftol, gtol : float, optional
        L-BFGS-B relative-cost and projected-gradient tolerances.
    memory : int, optional
        Number of L-BFGS correction pairs.

    Returns
    -------
    ShootingResult
        Optimised controls and trajectory with the adjoint gradient.

    Raises
    ------
    ParameterError
        (a ``ValueError``) On invalid input (same checks as :func:`cosim.optimal.ilqr`)
        or a non-finite initial rollout.
    """
    start = time.perf_counter()
    x0_arr, u_arr, lower, upper = _checked_inputs(
        dynamics, cost, x0, u_init, u_lower, u_upper, max_iterations
    )
    horizon, m = u_arr.shape
    _first_step(dynamics, x0_arr, u_arr[0])
    initial_cost, _, _ = _cost_and_gradient(dynamics, cost, x0_arr, u_arr)
    if not np.isfinite(initial_cost):
        raise ParameterError("u_init gives a non-finite trajectory or cost from x0")

    def fun(z: FloatArray) -> tuple[float, FloatArray]:
        value, grad, _ = _cost_and_gradient(dynamics, cost, x0_arr, z.reshape(horizon, m))
        return value, grad.ravel()

    res = scipy.optimize.minimize(
        fun,
        u_arr.ravel(),
        jac=True,
        method="L-BFGS-B",
        bounds=scipy.optimize.Bounds(lower.ravel(), upper.ravel()),
        options={"maxiter": max_iterations, "ftol": ftol, "gtol": gtol, "maxcor": memory},
    )
    # L-BFGS-B may return points a hair outside the box; the limits are hard.
    u_opt = np.clip(res.x.reshape(horizon, m), lower, upper)
    value, grad, x = _cost_and_gradient(dynamics, cost, x0_arr, u_opt)
    return ShootingResult(
        x=_frozen(x),
        u=_frozen(u_opt),
        cost=value,
        gradient=_frozen(grad),
        projected_gradient_norm=_projected_gradient_norm(u_opt, grad, lower, upper),
        iterations=int(res.nit),
        function_evaluations=int(res.nfev),
        converged=bool(res.success),
        message=str(res.message),
        wall_time=time.perf_counter() - start,
    )
