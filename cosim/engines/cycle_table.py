"""Adaptive tables of the frozen circuit's cycle averages, with their interpolation error.

A `CycleTable` holds, on a tensor grid of (shaft speed, capacitor voltages..., command),
every cycle average the slow dynamics and the ledger need (`cosim.engines.frozen`). It
is interpolated per axis by piecewise cubic Hermite polynomials whose slopes are the
three-point finite differences of the nodes (exact for quadratics, C¹), one-sided at
the ends and at the kinks of the duty map, which are nodes: the cycle averages are smooth
between them.

Refinement is a posteriori: each interval's midpoint is computed and compared with the
interpolant of the nodes without it; intervals whose midpoint misses by more than the
tolerance are split again, and every computed point becomes a node. ``error`` is the
largest miss of the last check of every interval — an estimate of the interpolation
error of a table that is, by construction, denser than the one that was checked.

Tables depend on the circuit's numbers only (branch resistances, EMFs, inductances, the
motors' EMF constants), the PWM carrier and the damper's control; they are kept on disk
by that content (`table_key`), so a new link inertia or friction reuses them.
"""

from __future__ import annotations

import bisect
import hashlib
import io
import pickle
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "Axis",
    "CycleTable",
    "PatchTable",
    "SpeedSlice",
    "cell_weights",
    "hermite_weights",
    "locate",
    "patch_table",
]


@dataclass
class Axis:
    """Nodes of one table axis, where the slope may jump, and where the value may.

    ``kinks`` are nodes where two smooth pieces meet (the slope may jump); ``isolated``
    nodes are pieces of their own: the value there may differ from both neighbours'
    limits (a duty reaching exactly 0 or 1 removes a switching event). A query within
    1e-12 of an isolated node reads it; one between it and a neighbour reads the
    neighbour (the piece's end).
    """

    nodes: np.ndarray
    kinks: frozenset[float] = frozenset()
    isolated: frozenset[float] = frozenset()

    def insert(self, points: np.ndarray) -> np.ndarray:
        """Merge ``points`` into the nodes; returns where the old nodes went."""
        merged = np.union1d(self.nodes, points)
        where = np.searchsorted(merged, self.nodes)
        self.nodes = merged
        return where

    def is_isolated(self, i: int) -> bool:
        return float(self.nodes[i]) in self.isolated

    def piece(self, i: int) -> tuple[int, int]:
        """``(lo, hi)``: the node indices of the smooth piece holding the cell ``i``."""
        nodes, n = self.nodes, len(self.nodes)
        lo, hi = i, i + 1
        while lo > 0 and float(nodes[lo]) not in self.kinks and not self.is_isolated(lo - 1):
            lo -= 1
        while hi < n - 1 and float(nodes[hi]) not in self.kinks and not self.is_isolated(hi + 1):
            hi += 1
        return lo, hi


def _slope(x: np.ndarray, i: int, lo: int, hi: int) -> tuple[list[int], list[float]]:
    """Finite-difference slope at node ``i`` of the smooth piece ``[lo, hi]`` (indices)."""
    if hi - lo < 1:
        return [i], [0.0]
    if hi - lo == 1:
        h = x[hi] - x[lo]
        return [lo, hi], [-1.0 / h, 1.0 / h]
    if lo < i < hi:
        h0, h1 = x[i] - x[i - 1], x[i + 1] - x[i]
        return [i - 1, i, i + 1], [
            -h1 / (h0 * (h0 + h1)),
            (h1 - h0) / (h0 * h1),
            h0 / (h1 * (h0 + h1)),
        ]
    s = 1 if i == lo else -1
    h1, h2 = s * (x[i + s] - x[i]), s * (x[i + 2 * s] - x[i + s])
    w = [-(2 * h1 + h2) / (h1 * (h1 + h2)), (h1 + h2) / (h1 * h2), -h1 / (h2 * (h1 + h2))]
    return [i, i + s, i + 2 * s], [s * v for v in w]


def locate(axis: Axis, x: float) -> tuple[float, int, int | None]:
    """Where the interpolant reads ``x``: ``(x clamped to the axis, cell, node)``.

    ``node`` is the one node read alone (an isolated node within 1e-12 of ``x``, or the
    cell's other end when one end is isolated), else None (the cell's cubic).
    """
    nodes = axis.nodes
    n = len(nodes)
    if n == 1:
        return float(nodes[0]), 0, 0
    x = min(max(x, nodes[0]), nodes[-1])
    i = int(min(max(np.searchsorted(nodes, x, side="right") - 1, 0), n - 2))
    for j in (i, i + 1):
        if axis.is_isolated(j) and abs(x - nodes[j]) <= 1e-12 * max(1.0, abs(x)):
            return x, i, j
    if axis.is_isolated(i):
        return x, i, i + 1
    if axis.is_isolated(i + 1):
        return x, i, i
    return x, i, None


def hermite_weights(axis: Axis, x: float) -> tuple[np.ndarray, np.ndarray]:
    """Node indices and weights of the interpolant at ``x`` (clamped to the axis)."""
    x, i, alone = locate(axis, x)
    if alone is not None:
        return np.array([alone]), np.ones(1)
    return cell_weights(axis, i, x)


def cell_weights(axis: Axis, i: int, x: float, order: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Weights of cell ``i``'s cubic (or of its ``order``-th derivative) at ``x``.

    ``x`` may lie outside the cell (the cubic continued); `hermite_weights` picks the
    cell, this writes out its Hermite basis.
    """
    nodes = axis.nodes
    lo, hi = axis.piece(i)
    h = nodes[i + 1] - nodes[i]
    s = (x - nodes[i]) / h
    if order == 0:
        h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
        h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
    elif order == 1:  # d/ds of the basis, then d/dx = d/ds / h
        h00, h10 = (6 * s**2 - 6 * s) / h, (3 * s**2 - 4 * s + 1) / h
        h01, h11 = (-6 * s**2 + 6 * s) / h, (3 * s**2 - 2 * s) / h
    else:
        h00, h10 = (12 * s - 6) / h**2, (6 * s - 4) / h**2
        h01, h11 = (-12 * s + 6) / h**2, (6 * s - 2) / h**2
    acc: dict[int, float] = {i: h00, i + 1: h01}
    for node, basis in ((i, h10), (i + 1, h11)):
        idx, w = _slope(nodes, node, lo, hi)
        for j, wj in zip(idx, w, strict=True):
            acc[j] = acc.get(j, 0.0) + basis * h * wj
    keys = np.fromiter(acc, dtype=int)
    return keys, np.fromiter(acc.values(), dtype=float)


@dataclass
class CycleTable:
    """Cycle averages on a tensor grid, for one shaft direction.

    Attributes
    ----------
    axes : list of Axis
        Shaft speed [rad/s], then each capacitor's voltage [V], then the command [1].
    values : numpy.ndarray
        ``(n_0, ..., n_k, m)`` the averages at the nodes (columns: `layout`).
    layout : dict
        Column slices by name (``"X"``, ``"z"``, ``"p"``, ``"ripple"``).
    error : float
        Estimated interpolation error: the largest relative miss of the last check of
        every interval, scaled per kind of column (`relative_miss`) [1].
    tolerance : float
        Refinement target of ``error`` [1].
    time_constant : float
        Slowest time constant of the fast states over the configurations met [s].
    """

    axes: list[Axis]
    values: np.ndarray
    layout: dict[str, slice]
    tolerance: float
    error: float = 0.0
    time_constant: float = 0.0
    scales: np.ndarray | None = None
    stats: dict = field(default_factory=dict)

    def __call__(self, point: np.ndarray) -> np.ndarray:
        """Interpolated columns at ``point`` (one coordinate per axis)."""
        block = self.values
        for ax, x in zip(self.axes, point, strict=True):
            idx, w = hermite_weights(ax, float(x))
            block = np.tensordot(w, np.take(block, idx, axis=0), axes=(0, 0))
        return block

    def covers(self, point: np.ndarray) -> bool:
        """Whether ``point`` lies inside the grid (else the table is extrapolated)."""
        return all(
            ax.nodes[0] - 1e-12 * abs(ax.nodes[0]) <= x <= ax.nodes[-1] * (1 + 1e-12) + 1e-300
            for ax, x in zip(self.axes, point, strict=True)
        )


#: Floor of `relative_miss`'s denominator, as a fraction of the quantity's kind's scale.
MISS_FLOOR = 0.1


def relative_miss(guess: np.ndarray, truth: np.ndarray, scales: np.ndarray) -> np.ndarray:
    """``|guess − truth| / (|truth| + MISS_FLOOR s)``, maximal over the quantities [1].

    ``s`` is the quantity's kind's scale (the largest current or power of the table): a
    quantity near zero is held to a fraction of that scale, not to its own size.
    """
    return np.max(np.abs(guess - truth) / (np.abs(truth) + MISS_FLOOR * scales), axis=-1)


def table_key(*parts) -> str:
    """Content hash of the arrays and objects a table is computed from."""
    h = hashlib.sha256()
    for p in parts:
        if isinstance(p, np.ndarray):
            h.update(np.ascontiguousarray(p, dtype=float).tobytes())
        else:
            buf = io.BytesIO()
            pk = pickle.Pickler(buf, protocol=4)
            pk.fast = True
            pk.dump(p)
            h.update(buf.getvalue())
    return h.hexdigest()[:24]


class SpeedSlice:
    """A table contracted at one command: a piecewise cubic in the speed, per column.

    The same interpolant as `CycleTable` (its cells' cubics written out as coefficients),
    evaluated at one speed or many at once; what the slow integrator reads while a
    command is held.
    """

    def __init__(self, table: CycleTable, u: float) -> None:
        ax = table.axes[-1]
        idx, w = hermite_weights(ax, float(u))
        v = np.tensordot(w, np.take(table.values, idx, axis=-2), axes=(0, -2))
        speed = table.axes[0]
        x = speed.nodes
        self.x = x
        n, m = v.shape
        if n == 1:
            self.coef = v[None, :, :].repeat(4, axis=0) * np.array([1, 0, 0, 0])[:, None, None]
            self._xl = x.tolist()
            return
        # Each cell's cubic in s = (x - x_i)/h from the values and slopes at its ends.
        coef = np.zeros((4, n - 1, m))
        for i in range(n - 1):
            lo, hi = speed.piece(i)
            h = x[i + 1] - x[i]
            d = []
            for node in (i, i + 1):
                ii, ww = _slope(x, node, lo, hi)
                d.append(h * (np.asarray(ww) @ v[ii]))
            f0, f1 = v[i], v[i + 1]
            coef[0, i], coef[1, i] = f0, d[0]
            coef[2, i] = 3 * (f1 - f0) - 2 * d[0] - d[1]
            coef[3, i] = 2 * (f0 - f1) + d[0] + d[1]
        self.coef = coef
        self._xl = x.tolist()
        self._inv_h = (1.0 / np.diff(x)).tolist()
        self._cells = np.ascontiguousarray(np.moveaxis(coef, 1, 0))  # (cell, power, m)

    def at(self, speed: float) -> np.ndarray:
        """Columns at one speed (the integrator's call: no array work but the cubic)."""
        xl = self._xl
        if len(xl) == 1:
            return self.coef[0, 0]
        i = min(max(bisect.bisect_right(xl, speed) - 1, 0), len(xl) - 2)
        s = min(max((speed - xl[i]) * self._inv_h[i], 0.0), 1.0)
        c = self._cells[i]
        return ((c[3] * s + c[2]) * s + c[1]) * s + c[0]

    def __call__(self, speed: np.ndarray | float) -> np.ndarray:
        """Columns at one speed (``(m,)``) or at an array of speeds (``(k, m)``)."""
        x = self.x
        xs = np.clip(np.asarray(speed, dtype=float), x[0], x[-1])
        if len(x) == 1:
            return self.coef[0, 0] if xs.ndim == 0 else np.repeat(self.coef[0], len(xs), 0)
        i = np.clip(np.searchsorted(x, xs, side="right") - 1, 0, len(x) - 2)
        s = ((xs - x[i]) / (x[i + 1] - x[i]))[..., None]
        c = self.coef[:, i]
        return ((c[3] * s + c[2]) * s + c[1]) * s + c[0]


#: Interior points of a command cell where its patch is sampled: its ends may be
#: isolated nodes, which the interpolant reads as pieces of their own.
_T_SAMPLES = np.array([0.125, 0.375, 0.625, 0.875])


@dataclass
class PatchTable:
    """A table without capacitor axes as bicubic patches over (speed, command).

    The same interpolant as `SpeedSlice` at `effective command <CycleModel>`, written
    as numbers only, for code that must evaluate it without this module (the cycle
    FMU). Reading it: the command interval ``j`` with ``u_breaks[j] <= u`` (clamped to
    the first and last) gives the patch ``piece[j]`` and its local coordinate
    ``t = t0[j] + dt[j] (u - u_breaks[j])``; the speed cell ``i`` with
    ``speed[i] <= w`` (clamped) gives ``s = (w - speed[i]) / (speed[i+1] - speed[i])``,
    clamped to [0, 1]; the value is ``sum coef[piece, i, a, b] s^a t^b``.

    Attributes
    ----------
    speed : numpy.ndarray
        ``(n,)`` speed nodes [rad/s].
    u_breaks, t0, dt : numpy.ndarray
        ``(k,)`` command breakpoints [1], local coordinates there [1] and their slopes.
    piece : numpy.ndarray
        ``(k,)`` patch of each command interval.
    coef : numpy.ndarray
        ``(patches, n - 1, 4, 4, m)`` coefficients of ``s^a t^b``.
    """

    speed: np.ndarray
    u_breaks: np.ndarray
    t0: np.ndarray
    dt: np.ndarray
    piece: np.ndarray
    coef: np.ndarray

    def __call__(self, speed: float, u: float) -> np.ndarray:
        """The ``m`` columns at one speed [rad/s] and command [1]."""
        j = int(
            np.clip(np.searchsorted(self.u_breaks, u, side="right") - 1, 0, len(self.piece) - 1)
        )
        t = self.t0[j] + self.dt[j] * (u - self.u_breaks[j])
        x = self.speed
        i = int(np.clip(np.searchsorted(x, speed, side="right") - 1, 0, len(x) - 2))
        s = min(max((speed - x[i]) / (x[i + 1] - x[i]), 0.0), 1.0)
        c = self.coef[self.piece[j], i]
        return np.einsum("a,b,abm->m", s ** np.arange(4), t ** np.arange(4), c)


def patch_table(
    table: CycleTable, rows: np.ndarray, staircase: tuple[np.ndarray, np.ndarray] | None
) -> PatchTable:
    """``rows @ columns`` of ``table`` as a `PatchTable` over the command ``u``.

    Parameters
    ----------
    table : CycleTable
        A table over (speed, command) only.
    rows : numpy.ndarray
        ``(m, n_columns)`` the combinations of the table's columns to write.
    staircase : tuple or None
        ``(breaks, values)``: the effective command is ``values[j]`` from ``breaks[j]``
        on (a rounded duty); None: the command itself (continuous duties).
    """
    if len(table.axes) != 2:
        raise ValueError("patch_table: a table over (speed, command) only")
    axis = table.axes[-1]
    nodes = axis.nodes
    patches: dict[tuple, int] = {}
    coef: list[np.ndarray] = []
    vander_inv = np.linalg.inv(_T_SAMPLES[:, None] ** np.arange(4))

    def patch(cell: int, alone: int | None) -> int:
        key = ("node", alone) if alone is not None else ("cell", cell)
        if key not in patches:
            if alone is not None:
                c = np.zeros((4,) + SpeedSlice(table, float(nodes[alone])).coef.shape)
                c[0] = SpeedSlice(table, float(nodes[alone])).coef
            else:
                a, b = float(nodes[cell]), float(nodes[cell + 1])
                samples = [SpeedSlice(table, a + t * (b - a)).coef for t in _T_SAMPLES]
                c = np.tensordot(vander_inv, np.stack(samples), axes=(1, 0))
            patches[key] = len(coef)
            coef.append(np.einsum("bacm,km->cabk", c, rows))
        return patches[key]

    breaks, t0, dt, piece = [], [], [], []
    if staircase is None:
        special = sorted(axis.isolated)
        cuts = set(nodes.tolist())
        for uk in special:
            tol = 1e-12 * max(1.0, abs(uk))
            cuts.update(v for v in (uk - tol, uk + tol) if nodes[0] <= v <= nodes[-1])
        cuts = np.array(sorted(cuts))
        for lo, hi in zip(cuts[:-1], cuts[1:], strict=True):
            _x, i, alone = locate(axis, 0.5 * (lo + hi))
            h = float(nodes[i + 1] - nodes[i])
            breaks.append(lo)
            t0.append(0.0 if alone is not None else (lo - nodes[i]) / h)
            dt.append(0.0 if alone is not None else 1.0 / h)
            piece.append(patch(i, alone))
    else:
        for lo, value in zip(*staircase, strict=True):
            x, i, alone = locate(axis, float(value))
            breaks.append(float(lo))
            t0.append(0.0 if alone is not None else (x - nodes[i]) / (nodes[i + 1] - nodes[i]))
            dt.append(0.0)
            piece.append(patch(i, alone))
    return PatchTable(
        speed=table.axes[0].nodes.copy(),
        u_breaks=np.array(breaks),
        t0=np.array(t0),
        dt=np.array(dt),
        piece=np.array(piece, dtype=int),
        coef=np.stack(coef),
    )
