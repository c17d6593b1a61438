"""The paper's damping experiment (§Experiment) at periodic steady state, found by shooting.

The test rig is driven from a 10 V supply through the driver motor while the damper's
command ``u`` steps from 0 to 1. The paper measures the cycle-average currents I₁
(driver), I₂ (damper) and I_r (load) and infers, from ``V_bb = I₁ R_m + n k ω`` and
``τ_d = n k I₂ = d ω``,

    d(u) = n² k² I₂ / (V_bb − I₁ R_m),
    P_rege / ω² = I_r² R_l / ω² = n² k² I_r² R_l / (V_bb − I₁ R_m)².

Here the same formulas are applied to simulated cycle-average currents, beside the true
mean load power over ω² (which includes the current ripple the formula misses).

The periodic steady state is a fixed point of the one-period state map
``X(T) = Φ(X(0))``. The rig has a slow mechanical pole (time constant ~40 ms) and fast
electrical ones (~65 µs), so period-by-period iteration contracts by only
``1 − T/τ`` per period; Newton's method on ``Φ(X) − X = 0`` with a finite-difference
monodromy matrix ``∂Φ/∂X`` converges in a few periods instead (PLECS's steady-state
analysis does the same). States that no equation depends on (the shaft angle) are left
out of the fixed-point problem: they only drift.
"""

from __future__ import annotations

import math
import time as _time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import sympy as sp

from cosim.comparison import relative_error
from cosim.compiled import compile_system
from cosim.errors import ParameterError
from cosim.parameters import check_value
from cosim.result import Result
from cosim.simulation import FIDELITIES, simulate
from cosim.system import System

__all__ = [
    "PeriodicSteadyState",
    "periodic_steady_state",
    "RigPoint",
    "RigRun",
    "RigExperiment",
    "rig_experiment",
    "DEFAULT_US",
]

#: The paper's commands: u = 0, 0.1, ..., 1.
DEFAULT_US = tuple(round(0.1 * k, 10) for k in range(11))

#: Floor of the per-state scale of the convergence test, by unit: a state near zero is
#: compared with this absolute size instead of its own magnitude.
_SCALE_FLOOR = {"A": 1e-3, "V": 1e-3, "rad/s": 1e-2, "rad": 1e-3}


@dataclass
class PeriodicSteadyState:
    """A periodic steady state found by shooting on the PWM period.

    Attributes
    ----------
    state : dict
        State at the start of a period [SI], by state name.
    result : Result
        One PWM period simulated from ``state``.
    periodic_states : list of str
        States of the fixed-point problem (the others, e.g. the shaft angle [rad], drift).
    iterations : int
        Newton iterations taken.
    residual : float
        ``max_j |Φ_j(X) − X_j| / s_j`` at ``state`` [1]; ``s_j = max(|X_j|, floor)``.
    distance : float
        Newton's estimate of the distance to the fixed point,
        ``max_j |((M − I)⁻¹ (Φ(X) − X))_j| / s_j`` [1]: the convergence criterion.
    tolerance : float
        Accepted ``distance`` [1].
    converged : bool
        Whether ``distance <= tolerance``.
    periods : int
        PWM periods simulated in all (Newton, finite differences, the final period).
    wall_time : float
        Wall-clock time of the search [s].
    """

    state: dict[str, float]
    result: Result
    periodic_states: list[str]
    iterations: int
    residual: float
    distance: float
    tolerance: float
    converged: bool
    periods: int
    wall_time: float

    def diagnostics(self) -> dict[str, Any]:
        """The convergence report as a plain dict."""
        return {
            "criterion": "max_j |((M - I)^-1 (Phi(X) - X))_j| / max(|X_j|, floor_j) <= tolerance",
            "tolerance": self.tolerance,
            "distance": self.distance,
            "residual": self.residual,
            "iterations": self.iterations,
            "converged": self.converged,
            "periods": self.periods,
            "wall_time": self.wall_time,
            "periodic_states": list(self.periodic_states),
        }


def _cyclic_states(system: System) -> set[str]:
    """Mechanical states that no derivative and no branch of the circuit depends on."""
    cs = compile_system(system)
    used: set[sp.Symbol] = set()
    for e in cs.mech_rhs_exprs:
        used |= sp.sympify(e).free_symbols
    for b in system.circuit.branches:
        for e in (*b.resistance, *b.emf):
            used |= sp.sympify(e).free_symbols
    used.add(system.mechanism.shaft_speed)
    return {str(s) for s in system.mechanism.states if s not in used}


def periodic_steady_state(
    system: System,
    *,
    u: float | None = None,
    inputs: Mapping[str, float] | None = None,
    fidelity: str = "switched",
    initial_state: Mapping[str, float] | None = None,
    tolerance: float = 1e-7,
    max_iterations: int = 12,
    rtol: float | None = None,
    atol: float | None = None,
) -> PeriodicSteadyState:
    """Solve ``Φ(X) = X`` for the one-PWM-period map by Newton's method.

    The monodromy matrix ``M = ∂Φ/∂X`` is built once by forward differences and reused
    (chord iterations); it is rebuilt when an iteration contracts by less than a factor
    of 5. Under the averaged fidelity the inductor currents are algebraic (L → 0) and
    are taken from the run, not solved for.

    Parameters
    ----------
    system : System
        The system; its PWM period ``T`` [s] is the shooting interval.
    u : float, optional
        Constant damper command in [0, 1] (default: the system's).
    inputs : mapping, optional
        Constant mechanism inputs by name.
    fidelity : {"switched", "averaged"}
        Engine of the state map.
    initial_state : mapping, optional
        Starting guess by state name [SI] (default: the system's initial state).
    tolerance : float
        Accepted Newton distance to the fixed point, relative per state [1].
    max_iterations : int
        Newton iterations before giving up (the result then has ``converged=False``).
    rtol, atol : float, optional
        Integrator tolerances passed to `cosim.simulate`.

    Returns
    -------
    PeriodicSteadyState
    """
    if fidelity not in FIDELITIES:
        raise ParameterError(
            f"fidelity = {fidelity!r} is unknown; accepted: {', '.join(FIDELITIES)}"
        )
    tolerance = check_value("tolerance", tolerance, 0.0, 1.0, lower_open=True)
    t_wall = _time.perf_counter()
    cs = compile_system(system)
    names = list(cs.state_names)
    units = list(cs.state_units)
    cyclic = _cyclic_states(system)
    inductors = {n for n, b in zip(names, cs.circuit.states, strict=False) if b.kind == "inductor"}
    inductors_idx = [names.index(n) for n in sorted(inductors)]
    solved = [
        j
        for j, n in enumerate(names)
        if n not in cyclic and not (fidelity == "averaged" and n in inductors)
    ]
    x = cs.x0.astype(float).copy()
    for k, v in (initial_state or {}).items():
        if k not in names:
            raise ParameterError(f"initial_state {k!r} is unknown; accepted: {', '.join(names)}")
        x[names.index(k)] = check_value(f"initial_state[{k}]", v)
    T = system.pwm.period
    periods = 0

    def phi(xv: np.ndarray) -> tuple[np.ndarray, Result]:
        nonlocal periods
        periods += 1
        r = simulate(
            system,
            u=u,
            inputs=inputs,
            t_span=(0.0, T),
            fidelity=fidelity,
            initial_state=dict(zip(names, map(float, xv), strict=True)),
            rtol=rtol,
            atol=atol,
        )
        return np.array([r[n][-1] for n in names], dtype=float), r

    def scale(xv: np.ndarray) -> np.ndarray:
        floor = np.array([_SCALE_FLOOR.get(units[j], 1e-3) for j in solved])
        return np.maximum(np.abs(xv[solved]), floor)

    def monodromy(xv: np.ndarray, fx: np.ndarray) -> np.ndarray:
        # Forward differences; the map is close to affine (piecewise-affine circuit,
        # linear shaft), so a relative step of 1e-5 balances truncation and solver noise.
        m = np.empty((len(solved), len(solved)))
        s = scale(xv)
        for c, j in enumerate(solved):
            xh = xv.copy()
            h = 1e-5 * s[c]
            xh[j] += h
            m[:, c] = (phi(xh)[0][solved] - fx[solved]) / h
        return m

    fx, res = phi(x)
    if fidelity == "averaged":
        x[inductors_idx] = fx[inductors_idx]
    M = None
    iterations = 0
    distance = residual = np.inf
    last_distance = np.inf
    while True:
        s = scale(x)
        F = fx[solved] - x[solved]
        residual = float(np.max(np.abs(F) / s)) if solved else 0.0
        if not solved:
            distance = 0.0
            break
        if M is None:
            M = monodromy(x, fx)
        step = np.linalg.solve(M - np.eye(len(solved)), -F)
        distance = float(np.max(np.abs(step) / s))
        if distance <= tolerance or iterations >= max_iterations:
            break
        if distance > 0.2 * last_distance:
            M = monodromy(x, fx)  # slow contraction: the chord matrix is stale
            step = np.linalg.solve(M - np.eye(len(solved)), -F)
        last_distance = distance
        x[solved] += step
        iterations += 1
        fx, res = phi(x)
        if fidelity == "averaged":
            x[inductors_idx] = fx[inductors_idx]
    if fidelity == "averaged":
        # The averaged run settles the inductor currents: report them at the start.
        x[inductors_idx] = np.array([res[names[j]][0] for j in inductors_idx])
    return PeriodicSteadyState(
        state=dict(zip(names, map(float, x), strict=True)),
        result=res,
        periodic_states=[names[j] for j in solved],
        iterations=iterations,
        residual=residual,
        distance=distance,
        tolerance=tolerance,
        converged=bool(distance <= tolerance),
        periods=periods,
        wall_time=_time.perf_counter() - t_wall,
    )


# -- the experiment ---------------------------------------------------------------------
@dataclass
class RigPoint:
    """One command of the experiment at periodic steady state.

    Attributes
    ----------
    u : float
        Damper command [1].
    damping : float
        The paper's ``d(u) = n²k² I₂ / (V_bb − I₁ R_m)`` [N·m·s/rad].
    p_rege_norm : float
        The paper's ``P_rege/ω² = n²k² I_r² R_l / (V_bb − I₁ R_m)²`` [W·s²/rad²].
    p_load_over_speed2 : float
        True mean load power over the squared mean speed [W·s²/rad²].
    speed : float
        Cycle-average shaft speed ω [rad/s].
    i1, i2, i_r : float
        Cycle-average driver, damper and load currents [A]; ``i2`` is counted positive
        when it brakes the shaft (the paper's sign).
    shooting : dict
        `PeriodicSteadyState.diagnostics` of the point.
    """

    u: float
    damping: float
    p_rege_norm: float
    p_load_over_speed2: float
    speed: float
    i1: float
    i2: float
    i_r: float
    shooting: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, float]:
        """The point in the JSON shape of ``cosim rig``."""
        keys = ("u", "damping", "p_rege_norm", "p_load_over_speed2", "speed", "i1", "i2", "i_r")
        return {k: float(getattr(self, k)) for k in keys}


@dataclass
class RigRun:
    """The commands of one PWM frequency at one fidelity."""

    f_pwm: float
    fidelity: str
    points: list[RigPoint]

    def to_dict(self) -> dict[str, Any]:
        """The run in the JSON shape of ``cosim rig``."""
        return {
            "f_pwm": float(self.f_pwm),
            "fidelity": self.fidelity,
            "points": [p.to_dict() for p in self.points],
        }


@dataclass
class RigExperiment:
    """The paper's damping experiment, simulated: runs per PWM frequency and fidelity."""

    system: str
    runs: list[RigRun]
    parameters: dict[str, float] = field(default_factory=dict)

    def to_dict(self, *, diagnostics: bool = False) -> dict[str, Any]:
        """``{"system", "runs": [{"f_pwm", "fidelity", "points": [...]}]}`` [SI].

        With ``diagnostics=True`` a top-level ``"shooting"`` list adds the convergence
        report of every point.
        """
        out: dict[str, Any] = {"system": self.system, "runs": [r.to_dict() for r in self.runs]}
        if diagnostics:
            out["shooting"] = [
                {"f_pwm": r.f_pwm, "fidelity": r.fidelity, "u": p.u, **p.shooting}
                for r in self.runs
                for p in r.points
            ]
        return out

    def to_pandas(self):
        """One row per point, with the shooting diagnostics as extra columns."""
        import pandas as pd

        rows = []
        for r in self.runs:
            for p in r.points:
                sh = p.shooting
                rows.append(
                    {
                        "f_pwm [Hz]": r.f_pwm,
                        "fidelity": r.fidelity,
                        "u [1]": p.u,
                        "damping [N·m·s/rad]": p.damping,
                        "p_rege_norm [W·s²/rad²]": p.p_rege_norm,
                        "p_load_over_speed2 [W·s²/rad²]": p.p_load_over_speed2,
                        "speed [rad/s]": p.speed,
                        "i1 [A]": p.i1,
                        "i2 [A]": p.i2,
                        "i_r [A]": p.i_r,
                        "shooting_iterations": sh.get("iterations"),
                        "shooting_distance [1]": sh.get("distance"),
                        "shooting_converged": sh.get("converged"),
                        "wall_time [s]": sh.get("wall_time"),
                    }
                )
        return pd.DataFrame(rows)

    def errors(self) -> list[dict[str, float]]:
        """Averaged model's relative error against the switched run, per f_pwm and u.

        ``(averaged − switched) / |switched|`` [1] for ``damping`` and ``p_rege_norm``
        (and ``p_load_over_speed2``), wherever both fidelities have the point.
        """
        out = []
        by_key = {(r.f_pwm, r.fidelity): r for r in self.runs}
        for (f, fid), run in by_key.items():
            if fid != "switched" or (f, "averaged") not in by_key:
                continue
            av = {round(p.u, 9): p for p in by_key[(f, "averaged")].points}
            for p in run.points:
                a = av.get(round(p.u, 9))
                if a is None:
                    continue
                out.append(
                    {
                        "f_pwm": f,
                        "u": p.u,
                        "damping": relative_error(a.damping, p.damping),
                        "p_rege_norm": relative_error(a.p_rege_norm, p.p_rege_norm),
                        "p_load_over_speed2": relative_error(
                            a.p_load_over_speed2, p.p_load_over_speed2
                        ),
                    }
                )
        return out

    def summary(self, threshold: float = 0.05) -> str:
        """Text: where the averaged model is off by more than ``threshold`` [1]."""
        lines = [
            f"{self.system}: averaged model against the switched circuit at periodic steady state"
        ]
        for e in self.errors():
            worst = max(abs(e["damping"]), abs(e["p_rege_norm"]))
            flag = f"OFF BY > {100 * threshold:g} %" if worst > threshold else "within"
            lines.append(
                f"  f_pwm = {e['f_pwm']:8.1f} Hz, u = {e['u']:.1f}: d error "
                f"{100 * e['damping']:+7.2f} %, P_rege/ω² error {100 * e['p_rege_norm']:+7.2f} %"
                f"  [{flag}]"
            )
        return "\n".join(lines)

    def plot(self, path: str | Path | None = None):
        """The paper's figure: d against u and P_rege/ω² against u, every run.

        Switched runs are markers (filled: the paper's formula; open: true mean load
        power over ω²), averaged runs lines. Returns the figure; saved if ``path``.
        """
        import matplotlib

        if path is not None:
            matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, (a1, a2) = plt.subplots(2, 1, sharex=True, figsize=(6.4, 6.4))
        markers = iter("os^vD<>")
        for r in self.runs:
            u = [p.u for p in r.points]
            d = [p.damping for p in r.points]
            pn = [p.p_rege_norm for p in r.points]
            pt = [p.p_load_over_speed2 for p in r.points]
            lab = f"{r.fidelity} {r.f_pwm:g} Hz"
            if r.fidelity == "averaged":
                (ln,) = a1.plot(u, d, "-", lw=1.2, label=lab)
                a2.plot(u, pn, "-", lw=1.2, color=ln.get_color(), label=lab)
                a2.plot(u, pt, ":", lw=1.0, color=ln.get_color(), label=f"{lab}, true mean")
            else:
                mk = next(markers, "o")
                (ln,) = a1.plot(u, d, mk, ls="none", label=lab)
                a2.plot(u, pn, mk, ls="none", color=ln.get_color(), label=lab)
                a2.plot(
                    u,
                    pt,
                    mk,
                    ls="none",
                    mfc="none",
                    color=ln.get_color(),
                    label=f"{lab}, true mean",
                )
        a1.set_ylabel("d [N·m·s/rad]")
        a2.set_ylabel("P_rege / ω² [W·s²/rad²]")
        a2.set_xlabel("u [1]")
        a1.set_title(f"{self.system}: the paper's formulas on cycle-average currents")
        a1.legend(fontsize=7)
        a2.legend(fontsize=7)
        fig.tight_layout()
        if path is not None:
            fig.savefig(path, dpi=120)
            plt.close(fig)
        return fig

    def write(self, out: str | Path) -> dict[str, str]:
        """Write ``rig.csv``, ``rig.json`` (with diagnostics) and ``rig.png`` into ``out``."""
        import json

        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        files = {"csv": out / "rig.csv", "json": out / "rig.json", "figure": out / "rig.png"}
        self.to_pandas().to_csv(files["csv"], index=False)
        files["json"].write_text(json.dumps(self.to_dict(diagnostics=True), indent=1))
        self.plot(files["figure"])
        return {k: str(v) for k, v in files.items()}


def _period_mean(result: Result, name: str) -> float:
    """Time average of one signal over a run [its unit]: exact cycle averages if switched."""
    if result.cycle is not None and name in result.cycle:
        t = np.append(result.cycle["t"], result.t[-1])
        return float(np.average(result.cycle[name], weights=np.diff(t)))
    y = result[name]
    span = result.t[-1] - result.t[0]
    return float(np.trapezoid(y, result.t) / span) if span > 0 else float(y[-1])


def rig_point(system: System, pss: PeriodicSteadyState, u: float) -> RigPoint:
    """The paper's formulas on the cycle-average currents of a periodic steady state."""
    r = pss.result
    cs = compile_system(system)
    damper = system.damper.motor
    driver = next(c for c in cs.couplings if c.name != damper)
    dmp = next(c for c in cs.couplings if c.name == damper)
    storage = system.damper.storage
    v_bb = system.value("supply.voltage")
    r_m = system.value(f"{driver.name}.resistance")
    r_l = system.value(f"{storage}.resistance")
    i1 = _period_mean(r, f"{driver.name}.i")
    speed = _period_mean(r, r.extra["speed"])
    direction = 1.0 if speed >= 0 else -1.0
    i2 = -direction * _period_mean(r, f"{damper}.i")  # braking current counted positive
    i_r = _period_mean(r, f"{storage}.i")
    p_load = _period_mean(r, r.extra["p_rege"])
    # The paper's n_d k_t (ideal gearhead): the back-EMF constant at the shaft.
    nk_driver, nk_damper = driver.emf_per_speed, dmp.emf_per_speed
    emf = v_bb - i1 * r_m  # = n k ω of the driver
    return RigPoint(
        u=float(u),
        damping=nk_driver * nk_damper * i2 / emf,
        p_rege_norm=nk_driver**2 * i_r**2 * r_l / emf**2,
        p_load_over_speed2=p_load / speed**2,
        speed=speed,
        i1=i1,
        i2=i2,
        i_r=i_r,
        shooting=pss.diagnostics(),
    )


def _check_frequencies(f_pwm: float | Sequence[float]) -> list[float]:
    fs = [f_pwm] if np.isscalar(f_pwm) else list(f_pwm)  # type: ignore[arg-type]
    if not fs:
        raise ParameterError("f_pwm = [] is empty; accepted: one or more values in (0, inf) Hz")
    return [
        check_value("f_pwm", f, 0.0, math.inf, lower_open=True, upper_open=True, unit="Hz")
        for f in fs
    ]


def rig_experiment(
    *,
    f_pwm: float | Sequence[float] = (490.2,),
    us: Sequence[float] = DEFAULT_US,
    params: Mapping[str, float] | None = None,
    fidelities: Sequence[str] = ("switched", "averaged"),
    tolerance: float = 1e-7,
    progress: bool = False,
    gate_logic: str | None = None,
) -> RigExperiment:
    """The paper's damping experiment on the test rig, at periodic steady state.

    For every PWM frequency and command, the averaged model's periodic steady state is
    found first (Newton from the no-load speed); the switched one starts from it. The
    paper's formulas are then applied to the cycle-average currents of one period.

    Parameters
    ----------
    f_pwm : float or sequence of float
        PWM frequencies [Hz] (default: the Arduino's 490.2 Hz; 8-bit duty as the
        system's default).
    us : sequence of float
        Damper commands in [0, 1] (default 0, 0.1, ..., 1).
    params : mapping, optional
        Parameter overrides of the test rig (``cosim models`` lists them) [SI].
    fidelities : sequence of {"switched", "averaged"}
        Engines to run.
    tolerance : float
        Shooting tolerance (see `periodic_steady_state`) [1].
    progress : bool
        Show a tqdm progress bar.
    gate_logic : str, optional
        Gate logic of the bridge (`cosim.models.dampers.GATE_LOGICS`; default 'paper').

    Returns
    -------
    RigExperiment
    """
    from cosim.models import paper

    fs = _check_frequencies(f_pwm)
    us = [check_value("u", u, 0.0, 1.0) for u in np.atleast_1d(np.asarray(us, dtype=float))]
    if not us:
        raise ParameterError("us = [] is empty; accepted: one or more values in [0, 1]")
    fids = list(fidelities)
    for fid in fids:
        if fid not in FIDELITIES:
            raise ParameterError(
                f"fidelity = {fid!r} is unknown; accepted: {', '.join(FIDELITIES)}"
            )
    base = paper.test_rig()
    if gate_logic is not None:
        base = base.with_gate_logic(gate_logic)
    if params:
        base = base.with_parameters(dict(params))
    systems = {f: base.with_parameters({"pwm.frequency": f}) for f in fs}
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(fs) * len(us), desc="rig", unit="point")
    runs: dict[tuple[float, str], list[RigPoint]] = {(f, fid): [] for f in fs for fid in fids}
    for f, system in systems.items():
        cs = compile_system(system)
        driver = next(c for c in cs.couplings if c.name != system.damper.motor)
        # Start at the no-load speed V_bb / (n k) of the driver.
        w0 = system.value("supply.voltage") / driver.emf_per_speed
        for u in us:
            av = periodic_steady_state(
                system,
                u=u,
                fidelity="averaged",
                initial_state={cs.state_names[cs.shaft_index]: w0},
                tolerance=tolerance,
            )
            if "averaged" in fids:
                runs[(f, "averaged")].append(rig_point(system, av, u))
            if "switched" in fids:
                sw = periodic_steady_state(
                    system, u=u, fidelity="switched", initial_state=av.state, tolerance=tolerance
                )
                runs[(f, "switched")].append(rig_point(system, sw, u))
            if bar is not None:
                bar.update()
    if bar is not None:
        bar.close()
    return RigExperiment(
        system=base.name,
        runs=[RigRun(f, fid, pts) for (f, fid), pts in runs.items()],
        parameters={n: p.value for n, p in base.parameters.items()},
    )
