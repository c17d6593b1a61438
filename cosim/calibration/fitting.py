"""`calibrate`: a fit of named parameters on part of a data set, judged on the rest,
and the fitted model file it writes."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cosim.calibration.least_squares import CORRELATION_FLAG, Fit, fit_least_squares
from cosim.calibration.replay import (
    SENSOR_PREFIX,
    Replay,
    _split,
    _system_for,
    check_jobs,
    prefetch,
    replay,
    run_pool,
    simulate_experiment,
)
from cosim.errors import ParameterError
from cosim.experiments import (
    FITTABLE,
    DataSet,
    Experiment,
    noise_level,
)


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
    jobs: int = 1,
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
    jobs : int
        Worker processes running the experiments of an evaluation side by side
        (`run_pool`); 1: all in this process.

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
    check_jobs(jobs)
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
    pool = run_pool(jobs)
    try:
        result, tr, ho, start_replay = _fit(
            train,
            hold,
            fit,
            x0,
            lo,
            hi,
            fidelity,
            cache,
            pool,
            dict(starts=starts, seed=seed, max_nfev=max_nfev, verbose=verbose, progress=progress),
        )
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    values = dict(zip(fit, result.values, strict=True))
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


def _fit(train, hold, fit, x0, lo, hi, fidelity, cache, pool, options):
    """The least-squares fit on ``train`` and the replays that judge it."""
    sigma = {
        (e.name, n): noise_level(m.y, float(m.sensor.quantum))
        for e in train
        for n, m in e.measured.items()
    }

    def residuals(x: np.ndarray) -> np.ndarray:
        vals = dict(zip(fit, x, strict=True))
        prefetch(train, vals, fidelity=fidelity, cache=cache, pool=pool)
        out = []
        for e in train:
            pred, _ = simulate_experiment(e, vals, fidelity=fidelity, cache=cache)
            out += [(pred[n] - m.y) / sigma[(e.name, n)] for n, m in e.measured.items()]
        return np.concatenate(out)

    run = dict(fidelity=fidelity, cache=cache, pool=pool)
    start_replay = replay(train, dict(zip(fit, x0, strict=True)), **run)
    result = fit_least_squares(residuals, x0, lo, hi, fit, **options)
    values = dict(zip(fit, result.values, strict=True))
    tau = start_replay.baseline_tau
    tr = replay(train, values, baseline_tau=tau, **run)
    ho = replay(hold, values, baseline_tau=tau, **run) if hold else None
    return result, tr, ho, start_replay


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
