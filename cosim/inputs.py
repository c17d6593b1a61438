"""Command schedules: piecewise-constant inputs updated at a control rate."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from cosim.errors import ParameterError
from cosim.parameters import check_value
from cosim.system import System

__all__ = ["Schedule", "make_schedule"]

Command = float | Sequence[float] | np.ndarray | Callable[[float], float]


@dataclass(frozen=True)
class Schedule:
    """Inputs held constant between update instants (zero-order hold).

    Parameters
    ----------
    times : numpy.ndarray
        Update instants [s], increasing, starting at the span start.
    values : dict
        Input name -> array of values, one per update instant.
    """

    times: np.ndarray
    values: dict[str, np.ndarray]

    def index(self, t: float) -> int:
        """Index of the update in force at time ``t`` [s]."""
        return max(int(np.searchsorted(self.times, t, side="right")) - 1, 0)

    def at(self, t: float) -> dict[str, float]:
        """Input values at time ``t`` [s]."""
        k = self.index(t)
        return {n: float(v[k]) for n, v in self.values.items()}

    def values_at(self, t: np.ndarray) -> dict[str, np.ndarray]:
        """Input values at many instants ``t`` [s] at once (name -> array)."""
        k = np.maximum(np.searchsorted(self.times, np.asarray(t), side="right") - 1, 0)
        return {n: np.asarray(v, dtype=float)[k] for n, v in self.values.items()}

    def next_change(self, t: float) -> float:
        """First update instant after ``t`` [s] (inf if none)."""
        k = int(np.searchsorted(self.times, t, side="right"))
        return float(self.times[k]) if k < len(self.times) else np.inf


def make_schedule(
    system: System,
    t_span: tuple[float, float],
    *,
    u: Command | None = None,
    inputs: Mapping[str, Command] | None = None,
    control_rate: float = 50.0,
) -> Schedule:
    """Build and validate the input schedule of one run.

    Parameters
    ----------
    system : System
        Whose inputs are scheduled.
    t_span : tuple of float
        ``(t0, t_end)`` [s].
    u : float, sequence or callable, optional
        Damper command in [0, 1]; a sequence is applied at ``control_rate``, a callable
        ``u(t)`` is sampled at it.
    inputs : mapping, optional
        Mechanism inputs by name (same forms as ``u``).
    control_rate : float
        Update rate of sequences and callables [Hz] (paper: 50 Hz).
    """
    t0, t1 = t_span
    check_value("control_rate", control_rate, 0.0, lower_open=True, unit="Hz")
    specs = {i.name: i for i in system.inputs}
    given: dict[str, Command] = dict(inputs or {})
    unknown = sorted(set(given) - set(specs) - {"u"})
    if unknown:
        raise ParameterError(
            f"input {unknown[0]!r} is unknown for {system.name}; accepted: {', '.join(specs)}"
        )
    if u is not None:
        given["u"] = u
    n_steps = max(int(np.ceil((t1 - t0) * control_rate - 1e-9)), 1)
    grid = t0 + np.arange(n_steps) / control_rate
    series: dict[str, np.ndarray] = {}
    varying = False
    for name, spec in specs.items():
        cmd = given.get(name, spec.default)
        if callable(cmd):
            vals = np.array([float(cmd(t)) for t in grid])
            varying = True
        elif np.ndim(cmd) == 0:
            vals = np.full(n_steps, float(cmd))  # type: ignore[arg-type]
        else:
            arr = np.asarray(cmd, dtype=float).ravel()
            if len(arr) == 0:
                raise ParameterError(f"input {name} is an empty sequence")
            vals = np.concatenate([arr, np.full(max(n_steps - len(arr), 0), arr[-1])])[:n_steps]
            varying = True
        for v in vals:
            check_value(name, v, spec.lower, spec.upper, unit=spec.unit)
        series[name] = vals
    if not varying:
        return Schedule(np.array([t0]), {k: v[:1] for k, v in series.items()})
    return _delayed(system, Schedule(grid, series), t1)


def _delayed(system: System, schedule: Schedule, t1: float) -> Schedule:
    """Shift the inputs that have a dead time by it (exact for held commands).

    A held command delayed by ``τ`` is the same command held from ``t_k + τ``: the
    update instants become the union of both grids; before ``t0 + τ`` a delayed input
    keeps its first value (the system is taken to rest at its first command).
    """
    delays = {}
    for spec in system.inputs:
        tau = system.value(spec.delay) if spec.delay else 0.0
        if tau > 0.0 and spec.name in schedule.values:
            delays[spec.name] = tau
    if not delays:
        return schedule
    grid = schedule.times
    times = np.unique(np.concatenate([grid, *(grid + tau for tau in delays.values())]))
    times = times[times < t1]
    keep = np.concatenate([[True], np.diff(times) > 1e-12 * max(1.0, abs(t1))])
    times = times[keep]
    values = {}
    for name, v in schedule.values.items():
        at = times - delays.get(name, 0.0)
        k = np.clip(
            np.searchsorted(grid, at + 1e-12 * max(1.0, abs(t1)), side="right") - 1, 0, None
        )
        values[name] = np.asarray(v)[k]
    return Schedule(times, values)
