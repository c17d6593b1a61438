"""What ``cosim simulate --out`` writes: chosen signals, window and rows, sized before the run.

A short probe run (a few PWM periods) gives the rows per second and the signal names;
from them the output is estimated before the run, and refused in one line when it would
exceed `MAX_ROWS` rows, `MAX_BYTES` of files, or `MAX_MEMORY` of samples held in memory
(the last also without ``--out``: ``--t-end 1e9``). ``--signals``, ``--window T0:T1``,
``--every N`` and ``--max-rows N`` bring it down. With a window or thinning, a switched
run computes only the exported rows: the exact states on a uniform grid of
`SAMPLES_PER_PERIOD` per PWM period, one in ``N`` kept.

Samples that are too far apart for the fastest winding time constant ``L/R`` cannot be
integrated by trapezoids (at 490.2 Hz the default 20 rows per period are 102 µs apart
against the damper's 65 µs, and the trapezoid mean of the torque is 1.8 % off), so a
switched export always has the exact per-period averages beside it, and says whether the
samples resolve ``L/R`` (spacing at most ``L/R / RESOLVE``). Thinned below one row per
period, the averages are over blocks of whole periods, so that file is no longer.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cosim.errors import ParameterError
from cosim.output import atomic_path

__all__ = [
    "MAX_ROWS",
    "MAX_BYTES",
    "MAX_MEMORY",
    "RESOLVE",
    "ExportPlan",
    "plan_export",
    "write_export",
    "fastest_time_constant",
]

#: Largest number of rows ``simulate --out`` writes unless --window/--every/--max-rows.
MAX_ROWS = 10_000_000
#: Largest size of the files ``simulate --out`` writes (CSV, MAT, cycle averages) [B].
MAX_BYTES = 100e6
#: Largest memory the samples of one run may take [B].
MAX_MEMORY = 2e9
#: Samples resolve a time constant τ when they are at most τ / RESOLVE apart [1].
RESOLVE = 10
#: The switched engine's rows per PWM period (`cosim.engines.switched_common`).
SAMPLES_PER_PERIOD = 20
#: Bytes per value: a CSV float as pandas writes it (about 20 characters and a comma),
#: a MAT double.
CSV_VALUE_BYTES, MAT_VALUE_BYTES = 21, 8
#: Signals a run without ``--out`` makes beside its states (summary, steady state).
SUMMARY_SIGNALS = 8
#: PWM periods of the switched probe run.
PROBE_PERIODS = 4
#: Length of the averaged probe run [s].
PROBE_SPAN = 0.02  # (its row count does not grow with the span)


def _size(n: float) -> str:
    for unit, scale in (("PB", 1e15), ("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= scale:
            return f"{n / scale:.3g} {unit}"
    return f"{n:.0f} B"


def fastest_time_constant(system) -> float:
    """Smallest winding ``L / R`` of the system's motors [s] (inf without motors)."""
    params = system.parameters
    taus = [
        params[f"{m.name}.inductance"].value / params[f"{m.name}.resistance"].value
        for m in system.motors
        if f"{m.name}.inductance" in params and params[f"{m.name}.resistance"].value > 0
    ]
    return min(taus, default=math.inf)


def parse_window(text: str | None, t_end: float) -> tuple[float, float] | None:
    """``"T0:T1"`` [s] -> ``(T0, T1)`` inside ``[0, t_end]``; an empty end means t_end."""
    if text is None:
        return None
    parts = text.split(":")
    try:
        t0 = float(parts[0]) if parts[0].strip() else 0.0
        t1 = float(parts[1]) if len(parts) == 2 and parts[1].strip() else t_end
    except ValueError:
        t0 = t1 = math.nan
    if len(parts) != 2 or not (0.0 <= t0 < t1 <= t_end):
        raise ParameterError(
            f"--window {text!r}; accepted: T0:T1 [s] with 0 <= T0 < T1 <= --t-end ({t_end:g})"
        )
    return t0, t1


@dataclass
class ExportPlan:
    """The rows and signals of one ``simulate`` run and its export, sized before the run.

    Attributes
    ----------
    window : tuple of float
        Exported time window [s].
    every : int
        One exported row in ``every`` [1].
    signals : list of str or None
        Exported signals (None: every time series).
    t_eval : ndarray or None
        The switched run's rows [s], when a window or thinning is asked for.
    estimate : dict
        ``rows`` (exported), ``columns``, ``bytes`` (files), ``memory`` [B].
    """

    window: tuple[float, float]
    every: int
    signals: list[str] | None
    t_eval: np.ndarray | None
    estimate: dict[str, Any] = field(default_factory=dict)


def _probe(system, args: argparse.Namespace, t_end: float):
    from cosim.simulation import simulate

    span = PROBE_PERIODS * system.pwm.period if args.fidelity == "switched" else PROBE_SPAN
    span = min(span, t_end)
    return simulate(system, u=args.u, t_span=(0.0, span), fidelity=args.fidelity), span


def _check_signals(names: list[str] | None, available: list[str]) -> None:
    unknown = [n for n in names or () if n not in available]
    if unknown:
        some = ", ".join(available[:8])
        raise ParameterError(
            f"--signals {unknown[0]}: not a signal of this run; accepted: {some}, ... "
            f"({len(available)} in all; the CSV header of a short run lists them)"
        )


def _options(args: argparse.Namespace, t_end: float):
    """The checked ``--signals`` (names: by `_check_signals`), ``--window``, ``--every``,
    ``--max-rows``, before anything is computed."""
    chosen = [f"--{n.replace('_', '-')}" for n in ("signals", "window", "every", "max_rows")]
    given = [
        o
        for o, n in zip(chosen, ("signals", "window", "every", "max_rows"), strict=True)
        if getattr(args, n) is not None
    ]
    if given and not args.out:
        raise ParameterError(f"{given[0]} chooses what --out writes; give --out DIR too")
    signals = [s.strip() for s in args.signals.split(",")] if args.signals else None
    for name in ("every", "max_rows"):
        value = getattr(args, name)
        if value is not None and value < 1:
            flag = f"--{name.replace('_', '-')}"
            raise ParameterError(f"{flag} = {value}; accepted: an integer >= 1")
    return signals, parse_window(args.window, t_end)


def _refuse_memory(memory: float, held: float, width: int, periods: float, t_end: float, hint: str):
    if memory > MAX_MEMORY:
        kept = f"{held:.3g} rows of {width} signals"
        kept += f" and {periods:.3g} PWM periods" if periods else ""
        raise ParameterError(
            f"--t-end {t_end:g} s: the run would hold about {kept} ({_size(memory)} in "
            f"memory; accepted up to {_size(MAX_MEMORY)}); shorten --t-end{hint}"
        )


def plan_export(system, args: argparse.Namespace, t_end: float) -> ExportPlan:
    """Probe the run, choose its rows, and refuse (one line) what would not fit.

    Raises
    ------
    ParameterError
        The run's samples would exceed `MAX_MEMORY`, or the export `MAX_ROWS` or
        `MAX_BYTES`; an unknown ``--signals`` name; a bad ``--window``/``--every``; one
        of these without ``--out``.
    """
    signals, window = _options(args, t_end)
    probe, span = _probe(system, args, t_end)  # a few periods: the rows and the names
    columns = probe.export_columns()
    _check_signals(signals, columns)
    selected = window is not None or args.every is not None or args.max_rows is not None
    w0, w1 = window or (0.0, t_end)
    switched = args.fidelity == "switched"
    # The switched engine writes rows per PWM period (chosen ones: SAMPLES_PER_PERIOD);
    # the averaged one a fixed number over the run (400 samples) and its events.
    rate = len(probe.t) / span if switched else len(probe.t) / t_end
    rows_full = rate * t_end
    if switched and selected:
        rate = SAMPLES_PER_PERIOD / system.pwm.period
    every = args.every or 1
    if args.max_rows is not None:
        every = max(every, math.ceil(rate * (w1 - w0) / args.max_rows))
    rows = rate * (w1 - w0) / every
    n_cols = len(signals) if signals is not None else len(columns)
    n_cycle = len(probe.cycle) - 1 if probe.cycle is not None else 0
    periods = t_end / system.pwm.period if probe.cycle is not None else 0.0
    held = rows if switched and selected else rows_full
    # Written, every exported signal is made; otherwise the states and the few signals
    # of the summary (the others are computed on demand, never).
    width = n_cols if args.out else len(probe.state_names) + SUMMARY_SIGNALS
    memory = (held * width + periods * n_cycle) * MAT_VALUE_BYTES
    hint = ", or with --out choose rows (--window, --every, --max-rows)" if switched else ""
    _refuse_memory(memory, held, width, periods, t_end, "" if selected else hint)
    t_eval = None
    if switched and selected:
        t_eval = np.arange(w0, w1, every * system.pwm.period / SAMPLES_PER_PERIOD)
        t_eval = t_eval if t_eval[-1] >= w1 else np.append(t_eval, w1)
        rows = len(t_eval)
    cycle_cols = len(signals) if signals is not None else n_cycle
    cycle_rows = min(periods * (w1 - w0) / t_end, rows)  # blocks of periods (_cycle_csv)
    size = rows * (n_cols + 1) * (CSV_VALUE_BYTES + MAT_VALUE_BYTES)
    size += cycle_rows * (cycle_cols + 2) * CSV_VALUE_BYTES
    if args.out and (rows > MAX_ROWS or size > MAX_BYTES):
        raise ParameterError(
            f"--out {args.out}: about {rows:.3g} rows of {n_cols} signals ({_size(size)} "
            f"of CSV, MAT and cycle averages) exceed the limit of {MAX_ROWS:.0e} rows or "
            f"{_size(MAX_BYTES)}; choose --signals, --window T0:T1, --every N or --max-rows N"
        )
    estimate = {"rows": rows, "columns": n_cols, "bytes": size, "memory": memory}
    return ExportPlan((w0, w1), every, signals, t_eval, estimate)


def _rows(result, plan: ExportPlan) -> np.ndarray:
    """Indices of the exported rows of ``result``."""
    t = result.t
    eps = 1e-12 * max(1.0, abs(plan.window[1]))
    inside = np.flatnonzero((t >= plan.window[0] - eps) & (t <= plan.window[1] + eps))
    return inside if plan.t_eval is not None else inside[:: plan.every]


def _cycle_csv(result, plan: ExportPlan, columns: list[str], path: Path, rows: int) -> int:
    """Write the exact averages over whole PWM periods in the window; returns the block.

    Each row is the time-weighted mean over ``block`` consecutive periods (1 unless the
    samples are thinned below one row per period: the file has no more rows than the
    samples, ``rows``).
    """
    import pandas as pd

    starts = result.cycle["t"]
    ends = np.append(starts[1:], result.t[-1])
    eps = 1e-12 * max(1.0, abs(plan.window[1]))
    idx = np.flatnonzero((starts >= plan.window[0] - eps) & (ends <= plan.window[1] + eps))
    block = max(1, math.ceil(len(idx) / max(rows, 1)))
    cuts = np.arange(0, len(idx), block)
    dt = (ends - starts)[idx]
    span = np.add.reduceat(dt, cuts) if len(idx) else dt

    def means(v: np.ndarray) -> np.ndarray:
        return np.add.reduceat(v[idx] * dt, cuts) / span if len(idx) else v[idx]

    names = [c for c in columns if c in result.cycle]
    frame = pd.DataFrame(
        {f"{c} [{result.signals.get(c, '')}]": means(result.cycle[c]) for c in names}
    )
    last = np.minimum(cuts + block, len(idx)) - 1
    frame.insert(0, "t_end [s]", ends[idx][last] if len(idx) else [])
    frame.insert(0, "t_start [s]", starts[idx][cuts] if len(idx) else [])
    with atomic_path(path) as tmp:
        frame.to_csv(tmp, index=False)
    return block


def _sampling(result, plan: ExportPlan, t: np.ndarray, tau: float) -> dict[str, Any]:
    """How the exported rows were taken and whether they resolve ``tau``."""
    spacing = float(np.max(np.diff(t))) if len(t) > 1 else math.inf
    if result.cycle is None:
        how = (
            "the averaged model's samples (400 over the run and one at every event; its "
            "signals are cycle averages already)"
        )
        return {"rows_are": how, "largest_spacing": spacing, "resolves_fastest": None}
    if plan.t_eval is None:
        how = f"the engine's rows ({SAMPLES_PER_PERIOD} per PWM period, every edge and event)"
    else:
        how = f"exact states on a uniform grid, {SAMPLES_PER_PERIOD} per PWM period, one in {plan.every}"
    return {
        "rows_are": how,
        "largest_spacing": spacing,
        "resolves_fastest": bool(spacing <= tau / RESOLVE),
    }


def write_export(result, plan: ExportPlan, out: Path, system) -> dict[str, Any]:
    """Write CSV, MAT, cycle averages (switched) and figure into ``out``; what was written."""
    out.mkdir(parents=True, exist_ok=True)
    stem = f"{result.system}_{result.fidelity}"
    rows = _rows(result, plan)
    columns = plan.signals or result.export_columns()
    files: dict[str, Any] = {}
    with atomic_path(out / f"{stem}.csv") as tmp:
        result.to_csv(tmp, columns=columns, rows=rows)
    files["csv"] = str(out / f"{stem}.csv")
    with atomic_path(out / f"{stem}.mat") as tmp:
        result.to_mat(tmp, columns=columns, rows=rows)
    files["mat"] = str(out / f"{stem}.mat")
    tau = fastest_time_constant(system)
    info = {
        "rows": len(rows),
        "signals": len(columns),
        "window": list(plan.window),
        "every": plan.every,
        "fastest_time_constant": tau,
        **_sampling(result, plan, result.t[rows], tau),
        "cycle_averages": None,
    }
    if result.cycle is not None:
        path = out / f"{stem}_cycle_averages.csv"
        info["cycle_average_block"] = _cycle_csv(result, plan, columns, path, len(rows))
        info["cycle_averages"] = files["cycle_averages"] = str(path)
    files["figure"] = str(out / f"{stem}.png")
    with atomic_path(out / f"{stem}.png") as tmp:
        plot_run(result, system.damper.storage, tmp)
    files["export"] = info
    return files


def export_line(info: dict[str, Any]) -> str:
    """One line saying what the export holds and where exact means are."""
    head = (
        f"exported {info['rows']} rows of {info['signals']} signals "
        f"({info['window'][0]:g}..{info['window'][1]:g} s, one row in {info['every']})"
    )
    resolves = info["resolves_fastest"]
    if resolves is None:
        return f"{head}: {info['rows_are']}"
    gap, tau = info["largest_spacing"], info["fastest_time_constant"]
    if resolves:
        return (
            f"{head}: rows at most {gap:.3g} s apart resolve L/R = {tau:.3g} s; exact "
            f"per-period averages in {info['cycle_averages']}"
        )
    return (
        f"note: {head}: rows up to {gap:.3g} s apart do NOT resolve L/R = {tau:.3g} s, so "
        f"means of the samples are off; take means from the exact per-period averages in "
        f"{info['cycle_averages']}"
    )


#: PWM periods shown in the ripple panels of the run figure.
RIPPLE_PERIODS = 3


def plot_run(result, storage: str, path: Path | str) -> None:
    """`run_figure` saved as PNG at ``path``."""
    run_figure(result, storage).savefig(path, dpi=110)


def run_figure(result, storage: str):
    """The run at a glance: the currents' ripple over the last periods, the mechanics over
    the whole run (switched: per-period averages as steps), in a 2 × 2 grid.

    ``storage`` is the element that takes the regenerated energy (its current ``.i`` is
    the load current). Returns a `matplotlib.figure.Figure` (no pyplot state).
    """
    from matplotlib.figure import Figure

    ex = result.extra
    fig = Figure(figsize=(10, 6))
    axes = fig.subplots(2, 2)
    t = result.t
    if result.cycle is not None and len(result.cycle["t"]) > RIPPLE_PERIODS:
        t_zoom = float(result.cycle["t"][-RIPPLE_PERIODS - 1])
        zoom, scale = f"last {RIPPLE_PERIODS} PWM periods", 1e3
        xlabel = f"t − {t_zoom:.6g} s [ms]"
    else:  # no PWM periods (averaged): no ripple to show, the whole run
        t_zoom, zoom, scale, xlabel = float(t[0]), "whole run (no ripple)", 1.0, "t [s]"
    sel = t >= t_zoom
    for ax, name in zip(axes[:, 0], (ex["damper_current"], f"{storage}.i"), strict=True):
        if name in result.data:
            shift = t_zoom if scale != 1.0 else 0.0
            ax.plot((t[sel] - shift) * scale, result[name][sel], lw=0.9)
        ax.set_ylabel(f"{name} [{result.signals.get(name, 'A')}]")
        ax.set_title(f"{name}: {zoom}", fontsize=9)
        ax.set_xlabel(xlabel)
    for ax, key in zip(axes[:, 1], ("speed", "damper_torque"), strict=True):
        name = ex[key]
        ct, cv = result.cycle_average(name)
        if result.cycle is not None:
            ends = np.append(ct[1:], t[-1])
            # A last, partial period has an exact mean too, but over another span.
            full = ends - ct >= (ends - ct).max() * (1 - 1e-9)
            ct, cv, ends = ct[full], cv[full], ends[full]
            ax.step(np.append(ct, ends[-1]), np.append(cv, cv[-1]), where="post", lw=1.0)
            title = f"{name}: whole run, per-PWM-period averages"
        else:
            ax.plot(ct, cv, lw=1.0)
            title = f"{name}: whole run"
        ax.set_title(title, fontsize=9)
        ax.set_ylabel(f"{name} [{result.signals.get(name, '')}]")
        ax.set_xlabel("t [s]")
    fig.suptitle(f"{result.system}, {result.fidelity}", fontsize=10)
    fig.tight_layout()
    return fig
