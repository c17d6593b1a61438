"""Replays of recorded experiments through their systems, the errors of a model and of
the lag baseline, and the cached, optionally parallel runs behind them."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cosim.calibration.least_squares import Fit, fit_least_squares
from cosim.errors import ParameterError
from cosim.experiments import (
    DataSet,
    Experiment,
    Measured,
    noise_level,
    structured_system,
)

SENSOR_PREFIX = "sensor."
#: Compiled systems kept per replay or calibration (the last ones evaluated).
CACHE_SIZE = 8
#: Range of the baseline's lag time constant [s].
LAG_RANGE = (1e-3, 10.0)


# -- the baseline ----------------------------------------------------------------------
def lag_response(
    times: np.ndarray, command: np.ndarray, tau: float, y0: float, t: np.ndarray
) -> np.ndarray:
    """A first-order lag of a held command, exact between updates.

    Parameters
    ----------
    times, command : numpy.ndarray
        Update instants [s] and the values held from them (zero-order hold).
    tau : float
        Time constant [s], > 0.
    y0 : float
        Output at ``t[0]``.
    t : numpy.ndarray
        Output instants [s], increasing.
    """
    y = np.empty(len(t))
    k = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 1)
    state, t_prev = y0, float(t[0])
    for j, tj in enumerate(t):
        # Walk over the command updates between the previous output and this one.
        kk = int(np.searchsorted(times, t_prev, side="right"))
        while kk < len(times) and times[kk] <= tj:
            c = command[kk - 1] if kk > 0 else command[0]
            state = c + (state - c) * math.exp(-(times[kk] - t_prev) / tau)
            t_prev = float(times[kk])
            kk += 1
        c = command[k[j]]
        state = c + (state - c) * math.exp(-(tj - t_prev) / tau)
        t_prev = float(tj)
        y[j] = state
    return y


def _baseline_input(exp: Experiment, m: Measured, system) -> str:
    """The input whose value is ``m``'s commanded equilibrium, or ``"zero"``."""
    if m.baseline:
        if m.baseline != "zero" and m.baseline not in exp.inputs:
            raise ParameterError(
                f"{exp.path}: measured {m.name} baseline = {m.baseline!r} is not an input "
                f"of the experiment; accepted: zero, {', '.join(exp.inputs)}"
            )
        return m.baseline
    if system is not None and m.name == system.mechanism.states[0].name:
        for spec in system.mechanism.inputs:
            if spec.unit == "rad" and spec.name in exp.inputs:
                return spec.name
    return "zero"


def _baseline(exp: Experiment, m: Measured, source: str, tau: float) -> np.ndarray:
    if source == "zero":
        return m.sensor.apply(np.zeros_like(m.t))
    return lag_response(exp.times, exp.inputs[source], tau, float(m.y[0]), m.t)


def fit_baseline(experiments: Sequence[Experiment], system) -> Fit:
    """Fit the baseline's lag time constant [s] to ``experiments`` (noise-weighted)."""
    pairs = []
    for e in experiments:
        for m in e.measured.values():
            src = _baseline_input(e, m, system)
            if src != "zero":
                pairs.append((e, m, src, noise_level(m.y, float(m.sensor.quantum))))
    if not pairs:
        return Fit(["tau"], np.array([math.nan]), np.array([math.nan]), np.zeros((1, 1)), 0.0,
                   0, 0, True, "no signal has a commanded equilibrium")  # fmt: skip

    def res(x: np.ndarray) -> np.ndarray:
        return np.concatenate([(_baseline(e, m, s, x[0]) - m.y) / sd for e, m, s, sd in pairs])

    return fit_least_squares(res, [0.1], [LAG_RANGE[0]], [LAG_RANGE[1]], ["tau"])


# -- replay ----------------------------------------------------------------------------
def _errors(pred: np.ndarray, y: np.ndarray) -> dict[str, float]:
    e = pred - y
    return {
        "rms": float(np.sqrt(np.mean(e**2))),
        "max": float(np.max(np.abs(e))),
        "final": float(abs(e[-1])),
    }


def _system_for(exp: Experiment, overrides: Mapping[str, float], cache: dict) -> Any:
    # Keyed by the values, so experiments that share them share one compiled system.
    merged = {**exp.parameters, **overrides}
    structure = tuple(sorted((k, v) for k, v in exp.structure.items() if k != "clip_inputs"))
    root = (exp.system, structure)
    key = (root, tuple(sorted(merged.items())))
    if key in cache:
        cache[key] = cache.pop(key)  # most recently used last
        return cache[key]
    base = cache.get((root, ()))
    if base is None:
        base = cache[(root, ())] = structured_system(exp.system, exp.structure)
    cache[key] = base.with_parameters(merged) if merged else base
    # Each entry holds a compiled model: keep the base systems and the last few.
    fitted = [k for k in cache if k != RUNS and k[1]]
    for k in fitted[: max(len(fitted) - CACHE_SIZE, 0)]:
        del cache[k]
    return cache[key]


def input_range(exp: Experiment, system) -> tuple[dict[str, np.ndarray], dict[str, int]]:
    """The experiment's commands within their inputs' declared ranges.

    A command outside its range raises `ParameterError` naming the experiment, the
    input, the sample and its time, unless the experiment's ``[structure]`` sets
    ``clip_inputs``: then it is clipped to the range (a servo stops at its end stops)
    and counted in the second value (input -> clipped samples).
    """
    specs = {i.name: i for i in system.inputs}
    clip = bool(exp.structure.get("clip_inputs", False))
    out, clipped = {}, {}
    for name, v in exp.inputs.items():
        spec = specs.get(name)
        if spec is None:
            out[name] = v
            continue
        bad = np.flatnonzero((v < spec.lower) | (v > spec.upper))
        if bad.size and not clip:
            k = int(bad[0])
            raise ParameterError(
                f"{exp.path}: input {name} = {v[k]:.6g} {spec.unit} at command sample {k} "
                f"(t = {exp.times[k]:.4g} s) is outside [{spec.lower:.6g}, {spec.upper:.6g}] "
                f"({bad.size} samples); set clip_inputs = true in [structure] to clip it"
            )
        if bad.size:
            clipped[name] = int(bad.size)
        out[name] = np.clip(v, spec.lower, spec.upper)
    return out, clipped


def _split(values: Mapping[str, float]) -> tuple[dict[str, float], dict[str, dict]]:
    """System overrides, and sensor values by signal (``sensor.<signal>.<field>``)."""
    sys_vals: dict[str, float] = {}
    sensors: dict[str, dict[str, float]] = {}
    for name, v in values.items():
        if name.startswith(SENSOR_PREFIX):
            sig, fld = name[len(SENSOR_PREFIX) :].rsplit(".", 1)
            sensors.setdefault(sig, {})[fld] = float(v)
        else:
            sys_vals[name] = float(v)
    return sys_vals, sensors


def simulate_experiment(
    exp: Experiment,
    values: Mapping[str, float] | None = None,
    *,
    fidelity: str = "averaged",
    cache: dict | None = None,
) -> tuple[dict[str, np.ndarray], Any]:
    """Replay one experiment; returns (sensor readings predicted at the sample times, result).

    Parameters
    ----------
    exp : Experiment
        The experiment.
    values : mapping, optional
        Parameter values [SI] on top of the experiment's: system parameters by name and
        sensor fields as ``sensor.<signal>.<field>``.
    fidelity : {"averaged", "switched"}
        Engine.
    cache : dict, optional
        Built base systems by name, reused across calls.
    """
    sys_vals, sensors = _split(values or {})
    cache = {} if cache is None else cache
    runs = cache.setdefault(RUNS, {})
    key = _run_key(exp, sys_vals, fidelity)
    if key not in runs:
        _remember(runs, key, _run(exp, sys_vals, fidelity, cache))
    true, res = runs[key]
    pred = {name: m.sensor.apply(true[name], sensors.get(name)) for name, m in exp.measured.items()}
    return pred, res


#: Cache key of the runs memo, and runs kept in it (sensor fields need no new run).
RUNS = "runs"
RUNS_KEPT = 64


def _run_key(exp: Experiment, sys_vals: Mapping[str, float], fidelity: str) -> tuple:
    return (str(exp.path), exp.name, fidelity, tuple(sorted(sys_vals.items())))


def _remember(runs: dict, key: tuple, value: tuple) -> None:
    # A fit's Jacobian steps each parameter from one point: keep that point's runs
    # (sensor fields reuse them) and the last few.
    runs[key] = value
    for k in list(runs)[: max(len(runs) - RUNS_KEPT, 0)]:
        del runs[k]


def run_pool(jobs: int) -> Executor | None:
    """Worker processes for the runs of `replay` and `calibrate` (None for ``jobs`` = 1:
    every run in this process).

    Each worker builds the compiled systems it meets once and keeps them for the pool's
    life, so a fit pays the build once per worker, not once per evaluation.
    """
    check_jobs(jobs)
    return None if jobs == 1 else ProcessPoolExecutor(max_workers=int(jobs))


def check_jobs(jobs: int) -> None:
    """``jobs`` is a whole number of worker processes in [1, 256]."""
    if isinstance(jobs, bool) or not isinstance(jobs, int | np.integer) or not 1 <= jobs <= 256:
        raise ParameterError(f"jobs = {jobs!r}: a whole number of worker processes in [1, 256]")


#: The compiled systems of a worker process of `run_pool` (see `_worker_run`).
_WORKER_CACHE: dict = {}


def _worker_run(exp: Experiment, sys_vals: Mapping[str, float], fidelity: str):
    return _run(exp, sys_vals, fidelity, _WORKER_CACHE)


def prefetch(
    exps: Sequence[Experiment],
    values: Mapping[str, float] | None,
    *,
    fidelity: str,
    cache: dict,
    pool: Executor | None,
) -> None:
    """Run in ``pool`` every experiment whose run at ``values`` the cache lacks (the
    sequential replay that follows finds them all); nothing without a pool."""
    if pool is None:
        return
    sys_vals, _ = _split(values or {})
    runs = cache.setdefault(RUNS, {})
    todo = {_run_key(e, sys_vals, fidelity): e for e in exps}
    todo = {k: e for k, e in todo.items() if k not in runs}
    futures = {k: pool.submit(_worker_run, e, sys_vals, fidelity) for k, e in todo.items()}
    for k, f in futures.items():
        _remember(runs, k, f.result())


def _run(exp: Experiment, sys_vals: Mapping[str, float], fidelity: str, cache: dict):
    """The true values of the measured signals at their sample times, and the result."""
    from cosim.simulation import simulate

    system = _system_for(exp, sys_vals, cache)
    check_inputs(exp, system)
    commands, clipped = input_range(exp, system)
    init = dict(exp.initial_state)
    states = [s.name for s in system.mechanism.states]
    for name, m in exp.measured.items():
        if name in states and name not in init and not m.sensor.free:
            s = m.sensor
            # The first reading through the sensor's inverse (away from its dead zone).
            init[name] = (float(m.y[0]) - float(s.bias)) / float(s.gain)
    inputs = {n: v for n, v in commands.items() if n != "u"}
    res = simulate(
        system,
        u=commands.get("u"),
        inputs=inputs,
        t_span=exp.t_span,
        fidelity=fidelity,
        control_rate=exp.control_rate,
        initial_state=init,
    )
    check_measured(exp, res.signals)
    res.stats["clipped_inputs"] = clipped
    return {name: np.interp(m.t, res.t, res[name]) for name, m in exp.measured.items()}, res


def check_inputs(exp: Experiment, system) -> None:
    """Every commanded input of ``exp`` exists in ``system``."""
    names = {i.name for i in system.inputs}
    for n in exp.inputs:
        if n not in names:
            raise ParameterError(
                f"{exp.path}: input {n!r} is unknown for {system.name}; "
                f"accepted: {', '.join(sorted(names))}"
            )


def check_measured(exp: Experiment, signals: Mapping[str, str]) -> None:
    """Every measured signal is a model signal (``signals``: name -> unit) in its unit."""
    for name, m in exp.measured.items():
        if name not in signals:
            raise ParameterError(
                f"{exp.path}: measured {name!r} is not a signal of the model "
                "(`cosim simulate --out` lists them)"
            )
        if signals[name] != m.unit:
            raise ParameterError(
                f"{exp.path}: measured {name} is in {m.unit}, the model's signal in {signals[name]}"
            )


@dataclass
class Replay:
    """Errors of a model and of the baseline on a set of experiments.

    Attributes
    ----------
    experiments : dict
        Experiment name -> signal -> {"model": {rms, max, final}, "baseline": {...}} [SI].
    model, baseline : dict
        Signal -> RMS error over every sample of every experiment [SI].
    baseline_tau : float
        The baseline lag's time constant [s].
    traces : dict
        Experiment -> signal -> (t, measured, model, baseline) for figures.
    trusted : bool
        False if an experiment's run is flagged by its engine.
    units : dict
        Signal -> SI unit of its errors.
    runs : dict
        Experiment -> {"wall_time": the engine's [s], "trusted": bool}.
    clipped : dict
        Experiment -> input -> number of command samples clipped to the input's declared
        range (``clip_inputs`` in the experiment's ``[structure]``); empty if none.
    """

    experiments: dict[str, dict[str, dict[str, dict[str, float]]]]
    model: dict[str, float]
    baseline: dict[str, float]
    baseline_tau: float
    traces: dict[str, dict[str, tuple]] = field(default_factory=dict, repr=False)
    trusted: bool = True
    units: dict[str, str] = field(default_factory=dict)
    runs: dict[str, dict[str, float]] = field(default_factory=dict)
    clipped: dict[str, dict[str, int]] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary: every attribute but the traces (arrays for figures)."""
        return {
            f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "traces"
        }

    def table(self) -> str:
        """One line per experiment and signal: model and baseline RMS / max / final."""
        lines = [
            f"{'experiment':<14} {'signal':<12} {'unit':<6} {'rms':>10} {'max':>10} "
            f"{'final':>10} | {'base rms':>10} {'base max':>10} {'base fin':>10}"
        ]
        for en, sigs in self.experiments.items():
            for sn, e in sigs.items():
                m, b = e["model"], e["baseline"]
                lines.append(
                    f"{en:<14} {sn:<12} {self.units.get(sn, ''):<6} {m['rms']:10.4g} "
                    f"{m['max']:10.4g} {m['final']:10.4g} | {b['rms']:10.4g} {b['max']:10.4g} "
                    f"{b['final']:10.4g}"
                )
        for sn in self.model:
            lines.append(
                f"{'all':<14} {sn:<12} {self.units.get(sn, ''):<6} {self.model[sn]:10.4g} "
                f"{'':>10} {'':>10} | {self.baseline[sn]:10.4g}"
            )
        lines.append(f"baseline: commanded equilibrium through a lag of {self.baseline_tau:.4g} s")
        if not self.trusted:
            lines.append("WARNING: an engine flagged a run; see stats")
        for en, c in self.clipped.items():
            lines.append(
                f"NOTE: {en}: commands clipped to their declared range: "
                + ", ".join(f"{n} ({k} samples)" for n, k in c.items())
            )
        return "\n".join(lines)

    def plot(self, folder: str | Path) -> list[str]:
        """Overlay figures (measured, model, baseline), one PNG per experiment."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        out = Path(folder)
        out.mkdir(parents=True, exist_ok=True)
        files = []
        for en, sigs in self.traces.items():
            fig, axes = plt.subplots(len(sigs), 1, sharex=True, figsize=(7, 2.4 * len(sigs)))
            for ax, (sn, (t, y, pm, pb)) in zip(np.atleast_1d(axes), sigs.items(), strict=True):
                ax.plot(t, y, ".", ms=2, color="0.5", label="measured")
                ax.plot(t, pm, lw=1.2, label="model")
                ax.plot(t, pb, lw=1.0, ls="--", label="baseline")
                ax.set_ylabel(f"{sn} [{self.units.get(sn, '')}]")
            np.atleast_1d(axes)[0].legend(fontsize=7)
            np.atleast_1d(axes)[-1].set_xlabel("t [s]")
            fig.suptitle(en)
            fig.tight_layout()
            path = out / f"replay_{en}.png"
            fig.savefig(path, dpi=110)
            plt.close(fig)
            files.append(str(path))
        return files


def _pooled(per_exp: list[dict[str, np.ndarray]]) -> dict[str, float]:
    acc: dict[str, list[np.ndarray]] = {}
    for d in per_exp:
        for k, v in d.items():
            acc.setdefault(k, []).append(v)
    return {k: float(np.sqrt(np.mean(np.concatenate(v) ** 2))) for k, v in acc.items()}


def replay(
    data: DataSet | Sequence[Experiment],
    values: Mapping[str, float] | None = None,
    *,
    fidelity: str = "averaged",
    baseline_tau: float | None = None,
    cache: dict | None = None,
    pool: Executor | None = None,
) -> Replay:
    """Run every experiment through its model; errors of the model and the baseline.

    Parameters
    ----------
    data : DataSet or sequence of Experiment
        The experiments.
    values : mapping, optional
        Parameter values [SI] on top of each experiment's (see `simulate_experiment`).
    fidelity : {"averaged", "switched"}
        Engine.
    baseline_tau : float, optional
        The baseline lag's time constant [s]; default: fitted to these experiments.
    cache : dict, optional
        Built systems, shared with other replays (see `simulate_experiment`).
    pool : Executor, optional
        Worker processes for the runs (`run_pool`); default: this process.
    """
    exps = list(data.experiments if isinstance(data, DataSet) else data)
    cache = {} if cache is None else cache
    out: dict[str, dict] = {}
    traces: dict[str, dict] = {}
    err_m, err_b = [], []
    trusted = True
    units: dict[str, str] = {}
    stats: dict[str, dict] = {}
    runs = []
    clipped: dict[str, dict[str, int]] = {}
    prefetch(exps, values, fidelity=fidelity, cache=cache, pool=pool)
    for e in exps:
        pred, res = simulate_experiment(e, values, fidelity=fidelity, cache=cache)
        runs.append((e, pred, res))
        ok = not res.stats.get("unheld_intervals", 0)
        trusted &= ok
        stats[e.name] = {"wall_time": float(res.stats.get("wall_time", math.nan)), "trusted": ok}
        if res.stats.get("clipped_inputs"):
            clipped[e.name] = dict(res.stats["clipped_inputs"])
    system = _system_for(exps[0], _split(values or {})[0], cache)
    tau = baseline_tau if baseline_tau is not None else float(fit_baseline(exps, system).values[0])
    for e, pred, _ in runs:
        out[e.name], traces[e.name] = {}, {}
        em, eb = {}, {}
        for name, m in e.measured.items():
            pb = _baseline(e, m, _baseline_input(e, m, system), tau)
            out[e.name][name] = {"model": _errors(pred[name], m.y), "baseline": _errors(pb, m.y)}
            traces[e.name][name] = (m.t, m.y, pred[name], pb)
            em[name], eb[name] = pred[name] - m.y, pb - m.y
            units[name] = m.unit
        err_m.append(em)
        err_b.append(eb)
    return Replay(out, _pooled(err_m), _pooled(err_b), tau, traces, trusted, units, stats, clipped)
