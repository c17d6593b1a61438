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

import hashlib
import io
import pickle
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Axis", "CycleTable", "hermite_weights"]


@dataclass
class Axis:
    """Nodes of one table axis and the nodes where the slope may jump (kinks)."""

    nodes: np.ndarray
    kinks: frozenset[float] = frozenset()

    def insert(self, points: np.ndarray) -> np.ndarray:
        """Merged nodes with ``points`` added; returns where the old nodes went."""
        merged = np.union1d(self.nodes, points)
        where = np.searchsorted(merged, self.nodes)
        self.nodes = merged
        return where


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


def hermite_weights(axis: Axis, x: float) -> tuple[np.ndarray, np.ndarray]:
    """Node indices and weights of the interpolant at ``x`` (clamped to the axis)."""
    nodes = axis.nodes
    n = len(nodes)
    if n == 1:
        return np.zeros(1, dtype=int), np.ones(1)
    x = min(max(x, nodes[0]), nodes[-1])
    i = int(min(max(np.searchsorted(nodes, x, side="right") - 1, 0), n - 2))
    # The smooth piece holding the cell: between the kinks around it.
    lo, hi = i, i + 1
    while lo > 0 and float(nodes[lo]) not in axis.kinks:
        lo -= 1
    while hi < n - 1 and float(nodes[hi]) not in axis.kinks:
        hi += 1
    h = nodes[i + 1] - nodes[i]
    s = (x - nodes[i]) / h
    h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
    h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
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
    """

    axes: list[Axis]
    values: np.ndarray
    layout: dict[str, slice]
    tolerance: float
    error: float = 0.0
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


def relative_miss(guess: np.ndarray, truth: np.ndarray, scales: np.ndarray) -> np.ndarray:
    """``|guess − truth| / (|truth| + 1e-3 s)``, maximal over the columns [1].

    ``s`` is the column's kind's scale (the largest current, voltage or power of the
    table): a column near zero is held to 1e-3 of that scale, not to its own size.
    """
    return np.max(np.abs(guess - truth) / (np.abs(truth) + 1e-3 * scales), axis=-1)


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
