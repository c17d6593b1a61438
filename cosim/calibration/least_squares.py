"""The least-squares core of calibration: a bounded, scaled, multi-start fit with
95 % intervals, and the verdict notes of each estimate."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np


# -- the least-squares core ------------------------------------------------------------
@dataclass(frozen=True)
class Fit:
    """A weighted least-squares fit and its confidence intervals.

    Attributes
    ----------
    names : list of str
        Fitted quantities.
    values, ci95 : numpy.ndarray
        Estimates and half-widths of their 95 % confidence intervals (same units); inf
        where the data do not determine a quantity.
    covariance : numpy.ndarray
        ``(JᵀJ)⁻¹ s²`` with ``s² = Σr²/(n − p)`` (1 when the noise weights are right).
    s2 : float
        Residual variance of the weighted residuals [1].
    n, nfev : int
        Number of residuals; number of model evaluations (every start, Jacobians
        included).
    success : bool
        Whether `least_squares` reports convergence.
    message : str
        Its message.
    cost_start, cost : float
        ``Σr²/2`` at the start and at the estimate [1].
    moved : bool
        Whether any estimate left its start by more than 1e-6 of its scale.
    notes : list of str
        Per quantity: "" or why its interval is not to be trusted ("at a bound",
        "unidentifiable").
    starts : int
        Starts tried (the best is kept).
    """

    names: list[str]
    values: np.ndarray
    ci95: np.ndarray
    covariance: np.ndarray
    s2: float
    n: int
    nfev: int
    success: bool
    message: str
    cost_start: float = math.nan
    cost: float = math.nan
    moved: bool = True
    notes: list[str] = field(default_factory=list)
    starts: int = 1

    @property
    def correlation(self) -> np.ndarray:
        """Correlation matrix of the estimates [1] (NaN where a variance is not finite)."""
        sd = np.sqrt(np.abs(np.diag(self.covariance)))
        with np.errstate(invalid="ignore", divide="ignore"):
            r = self.covariance / np.outer(sd, sd)
        r[~np.isfinite(r)] = np.nan
        return r


#: Correlation above which two estimates are flagged as not separated by the data.
CORRELATION_FLAG = 0.95


def _scale(x0: float, lower: float, upper: float) -> float:
    if math.isfinite(upper - lower) and upper > lower:
        # A finite range: its tenth, unless the start is much smaller (a small positive
        # quantity with a wide range, where a tenth of it would be a coarse step).
        return max(min((upper - lower) / 10.0, abs(x0) or math.inf), 1e-12 * (upper - lower))
    if x0 != 0.0:
        return abs(x0)
    return 1.0


def _inside(z0: np.ndarray, zlo: np.ndarray, zhi: np.ndarray) -> np.ndarray:
    # A start on a bound (a structure term that is off, at 0) barely moves: the trust
    # region's scaling shrinks steps towards a bound. Start a tenth of the scale inside.
    z0 = np.clip(z0, zlo, zhi)
    inner = np.minimum(0.1, (zhi - zlo) / 4)
    z0 = np.where(z0 - zlo < inner, zlo + inner, z0)
    return np.where(zhi - z0 < inner, zhi - inner, z0)


def _other_starts(z0, zlo, zhi, n: int, seed: int) -> list[np.ndarray]:
    """``n`` starts spread about ``z0``: each coordinate moved by up to ±1 scale (or ×/÷ 3
    for a quantity bounded below by 0), kept inside the bounds."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        step = rng.uniform(-1.0, 1.0, z0.size)
        positive = (zlo >= 0) & (z0 > 0)
        z = np.where(positive, z0 * 3.0**step, z0 + step)
        out.append(_inside(z, zlo, zhi))
    return out


def _jacobian(fun, z, r, zlo, zhi, diff_step: float) -> np.ndarray:
    """Forward differences of ``fun`` at ``z`` (residuals ``r``), each step pointing
    into the bounds."""
    cols = []
    for i in range(z.size):
        h = diff_step * max(1.0, abs(z[i]))
        if z[i] + h > zhi[i]:
            h = -h
        zi = z.copy()
        zi[i] += h
        cols.append((fun(zi) - r) / h)
    return np.column_stack(cols) if cols else np.zeros((r.size, 0))


def fit_least_squares(
    residuals: Callable[[np.ndarray], np.ndarray],
    x0: Sequence[float],
    lower: Sequence[float],
    upper: Sequence[float],
    names: Sequence[str],
    *,
    diff_step: float = 1e-3,
    starts: int = 1,
    seed: int = 0,
    max_nfev: int | None = None,
    verbose: int = 0,
    progress: Callable[[np.ndarray, float], None] | None = None,
) -> Fit:
    """Minimise ``Σ residuals(x)²`` within bounds and give 95 % intervals.

    ``residuals`` must be weighted (each divided by its noise standard deviation). The
    search runs on ``x / scale`` (scale: a tenth of a finite range, or the start
    value) so that finite differences and the trust region see numbers near one; the
    finite-difference step is ``diff_step`` of that scale, large enough to see a
    residual that is piecewise smooth (a clip, a dead zone, a stick phase) through its
    kinks. ``starts`` > 1 adds starts spread about ``x0`` (seeded by ``seed``) and
    keeps the best; the problem of a servo's dead time and slew limit is not convex.
    It stops when the cost changes by less than 1e-8 of itself. ``verbose`` is passed
    to `least_squares` (2: a line per iteration); ``progress(x, cost)`` is called at
    every evaluation (for a checkpoint of a long fit).

    The intervals are ``t₀.₉₇₅ sqrt(diag((JᵀJ)⁻¹ s²))``; a quantity that the residuals
    do not see gets an infinite interval and the note "unidentifiable", one that ends
    on a bound the note "at a bound" (its interval is one-sided and the quadratic
    approximation behind it does not hold).
    """
    from scipy import optimize, stats

    x0 = np.asarray(x0, dtype=float)
    lo, hi = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
    scale = np.array([_scale(*a) for a in zip(x0, lo, hi, strict=True)])

    def fun(z: np.ndarray) -> np.ndarray:
        r = residuals(z * scale)
        if progress is not None:
            progress(z * scale, 0.5 * float(r @ r))
        return r

    zlo, zhi = lo / scale, hi / scale
    z_first = _inside(x0 / scale, zlo, zhi)
    r0 = fun(z_first)
    cost_start = 0.5 * float(r0 @ r0)
    best, nfev = None, 1
    for z0 in [z_first, *_other_starts(z_first, zlo, zhi, starts - 1, seed)]:
        sol = optimize.least_squares(
            fun,
            z0,
            bounds=(zlo, zhi),
            diff_step=diff_step,
            x_scale=1.0,
            ftol=1e-8,
            xtol=1e-8,
            max_nfev=max_nfev,
            verbose=verbose,
        )
        nfev += int(sol.nfev) + int(getattr(sol, "njev", 0) or 0) * x0.size
        if best is None or sol.cost < best.cost:
            best = sol
    sol = best
    # least_squares zeroes the Jacobian's columns of estimates on a bound: the
    # intervals need the residuals' true sensitivity there, stepped inwards.
    jac = _jacobian(fun, sol.x, sol.fun, zlo, zhi, diff_step)
    nfev += x0.size
    J = jac / scale  # d r / d x
    n, p = sol.fun.size, x0.size
    s2 = float(sol.fun @ sol.fun) / max(n - p, 1)
    cov = np.linalg.pinv(J.T @ J) * s2
    diag = np.diag(cov).copy()
    notes = [""] * p
    # A direction the residuals do not see (a negligible singular value of the scaled
    # Jacobian): the quantities it is made of have unbounded intervals, not zero ones.
    blind = np.zeros(p, dtype=bool)
    if jac.size:
        _, sing, vt = np.linalg.svd(jac, full_matrices=False)
        for k in np.flatnonzero(sing <= 1e-8 * max(sing.max(), 1e-300)):
            blind |= np.abs(vt[k]) > 0.3
    for i in np.flatnonzero(blind):
        diag[i], notes[i] = np.inf, "unidentifiable"
    span = zhi - zlo
    edge = 1e-6 * np.where(np.isfinite(span), np.maximum(span, 1.0), 1.0)
    for i in range(p):
        if not notes[i] and (sol.x[i] - zlo[i] <= edge[i] or zhi[i] - sol.x[i] <= edge[i]):
            notes[i] = "at a bound"
    tq = float(stats.t.ppf(0.975, max(n - p, 1)))
    moved = bool(np.any(np.abs(sol.x - z_first) > 1e-6))
    return Fit(
        list(names),
        sol.x * scale,
        tq * np.sqrt(diag),
        cov,
        s2,
        n,
        nfev,
        bool(sol.success),
        str(sol.message),
        cost_start,
        float(sol.cost),
        moved,
        notes,
        max(starts, 1),
    )
