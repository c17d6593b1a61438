"""The cycle fidelity: the slow dynamics driven by the switched circuit's exact cycle averages.

At a frozen slow state (shaft speed, capacitor voltages) and a held command the switched
circuit settles into a periodic steady state within a few armature time constants; its
cycle averages — motor currents, capacitor currents, every branch power — are exact
functions of that state (`cosim.engines.frozen`: the same compiled system and switched
engine with the slow rows zeroed). `CycleModel` tabulates them adaptively per shaft
direction (`cosim.engines.cycle_table`) and keeps the tables on disk;
`cosim.engines.cycle_run.simulate_cycle` integrates the slow states with them, through the averaged engine's slow integrator
(the same stick/slip events and command splitting), so that the only difference from the
paper's averaged model is where the circuit's averages come from.

Every cycle run reports ``stats["error_estimate"]``, an estimate of its relative error
against the switched model (`error_estimate`): the tables' interpolation error, the
speed ripple the frozen model leaves out, and the circuit's lag behind a moving slow
state or a command step. Above `ERROR_LIMIT` the run is marked ``trusted = False``.
"""

from __future__ import annotations

import functools
import math
import pickle
import time as _time

import numpy as np

from cosim.compiled import CompiledSystem, compile_system
from cosim.engines.cycle_table import (
    Axis,
    CycleTable,
    SpeedSlice,
    hermite_weights,
    relative_miss,
    table_key,
)
from cosim.engines.frozen import MAX_PERIODS, MIN_PERIODS, SETTLE_TOL, frozen_run, frozen_system
from cosim.engines.frozen import slow_indices as _slow_indices
from cosim.errors import ParameterError
from cosim.output import save_cache
from cosim.system import System

__all__ = [
    "CycleModel",
    "ERROR_LIMIT",
    "cycle_equilibrium",
    "cycle_model",
    "slow_rhs",
]

#: Estimated relative error above which a cycle run is not to be trusted [1].
ERROR_LIMIT = 0.01
#: Refinement target of the tables' interpolation error [1].
TABLE_TOLERANCE = 2e-3
#: Refinement rounds per axis before a table is accepted as it is (its error then says).
MAX_ROUNDS = 24
#: Version of the tables' columns and attributes (part of their file names).
TABLE_FORMAT = "v2"
#: Narrowest cell refinement makes, as a fraction of the axis [1].
MIN_WIDTH = 1e-6
#: Command nodes of a new table, before refinement.
U_NODES = 11
#: Speed nodes of a new table, as fractions of its range.
SPEED_FRACTIONS = (0.0, 0.125, 0.25, 0.5, 0.75, 1.0)
#: The speed of the "zero" node, as a fraction of the range: the direction must be known.
ZERO_SPEED = 1e-9


class CycleModel:
    """Cycle averages of one system's switched circuit, tabulated on demand.

    Parameters
    ----------
    system : System
        The system; only its circuit, PWM carrier and damper control matter here.
    tolerance : float
        Interpolation error the tables are refined to [1].
    """

    def __init__(self, system: System, tolerance: float = TABLE_TOLERANCE) -> None:
        self.system = system
        self.cs = compile_system(system)
        cc = self.cs.circuit
        if cc.time_dependent:
            raise ParameterError(
                f"fidelity = 'cycle' needs constant sources; {system.name} has "
                "time-dependent ones (use 'switched' or 'averaged')"
            )
        self.fs = frozen_system(system)
        self.tolerance = tolerance
        self.slow = _slow_indices(self.cs)
        self.caps = [j for j in self.slow if j < self.cs.ns]
        fcs = compile_system(self.fs)
        n, nz, nb = fcs.n, cc.nv + cc.nb, cc.nb
        self.layout = {
            "X": slice(0, n),
            "z": slice(n, n + nz),
            "p": slice(n + nz, n + nz + nb),
            "ripple": slice(n + nz + nb, n + nz + nb + 1),
            "ripple_rege": slice(n + nz + nb + 1, n + nz + nb + 2),
        }
        self.tables: dict[int, CycleTable] = {}
        self.builds = 0  # frozen runs made
        self.build_time = 0.0  # [s]
        self._periods: int | None = None
        self._u_eff: dict = {}
        self._slices: dict = {}
        self.key = _content_key(system, self.cs)

    # -- the frozen runs -------------------------------------------------------------
    def periods(self) -> int:
        """Periods each command is held to settle: from the circuit's slowest fast mode."""
        if self._periods is None:
            fr = frozen_run(self.fs, self._slow_at(1.0), np.linspace(0.05, 1, 6), periods=3)
            tau = _slowest_fast_mode(compile_system(self.fs), self.caps)
            T = self.system.pwm.period
            need = math.ceil(tau / T * math.log(1.0 / SETTLE_TOL)) + 2 if tau > 0 else 0
            self._periods = int(min(max(need, MIN_PERIODS), MAX_PERIODS))
            del fr
        return self._periods

    def _slow_at(self, speed: float, caps=()) -> np.ndarray:
        cs = self.cs
        x = cs.x0[self.slow].astype(float).copy()
        x[list(self.slow).index(cs.shaft_index)] = speed
        for j, v in zip(range(len(self.caps)), caps, strict=False):
            x[j] = v
        return x

    def _columns(self, speed: float, caps, us: np.ndarray) -> np.ndarray:
        """Exact columns at one slow point for every command of ``us``: ``(len(us), m)``."""
        t = _time.perf_counter()
        fr = frozen_run(self.fs, self._slow_at(speed, caps), us, periods=self.periods())
        self.builds += 1
        self.build_time += _time.perf_counter() - t
        return np.column_stack([fr.X, fr.z, fr.p, fr.ripple, fr.ripple_rege])

    # -- building and extending the tables ---------------------------------------------
    def table(self, sign: int, speed: float) -> CycleTable:
        """The table of direction ``sign`` covering ``|speed|`` (loaded, built or extended).

        Ranges are powers of two [rad/s]; a table that falls short is extended (new
        speed slices, refined alone), never rebuilt, and kept on disk under its new
        range, where any later run whose reach it covers finds it.
        """
        tab = self.tables.get(sign)
        reach = abs(speed)
        if tab is not None and _top(tab) >= reach:
            return tab
        need = 2.0 ** math.ceil(math.log2(max(reach * 1.25, 1.0)))
        if tab is None:
            tab = self._find(sign, need)
        if tab is None:
            tab = self._build(sign, need)
        elif _top(tab) < reach:
            self._extend(tab, sign, max(need, 2.0 * _top(tab)))
        else:
            self.tables[sign] = tab
            return tab
        save_cache(self._file(sign, _top(tab)), tab)
        self.tables[sign] = tab
        return tab

    def _file(self, sign: int, top: float):
        from cosim.codegen import cache_dir

        tag = f"{TABLE_FORMAT}-{self.key}-{'p' if sign > 0 else 'm'}{top:g}-{self.tolerance:g}"
        return cache_dir() / f"cycle-{tag}.pkl"

    def _find(self, sign: int, need: float) -> CycleTable | None:
        """The smallest table on disk that covers ``need`` [rad/s], if any."""
        from cosim.codegen import cache_dir

        side = "p" if sign > 0 else "m"
        stem = f"cycle-{TABLE_FORMAT}-{self.key}-{side}"
        tops = []
        for path in cache_dir().glob(f"{stem}*-{self.tolerance:g}.pkl"):
            try:
                tops.append((float(path.name[len(stem) :].split("-")[0]), path))
            except ValueError:
                continue
        for top, path in sorted(tops):
            if top >= need:
                found = _load(path)
                if found is not None:
                    return found
        return None

    def _extend(self, tab: CycleTable, sign: int, top: float) -> None:
        """Add speed slices up to ``top`` [rad/s] and refine the new cells alone."""
        ax = tab.axes[0]
        old = _top(tab)
        new = sign * np.linspace(old, top, 5)[1:]
        t0, b0 = _time.perf_counter(), self.builds
        self._sign = sign
        truth = self._hyperplane(tab, 0, np.sort(new))
        where = ax.insert(new)
        fresh = np.setdiff1d(np.arange(len(ax.nodes)), where)
        merged = np.empty((len(ax.nodes),) + tab.values.shape[1:])
        merged[where], merged[fresh] = tab.values, truth
        tab.values = merged
        tab.scales = np.maximum(tab.scales, self._scales(truth))
        cells = {int(min(c, len(ax.nodes) - 2)) for c in fresh} | {int(c) - 1 for c in fresh}
        cells = {c for c in cells if 0 <= c < len(ax.nodes) - 1}
        misses = self._refine(tab, only=0, cells=cells)
        tab.error = max([tab.error, *misses])
        tab.stats["frozen_runs"] += self.builds - b0
        tab.stats["build_time"] += _time.perf_counter() - t0
        tab.stats["shape"] = [len(a.nodes) for a in tab.axes]
        tab.stats["nodes"] = int(np.prod(tab.values.shape[:-1]))

    def _build(self, sign: int, top: float) -> CycleTable:
        top = 2.0 ** math.ceil(math.log2(top))
        t0, b0 = _time.perf_counter(), self.builds
        u_axis = self._u_axis(sign)
        speeds = sign * top * np.array(SPEED_FRACTIONS)
        speeds[0] = sign * top * ZERO_SPEED
        axes = [Axis(np.sort(speeds))]
        axes += [Axis(np.linspace(*self._cap_range(j), 5)) for j in range(len(self.caps))]
        axes.append(u_axis)
        self._sign = sign
        tab = self._grid(axes)
        misses = self._refine(tab)
        tab.error = float(max(misses)) if misses else 0.0
        tab.time_constant = _slowest_fast_mode(compile_system(self.fs), self.caps)
        tab.stats = {
            "frozen_runs": self.builds - b0,
            "build_time": _time.perf_counter() - t0,
            "nodes": int(np.prod(tab.values.shape[:-1])),
            "shape": [len(a.nodes) for a in tab.axes],
        }
        return tab

    def _grid(self, axes: list[Axis]) -> CycleTable:
        """A table with exact values at every node of ``axes``."""
        u_nodes = axes[-1].nodes
        grid = [self._columns(*self._point(axes, idx), u_nodes) for idx in _combos(axes[:-1])]
        values = np.stack(grid).reshape([len(a.nodes) for a in axes] + [-1])
        tab = CycleTable(axes, values, self.layout, self.tolerance)
        tab.scales = self._scales(values)
        return tab

    def command_staircase(self, sign: int) -> tuple[np.ndarray, np.ndarray] | None:
        """``(breaks, values)``: `effective_command` as the step function it is [1].

        The command ``u`` reads ``values[j]`` from ``breaks[j]`` on: between two
        breakpoints the modulator's rounded gate edges do not change, nor does the
        command they realise. None where the duties are not rounded (the effective
        command is ``u`` itself). Breakpoints are located to 1e-15 by bisection.
        """
        if self.system.pwm.resolution_bits is None:
            return None
        key = ("staircase", sign)
        if key not in self._u_eff:

            def edges(v: float) -> np.ndarray:
                return _edges(self.system, v, sign, rounded=True)

            grid = np.linspace(0.0, 1.0, 4097)
            breaks = [0.0]
            for a, b in zip(grid[:-1], grid[1:], strict=True):
                lo, e_lo = float(a), edges(float(a))
                while not np.array_equal(e_lo, edges(float(b))):
                    x0, x1 = lo, float(b)
                    while x1 - x0 > 1e-15:
                        mid = 0.5 * (x0 + x1)
                        x0, x1 = (mid, x1) if np.array_equal(edges(mid), e_lo) else (x0, mid)
                    breaks.append(x1)
                    lo, e_lo = x1, edges(x1)
            ends = breaks[1:] + [1.0]
            values = [
                self.effective_command(0.5 * (lo + hi) if hi > lo else lo, sign)[0]
                for lo, hi in zip(breaks, ends, strict=True)
            ]
            self._u_eff[key] = (np.array(breaks), np.array(values))
        return self._u_eff[key]

    def special_commands(self, sign: int) -> list[float]:
        """The commands read as isolated nodes: 0, 1 and the duty map's kinks [1]."""
        key = ("special", sign)
        if key not in self._u_eff:
            self._u_eff[key] = sorted({0.0, 1.0, *duty_kinks(self.system, sign)})
        return self._u_eff[key]

    def snap(self, u: float, sign: int) -> float:
        """The realisable command nearest ``u``: ``u`` itself unless the duty is rounded."""
        return self.effective_command(u, sign)[0]

    def _u_axis(self, sign: int) -> Axis:
        """Command nodes: isolated specials, their nearest neighbours, an even grid."""
        special = self.special_commands(sign)
        nodes = set(special)
        for uk in special:
            for side in (-1, 1):
                if 0.0 <= uk + side * 1e-9 <= 1.0:
                    nodes.add(self._neighbour(uk, side, sign))
        for v in np.linspace(0.0, 1.0, U_NODES)[1:-1]:
            if all(abs(v - uk) > 2e-3 for uk in special):
                nodes.add(self.snap(float(v), sign))
        return Axis(np.array(sorted(nodes)), isolated=frozenset(special))

    def _neighbour(self, uk: float, side: int, sign: int) -> float:
        """The realisable command next to ``uk`` on ``side`` (1e-7 away if continuous)."""
        step = 1e-7
        while step < 0.1:
            v = self.snap(min(max(uk + side * step, 0.0), 1.0), sign)
            if abs(v - uk) > 1e-12:
                return v
            step *= 2.0
        return uk + side * 1e-7

    def _point(self, axes, idx) -> tuple[float, list[float]]:
        return float(axes[0].nodes[idx[0]]), [
            float(axes[k].nodes[i]) for k, i in enumerate(idx) if k
        ]

    def _cap_range(self, j: int) -> tuple[float, float]:
        v0 = float(self.cs.x0[self.caps[j]])
        hi = max(abs(v0) * 1.5, 1.0)
        return (min(0.0, v0), hi)

    @functools.cached_property
    def checked(self) -> tuple[np.ndarray, np.ndarray]:
        """``(W, kinds)``: the quantities refinement checks, ``W @ columns``, and their units.

        What the slow dynamics and the reports read: the inductor currents (motor
        torques), the capacitor currents, the regenerated power, each loss kind and the
        input power — not every branch, whose commutation kinks matter to nobody.
        """
        from cosim.ledger import account, delivered_branches, loss_kind

        _cs, cc = self.cs, self.cs.circuit
        L, m = self.layout, self.layout["ripple_rege"].stop
        rows, kinds = [], []

        def add(cols, unit):
            w = np.zeros(m)
            w[cols] = 1.0
            rows.append(w)
            kinds.append(unit)

        for j in self.fast:
            add([L["X"].start + j], "A")
        for j in self.caps:
            add([L["z"].start + cc.nv + cc.state_branch_index[j]], "A")
        br = cc.circuit.branches
        p0 = L["p"].start
        groups: dict[str, list[int]] = {
            "p_rege": delivered_branches(br, self.system.damper.storage)
        }
        for k, b in enumerate(br):
            kind = loss_kind(b)
            if kind is not None:
                groups.setdefault(kind, []).append(k)
            if account(b) == "input":
                groups.setdefault("input", []).append(k)
        for ks in groups.values():
            if ks:
                add([p0 + k for k in ks], "W")
        return np.array(rows), np.array(kinds)

    def _scales(self, values: np.ndarray) -> np.ndarray:
        """Scale of each checked quantity: the largest of its unit over ``values``."""
        W, kinds = self.checked
        flat = np.abs(values.reshape(-1, values.shape[-1]) @ W.T).max(axis=0)
        scales = np.ones(len(kinds))
        for unit in set(kinds.tolist()):
            sel = kinds == unit
            scales[sel] = max(float(flat[sel].max()), 1e-12)
        return scales

    def _refine(
        self, tab: CycleTable, only: int | None = None, cells: set[int] | None = None
    ) -> list[float]:
        """Split every axis until its midpoints are met to the tolerance.

        Returns the last miss of every interval checked: those that passed, and those
        still above the tolerance after `MAX_ROUNDS` (the table's error then says so).
        """
        passed: list[float] = []
        failing: dict[int, list[float]] = {}
        active = {
            k: (set(cells) if cells is not None else set(range(len(a.nodes) - 1)))
            if only in (None, k)
            else set()
            for k, a in enumerate(tab.axes)
        }
        for _ in range(MAX_ROUNDS):
            if not any(active.values()):
                break
            for k in range(len(tab.axes)):
                if active[k]:
                    active[k], ok, bad = self._split(tab, k, sorted(active[k]))
                    passed += ok
                    failing[k] = bad
        return passed + [m for k, ms in failing.items() if active[k] for m in ms]

    def _split(self, tab: CycleTable, k: int, cells: list[int]):
        """Compute the midpoints of ``cells`` on axis ``k``; insert them; the cells to split.

        Cells next to an isolated node are never split (nothing realisable lies inside),
        nor cells whose midpoint snaps onto an end (adjacent duty levels) or narrower
        than `MIN_WIDTH` of the axis.
        """
        ax = tab.axes[k]
        u_axis = k == len(tab.axes) - 1
        width = MIN_WIDTH * (ax.nodes[-1] - ax.nodes[0])
        keep, mids = [], []
        for c in cells:
            a, b = float(ax.nodes[c]), float(ax.nodes[c + 1])
            if ax.is_isolated(c) or ax.is_isolated(c + 1) or b - a < width:
                continue
            m = self.snap(0.5 * (a + b), self._sign) if u_axis else 0.5 * (a + b)
            if min(m - a, b - m) > 1e-12:
                keep.append(c)
                mids.append(m)
        if not mids:
            return set(), [], []
        cells, mids = keep, np.array(mids)
        truth = self._hyperplane(tab, k, mids)  # axis k replaced by the midpoints
        guess = np.stack([self._hyperplane_guess(tab, k, m) for m in mids], axis=k)
        W = self.checked[0]
        miss = relative_miss(guess @ W.T, truth @ W.T, tab.scales)
        per_cell = np.moveaxis(miss, k, 0).reshape(len(mids), -1).max(axis=1)
        where = ax.insert(mids)
        shape = list(tab.values.shape)
        shape[k] = len(ax.nodes)
        merged = np.empty(shape)
        new = np.setdiff1d(np.arange(len(ax.nodes)), where)
        np.moveaxis(merged, k, 0)[where] = np.moveaxis(tab.values, k, 0)
        np.moveaxis(merged, k, 0)[new] = np.moveaxis(truth, k, 0)
        tab.values = merged
        tab.scales = np.maximum(tab.scales, self._scales(truth))
        split = set()
        for c, m in zip(cells, per_cell, strict=True):
            if m > tab.tolerance:
                split.update((int(where[c]), int(where[c]) + 1))
        ok = [float(m) for m in per_cell if m <= tab.tolerance]
        return split, ok, [float(m) for m in per_cell if m > tab.tolerance]

    def _hyperplane(self, tab: CycleTable, k: int, xs: np.ndarray) -> np.ndarray:
        """Exact values on the grid with axis ``k``'s nodes replaced by ``xs``."""
        axes = [Axis(xs) if j == k else a for j, a in enumerate(tab.axes)]
        u_nodes = axes[-1].nodes
        cols = [self._columns(*self._point(axes, idx), u_nodes) for idx in _combos(axes[:-1])]
        return np.stack(cols).reshape([len(a.nodes) for a in axes] + [-1])

    def _hyperplane_guess(self, tab: CycleTable, k: int, x: float) -> np.ndarray:
        """The interpolant on the grid's other nodes with axis ``k`` at ``x``."""
        idx, w = hermite_weights(tab.axes[k], float(x))
        return np.tensordot(w, np.take(tab.values, idx, axis=k), axes=(0, k))

    # -- reading the tables ---------------------------------------------------------------
    def effective_command(self, u: float, sign: int) -> tuple[float, float]:
        """``(u_eff, mismatch)``: the continuous command whose gate edges are ``u``'s as
        the modulator rounds them (the tables are built without rounding), and how far
        the best match misses [fraction of a period]."""
        key = (float(u), sign)
        hit = self._u_eff.get(key)
        if hit is None:
            hit = _effective_command(self.system, float(u), sign)
            # A special command the rounded edges realise exactly is read exactly.
            target = _edges(self.system, float(u), sign, rounded=True)
            for uk in self.special_commands(sign):
                if abs(uk - float(u)) < 0.02:
                    if np.abs(_edges(self.system, uk, sign, rounded=False) - target).max() < 1e-12:
                        hit = (uk, 0.0)
            self._u_eff[key] = hit
        return hit

    def exact_means(self, X: np.ndarray, u: float, sign: int) -> tuple[dict[str, float], float]:
        """The exact cycle averages at the full state ``X`` by signal name, from one
        frozen run (no table), and their steady-state error estimate [1] (the speed
        ripple, second order in period means; see `cosim.engines.pss`)."""
        from cosim.ledger import delivered_branches

        cs, cc, L = self.cs, self.cs.circuit, self.layout
        speed = float(X[cs.shaft_index])
        if speed == 0.0:
            speed = sign * ZERO_SPEED
        caps = [float(X[j]) for j in self.caps]
        col = self._columns(speed, caps, np.array([self.effective_command(u, sign)[0]]))[0]
        xm, z, p = col[L["X"]], col[L["z"]], col[L["p"]]
        out = dict(zip(cs.state_names, map(float, xm), strict=True))
        for k, b in enumerate(cc.circuit.branches):
            out[f"{b.name}.i"], out[f"{b.name}.p"] = float(z[cc.nv + k]), float(p[k])
        for c in cs.couplings:
            out[f"{c.name}.torque"] = c.torque_per_amp * float(xm[c.state_index])
        rege = delivered_branches(cc.circuit.branches, self.system.damper.storage)
        out["p_rege"] = float(sum(p[k] for k in rege))
        ripple = float(col[L["ripple"]][0]) / cs.inertia / max(abs(speed), 1e-12)
        return out, 8.0 * (0.5 * ripple) ** 2

    def columns(self, X: np.ndarray, u: float, sign: int) -> np.ndarray:
        """Interpolated columns at the full state ``X`` and command ``u``."""
        speed = float(X[self.cs.shaft_index])
        tab = self.table(sign, speed)
        if sign * speed < 0:  # held shaft about to move the other way: the zero node
            speed = float(tab.axes[0].nodes[0 if sign > 0 else -1])
        if not self.caps:
            return self.speed_slice(tab, u, sign)(speed)
        u_eff, _ = self.effective_command(u, sign)
        point = [speed] + [float(X[j]) for j in self.caps] + [u_eff]
        return tab(np.array(point))

    def speed_slice(self, tab: CycleTable, u: float, sign: int) -> SpeedSlice:
        """``tab`` contracted at command ``u`` (memoised per table and command)."""
        key = (id(tab), float(u), sign)
        sl = self._slices.get(key)
        if sl is None:
            if len(self._slices) > 4096:
                self._slices.clear()
            sl = self._slices[key] = SpeedSlice(tab, self.effective_command(u, sign)[0])
        return sl

    def columns_many(self, X: np.ndarray, u: float, sign: int) -> np.ndarray:
        """`columns` at many states (rows of ``X``) under one command and direction."""
        if self.caps or not len(X):
            return np.array([self.columns(x, u, sign) for x in X]).reshape(len(X), -1)
        speeds = X[:, self.cs.shaft_index]
        tab = self.table(sign, float(np.max(np.abs(speeds))))
        zero = tab.axes[0].nodes[0 if sign > 0 else -1]
        return self.speed_slice(tab, u, sign)(np.where(sign * speeds < 0, zero, speeds))

    def average(self, X: np.ndarray, inputs: dict[str, float], direction: int, t: float = 0.0):
        """``(X with mean currents, mean z, mean branch powers, None)``, as the averaged
        model's `AveragedModel.average` (the slow integrator reads either)."""
        col = self.columns(X, float(inputs["u"]), 1 if direction >= 0 else -1)
        L = self.layout
        Xa = X.copy()
        fast = self.fast
        Xa[fast] = col[L["X"]][fast]
        return Xa, col[L["z"]], col[L["p"]], None

    def fast_time_constant(self) -> float:
        """The slowest time constant of the fast states over the tables' configurations [s]."""
        return max((tab.time_constant for tab in self.tables.values()), default=0.0)

    @functools.cached_property
    def fast(self) -> np.ndarray:
        """Indices of the fast (inductor) states in ``X``."""
        return np.setdiff1d(np.arange(self.cs.n), self.slow)


# -- helpers -------------------------------------------------------------------------------
def _top(tab: CycleTable) -> float:
    """The largest |speed| a table covers [rad/s]."""
    return float(np.max(np.abs(tab.axes[0].nodes)))


def _combos(axes):
    return list(np.ndindex(*[len(a.nodes) for a in axes]))


def _slowest_fast_mode(fcs: CompiledSystem, caps: list[int]) -> float:
    """Largest time constant of the inductor currents over the configurations met [s]."""
    cc = fcs.circuit
    ind = [j for j, b in enumerate(cc.states) if b.kind == "inductor"]
    if not ind:
        return 0.0
    tau = 0.0
    for cfg in list(cc._cache.values()):
        A = cfg.Ae[np.ix_(ind, ind)]
        re = np.linalg.eigvals(A).real
        slow = re[re < 0]
        if len(slow):
            tau = max(tau, -1.0 / float(slow.max()))
    return tau


def duty_kinks(system: System, sign: int, n: int = 4001) -> list[float]:
    """Commands where a gate edge's slope in ``u`` jumps (the duty map's kinks) [1]."""
    us = np.linspace(0.0, 1.0, n)
    # Each gate's on time: continuous in u (its edges jump where a duty reaches 0).
    edges = np.array([_edges(system, u, sign, rounded=False) for u in us])
    edges = edges[:, 1::2] - edges[:, 0::2]
    d2 = np.abs(edges[2:] - 2 * edges[1:-1] + edges[:-2]).max(axis=1)
    typical = np.median(d2) if len(d2) else 0.0
    hits = np.flatnonzero((d2 > 1e-9) & (d2 > 50 * typical)) + 1
    kinks: list[float] = []
    for i in hits:
        if i < 2 or i > n - 3:
            continue
        j = int(np.argmax(np.abs(edges[i + 1] - 2 * edges[i] + edges[i - 1])))
        s0 = (edges[i - 1, j] - edges[i - 2, j]) / (us[i - 1] - us[i - 2])
        s1 = (edges[i + 2, j] - edges[i + 1, j]) / (us[i + 2] - us[i + 1])
        if s0 == s1:
            continue
        # The two lines' intersection: exact for a piecewise-affine duty map.
        uk = (edges[i + 1, j] - edges[i - 1, j] + s0 * us[i - 1] - s1 * us[i + 1]) / (s0 - s1)
        uk = round(float(uk), 9)  # 0.5, not 0.5000000000000002: kinks are nodes
        if 0.0 < uk < 1.0 and all(abs(uk - k) > 2.0 / n for k in kinks):
            kinks.append(uk)
    return kinks


def _edges(system: System, u: float, sign: int, *, rounded: bool) -> np.ndarray:
    """Every gate's on interval at command ``u`` as fractions of the period."""
    pwm = system.pwm if rounded else _continuous(system.pwm)
    duties = system.damper.gate_duties(u, sign)
    T = pwm.period
    out = []
    for g in sorted(duties):
        on, off = pwm.on_interval(duties[g])
        out += [on / T, off / T] if off > on else [0.0, 0.0]  # never on: one spelling
    return np.array(out)


_CONTINUOUS: dict = {}


def _continuous(pwm):
    """``pwm`` without its duty resolution (memoised: it is asked for at every edge)."""
    import dataclasses

    hit = _CONTINUOUS.get(id(pwm))
    if hit is None or hit[0] is not pwm:
        if len(_CONTINUOUS) > 64:
            _CONTINUOUS.clear()
        hit = _CONTINUOUS[id(pwm)] = (pwm, dataclasses.replace(pwm, resolution_bits=None))
    return hit[1]


def _effective_command(system: System, u: float, sign: int) -> tuple[float, float]:
    """The continuous command nearest ``u`` with ``u``'s rounded gate edges (see
    `CycleModel.effective_command`).

    The edges are piecewise affine in the command: secant steps on the edge that moves
    fastest land on the rounded one; the others follow where the duty map is one
    duty at a time (the paper's hybrid map, the gate logics), and the miss says where
    they do not.
    """
    if system.pwm.resolution_bits is None:
        return u, 0.0
    target = _edges(system, u, sign, rounded=True)

    def lengths(v: float, rounded: bool = False) -> np.ndarray:
        e = _edges(system, v, sign, rounded=rounded)
        return e[1::2] - e[0::2]  # on times: continuous in v, where edges may jump

    want = lengths(u, rounded=True)
    h = 1e-7 if u < 0.5 else -1e-7
    slope = (lengths(u + h) - lengths(u)) / h
    v = u
    if np.any(slope):
        j = int(np.argmax(np.abs(slope)))
        for _ in range(4):
            got = lengths(v)[j]
            if abs(got - want[j]) <= 1e-15:
                break
            v = min(max(v + (want[j] - got) / slope[j], 0.0), 1.0)
    return v, float(np.abs(_edges(system, v, sign, rounded=False) - target).max())


def _content_key(system: System, cs: CompiledSystem) -> str:
    """What the tables depend on: the circuit's numbers, the carrier and the control."""
    import dataclasses

    from cosim.compiled import topology_key

    cc = cs.circuit
    pwm = dataclasses.replace(system.pwm, resolution_bits=None)
    coup = np.array([[c.emf_per_speed, c.torque_per_amp, c.state_index] for c in cs.couplings])
    return table_key(
        topology_key(system),
        cc.r_states,
        cc.e_states,
        cc.K,
        cc.dyn_values,
        coup,
        np.array([pwm.frequency, pwm.dead_time]),
        # The control as the gates see it: every gate's edges over a grid of commands.
        np.array([_edges(system, u, sg, rounded=False) for sg in (1, -1) for u in _KEY_US]),
    )


#: Commands at which the gate edges enter a table's key.
_KEY_US = np.linspace(0.0, 1.0, 257)


def _load(path) -> CycleTable | None:
    try:
        with open(path, "rb") as f:
            tab = pickle.load(f)
        return tab if isinstance(tab, CycleTable) else None
    except Exception:  # absent, stale or unreadable: build again
        return None


def cycle_model(system: System) -> CycleModel:
    """The `CycleModel` of ``system`` (one per system object, see `System.derived`)."""
    return system.derived("_cycle_model", CycleModel)


def slow_rhs(model: CycleModel, X: np.ndarray, inputs: dict[str, float]) -> np.ndarray:
    """Derivatives of every state at ``X`` [SI/s]: the slow ones from the cycle
    averages (capacitor current over C, the mechanics with the mean motor currents), the
    fast ones zero (they are at their cycle average)."""
    cs, cc = model.cs, model.cs.circuit
    w = float(X[cs.shaft_index])
    mode = 1 if w > 0 else (-1 if w < 0 else 0)
    Xa, za, _, _ = model.average(X, inputs, mode or 1)
    d = np.zeros(cs.n)
    for j in model.caps:
        d[j] = za[cc.nv + cc.state_branch_index[j]] / cc.dyn_values[j]
    im = np.array([Xa[c.state_index] for c in cs.couplings])
    d[cs.ns :] = cs.mech_rhs(X[cs.ns :], im, cs.input_vector(inputs), mode)
    return d


def cycle_equilibrium(
    model: CycleModel,
    inputs: dict[str, float],
    x: np.ndarray,
    solved: list[int],
    floor: np.ndarray,
    tolerance: float,
    max_iterations: int = 30,
) -> tuple[np.ndarray, int, float]:
    """Equilibrium of the cycle model's slow dynamics under constant commands.

    Newton with a forward-difference Jacobian on the ``solved`` states (the others, as
    the shaft angle, drift); steps are halved while they do not lower the residual.
    Returns ``(state, iterations, distance)``, ``distance`` the last step relative to
    ``max(|x|, floor)`` [1] (converged where ``distance <= tolerance``).
    """
    x = x.astype(float).copy()
    idx = np.asarray(solved, dtype=int)

    def f(xv):
        return slow_rhs(model, xv, inputs)[idx]

    fx = f(x)
    distance = np.inf
    for k in range(max_iterations):
        scale = np.maximum(np.abs(x[idx]), floor)
        J = np.empty((len(idx), len(idx)))
        for c, j in enumerate(idx):
            h = 1e-6 * scale[c]
            xp = x.copy()
            xp[j] += h
            J[:, c] = (f(xp) - fx) / h
        try:
            step = np.linalg.solve(J, -fx)
        except np.linalg.LinAlgError:
            return x, k, np.inf
        distance = float(np.max(np.abs(step) / scale))
        lam, base = 1.0, float(np.max(np.abs(fx)))
        for _ in range(8):
            xn = x.copy()
            xn[idx] += lam * step
            fn = f(xn)
            if float(np.max(np.abs(fn))) < base or lam < 1e-2:
                break
            lam *= 0.5
        x, fx = xn, fn
        if distance <= tolerance:
            return x, k + 1, distance
    return x, max_iterations, distance
