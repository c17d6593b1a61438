"""Replay recorded experiments through a model, measure its error, and fit it.

`replay` runs every experiment of a `cosim.experiments.DataSet` through its system and
reports, per experiment and measured signal, the RMS, largest and final error, beside a
trivial baseline: the commanded equilibrium through a first-order lag whose time
constant is fitted to the same data (the best such lag, so a model that loses to it is
plainly wrong). `calibrate` fits named parameters (of the system, or of a sensor, named
``sensor.<signal>.<field>``) by `scipy.optimize.least_squares` on the replay residuals
of every measured signal, each weighted by its noise as estimated from the data
(`cosim.experiments.noise_level`), with bounds from the parameters' declared ranges and
95 % confidence intervals from the Jacobian, ``(JᵀJ)⁻¹ s²``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cosim.errors import ParameterError
from cosim.experiments import (
    FITTABLE,
    DataSet,
    Experiment,
    Measured,
    noise_level,
    structured_system,
)
from cosim.models import load_override_file
from cosim.models.files import is_override_file

__all__ = [
    "Fit",
    "fit_least_squares",
    "lag_response",
    "Replay",
    "replay",
    "calibrate",
    "Calibration",
    "write_override_file",
    "load_override_file",
    "is_override_file",
]

SENSOR_PREFIX = "sensor."
#: Compiled systems kept per replay or calibration (the last ones evaluated).
CACHE_SIZE = 8
#: Range of the baseline's lag time constant [s].
LAG_RANGE = (1e-3, 10.0)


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
    key = (str(exp.path), exp.name, fidelity, tuple(sorted(sys_vals.items())))
    if key not in runs:
        runs[key] = _run(exp, sys_vals, fidelity, cache)
        # A fit's Jacobian steps each parameter from one point: keep that point's runs
        # (sensor fields reuse them) and the last few.
        for k in list(runs)[: max(len(runs) - RUNS_KEPT, 0)]:
            del runs[k]
    true, res = runs[key]
    pred = {name: m.sensor.apply(true[name], sensors.get(name)) for name, m in exp.measured.items()}
    return pred, res


#: Cache key of the runs memo, and runs kept in it (sensor fields need no new run).
RUNS = "runs"
RUNS_KEPT = 64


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


# -- calibration -----------------------------------------------------------------------
@dataclass
class Calibration:
    """Fitted parameters, errors on training and held-out experiments, the model file.

    Attributes
    ----------
    fit : Fit
        The parameter fit (values [SI] and 95 % half-widths).
    train, holdout : Replay or None
        Errors of the fitted model on the training and held-out experiments.
    start : Replay
        Errors of the model before the fit, on the training experiments.
    baseline : dict
        Signal -> baseline RMS error (lag fitted on the training experiments, evaluated
        on the held-out ones if any, else on the training ones) [SI].
    model_file : str or None
        The written model file.
    train_names, holdout_names : list of str
        Experiments fitted and held out.
    """

    fit: Fit
    train: Replay
    holdout: Replay | None
    start: Replay
    baseline: dict[str, float]
    model_file: str | None = None
    train_names: list[str] = field(default_factory=list)
    holdout_names: list[str] = field(default_factory=list)
    reasons: list[str] = field(default_factory=list)

    @property
    def converged(self) -> bool:
        """Whether the fit is to be trusted: no reason against it (see `calibrate`)."""
        return not self.reasons

    @property
    def fitted(self) -> dict[str, dict[str, Any]]:
        """Name -> {"value", "ci95", "note"} [SI]; note: "" or why the interval is not
        to be trusted."""
        notes = self.fit.notes or [""] * len(self.fit.names)
        return {
            n: {"value": float(v), "ci95": float(c), "note": note}
            for n, v, c, note in zip(
                self.fit.names, self.fit.values, self.fit.ci95, notes, strict=True
            )
        }

    def correlated(self, threshold: float = CORRELATION_FLAG) -> list[tuple[str, str, float]]:
        """Pairs of fitted names whose estimates correlate beyond ``threshold`` [1]: the
        data do not separate them."""
        r, names = self.fit.correlation, self.fit.names
        return [
            (names[i], names[j], float(r[i, j]))
            for i in range(len(names))
            for j in range(i + 1, len(names))
            if np.isfinite(r[i, j]) and abs(r[i, j]) > threshold
        ]

    def to_dict(self) -> dict[str, Any]:
        """The JSON object of ``cosim calibrate``."""
        return {
            "fitted": self.fitted,
            "train": self.train.model,
            "holdout": self.holdout.model if self.holdout else {},
            "baseline": self.baseline,
            "start": self.start.model,
            "model_file": self.model_file,
            "experiments": {"train": self.train_names, "holdout": self.holdout_names},
            "converged": self.converged,
            "reason": "; ".join(self.reasons) or "fit moved, cost decreased, beats the baseline",
            "message": self.fit.message,
            "nfev": self.fit.nfev,
            "starts": self.fit.starts,
            "cost": {"start": self.fit.cost_start, "end": self.fit.cost},
            "s2": self.fit.s2,
            "correlation": {
                "names": self.fit.names,
                "matrix": self.fit.correlation.tolist(),
                "flagged": [list(c) for c in self.correlated()],
            },
            "clipped": {**self.train.clipped, **(self.holdout.clipped if self.holdout else {})},
        }


def split_holdout(
    experiments: Sequence[Experiment], fraction: float, seed: int = 0
) -> tuple[list[Experiment], list[Experiment]]:
    """Split into training and held-out experiments (``fraction`` of them, at least one)."""
    from cosim.parameters import check_value

    check_value("holdout", fraction, 0.0, 1.0, upper_open=True)
    n = len(experiments)
    n_hold = int(round(fraction * n))
    if fraction > 0 and n_hold == 0:
        n_hold = 1
    if n_hold >= n:
        raise ParameterError(
            f"holdout = {fraction:g} leaves no experiment to fit ({n} in the data set)"
        )
    order = np.random.default_rng(seed).permutation(n)
    hold = sorted(order[:n_hold].tolist())
    return [e for i, e in enumerate(experiments) if i not in hold], [experiments[i] for i in hold]


def _bounds(names: Sequence[str], system, experiments: Sequence[Experiment]):
    """Start values and bounds [SI] of every fitted name, checked before any run."""
    x0, lo, hi = [], [], []
    params = system.parameters
    for name in names:
        if name.startswith(SENSOR_PREFIX):
            sig, _, fld = name[len(SENSOR_PREFIX) :].rpartition(".")
            owners = [e for e in experiments if sig in e.measured]
            if not owners or fld not in FITTABLE:
                raise ParameterError(
                    f"--fit {name}: a sensor field is sensor.<measured signal>.<field>, "
                    f"field one of {', '.join(FITTABLE)}"
                )
            if any(fld not in e.measured[sig].sensor.free for e in owners):
                raise ParameterError(
                    f'--fit {name}: declare {fld} = "fit" for {sig} in every experiment'
                )
            y = np.concatenate([e.measured[sig].y for e in owners])
            top = float(np.max(np.abs(y))) or 1.0
            start = {"dead_zone": 0.0, "bias": 0.0, "gain": 1.0, "saturation": top}
            # Finite ranges in the readings' own scale: the search's scaling needs them,
            # and a sensor beyond them (a dead zone ten times the largest reading) reads
            # nothing at all.
            bounds = {
                "dead_zone": (0.0, 10.0 * top),
                "bias": (-top, top),
                "gain": (1e-3, 1e3),
                "saturation": (0.0, 10.0 * top),
            }
            a, b = bounds[fld]
            assert fld in FITTABLE
            x0.append(start[fld]), lo.append(a), hi.append(b)
            continue
        system.value(name)  # an unknown name fails here, with suggestions
        p = params[name]
        span = p.upper - p.lower if math.isfinite(p.upper - p.lower) else abs(p.value) or 1.0
        # Open bounds are nudged inside: the model is not defined on them.
        lo.append(p.lower + (1e-9 * span if p.lower_open else 0.0))
        hi.append(p.upper - (1e-9 * span if p.upper_open else 0.0))
        x0.append(p.value)
    return x0, lo, hi


def calibrate(
    data: DataSet,
    fit: Sequence[str],
    *,
    holdout: float = 0.0,
    seed: int = 0,
    fidelity: str = "averaged",
    start: Mapping[str, float] | None = None,
    model_file: str | Path | None = None,
    starts: int = 1,
    max_nfev: int | None = None,
    verbose: int = 0,
    progress: Callable[[np.ndarray, float], None] | None = None,
) -> Calibration:
    """Fit named parameters to a data set; report errors on held-out experiments.

    Parameters
    ----------
    data : DataSet
        Experiments of one system.
    fit : sequence of str
        Names to fit: system parameters (``link.inertia``) or sensor fields declared
        ``"fit"`` (``sensor.load.i.bias``).
    holdout : float
        Fraction of the experiments kept out of the fit, in [0, 1).
    seed : int
        Seed of the random hold-out split.
    fidelity : {"averaged", "switched"}
        Engine.
    start : mapping, optional
        Start values [SI] (default: the model's values).
    model_file : str or Path, optional
        Where to write the fitted model (see `write_override_file`).
    starts : int
        Starts of the search (see `fit_least_squares`); the best is kept.
    max_nfev : int, optional
        Largest number of model evaluations per start (default: `least_squares`').
    verbose : int
        `least_squares`' verbosity (2: a line per iteration).
    progress : callable, optional
        ``progress(x, cost)`` at every evaluation (see `fit_least_squares`).

    The result is marked not converged (``Calibration.converged``, with its reasons)
    when `least_squares` did not converge, the estimate did not move from its start, the
    cost did not decrease, or the fitted model's error on the held-out experiments (the
    training ones without a hold-out) exceeds the baseline's on any signal.
    """
    exps = list(data.experiments)
    systems = sorted({e.system for e in exps})
    if len(systems) != 1:
        raise ParameterError(f"{data.path}: experiments use several systems ({', '.join(systems)})")
    if not fit:
        raise ParameterError("--fit names no parameter")
    cache: dict = {}
    system = _system_for(exps[0], {}, cache)
    x0, lo, hi = _bounds(fit, system, exps)
    for n, v in (start or {}).items():
        if n not in fit:
            raise ParameterError(
                f"start value for {n!r}, which is not fitted; fitted: {', '.join(fit)}"
            )
        x0[list(fit).index(n)] = float(v)
    train, hold = split_holdout(exps, holdout, seed)
    sigma = {
        (e.name, n): noise_level(m.y, float(m.sensor.quantum))
        for e in train
        for n, m in e.measured.items()
    }

    def residuals(x: np.ndarray) -> np.ndarray:
        vals = dict(zip(fit, x, strict=True))
        out = []
        for e in train:
            pred, _ = simulate_experiment(e, vals, fidelity=fidelity, cache=cache)
            out += [(pred[n] - m.y) / sigma[(e.name, n)] for n, m in e.measured.items()]
        return np.concatenate(out)

    start_replay = replay(train, dict(zip(fit, x0, strict=True)), fidelity=fidelity, cache=cache)
    result = fit_least_squares(
        residuals,
        x0,
        lo,
        hi,
        fit,
        starts=starts,
        seed=seed,
        max_nfev=max_nfev,
        verbose=verbose,
        progress=progress,
    )
    values = dict(zip(fit, result.values, strict=True))
    tau = start_replay.baseline_tau
    tr = replay(train, values, fidelity=fidelity, baseline_tau=tau, cache=cache)
    ho = replay(hold, values, fidelity=fidelity, baseline_tau=tau, cache=cache) if hold else None
    cal = Calibration(
        result,
        tr,
        ho,
        start_replay,
        (ho or tr).baseline,
        None,
        [e.name for e in train],
        [e.name for e in hold],
    )
    cal.reasons = _verdict(result, ho or tr)
    if model_file is not None:
        cal.model_file = write_override_file(model_file, exps, values, cal)
    return cal


def _verdict(fit: Fit, check: Replay) -> list[str]:
    """Why a fit is not to be trusted (empty: it is); ``check`` is the held-out replay."""
    reasons = []
    if not fit.success:
        reasons.append(f"least_squares did not converge ({fit.message})")
    if not fit.moved:
        reasons.append("no estimate moved from its start")
    if not fit.cost < fit.cost_start:
        reasons.append(f"the cost did not decrease ({fit.cost_start:.6g} -> {fit.cost:.6g})")
    for sig, err in check.model.items():
        base = check.baseline.get(sig, math.inf)
        if err > base:
            reasons.append(
                f"{sig}: model RMS {err:.4g} {check.units.get(sig, '')} exceeds the "
                f"baseline's {base:.4g}"
            )
    return reasons


# -- fitted model files ----------------------------------------------------------------
def write_override_file(
    path: str | Path, experiments: Sequence[Experiment], values: Mapping[str, float], cal=None
) -> str:
    """Write the fitted system as an override file that ``cosim simulate`` loads.

    The file names the base system (as the experiments do) and its parameters: those
    every experiment sets alike, then the fitted ones; sensor fields are recorded as
    comments (they are not part of the system).
    """
    base = experiments[0].system
    shared = {
        k: v
        for k, v in experiments[0].parameters.items()
        if all(e.parameters.get(k) == v for e in experiments)
    }
    sys_vals, sensors = _split(values)
    lines = ["# Fitted by cosim calibrate; load with `cosim simulate THIS_FILE`.", ""]
    lines.append(f"system = {_toml_str(base)}")
    lines += ["", "[parameters]"]
    for k, v in {**shared, **sys_vals}.items():
        ci = cal.fitted[k]["ci95"] if cal is not None and k in cal.fitted else None
        note = f"  # ± {ci:.3g} (95 %)" if ci is not None else ""
        lines.append(f"{_toml_str(k)} = {float(v)!r}{note}")
    for sig, fields in sensors.items():
        for f, v in fields.items():
            lines.append(f"# sensor {sig}: {f} = {v!r}")
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return str(out)


def _toml_str(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'
