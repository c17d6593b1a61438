"""Box-constrained quadratic programme by projected Newton.

Solves

.. math::

    \\min_x \\; \\tfrac12 x^\\top H x + g^\\top x \\quad
    \\text{s.t.} \\quad \\ell \\le x \\le u

with the projected-Newton method of Tassa, Mansard & Todorov, "Control-limited
differential dynamic programming", ICRA 2014: at every iteration the variables split
into a *clamped* set (at a bound, with the gradient pushing outwards) and a *free* set;
a Newton step is taken on the free set only and projected back onto the box, with an
Armijo backtracking line search along the projected arc.  The Cholesky factor of the
free block of ``H`` is returned because iLQR reuses it for the feedback gains.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from cosim.errors import ParameterError

__all__ = ["BoxQPResult", "BoxQPStatus", "box_qp"]


class BoxQPStatus(enum.IntEnum):
    """Termination status of :func:`box_qp` (codes as in Tassa's reference code).

    Negative and zero values are failures; positive values mean ``x`` is usable.
    """

    HESSIAN_NOT_POSITIVE_DEFINITE = -1
    NO_DESCENT_DIRECTION = 0
    MAX_ITERATIONS = 1
    MAX_LINE_SEARCH = 2
    UNCONSTRAINED_NEWTON = 3
    SMALL_IMPROVEMENT = 4
    SMALL_GRADIENT = 5
    ALL_CLAMPED = 6


@dataclass(frozen=True)
class BoxQPResult:
    """Outcome of :func:`box_qp`.

    Attributes
    ----------
    x : ndarray, shape (n,)
        The minimiser found (always inside the box).
    clamped : ndarray of bool, shape (n,)
        ``True`` where the variable sits on a bound with the gradient pointing out of
        the box, i.e. the active set at the last iteration.
    cholesky_free : ndarray, shape (n_free, n_free)
        Lower-triangular ``L`` with ``L @ L.T == H[free][:, free]`` for
        ``free = ~clamped`` (empty when everything is clamped or on failure).
    status : BoxQPStatus
        Why the iteration stopped.
    iterations : int
        Number of projected-Newton iterations performed.
    value : float
        Objective ``0.5 x'Hx + g'x`` at ``x``.
    """

    x: NDArray[np.float64]
    clamped: NDArray[np.bool_]
    cholesky_free: NDArray[np.float64]
    status: BoxQPStatus
    iterations: int
    value: float

    @property
    def free(self) -> NDArray[np.bool_]:
        """Complement of :attr:`clamped`."""
        return ~self.clamped

    @property
    def success(self) -> bool:
        """``True`` when :attr:`status` is not a failure code."""
        return self.status > 0


def _cholesky_lower(a: NDArray[np.float64]) -> NDArray[np.float64] | None:
    """Lower Cholesky factor, or ``None`` when ``a`` is not positive definite."""
    try:
        return scipy.linalg.cholesky(a, lower=True, check_finite=False)
    except np.linalg.LinAlgError:
        return None


def _checked_problem(H, g, lower, upper, x0):
    """``H, g`` as float arrays, the bounds broadcast to ``(n,)`` and the projected start.

    Raises `ParameterError` on inconsistent shapes, non-finite values or crossed bounds.
    """
    H = np.asarray(H, dtype=float)
    g = np.asarray(g, dtype=float)
    if g.ndim != 1:
        raise ParameterError(f"g must be one-dimensional, got shape {g.shape}")
    n = g.shape[0]
    if H.shape != (n, n):
        raise ParameterError(f"H must have shape ({n}, {n}) to match g, got {H.shape}")
    if not np.all(np.isfinite(H)):
        raise ParameterError(f"H must be finite, got H={' '.join(str(H.tolist()).split())}")
    if not np.all(np.isfinite(g)):
        raise ParameterError(f"g must be finite, got g={g.tolist()}")
    bounds = []
    for name, value in (("lower", lower), ("upper", upper)):
        arr = np.asarray(value, dtype=float)
        if arr.shape not in ((), (n,)):
            raise ParameterError(f"{name} must be a scalar or of shape ({n},), got {arr.shape}")
        bounds.append(np.broadcast_to(arr, (n,)))
    lower, upper = bounds
    if np.any(np.isnan(lower)) or np.any(np.isnan(upper)):
        raise ParameterError(
            f"lower and upper must not contain NaN, got lower={lower.tolist()}, "
            f"upper={upper.tolist()}"
        )
    if np.any(lower > upper):
        i = int(np.argmax(lower > upper))
        raise ParameterError(
            f"lower must be <= upper, got lower[{i}]={float(lower[i])!r} > "
            f"upper[{i}]={float(upper[i])!r}"
        )
    if x0 is None:
        x = np.clip(np.zeros(n), lower, upper)
    else:
        x0 = np.asarray(x0, dtype=float)
        if x0.shape != (n,) or not np.all(np.isfinite(x0)):
            raise ParameterError(
                f"x0 must be a finite array of shape ({n},), got shape {x0.shape}: "
                + " ".join(np.array2string(x0, separator=", ", threshold=8).split())
            )
        x = np.clip(x0, lower, upper)
    return H, g, lower, upper, x


def _armijo_search(objective, x, value, search, slope, lower, upper, armijo, decrease, min_step):
    """Armijo backtracking along the projected arc: ``(x, objective(x))``, or None if the
    step falls below ``min_step``."""
    step = 1.0
    candidate = np.clip(x + step * search, lower, upper)
    candidate_value = objective(candidate)
    while (candidate_value - value) / (step * slope) < armijo:
        step *= decrease
        if step < min_step:
            return None
        candidate = np.clip(x + step * search, lower, upper)
        candidate_value = objective(candidate)
    return candidate, candidate_value


def _final_active_set(H, g, x, lower, upper, clamped, chol):
    """The clamped mask at ``x`` and the Cholesky factor of its free block (refactorised
    only if the mask changed)."""
    grad = g + H @ x
    final_clamped = ((x == lower) & (grad > 0)) | ((x == upper) & (grad < 0))
    if np.any(final_clamped != clamped):
        free = ~final_clamped
        chol = _cholesky_lower(H[np.ix_(free, free)]) if np.any(free) else np.zeros((0, 0))
        return final_clamped, chol
    return clamped, chol


def _projected_newton(problem, x, objective, stops, line_search):
    """The projected-Newton iterations of `box_qp` from ``x``.

    Returns ``(x, value, clamped, chol, status, iterations)``; ``chol`` is None if the
    free block was not positive definite. ``line_search`` is ``(armijo, decrease,
    min_step)``, ``problem`` ``(H, g, lower, upper)`` and ``stops`` ``(max_iterations,
    min_gradient, min_relative_improvement)``.
    """
    H, g, lower, upper = problem
    max_iterations, min_gradient, min_relative_improvement = stops
    n = g.shape[0]
    value = objective(x)
    old_value = value
    clamped = np.zeros(n, dtype=bool)
    empty = np.zeros((0, 0))
    chol: NDArray[np.float64] | None = empty
    status: BoxQPStatus | None = None
    iteration = 0
    while iteration < max_iterations:
        iteration += 1
        if iteration > 1 and (old_value - value) < min_relative_improvement * abs(old_value):
            status = BoxQPStatus.SMALL_IMPROVEMENT
            break
        old_value = value

        grad = g + H @ x
        old_clamped = clamped
        clamped = ((x == lower) & (grad > 0)) | ((x == upper) & (grad < 0))
        free = ~clamped
        if np.all(clamped):
            chol = empty
            status = BoxQPStatus.ALL_CLAMPED
            break

        # Refactorise only when the active set changed.
        if iteration == 1 or np.any(old_clamped != clamped):
            chol = _cholesky_lower(H[np.ix_(free, free)])
            if chol is None:
                status = BoxQPStatus.HESSIAN_NOT_POSITIVE_DEFINITE
                break

        if np.linalg.norm(grad[free]) < min_gradient:
            status = BoxQPStatus.SMALL_GRADIENT
            break

        # Newton step on the free set with the clamped variables held fixed.
        grad_clamped = g + H[:, clamped] @ x[clamped]
        search = np.zeros(n)
        search[free] = (
            -scipy.linalg.cho_solve((chol, True), grad_clamped[free], check_finite=False) - x[free]
        )
        slope = float(search @ grad)
        if slope >= 0:  # only from round-off once the free gradient is already tiny
            status = BoxQPStatus.NO_DESCENT_DIRECTION
            break

        found = _armijo_search(objective, x, value, search, slope, lower, upper, *line_search)
        if found is None:
            status = BoxQPStatus.MAX_LINE_SEARCH
            break
        x, value = found
    else:
        status = BoxQPStatus.MAX_ITERATIONS

    return x, value, clamped, chol, status, iteration


def box_qp(
    H: ArrayLike,
    g: ArrayLike,
    lower: ArrayLike,
    upper: ArrayLike,
    x0: ArrayLike | None = None,
    *,
    max_iterations: int = 100,
    min_gradient: float = 1e-8,
    min_relative_improvement: float = 1e-8,
    step_decrease: float = 0.6,
    min_step: float = 1e-22,
    armijo: float = 0.1,
) -> BoxQPResult:
    """Minimise ``0.5 x'Hx + g'x`` subject to ``lower <= x <= upper``.

    Parameters
    ----------
    H : array_like, shape (n, n)
        Symmetric Hessian; its free block must be positive definite.
    g : array_like, shape (n,)
        Linear term.
    lower, upper : array_like, shape (n,) or scalar
        Bounds; ``-inf`` / ``inf`` are allowed.  Requires ``lower <= upper``.
    x0 : array_like, shape (n,), optional
        Warm start (projected onto the box).  Defaults to the projection of zero.
    max_iterations : int, optional
        Maximum number of projected-Newton iterations.
    min_gradient : float, optional
        Stop when the norm of the gradient on the free set drops below this.
    min_relative_improvement : float, optional
        Stop when an iteration improves the objective by less than this times its
        magnitude.
    step_decrease : float, optional
        Backtracking factor of the line search, in (0, 1).
    min_step : float, optional
        Give up the line search below this step length.
    armijo : float, optional
        Sufficient-decrease constant of the Armijo test, in (0, 1).

    Returns
    -------
    BoxQPResult
        Minimiser, clamped mask, Cholesky factor of the free block, status, iterations.

    Raises
    ------
    ParameterError
        (a ``ValueError``) On inconsistent shapes, non-finite ``H`` or ``g``, or
        ``lower > upper``.
    """
    H, g, lower, upper, x = _checked_problem(H, g, lower, upper, x0)
    n = g.shape[0]

    def objective(z: NDArray[np.float64]) -> float:
        return float(z @ g + 0.5 * z @ H @ z)

    empty = np.zeros((0, 0))
    no_clamp = np.zeros(n, dtype=bool)

    # Without finite bounds the answer is the plain Newton point.
    if np.all(np.isinf(lower)) and np.all(np.isinf(upper)):
        chol = _cholesky_lower(H)
        if chol is None:
            return BoxQPResult(
                x, no_clamp, empty, BoxQPStatus.HESSIAN_NOT_POSITIVE_DEFINITE, 0, objective(x)
            )
        x = -scipy.linalg.cho_solve((chol, True), g, check_finite=False)
        return BoxQPResult(x, no_clamp, chol, BoxQPStatus.UNCONSTRAINED_NEWTON, 0, objective(x))

    stops = (max_iterations, min_gradient, min_relative_improvement)
    x, value, clamped, chol, status, iteration = _projected_newton(
        (H, g, lower, upper), x, objective, stops, (armijo, step_decrease, min_step)
    )
    if status in (
        BoxQPStatus.SMALL_IMPROVEMENT,
        BoxQPStatus.MAX_ITERATIONS,
        BoxQPStatus.MAX_LINE_SEARCH,
    ):
        # The last step may have moved x onto or off a bound: report the active set
        # (and factor) that belong to the returned x.
        clamped, chol = _final_active_set(H, g, x, lower, upper, clamped, chol)
    if chol is None:
        chol = empty
        status = BoxQPStatus.HESSIAN_NOT_POSITIVE_DEFINITE
    return BoxQPResult(x, clamped, chol, status, iteration, value)
