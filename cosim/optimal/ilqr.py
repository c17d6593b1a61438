"""Control-limited iterative LQR.

Iterative LQR (Li & Todorov, ICINCO 2004) for discrete-time problems

.. math::

    \\min_{u_0..u_{N-1}} \\; \\sum_{k=0}^{N-1} \\ell(x_k, u_k, k) + \\ell_f(x_N)
    \\quad \\text{s.t.} \\quad x_{k+1} = f(x_k, u_k, k), \\;
    \\underline u_k \\le u_k \\le \\overline u_k,

with the control limits handled as in Tassa, Mansard & Todorov (ICRA 2014): the
feedforward term of every backward-pass step is the solution of a box-constrained QP
(:func:`cosim.optimal.box_qp`) and the feedback gains act only on the controls that
QP leaves free.  Regularisation and line search follow Tassa's reference code.

The problem is described by two objects, whose contract is defined here once:

* ``dynamics(x, u, k) -> (x_next, f_x, f_u)`` (:class:`Dynamics`), the discrete step and
  its exact Jacobians, e.g. from :func:`cosim.optimal.rk4_discretize`;
* a cost obeying :class:`QuadraticizedCost`, which evaluates the running and final
  costs and returns their second-order expansions (:class:`RunningCostExpansion`,
  :class:`FinalCostExpansion`).  :class:`QuadraticCost` is a ready-made tracking cost.
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from cosim.errors import ParameterError
from cosim.optimal.boxqp import BoxQPStatus, box_qp

__all__ = [
    "Dynamics",
    "FinalCostExpansion",
    "ILQRResult",
    "QuadraticCost",
    "QuadraticizedCost",
    "RunningCostExpansion",
    "ilqr",
]

FloatArray = NDArray[np.float64]

# Termination reasons reported in ILQRResult.reason.
REASON_COST = "relative cost decrease below tolerance"
REASON_GRADIENT = "gradient norm below tol_grad"
REASON_MAX_ITERATIONS = "maximum iterations reached"
REASON_REGULARIZATION = "regularization exceeded regularization_max"


# ---------------------------------------------------------------------------------------
# Problem contract
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RunningCostExpansion:
    """Second-order expansion of the running cost ``l(x, u, k)`` about ``(x, u)``.

    Attributes
    ----------
    value : float
        ``l(x, u, k)``.
    l_x : ndarray, shape (n,)
        Gradient with respect to the state.
    l_u : ndarray, shape (m,)
        Gradient with respect to the control.
    l_xx : ndarray, shape (n, n)
        State Hessian.
    l_uu : ndarray, shape (m, m)
        Control Hessian; should be positive definite (regularisation covers the rest).
    l_ux : ndarray, shape (m, n)
        Mixed second derivative ``d^2 l / (du dx)``.
    """

    value: float
    l_x: FloatArray
    l_u: FloatArray
    l_xx: FloatArray
    l_uu: FloatArray
    l_ux: FloatArray


@dataclass(frozen=True)
class FinalCostExpansion:
    """Second-order expansion of the final cost ``l_f(x)`` about ``x``.

    Attributes
    ----------
    value : float
        ``l_f(x)``.
    l_x : ndarray, shape (n,)
        Gradient.
    l_xx : ndarray, shape (n, n)
        Hessian.
    """

    value: float
    l_x: FloatArray
    l_xx: FloatArray


@runtime_checkable
class QuadraticizedCost(Protocol):
    """Cost contract of :func:`ilqr` and :func:`cosim.optimal.direct_shooting`.

    The total cost of a trajectory is ``sum_k running(x_k, u_k, k) + final(x_N)``.
    The expansions must be exact derivatives of the values (the solvers' optimality
    rests on ``l_x`` and ``l_u``; the Hessians only shape the steps).
    """

    def running(self, x: FloatArray, u: FloatArray, k: int) -> float:
        """Running cost ``l(x, u, k)`` at step ``k`` (0 <= k < N)."""
        ...

    def running_expansion(self, x: FloatArray, u: FloatArray, k: int) -> RunningCostExpansion:
        """Value and derivatives of the running cost at step ``k``."""
        ...

    def final(self, x: FloatArray) -> float:
        """Final cost ``l_f(x_N)``."""
        ...

    def final_expansion(self, x: FloatArray) -> FinalCostExpansion:
        """Value and derivatives of the final cost."""
        ...


class Dynamics(Protocol):
    """Discrete-time dynamics contract: ``x_next, f_x, f_u = dynamics(x, u, k)``.

    ``x`` has shape (n,), ``u`` shape (m,); the returns have shapes (n,), (n, n) and
    (n, m), the Jacobians being exact derivatives of ``x_next``.
    """

    def __call__(
        self, x: FloatArray, u: FloatArray, k: int
    ) -> tuple[FloatArray, FloatArray, FloatArray]: ...


class QuadraticCost:
    """Quadratic tracking cost obeying :class:`QuadraticizedCost`.

    ``l(x, u, k) = 0.5 dx'Q dx + 0.5 du'R du + du'S dx`` with ``dx = x - x_ref[k]``,
    ``du = u - u_ref[k]``, and ``l_f(x) = 0.5 (x - x_final_ref)' Q_final (x - x_final_ref)``.

    Parameters
    ----------
    Q : array_like, shape (n, n)
        State weight (symmetric).
    R : array_like, shape (m, m)
        Control weight (symmetric positive definite).
    Q_final : array_like, shape (n, n)
        Final-state weight (symmetric).
    S : array_like, shape (m, n), optional
        Cross weight; zero by default.
    x_ref : array_like, shape (n,) or (N, n), optional
        State reference, constant or per step; zero by default.
    u_ref : array_like, shape (m,) or (N, m), optional
        Control reference, constant or per step; zero by default.
    x_final_ref : array_like, shape (n,), optional
        Final-state reference; zero by default.
    """

    def __init__(
        self,
        Q: ArrayLike,
        R: ArrayLike,
        Q_final: ArrayLike,
        *,
        S: ArrayLike | None = None,
        x_ref: ArrayLike | None = None,
        u_ref: ArrayLike | None = None,
        x_final_ref: ArrayLike | None = None,
    ) -> None:
        self.Q = np.atleast_2d(np.asarray(Q, dtype=float))
        self.R = np.atleast_2d(np.asarray(R, dtype=float))
        self.Q_final = np.atleast_2d(np.asarray(Q_final, dtype=float))
        n, m = self.Q.shape[0], self.R.shape[0]
        for name, mat, shape in (
            ("Q", self.Q, (n, n)),
            ("R", self.R, (m, m)),
            ("Q_final", self.Q_final, (n, n)),
        ):
            if mat.shape != shape or not np.all(np.isfinite(mat)):
                raise ParameterError(
                    f"{name} must be a finite {shape} array, got shape {mat.shape}"
                )
        self.S = np.zeros((m, n)) if S is None else np.asarray(S, dtype=float)
        if self.S.shape != (m, n):
            raise ParameterError(f"S must have shape {(m, n)}, got {self.S.shape}")
        self.x_ref = np.zeros(n) if x_ref is None else np.asarray(x_ref, dtype=float)
        self.u_ref = np.zeros(m) if u_ref is None else np.asarray(u_ref, dtype=float)
        self.x_final_ref = (
            np.zeros(n) if x_final_ref is None else np.asarray(x_final_ref, dtype=float)
        )
        if self.x_ref.shape[-1:] != (n,) or self.x_ref.ndim > 2:
            raise ParameterError(
                f"x_ref must have shape ({n},) or (N, {n}), got {self.x_ref.shape}"
            )
        if self.u_ref.shape[-1:] != (m,) or self.u_ref.ndim > 2:
            raise ParameterError(
                f"u_ref must have shape ({m},) or (N, {m}), got {self.u_ref.shape}"
            )
        if self.x_final_ref.shape != (n,):
            raise ParameterError(
                f"x_final_ref must have shape ({n},), got {self.x_final_ref.shape}"
            )

    def _deviations(self, x: FloatArray, u: FloatArray, k: int) -> tuple[FloatArray, FloatArray]:
        x_ref = self.x_ref[k] if self.x_ref.ndim == 2 else self.x_ref
        u_ref = self.u_ref[k] if self.u_ref.ndim == 2 else self.u_ref
        return x - x_ref, u - u_ref

    def running(self, x: FloatArray, u: FloatArray, k: int) -> float:
        """Running cost at step ``k``."""
        dx, du = self._deviations(x, u, k)
        return float(0.5 * dx @ self.Q @ dx + 0.5 * du @ self.R @ du + du @ self.S @ dx)

    def running_expansion(self, x: FloatArray, u: FloatArray, k: int) -> RunningCostExpansion:
        """Exact expansion of the running cost at step ``k``."""
        dx, du = self._deviations(x, u, k)
        return RunningCostExpansion(
            value=float(0.5 * dx @ self.Q @ dx + 0.5 * du @ self.R @ du + du @ self.S @ dx),
            l_x=self.Q @ dx + self.S.T @ du,
            l_u=self.R @ du + self.S @ dx,
            l_xx=self.Q,
            l_uu=self.R,
            l_ux=self.S,
        )

    def final(self, x: FloatArray) -> float:
        """Final cost."""
        dx = x - self.x_final_ref
        return float(0.5 * dx @ self.Q_final @ dx)

    def final_expansion(self, x: FloatArray) -> FinalCostExpansion:
        """Exact expansion of the final cost."""
        dx = x - self.x_final_ref
        return FinalCostExpansion(
            value=float(0.5 * dx @ self.Q_final @ dx), l_x=self.Q_final @ dx, l_xx=self.Q_final
        )


@dataclass(frozen=True)
class ILQRResult:
    """Outcome of :func:`ilqr`; all arrays are read-only.

    Attributes
    ----------
    x : ndarray, shape (N + 1, n)
        Optimised state trajectory, ``x[0] == x0``.
    u : ndarray, shape (N, m)
        Optimised controls, inside the limits entry by entry.
    cost : float
        Total cost of ``(x, u)``.
    iterations : int
        Outer iterations performed (backward passes that completed).
    converged : bool
        ``True`` if a tolerance criterion (cost or gradient) stopped the solver.
    reason : str
        Which criterion stopped it.
    cost_history : ndarray, shape (accepted steps + 1,)
        Cost of the initial rollout then after each accepted step (non-increasing).
    gradient : ndarray, shape (N, m)
        Exact gradient ``dJ/du`` of the total cost at ``u`` (adjoint sweep).
    gradient_norm : float
        First-order optimality measure ``max |clip(u - gradient, u_lower, u_upper) - u|``
        (the projected gradient of L-BFGS-B): zero exactly at a KKT point of the
        control-limited problem, whatever the regularisation.
    regularization : float
        Final Levenberg-Marquardt parameter ``mu`` added to ``Q_uu``.
    wall_time : float
        Solver wall-clock time (s).
    gains : ndarray, shape (N, m, n)
        Feedback gains ``K`` of the last completed backward pass (``du = K dx``); rows of
        controls clamped at a limit are zero.  They belong to the returned trajectory
        when ``reason`` is the gradient criterion, else to the one before the last step.
    """

    x: FloatArray
    u: FloatArray
    cost: float
    iterations: int
    converged: bool
    reason: str
    cost_history: FloatArray
    gradient: FloatArray
    gradient_norm: float
    regularization: float
    wall_time: float
    gains: FloatArray


# ---------------------------------------------------------------------------------------
# Input validation (shared with direct_shooting)
# ---------------------------------------------------------------------------------------


def _fmt(a: ArrayLike) -> str:
    """One-line rendering of a value for an error message."""
    arr = np.asarray(a)
    if arr.ndim == 0:
        return repr(arr.item())
    text = np.array2string(arr, separator=", ", threshold=8, max_line_width=10**6)
    return " ".join(text.split())


def _as_float_array(value: ArrayLike, name: str) -> FloatArray:
    """``np.asarray(value, float)`` with a one-line error naming the argument."""
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(
            f"{name} must be a numeric array, got {' '.join(repr(value).split())[:200]}"
        ) from None


def _validate_problem(
    x0: ArrayLike, u_init: ArrayLike, u_lower: ArrayLike | None, u_upper: ArrayLike | None
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Check and convert ``x0``, ``u_init`` and the limits; limits broadcast to (N, m)."""
    x0_arr = _as_float_array(x0, "x0")
    if x0_arr.ndim != 1 or x0_arr.size == 0:
        raise ParameterError(
            f"x0 must be a non-empty 1-D array of shape (n,), got shape {x0_arr.shape}"
        )
    if not np.all(np.isfinite(x0_arr)):
        raise ParameterError(f"x0 must be finite, got x0={_fmt(x0_arr)}")
    u_arr = _as_float_array(u_init, "u_init")
    if u_arr.ndim != 2 or u_arr.shape[0] == 0 or u_arr.shape[1] == 0:
        raise ParameterError(f"u_init must be a 2-D array of shape (N, m), got shape {u_arr.shape}")
    if not np.all(np.isfinite(u_arr)):
        bad = tuple(int(i) for i in np.argwhere(~np.isfinite(u_arr))[0])
        raise ParameterError(
            f"u_init must be finite, got u_init[{bad[0]}, {bad[1]}]={float(u_arr[bad])!r}"
        )
    horizon, m = u_arr.shape

    limits = []
    for name, value, default in (("u_lower", u_lower, -np.inf), ("u_upper", u_upper, np.inf)):
        arr = _as_float_array(default if value is None else value, name)
        try:
            arr = np.broadcast_to(arr, (horizon, m)).copy()
        except ValueError:
            raise ParameterError(
                f"{name} must be a scalar or have shape ({m},) or ({horizon}, {m}), "
                f"got shape {arr.shape}"
            ) from None
        if np.any(np.isnan(arr)):
            raise ParameterError(f"{name} must not contain NaN, got {name}={_fmt(arr)}")
        limits.append(arr)
    lower, upper = limits
    if np.any(lower > upper):
        k, i = (int(j) for j in np.argwhere(lower > upper)[0])
        raise ParameterError(
            f"u_lower must be <= u_upper, got u_lower[{k}, {i}]={float(lower[k, i])!r} > "
            f"u_upper[{k}, {i}]={float(upper[k, i])!r}"
        )
    outside = (u_arr < lower) | (u_arr > upper)
    if np.any(outside):
        k, i = (int(j) for j in np.argwhere(outside)[0])
        raise ParameterError(
            f"u_init must lie within [u_lower, u_upper], got "
            f"u_init[{k}, {i}]={float(u_arr[k, i])!r} "
            f"outside [{float(lower[k, i])!r}, {float(upper[k, i])!r}]"
        )
    return x0_arr, u_arr, lower, upper


def _first_step(
    dynamics: Dynamics, x: FloatArray, u: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """First dynamics call, checked, so that a mismatch surfaces with a clear message."""
    n, m = x.shape[0], u.shape[0]
    try:
        out = dynamics(x, u, 0)
    except (ValueError, TypeError, IndexError) as err:
        # Typically x0 or u_init of a size the model does not expect.
        detail = " ".join(str(err).split())
        raise ParameterError(
            f"dynamics failed on x0 of shape {x.shape} and u_init[0] of shape {u.shape}: "
            f"{type(err).__name__}: {detail}"
        ) from err
    try:
        x_next, f_x, f_u = out  # type: ignore[misc]
    except (TypeError, ValueError):
        raise ParameterError(
            f"dynamics must return a tuple (x_next, f_x, f_u), got {type(out).__name__}"
        ) from None
    x_next, f_x, f_u = (np.asarray(a, dtype=float) for a in (x_next, f_x, f_u))
    for name, arr, shape in (("x_next", x_next, (n,)), ("f_x", f_x, (n, n)), ("f_u", f_u, (n, m))):
        if arr.shape != shape:
            raise ParameterError(f"dynamics must return {name} of shape {shape}, got {arr.shape}")
    return x_next, f_x, f_u


def _check_expansion(exp: RunningCostExpansion | FinalCostExpansion, n: int, m: int) -> None:
    """Validate the shapes of a cost expansion (done once per solve)."""
    if isinstance(exp, RunningCostExpansion):
        shapes = {"l_x": (n,), "l_u": (m,), "l_xx": (n, n), "l_uu": (m, m), "l_ux": (m, n)}
        where = "cost.running_expansion"
    else:
        shapes = {"l_x": (n,), "l_xx": (n, n)}
        where = "cost.final_expansion"
    for name, shape in shapes.items():
        got = np.shape(getattr(exp, name))
        if got != shape:
            raise ParameterError(f"{where} must return {name} of shape {shape}, got {got}")


def _check_cost(cost: object) -> None:
    if not isinstance(cost, QuadraticizedCost):
        raise ParameterError(
            "cost must provide running, running_expansion, final and final_expansion "
            f"(QuadraticizedCost), got {type(cost).__name__}"
        )


# ---------------------------------------------------------------------------------------
# Solver
# ---------------------------------------------------------------------------------------


@dataclass
class _Trajectory:
    x: FloatArray  # (N+1, n)
    u: FloatArray  # (N, m)
    f_x: FloatArray  # (N, n, n)
    f_u: FloatArray  # (N, n, m)
    cost: float


def _rollout(
    dynamics: Dynamics,
    cost: QuadraticizedCost,
    x0: FloatArray,
    u_nominal: FloatArray,
    lower: FloatArray,
    upper: FloatArray,
    reference: _Trajectory | None = None,
    gains: FloatArray | None = None,
    feedforward: FloatArray | None = None,
    alpha: float = 1.0,
) -> _Trajectory:
    """Simulate forward; with a reference, apply ``u = u_ref + alpha k + K (x - x_ref)``.

    A non-finite state or cost ends the rollout with ``cost = inf`` (step rejected).
    """
    horizon, m = u_nominal.shape
    n = x0.shape[0]
    x = np.empty((horizon + 1, n))
    u = np.empty((horizon, m))
    f_x = np.empty((horizon, n, n))
    f_u = np.empty((horizon, n, m))
    x[0] = x0
    total = 0.0
    for k in range(horizon):
        if reference is None:
            u[k] = u_nominal[k]
        else:
            du = alpha * feedforward[k] + gains[k] @ (x[k] - reference.x[k])
            # Clamping keeps the controls feasible even where the linear policy is not.
            u[k] = np.clip(reference.u[k] + du, lower[k], upper[k])
        if reference is None and k == 0:
            x[1], f_x[0], f_u[0] = _first_step(dynamics, x[0], u[0])
        else:
            x[k + 1], f_x[k], f_u[k] = dynamics(x[k], u[k], k)
        total += cost.running(x[k], u[k], k)
        if not (np.all(np.isfinite(x[k + 1])) and np.isfinite(total)):
            return _Trajectory(x, u, f_x, f_u, np.inf)
    total += cost.final(x[horizon])
    return _Trajectory(x, u, f_x, f_u, float(total) if np.isfinite(total) else np.inf)


def _backward_pass(
    traj: _Trajectory,
    running: list[RunningCostExpansion],
    final: FinalCostExpansion,
    lower: FloatArray,
    upper: FloatArray,
    mu: float,
    feedforward_prev: FloatArray,
) -> tuple[bool, FloatArray, FloatArray, tuple[float, float]]:
    """Riccati-like sweep with the box QP for the feedforward term.

    Returns ``(ok, feedforward, gains, (dV1, dV2))``; ``ok`` is ``False`` when a
    regularised ``Q_uu`` block was not positive definite.
    """
    horizon, m = traj.u.shape
    n = traj.x.shape[1]
    feedforward = np.zeros((horizon, m))
    gains = np.zeros((horizon, m, n))
    dv1 = dv2 = 0.0
    v_x = final.l_x
    v_xx = final.l_xx
    eye = np.eye(m)
    for k in range(horizon - 1, -1, -1):
        e = running[k]
        fx, fu = traj.f_x[k], traj.f_u[k]
        q_x = e.l_x + fx.T @ v_x
        q_u = e.l_u + fu.T @ v_x
        vxx_fx = v_xx @ fx
        q_xx = e.l_xx + fx.T @ vxx_fx
        q_ux = e.l_ux + fu.T @ vxx_fx
        q_uu = e.l_uu + fu.T @ v_xx @ fu
        q_uu_reg = q_uu + mu * eye

        # Warm start from the neighbouring step's solution (Tassa's choice).
        warm = feedforward[k + 1] if k + 1 < horizon else feedforward_prev[k]
        qp = box_qp(q_uu_reg, q_u, lower[k] - traj.u[k], upper[k] - traj.u[k], warm)
        if qp.status == BoxQPStatus.HESSIAN_NOT_POSITIVE_DEFINITE:
            return False, feedforward, gains, (0.0, 0.0)
        l_k = qp.x
        free = ~qp.clamped
        K_k = np.zeros((m, n))
        if np.any(free):
            # Gains only on the free controls: clamped ones cannot respond to dx.
            K_k[free] = -scipy.linalg.cho_solve(
                (qp.cholesky_free, True), q_ux[free], check_finite=False
            )
        feedforward[k] = l_k
        gains[k] = K_k

        dv1 += float(l_k @ q_u)
        dv2 += float(0.5 * l_k @ q_uu @ l_k)
        v_x = q_x + K_k.T @ q_uu @ l_k + K_k.T @ q_u + q_ux.T @ l_k
        v_xx = q_xx + K_k.T @ q_uu @ K_k + K_k.T @ q_ux + q_ux.T @ K_k
        v_xx = 0.5 * (v_xx + v_xx.T)
    return True, feedforward, gains, (dv1, dv2)


def _expand(
    cost: QuadraticizedCost, traj: _Trajectory, check: bool
) -> tuple[list[RunningCostExpansion], FinalCostExpansion]:
    horizon, m = traj.u.shape
    n = traj.x.shape[1]
    running = [cost.running_expansion(traj.x[k], traj.u[k], k) for k in range(horizon)]
    final = cost.final_expansion(traj.x[horizon])
    if check:
        _check_expansion(running[0], n, m)
        _check_expansion(final, n, m)
    return running, final


def _adjoint_gradient(
    traj: _Trajectory, running: list[RunningCostExpansion], final: FinalCostExpansion
) -> FloatArray:
    """Exact ``dJ/du`` by the costate sweep ``p_k = l_x + f_x' p_{k+1}``, ``p_N = l_f,x``."""
    horizon, m = traj.u.shape
    grad = np.empty((horizon, m))
    p = np.asarray(final.l_x, dtype=float)
    for k in range(horizon - 1, -1, -1):
        grad[k] = running[k].l_u + traj.f_u[k].T @ p
        p = running[k].l_x + traj.f_x[k].T @ p
    return grad


def _projected_gradient_norm(
    u: FloatArray, grad: FloatArray, lower: FloatArray, upper: FloatArray
) -> float:
    """``max |clip(u - grad, lower, upper) - u|``: zero exactly at a KKT point."""
    return float(np.max(np.abs(np.clip(u - grad, lower, upper) - u)))


def _frozen(a: ArrayLike) -> FloatArray:
    arr = np.array(a, dtype=float)
    arr.flags.writeable = False
    return arr


def _checked_inputs(
    dynamics, cost, x0, u_init, u_lower, u_upper, max_iterations
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """The checks `ilqr` and `direct_shooting` share; ``x0, u_init, lower, upper`` as arrays."""
    x0_arr, u_arr, lower, upper = _validate_problem(x0, u_init, u_lower, u_upper)
    _check_cost(cost)
    if not callable(dynamics):
        raise ParameterError(f"dynamics must be callable, got {type(dynamics).__name__}")
    if isinstance(max_iterations, bool) or not isinstance(max_iterations, int | np.integer):
        raise ParameterError(f"max_iterations must be an int, got {max_iterations!r}")
    if max_iterations < 1:
        raise ParameterError(f"max_iterations must be >= 1, got {max_iterations!r}")
    return x0_arr, u_arr, lower, upper


def _checked_options(
    alphas,
    *,
    tolerance,
    tol_grad,
    regularization_init,
    regularization_min,
    regularization_max,
    regularization_factor,
    min_reduction_ratio,
) -> np.ndarray:
    """Check `ilqr`'s own options; return the line-search step sizes."""
    for name, value in (
        ("tolerance", tolerance),
        ("tol_grad", tol_grad),
        ("regularization_init", regularization_init),
        ("regularization_min", regularization_min),
        ("regularization_max", regularization_max),
    ):
        if not (np.isfinite(value) and value >= 0):
            raise ParameterError(f"{name} must be finite and >= 0, got {value!r}")
    if not (np.isfinite(regularization_factor) and regularization_factor > 1):
        raise ParameterError(f"regularization_factor must be > 1, got {regularization_factor!r}")
    if not np.isfinite(min_reduction_ratio):
        raise ParameterError(f"min_reduction_ratio must be finite, got {min_reduction_ratio!r}")
    alpha_list = (
        10.0 ** np.linspace(0.0, -3.0, 11) if alphas is None else np.asarray(alphas, dtype=float)
    )
    if alpha_list.ndim != 1 or alpha_list.size == 0 or np.any(~(alpha_list > 0)):
        raise ParameterError(
            f"alphas must be a non-empty 1-D array of positive steps, got {alphas!r}"
        )
    return alpha_list


class _Regularization:
    """The ``mu`` added to ``Q_uu`` and its increase/decrease schedule (factor ``> 1``)."""

    def __init__(self, mu: float, factor: float, minimum: float) -> None:
        self.mu, self.dmu, self.factor, self.minimum = mu, 1.0, factor, minimum

    def increase(self) -> float:
        self.dmu = max(self.dmu * self.factor, self.factor)
        self.mu = max(self.mu * self.dmu, self.minimum)
        return self.mu

    def decrease(self) -> float:
        self.dmu = min(self.dmu / self.factor, 1.0 / self.factor)
        mu = self.mu * self.dmu
        self.mu = mu if mu > self.minimum else 0.0
        return self.mu


def _expansion(cost, traj, lower, upper, *, check: bool):
    """Cost expansions along ``traj``, the adjoint gradient and its projected norm."""
    running, final = _expand(cost, traj, check=check)
    gradient = _adjoint_gradient(traj, running, final)
    return running, final, gradient, _projected_gradient_norm(traj.u, gradient, lower, upper)


def _regularized_backward_pass(traj, running, final, lower, upper, reg, feedforward, mu_max):
    """`_backward_pass`, raising ``reg.mu`` until it succeeds or ``mu`` exceeds ``mu_max``."""
    while True:
        ok, ff_new, gains_new, dv = _backward_pass(
            traj, running, final, lower, upper, reg.mu, feedforward
        )
        if ok or reg.increase() > mu_max:
            return ok, ff_new, gains_new, dv


def _line_search(rollout, current_cost, alphas, expected_terms, min_reduction_ratio):
    """The first ``rollout(alpha)`` whose actual / expected reduction exceeds the ratio."""
    dv1, dv2 = expected_terms
    for alpha in alphas:
        trial = rollout(alpha)
        actual = current_cost - trial.cost
        expected = -alpha * (dv1 + alpha * dv2)
        # A non-positive prediction (round-off near the optimum) falls back to the sign.
        ratio = actual / expected if expected > 0 else float(np.sign(actual))
        if ratio > min_reduction_ratio:
            return trial
    return None


@dataclass
class _Progress:
    """Where the iteration stands: the trajectory, its expansions, the gains, the record."""

    traj: _Trajectory
    running: list
    final: FinalCostExpansion
    gradient: FloatArray
    grad_norm: float
    feedforward: FloatArray
    gains: FloatArray
    history: list[float]
    iterations: int = 0
    converged: bool = False
    reason: str = REASON_MAX_ITERATIONS

    @classmethod
    def initial(cls, dynamics, cost, x0, u_init, lower, upper) -> _Progress:
        """The start from ``u_init``, with zero gains; refuses a non-finite rollout."""
        traj = _rollout(dynamics, cost, x0, u_init, lower, upper)
        if not np.isfinite(traj.cost):
            raise ParameterError("u_init gives a non-finite trajectory or cost from x0")
        expansion = _expansion(cost, traj, lower, upper, check=True)
        horizon, m = u_init.shape
        zeros = np.zeros((horizon, m)), np.zeros((horizon, m, x0.shape[0]))
        return cls(traj, *expansion, *zeros, history=[traj.cost])

    def result(self, regularization: float, wall_time: float) -> ILQRResult:
        """The solver's answer from here (``wall_time`` [s])."""
        return ILQRResult(
            x=_frozen(self.traj.x),
            u=_frozen(self.traj.u),
            cost=float(self.traj.cost),
            iterations=self.iterations,
            converged=self.converged,
            reason=self.reason,
            cost_history=_frozen(self.history),
            gradient=_frozen(self.gradient),
            gradient_norm=self.grad_norm,
            regularization=regularization,
            wall_time=wall_time,
            gains=_frozen(self.gains),
        )

    def accept(self, traj: _Trajectory, cost, lower: FloatArray, upper: FloatArray) -> None:
        """Move to the accepted trajectory ``traj`` and expand the cost along it."""
        self.traj = traj
        self.history.append(traj.cost)
        self.running, self.final, self.gradient, self.grad_norm = _expansion(
            cost, traj, lower, upper, check=False
        )


def _iterate(dynamics, cost, x0, bounds, state: _Progress, reg: _Regularization, options):
    """Run `ilqr`'s outer iterations from ``state`` until a stop; ``state`` records why.

    ``options``: max_iterations, tolerance, tol_grad, alphas, min_reduction_ratio and
    regularization_max, as `ilqr` takes them.
    """
    lower, upper = bounds
    mu_max = options["regularization_max"]
    for iteration in range(1, options["max_iterations"] + 1):
        # Backward pass, raising mu until every Q_uu block is positive definite.
        ok, ff_new, gains_new, expected_terms = _regularized_backward_pass(
            state.traj, state.running, state.final, lower, upper, reg, state.feedforward, mu_max
        )
        if not ok:
            state.reason = REASON_REGULARIZATION
            return
        state.iterations = iteration
        state.feedforward, state.gains = ff_new, gains_new

        # Backtracking line search on the feedforward step.
        traj = state.traj
        accepted = _line_search(
            functools.partial(
                _rollout, dynamics, cost, x0, traj.u, lower, upper, traj, state.gains, ff_new
            ),
            traj.cost,
            options["alphas"],
            expected_terms,
            options["min_reduction_ratio"],
        )
        if accepted is None:
            if reg.increase() > mu_max:
                state.reason = REASON_REGULARIZATION
                return
            continue

        reg.decrease()
        state.accept(accepted, cost, lower, upper)
        if state.grad_norm < options["tol_grad"]:
            state.converged, state.reason = True, REASON_GRADIENT
            return
        if traj.cost - accepted.cost < options["tolerance"] * abs(traj.cost):
            state.converged, state.reason = True, REASON_COST
            return


def ilqr(
    dynamics: Dynamics,
    cost: QuadraticizedCost,
    x0: ArrayLike,
    u_init: ArrayLike,
    *,
    u_lower: ArrayLike | None,
    u_upper: ArrayLike | None,
    max_iterations: int = 200,
    tolerance: float = 1e-7,
    tol_grad: float = 1e-6,
    alphas: ArrayLike | None = None,
    min_reduction_ratio: float = 0.0,
    regularization_init: float = 1.0,
    regularization_factor: float = 1.6,
    regularization_min: float = 1e-6,
    regularization_max: float = 1e10,
) -> ILQRResult:
    """Solve a control-limited discrete-time optimal-control problem by iLQR.

    Parameters
    ----------
    dynamics : Dynamics
        ``dynamics(x, u, k) -> (x_next, f_x, f_u)`` with exact Jacobians.
    cost : QuadraticizedCost
        Running and final costs with their expansions.
    x0 : array_like, shape (n,)
        Initial state (fixed).
    u_init : array_like, shape (N, m)
        Initial control sequence; must lie within the limits.  ``N`` is the horizon.
    u_lower, u_upper : array_like or None
        Control limits, scalar, shape (m,) or per step (N, m); ``None`` or +-inf means
        unbounded.
    max_iterations : int, optional
        Maximum number of outer iterations.
    tolerance : float, optional
        Stop when an accepted step lowers the cost by less than ``tolerance * |cost|``.
    tol_grad : float, optional
        Stop when the projected gradient (see :attr:`ILQRResult.gradient_norm`, in cost
        units per control unit) falls below this.
    alphas : array_like, optional
        Line-search step sizes tried in order; default ``10 ** linspace(0, -3, 11)``.
    min_reduction_ratio : float, optional
        A step is accepted when actual / expected cost reduction exceeds this.
    regularization_init : float, optional
        Initial ``mu`` added to ``Q_uu``; 0 gives pure Newton steps from the start.
    regularization_factor : float, optional
        Growth factor of the increase/decrease schedule.
    regularization_min : float, optional
        Below this ``mu`` is set to zero.
    regularization_max : float, optional
        The solver gives up when ``mu`` exceeds this.

    Returns
    -------
    ILQRResult
        Trajectory, cost, convergence record.

    Raises
    ------
    ParameterError
        (a ``ValueError``) On invalid input (shapes, non-finite values, inconsistent
        limits, ``u_init`` outside the limits, invalid options) or a non-finite initial
        rollout.
    """
    start = time.perf_counter()
    x0_arr, u_arr, lower, upper = _checked_inputs(
        dynamics, cost, x0, u_init, u_lower, u_upper, max_iterations
    )
    alpha_list = _checked_options(
        alphas,
        tolerance=tolerance,
        tol_grad=tol_grad,
        regularization_init=regularization_init,
        regularization_min=regularization_min,
        regularization_max=regularization_max,
        regularization_factor=regularization_factor,
        min_reduction_ratio=min_reduction_ratio,
    )

    state = _Progress.initial(dynamics, cost, x0_arr, u_arr, lower, upper)
    reg = _Regularization(
        float(regularization_init), float(regularization_factor), regularization_min
    )
    if state.grad_norm < tol_grad:
        # The initial guess may already be optimal (e.g. every control clamped).
        state.converged, state.reason = True, REASON_GRADIENT
    else:
        options = {
            "max_iterations": max_iterations,
            "tolerance": tolerance,
            "tol_grad": tol_grad,
            "alphas": alpha_list,
            "min_reduction_ratio": min_reduction_ratio,
            "regularization_max": regularization_max,
        }
        _iterate(dynamics, cost, x0_arr, (lower, upper), state, reg, options)
    return state.result(reg.mu, time.perf_counter() - start)
