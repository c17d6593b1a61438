"""What every path of the switched engine shares: periods, output rows, result assembly.

The NumPy exact path (`cosim.engines.switched`) and the ``solve_ivp`` path
(`cosim.engines.switched_ivp`) walk the same PWM periods, cut at the same gate edges,
write their output rows as the compiled kernel does (`Sampler`), and sum the same cycle
averages (`CycleSums`); all three paths end in `finish`, which assembles the `Result`.
"""

from __future__ import annotations

import time as _time
from collections.abc import Iterator

import numpy as np

from cosim.engines.run import Run
from cosim.ledger import delivered_branches
from cosim.result import CircuitSamples, EventLog, Result, build_result

__all__ = [
    "SAMPLES_PER_PERIOD",
    "CycleSums",
    "Sampler",
    "finish",
    "kernel_events",
    "period_cuts",
    "periods",
]

#: Output rows per PWM period of a switched run by default (besides every edge and event).
SAMPLES_PER_PERIOD = 20


def periods(run: Run) -> Iterator[tuple[float, float]]:
    """``(start, end)`` [s] of every PWM period of the run, the last one cut at its end.

    Starts are ``t0 + k T`` (no accumulated rounding); a remainder shorter than 1e-9 T
    at the end is rounding, not a period.
    """
    t0, t1 = run.t_span
    T = run.system.pwm.period
    t_period, k = t0, 0
    while t_period < t1 - 1e-9 * T:
        p_end = t0 + (k + 1) * T
        if p_end > t1 - 1e-9 * T:
            p_end = t1
        yield t_period, p_end
        t_period = p_end
        k += 1


def period_cuts(cuts: list[float], p_end: float) -> list[tuple[float, float]]:
    """The non-empty pieces ``(ta, tb)`` [s] between the edges ``cuts`` up to ``p_end``."""
    cuts = [c for c in cuts if c < p_end] + [p_end]
    return [(ta, tb) for ta, tb in zip(cuts[:-1], cuts[1:], strict=True) if tb > ta]


class CycleSums:
    """Per-period averages of the Python paths: states, tableau rows and branch powers."""

    def __init__(self) -> None:
        self.t: list = []
        self.X: list = []
        self.z: list = []
        self.E: list = []

    def add(self, t_start: float, dt: float, int_X, int_z, dE) -> None:
        """One period from ``t_start`` of length ``dt`` [s]: the integrals over it [SI·s].

        ``int_X``, ``int_z``: integrals of the state and of the tableau rows; ``dE``: the
        energies [J] it moved.
        """
        self.t.append(t_start)
        self.X.append(int_X / dt)
        self.z.append(int_z / dt)
        self.E.append(dE / dt)

    def lists(self) -> tuple[list, list, list, list]:
        """``(starts, X means, z means, power means)``, as `finish` takes them."""
        return self.t, self.X, self.z, self.E


class Sampler:
    """Output rows of the Python paths, as the compiled kernel writes them.

    ``run.t_eval``: exactly those instants; otherwise a regular grid from ``t0`` with
    spacing ``run.max_step`` (default: a PWM period over `SAMPLES_PER_PERIOD`) and the
    end of every segment. Rows strictly increase in time; each carries the configuration
    key of the segment that covers it.
    """

    def __init__(self, run: Run) -> None:
        self.t0 = run.t_span[0]
        self.times = run.t_eval
        self.dt = run.max_step or run.system.pwm.period / SAMPLES_PER_PERIOD
        self.ends = run.t_eval is None
        self.j = 0
        self.last = -np.inf
        self.rows_t: list = []
        self.rows_X: list = []
        self.keys: list = []

    def _at(self, j: int) -> float:
        if self.times is not None:
            return float(self.times[j]) if j < len(self.times) else np.inf
        return self.t0 + j * self.dt

    def pending(self, t_end: float) -> bool:
        """Whether an output instant falls before ``t_end`` [s]."""
        return self._at(self.j) < t_end

    def take(self, t_new: float) -> np.ndarray:
        """The output instants before ``t_new`` [s] not yet written (and moves past them)."""
        out = []
        while (ts := self._at(self.j)) < t_new:
            if ts > self.last:
                out.append(ts)
            self.j += 1
        if out:
            self.last = out[-1]
        return np.array(out)

    def add(self, ts: np.ndarray, X: np.ndarray, key) -> None:
        """Rows ``X`` (one per instant in ``ts``) in configuration ``key``."""
        self.rows_t.extend(ts.tolist())
        self.rows_X.extend(X)
        self.keys.extend([key] * len(ts))

    def end(self, t: float, X: np.ndarray, key) -> None:
        """A segment ends at ``t`` [s] in state ``X``."""
        if self.ends and t > self.last:
            self.add(np.array([t]), X[None, :], key)
            self.last = t

    def result(self, X: np.ndarray, key) -> tuple[np.ndarray, np.ndarray, np.ndarray, list]:
        """``(t, X, codes, keys)``: instants left at the very end take the end state."""
        rest = self.take(np.inf) if self.times is not None else np.zeros(0)
        self.add(rest, np.repeat(X[None, :], len(rest), axis=0), key)
        key_list = list(dict.fromkeys(self.keys))
        pos = {k: i for i, k in enumerate(key_list)}
        codes = np.array([pos[k] for k in self.keys], dtype=np.intp)
        return np.array(self.rows_t), np.array(self.rows_X), codes, key_list


def kernel_events(times: np.ndarray, codes: np.ndarray, diode_names: list[str]) -> EventLog:
    """The compiled kernel's events as an `EventLog`, its codes decoded by one table lookup.

    Parameters
    ----------
    times : numpy.ndarray
        Event instants [s].
    codes : numpy.ndarray
        The kernel's event codes: ``2 j`` (``2 j + 1``), diode or clamp ``j`` turned on
        (off); -1, the shaft stopped (``direction``); -2 / -3, it broke away forwards /
        backwards (``breakaway``).
    diode_names : list of str
        Branch name of every diode and clamp, in guard order.
    """
    table = ["breakaway", "breakaway", "direction"]
    table += [f"{name}:{state}" for name in diode_names for state in ("on", "off")]
    idx = np.asarray(codes, dtype=np.intp) + 3
    kinds = np.array(table, dtype=object)[idx].tolist()
    # Counts by kind in order of first occurrence, as the Python paths book them.
    used, first, count = np.unique(idx, return_index=True, return_counts=True)
    counts: dict[str, int] = {}
    for j in np.argsort(first, kind="stable"):
        kind = table[used[j]]
        counts[kind] = counts.get(kind, 0) + int(count[j])
    return EventLog(times, kinds, counts)


def cycle_means(cycles) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(X, z, powers)`` means per PWM period, one row each, from the engine's sums."""
    cyc_t, cyc_int_X, cyc_int_z, cyc_E = cycles
    k = len(cyc_t)
    return tuple(np.asarray(a, dtype=float).reshape(k, -1) for a in (cyc_int_X, cyc_int_z, cyc_E))


def _cycle_signals(run: Run, cycles) -> dict[str, np.ndarray]:
    """Cycle averages by signal name from ``(starts, X means, z means, power means)``."""
    cs = run.compiled
    cc = cs.circuit
    nv = cc.nv
    cyc_t = cycles[0]
    cycle = {"t": np.asarray(cyc_t, dtype=float)}
    CX, CZ, CE = cycle_means(cycles)
    for j, name in enumerate(cs.state_names):
        cycle[name] = CX[:, j]
    for k, b in enumerate(cc.circuit.branches):
        cycle[f"{b.name}.i"] = CZ[:, nv + k]
        cycle[f"{b.name}.p"] = CE[:, k]
    for c in cs.couplings:
        cycle[f"{c.name}.torque"] = c.torque_per_amp * CX[:, c.state_index]
    st_idx = delivered_branches(cc.circuit.branches, run.system.damper.storage)
    cycle["p_rege"] = CE[:, st_idx].sum(axis=1)
    return cycle


def finish(
    run: Run,
    Tm: np.ndarray,
    Xs: np.ndarray,
    codes: np.ndarray,
    key_list: list,
    E_end: np.ndarray,
    X_end: np.ndarray,
    stats: dict,
    t_wall: float,
    cycles,
    events: EventLog,
) -> Result:
    """Signals at the output rows, cycle averages and the ledger.

    ``Tm`` [s], ``Xs`` [SI]: the output rows; ``codes``: the configuration index (into
    ``key_list``) in force at each row; ``E_end``, ``X_end``: the energy integrals [J]
    (they start at 0) and the state [SI] at the end of the run; ``t_wall``: the
    `time.perf_counter` reading at the run's start [s]; ``cycles``: ``(starts, X means,
    z means, power means)`` per PWM period.
    Circuit signals are derived when first read (`cosim.result.CircuitSamples`).
    """
    t_asm = _time.perf_counter()
    cc = run.compiled.circuit
    circuit = CircuitSamples(Xs, codes, [cc.configuration(k) for k in key_list], cc)
    stats["configurations"] = cc.cache_size
    stats["rows"] = len(Tm)
    E = np.vstack([np.zeros(len(E_end)), E_end])
    result = build_result(
        run.system,
        "switched",
        Tm,
        Xs,
        circuit,
        None,
        E,
        run.schedule,
        stats,
        cycle=_cycle_signals(run, cycles),
        events=events,
        ends=((run.t_span[0], run.x0), (run.t_span[1], X_end)),
    )
    # The raw means, for what derives from whole periods (`cosim.engines.frozen`).
    result.extra["cycle_means"] = cycle_means(cycles)
    now = _time.perf_counter()
    stats["assembly_time"] = now - t_asm  # result assembly, after the propagation
    stats["wall_time"] = now - t_wall
    stats["periods_per_second"] = stats["pwm_periods"] / stats["wall_time"]
    return result
