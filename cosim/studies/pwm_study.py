"""PWM-frequency studies: where the averaged model holds and where it breaks.

`sweep` runs, at every point of a grid over the PWM frequency, the damper command and any
system parameter, the **switched** engine and the **averaged** engine on the same system
and records the averaged model's relative error beside both values.

Operating point of one grid point
---------------------------------
1. The averaged model is integrated until the shaft speed is steady (relative change
   below ``steady_tol`` over the last fifth of a ``averaged_span`` run, extending the run
   when it is not). Its final state (shaft speed and mean inductor currents) is the
   averaged steady state.
2. The switched engine starts from that state and runs ``n_settle`` PWM periods, enough
   for ``settle_time_constants`` electrical time constants ``L/R`` of the slowest motor
   winding (at least one period), then ``average_periods`` more periods over which every
   quantity is cycle-averaged.

The switched run is therefore the *electrical* periodic steady state at the averaged
model's speed, not the (slightly different) mechanical steady state of the switched
system, which would take thousands of periods at 20 kHz. The averaging approximation is
about the electrical fast dynamics, so this is the comparison that isolates it, and it
keeps a point at a few PWM periods. Damping is compared as ``d = -mean(τ) / mean(ω)`` and
regenerated power as ``p_load_over_speed2 = mean(P_load) / mean(ω)²`` (the true mean
load power; each fidelity over its own speed), so that the small speed drift during the
switched run does not enter the error. (The paper's multimeter formula
``p_rege_norm = n²k²I_r²R_l/(V_bb − I₁R_m)²`` on cycle-average currents is `cosim rig`'s.)
``pss_change`` (relative change of the damper current's cycle average over the last
period) tells how periodic the measured window is.

Results (`RESULT_UNITS` has every name and unit)
------------------------------------------------
Per fidelity (suffix ``_switched`` / ``_averaged`` / ``_cycle``): shaft speed [rad/s], damping
``d`` [N·m·s/rad], ``P_rege`` [W] and ``p_load_over_speed2`` [W·s²/rad²], mean damper
current [A],
the damper motor's generated electrical power ``P_generated = -mean(e i)`` of its back-EMF
branch [W], the regenerated fraction ``P_rege / P_generated`` [1] and the mean loss power
by kind [W]: ``winding`` (all motor windings), ``channel`` (MOSFET channels), ``diode``
(body and other diodes), ``avalanche`` (avalanche clamps), ``other`` (plain resistors
other than the load). Errors ``err_*`` are ``(averaged - switched) / |switched|`` [1],
``err_cycle_*`` the same of the cycle model (its exact cycle averages at the switched
window's mean state: one frozen run, what its tables interpolate; ``cycle_error_estimate``
[1] is its own steady-state estimate, ``cycle_trusted`` 1 where that is within 1 %).
``f_pwm_L_over_R`` is f_pwm times the damper winding's ``L/R``.

Storage
-------
Points go through `cosim.studies.sweep_engine.run_sweep`: one Parquet file per finished
point, written atomically. Parquet rather than a single netCDF file because a sweep is
written point by point from several processes or a cluster and must survive a kill at
any instant: a netCDF file would have to be rewritten (or locked) at each point, while a
per-point file is written once and never touched again, so an interrupted sweep resumes
by listing the folder. `SweepResult.to_pandas` gives the flat table, `SweepResult.to_xarray`
the labelled N-D dataset (units in ``attrs["units"]``), which can be saved as netCDF once
the sweep is complete. The fixed settings of the study (system, its parameter overrides,
the settling rule) are kept in ``pwm_study.json`` in the store, and a resumed sweep with
other settings is refused.
"""

from __future__ import annotations

import functools
import json
import math
import os
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from cosim.control import check_frequency
from cosim.errors import ParameterError
from cosim.ledger import LOSS_KINDS, account, loss_kind
from cosim.studies.figures import grid_of, legend_outside, series_colours
from cosim.studies.grid import Grid, parse_axis
from cosim.studies.sweep_engine import run_sweep
from cosim.studies.sweep_store import MANIFEST, StoreMismatchError, SweepResult, load_sweep
from cosim.system import System

__all__ = [
    "RESULT_UNITS",
    "ERROR_DEFINITIONS",
    "OPERATING_POINT",
    "LOSS_KINDS",
    "sweep",
    "evaluate_point",
    "averaged_steady_state",
    "load_study",
    "plot_study",
    "error_table",
]


_FIDELITY_RESULTS = {
    "speed": "rad/s",
    "damping": "N·m·s/rad",
    "p_rege": "W",
    "p_load_over_speed2": "W·s²/rad²",
    "i_damper": "A",
    "p_generated": "W",
    "regen_fraction": "1",
    **{f"loss_{k}": "W" for k in LOSS_KINDS},
}

#: Every result of a point and its unit.
RESULT_UNITS: dict[str, str] = {
    **{
        f"{n}_{fid}": u
        for n, u in _FIDELITY_RESULTS.items()
        for fid in ("switched", "averaged", "cycle")
    },
    "err_damping": "1",
    "err_p_load_over_speed2": "1",
    "err_i_damper": "1",
    "err_cycle_damping": "1",
    "err_cycle_p_load_over_speed2": "1",
    "err_cycle_i_damper": "1",
    "cycle_error_estimate": "1",
    "cycle_trusted": "1",
    "i_damper_ripple": "A",
    "f_pwm_L_over_R": "1",
    "tau_electrical": "s",
    "periods_settle": "1",
    "periods_average": "1",
    "pss_change": "1",
    "ledger_residual_switched": "1",
    "wall_time_switched": "s",
    "wall_time_averaged": "s",
    "wall_time_cycle": "s",
}

#: The relative errors a study reports, each with its definition (printed beside it).
ERROR_DEFINITIONS: dict[str, str] = {
    "err_damping": "(averaged − switched)/|switched| of d = −mean(τ_damper)/mean(ω)",
    "err_p_load_over_speed2": "(averaged − switched)/|switched| of "
    "p_load_over_speed2 = mean(P_load)/mean(ω)²",
    "err_cycle_damping": "(cycle − switched)/|switched| of d = −mean(τ_damper)/mean(ω)",
    "err_cycle_p_load_over_speed2": "(cycle − switched)/|switched| of "
    "p_load_over_speed2 = mean(P_load)/mean(ω)²",
}

#: Where a sweep point evaluates each fidelity (printed and stored beside the results).
OPERATING_POINT = (
    "each point at the averaged model's steady speed: the averaged fidelity at its "
    "equilibrium, the switched one started there and run for its electrical settling "
    "(5 L/R) and 2 periods, so its speed barely moves (speed_switched ≈ speed_averaged); "
    "cosim rig instead evaluates each fidelity at its own periodic steady state"
)

SETTINGS_FILE = "pwm_study.json"


# --------------------------------------------------------------------------------------
# One point


def _electrical_time_constant(system: System) -> float:
    """Largest winding ``L / R`` of the system's motors [s]."""
    params = system.parameters
    taus = []
    for m in system.motors:
        L = params.get(f"{m.name}.inductance")
        R = params.get(f"{m.name}.resistance")
        if L is not None and R is not None and R.value > 0:
            taus.append(L.value / R.value)
    return max(taus, default=0.0)


def _damper_tau(system: System) -> float:
    """The damper motor's winding ``L / R`` [s] (the f_pwm·L/R of the study)."""
    params = system.parameters
    name = system.damper.motor
    return params[f"{name}.inductance"].value / params[f"{name}.resistance"].value


def averaged_steady_state(
    system: System, u: float, span: float, tol: float, max_extensions: int
) -> Any:
    """Averaged run ending at a steady shaft speed (extended until it is).

    Parameters
    ----------
    system : System
        The system, run at the averaged fidelity; its shaft must settle.
    u : float
        Damper command [1], held.
    span : float
        Length of each run [s]; a run that is not steady is continued from its end.
    tol : float
        Largest relative speed change over the last fifth of a run counted as steady [1].
    max_extensions : int
        Runs after the first at most.
    """
    from cosim.simulation import simulate

    initial: dict[str, float] | None = None
    for _ in range(max_extensions + 1):
        result = simulate(
            system, u=u, t_span=(0.0, span), fidelity="averaged", initial_state=initial
        )
        speed_name = result.extra["speed"]
        w = result[speed_name]
        tail = result.t >= 0.8 * result.t[-1]
        change = float(np.ptp(w[tail])) / max(abs(float(w[-1])), 1e-12)
        if change < tol:
            return result
        initial = {n: float(result[n][-1]) for n in result.state_names}
    raise RuntimeError(
        f"averaged model not steady after {(max_extensions + 1) * span:g} s "
        f"(speed still changes by {change:.2g} relative); the system may have no steady "
        "speed (cosim.sweep needs a driven shaft like the test rig's)"
    )


def _branch_groups(system: System) -> tuple[dict[str, list[str]], str | None]:
    """Branch names per loss kind, and the damper motor's EMF branch."""
    groups: dict[str, list[str]] = {k: [] for k in LOSS_KINDS}
    emf = None
    for b in system.circuit.branches:
        kind = loss_kind(b)
        if kind is not None:
            groups[kind].append(b.name)
        if account(b) == "converted" and b.element == system.damper.motor:
            emf = b.name
    return groups, emf


def _quantities(mean, system: System, speed_name: str) -> dict[str, float]:
    """Cycle-average quantities of one fidelity; ``mean(signal)`` gives the average."""
    groups, emf = _branch_groups(system)
    dmp = system.damper.motor
    w = mean(speed_name)
    tau = mean(f"{dmp}.torque")
    p_rege = mean("p_rege")
    p_gen = -mean(f"{emf}.p") if emf else math.nan
    out = {
        "speed": w,
        "damping": -tau / w if w != 0 else math.nan,
        "p_rege": p_rege,
        "p_load_over_speed2": p_rege / w**2 if w != 0 else math.nan,
        "i_damper": mean(f"{dmp}.i"),
        "p_generated": p_gen,
        "regen_fraction": p_rege / p_gen if p_gen and p_gen > 0 else math.nan,
    }
    for kind, names in groups.items():
        out[f"loss_{kind}"] = float(sum(mean(f"{n}.p") for n in names))
    return out


# Systems derived for recent parameter sets, per process. A system caches its compiled
# model on itself, so reusing the object for the other points at the same f_pwm and
# parameters (the u axis) saves compiling it again, which costs more than a point's runs.
_DERIVED: dict[tuple, tuple[System, System]] = {}
_DERIVED_MAX = 4


def _with_parameters(system: System, params: Mapping[str, float]) -> System:
    key = (id(system), tuple(sorted((k, float(v)) for k, v in params.items())))
    hit = _DERIVED.get(key)
    if hit is not None and hit[0] is system:  # the base is held, so its id is not reused
        return hit[1]
    derived = system.with_parameters(params)
    if len(_DERIVED) >= _DERIVED_MAX:
        _DERIVED.pop(next(iter(_DERIVED)))
    _DERIVED[key] = (system, derived)
    return derived


def _rel(approx: float, reference: float) -> float:
    return (approx - reference) / abs(reference) if reference != 0 else math.nan


def evaluate_point(
    system: System,
    *,
    f_pwm: float,
    u: float,
    parameters: Mapping[str, float] | None = None,
    settle_time_constants: float = 5.0,
    average_periods: int = 2,
    averaged_span: float = 0.6,
    steady_tol: float = 1e-5,
) -> dict[str, float]:
    """Switched and averaged runs of one operating point (see the module docstring).

    Parameters
    ----------
    system : System
        The system; it needs a shaft that reaches a steady speed (the test rig).
    f_pwm : float
        PWM carrier frequency [Hz].
    u : float
        Damper command [1].
    parameters : Mapping[str, float], optional
        Further parameter values by full name (``"damper.inductance"``) [SI].
    settle_time_constants : float
        Switched settling time before the averaging window, in electrical time
        constants ``L/R`` of the slowest winding [1].
    average_periods : int
        Number of PWM periods averaged [1].
    averaged_span : float
        Length of each averaged run towards the steady speed [s].
    steady_tol : float
        Relative speed change over the last fifth of the averaged run counted as steady [1].

    Returns
    -------
    dict of str to float
        The results named in `RESULT_UNITS`.
    """
    from cosim.simulation import simulate

    params = {**(parameters or {}), "pwm.frequency": f_pwm}
    sys_p = _with_parameters(system, params)
    started = time.perf_counter()
    av = averaged_steady_state(sys_p, u, averaged_span, steady_tol, max_extensions=5)
    wall_av = time.perf_counter() - started

    period = sys_p.pwm.period
    tau_e = _electrical_time_constant(sys_p)
    n_settle = max(1, math.ceil(settle_time_constants * tau_e / period - 1e-9))
    n_total = n_settle + average_periods
    x0 = {n: float(av[n][-1]) for n in av.state_names}
    started = time.perf_counter()
    sw = simulate(sys_p, u=u, t_span=(0.0, n_total * period), fidelity="switched", initial_state=x0)
    wall_sw = time.perf_counter() - started
    if sw.cycle is None or len(sw.cycle["t"]) < n_total:
        raise RuntimeError(
            f"switched run gave {0 if sw.cycle is None else len(sw.cycle['t'])} cycle "
            f"averages, expected {n_total} PWM periods"
        )
    window = slice(len(sw.cycle["t"]) - average_periods, len(sw.cycle["t"]))

    def mean_sw(name: str) -> float:
        return sw.mean(name, float(sw.cycle["t"][window.start]), float(sw.t[-1]))

    def mean_av(name: str) -> float:
        return float(av[name][-1])  # steady: the last sample is the cycle average

    # The cycle model at the switched window's mean state: its exact cycle averages
    # there (one frozen run; what its tables interpolate), so both see one speed.
    from cosim.engines.cycle import cycle_model

    started = time.perf_counter()
    model = cycle_model(sys_p)
    x_sw = np.array([mean_sw(n) for n in sw.state_names])
    sign = 1 if x_sw[model.cs.shaft_index] >= 0 else -1
    cy_means, cy_est = model.exact_means(x_sw, u, sign)
    wall_cy = time.perf_counter() - started

    def mean_cy(name: str) -> float:
        return float(cy_means[name])

    speed = sw.extra["speed"]
    q = {
        fid: _quantities(mean, sys_p, speed)
        for fid, mean in (("switched", mean_sw), ("averaged", mean_av), ("cycle", mean_cy))
    }
    q_sw = q["switched"]
    out: dict[str, float] = {}
    for name in _FIDELITY_RESULTS:
        for fid in q:
            out[f"{name}_{fid}"] = q[fid][name]
    for fid, tag in (("averaged", "err_"), ("cycle", "err_cycle_")):
        for name in ("damping", "p_load_over_speed2", "i_damper"):
            out[tag + name] = _rel(q[fid][name], q_sw[name])
    out["cycle_error_estimate"] = float(cy_est)
    out["cycle_trusted"] = float(cy_est <= 0.01)

    # Ripple and periodicity from the waveform of the averaging window.
    i_d = sw[sw.extra["damper_current"]]
    t_start = sw.cycle["t"][window.start]
    in_window = sw.t >= t_start - 1e-15
    out["i_damper_ripple"] = float(np.ptp(i_d[in_window]))
    cyc_i = sw.cycle[f"{sys_p.damper.motor}.i"]
    out["pss_change"] = (
        abs(_rel(float(cyc_i[-2]), float(cyc_i[-1]))) if len(cyc_i) >= 2 else math.nan
    )
    tau_d = _damper_tau(sys_p)
    out["f_pwm_L_over_R"] = f_pwm * tau_d
    out["tau_electrical"] = tau_d
    out["periods_settle"] = float(n_settle)
    out["periods_average"] = float(average_periods)
    led = sw.ledger
    out["ledger_residual_switched"] = led.residual / led.E if led.E else math.nan
    out["wall_time_switched"] = wall_sw
    out["wall_time_averaged"] = wall_av
    out["wall_time_cycle"] = wall_cy
    return out


def _point_function(
    system: System,
    axis_params: Mapping[str, str],
    settings: Mapping[str, Any],
    *,
    f_pwm: float,
    u: float,
    **axes: float,
) -> dict[str, float]:
    """``run_sweep``'s function: map the grid's axis names back to parameter names."""
    parameters = {axis_params[a]: float(v) for a, v in axes.items()}
    return evaluate_point(system, f_pwm=float(f_pwm), u=float(u), parameters=parameters, **settings)


# --------------------------------------------------------------------------------------
# The study


def _axis_values(name: str, values: ArrayLike | str) -> np.ndarray:
    if isinstance(values, str):
        return parse_axis(name, values)
    arr = np.atleast_1d(np.asarray(values, dtype=float))
    if arr.ndim != 1 or arr.size == 0:
        raise ParameterError(f"axis {name!r} = {values!r}; accepted: a non-empty 1-D list")
    return arr


def _axis_name(parameter: str) -> str:
    """Grid axis name of a parameter: dots become underscores (axes are identifiers)."""
    return parameter.replace(".", "_")


def _fresh(system: System) -> System:
    """An equal system without the caches a run leaves on it (compiled model, lambdified
    duty map), which do not pickle: worker processes get a copy they can unpickle."""
    from dataclasses import replace

    control = replace(system.damper.control)
    return replace(system, damper=replace(system.damper, control=control))


def _check_settings(store: Path, settings: Mapping[str, Any]) -> None:
    path = store / SETTINGS_FILE
    if path.exists():
        old = json.loads(path.read_text())
        if old != settings:
            diff = sorted(k for k in {*old, *settings} if old.get(k) != settings.get(k))
            raise StoreMismatchError(
                f"store {store} holds a PWM study with other settings ({', '.join(diff)}); "
                "use another store"
            )


def _write_settings(store: Path, settings: Mapping[str, Any]) -> None:
    path = store / SETTINGS_FILE
    if (store / MANIFEST).exists() and not path.exists():
        path.write_text(json.dumps(settings, indent=2, sort_keys=True) + "\n")


def _check_point_settings(settle_time_constants: float, average_periods: int) -> None:
    if not (settle_time_constants >= 0 and math.isfinite(settle_time_constants)):
        raise ParameterError(
            f"settle_time_constants = {settle_time_constants!r}; accepted: >= 0 (finite)"
        )
    if isinstance(average_periods, bool) or not isinstance(average_periods, int):
        raise ParameterError(f"average_periods = {average_periods!r}; accepted: an integer >= 2")
    if average_periods < 2:
        raise ParameterError(f"average_periods = {average_periods!r}; accepted: an integer >= 2")


def _study_grid(
    system: System,
    f_pwm: ArrayLike | str | None,
    u: ArrayLike | str | None,
    params: Mapping[str, ArrayLike | str] | None,
) -> tuple[Grid, dict[str, str]]:
    """The study's grid (every value checked before any run) and its parameter axes."""
    axes: dict[str, np.ndarray] = {
        "f_pwm": _axis_values("f_pwm", system.pwm.frequency if f_pwm is None else f_pwm),
        "u": _axis_values("u", system.u if u is None else u),
    }
    for f in axes["f_pwm"]:  # the device models' range, before any run
        check_frequency(float(f), "f_pwm")
    bad_u = axes["u"][(axes["u"] < 0) | (axes["u"] > 1)]
    if bad_u.size:
        raise ParameterError(f"u = {float(bad_u[0])!r}; accepted: [0, 1]")
    units = {"f_pwm": "Hz", "u": "1"}
    axis_params: dict[str, str] = {}
    for name, values in (params or {}).items():
        if name == "pwm.frequency":
            raise ParameterError("params: 'pwm.frequency' is the f_pwm axis; use f_pwm=")
        axis = _axis_name(name)
        if axis in axes or axis in axis_params:
            raise ParameterError(f"params: {name!r} gives axis {axis!r} twice")
        vals = _axis_values(axis, values)
        for v in vals:  # name and range checked before any run
            system.with_parameters({name: float(v)})
        axes[axis], axis_params[axis] = vals, name
        units[axis] = system.parameters[name].unit
    return Grid(axes, units), axis_params


def sweep(
    system: System,
    *,
    store: str | os.PathLike[str],
    f_pwm: ArrayLike | str | None = None,
    u: ArrayLike | str | None = None,
    params: Mapping[str, ArrayLike | str] | None = None,
    workers: int | None = None,
    scheduler: Any = None,
    progress: bool = True,
    executor: str | None = None,
    settle_time_constants: float = 5.0,
    average_periods: int = 2,
    averaged_span: float = 0.6,
    steady_tol: float = 1e-5,
) -> SweepResult:
    """PWM-frequency study: switched and averaged runs over a grid, stored point by point.

    Parameters
    ----------
    system : System
        The system (for example ``cosim.models.paper.test_rig()``).
    store : path-like
        Store directory; an existing store of the same study is resumed.
    f_pwm : array-like or str, optional
        PWM frequencies [Hz], or an axis spec (``"100:100000:log:13"``); default: the
        system's.
    u : array-like or str, optional
        Damper commands [1] or an axis spec (``"0:1:0.1"``); default: the system's.
    params : Mapping[str, array-like or str], optional
        Further axes by full parameter name (``{"damper.inductance": "1e-4,1e-3"}``) [SI];
        the grid axis is the name with dots replaced by underscores.
    workers : int, optional
        Local worker processes (default `os.cpu_count`).
    scheduler : str or distributed.Client, optional
        A Dask scheduler address or client: run the points on that cluster.
    progress : bool
        Show a tqdm progress bar.
    executor : {"processes", "serial", "dask"}, optional
        Override the executor (default: processes, or dask when `scheduler` is given).
    settle_time_constants, average_periods, averaged_span, steady_tol
        The settling rule of one point, see `evaluate_point`.

    Returns
    -------
    SweepResult
        ``to_pandas()`` / ``to_xarray()`` give the table / N-D dataset of `RESULT_UNITS`.

    Raises
    ------
    ParameterError
        Bad axis values or names, or settings out of range.
    StoreMismatchError
        The store holds another study.
    """
    if not isinstance(system, System):
        raise ParameterError(f"system = {system!r}; accepted: a cosim.system.System")
    _check_point_settings(settle_time_constants, average_periods)
    grid, axis_params = _study_grid(system, f_pwm, u, params)
    point_settings = {
        "settle_time_constants": float(settle_time_constants),
        "average_periods": int(average_periods),
        "averaged_span": float(averaged_span),
        "steady_tol": float(steady_tol),
    }
    settings = {
        "study": "cosim.studies.pwm_study",
        "system": system.name,
        "overrides": {k: float(v) for k, v in sorted(system.overrides.items())},
        # Every value, so a model file rebuilt with other declared parameters (same
        # name, no overrides) is not taken for the stored study.
        "parameters": {n: float(p.value) for n, p in sorted(system.parameters.items())},
        "u_default": float(system.u),
        "axis_parameters": axis_params,
        **point_settings,
    }
    if system.damper.gate_logic_name != "paper":  # stores of the paper's logic unchanged
        settings["gate_logic"] = system.damper.gate_logic_name
    store = Path(store)
    _check_settings(store, settings)
    function = functools.partial(_point_function, _fresh(system), axis_params, point_settings)
    kwargs: dict[str, Any] = {}
    if executor is not None:
        kwargs["executor"] = executor
    try:
        return run_sweep(
            function,
            grid,
            store,
            workers=workers,
            scheduler=scheduler,
            progress=progress,
            units=RESULT_UNITS,
            **kwargs,
        )
    finally:
        # Also after an interrupt: the points stored so far belong to these settings.
        _write_settings(store, settings)


def load_study(store: str | os.PathLike[str]) -> SweepResult:
    """Open a PWM-study store (finished or not) without computing anything."""
    return load_sweep(store)


# --------------------------------------------------------------------------------------
# Tables and figures


def _frame(data: Any):
    """A pandas table of the points from a SweepResult, a Dataset or a DataFrame."""
    import pandas as pd

    if isinstance(data, SweepResult):
        frame = data.to_pandas()
        return frame[frame["status"] == "ok"]
    if isinstance(data, pd.DataFrame):
        return data
    return data.to_dataframe().reset_index().dropna(subset=["err_damping"])


def _series_columns(frame) -> list[str]:
    skip = {"f_pwm", *RESULT_UNITS, "point_id", "wall_time", "status", "error", "traceback"}
    return [c for c in frame.columns if c not in skip]


def error_table(data: Any) -> Any:
    """The fast models' relative errors by f_pwm (rows) and the other axes (columns).

    Parameters
    ----------
    data : SweepResult, xarray.Dataset or pandas.DataFrame
        A PWM study.

    Returns
    -------
    pandas.DataFrame
        Columns ``(quantity, other axes...)`` with ``quantity`` in ``err_damping``,
        ``err_p_load_over_speed2`` (averaged) and ``err_cycle_damping``,
        ``err_cycle_p_load_over_speed2`` (cycle); values are relative errors
        ``(fast − switched) / |switched|`` [1] (see `ERROR_DEFINITIONS`).
    """
    frame = _frame(data)
    others = _series_columns(frame)
    table = frame.pivot_table(index="f_pwm", columns=others or None, values=list(ERROR_DEFINITIONS))
    table.attrs["units"] = {name: "1" for name in ERROR_DEFINITIONS}
    return table


def plot_study(data: Any, out: str | os.PathLike[str] | None = None) -> dict[str, Any]:
    """The study's figures: errors vs f_pwm and vs f_pwm·L/R, losses, regeneration, time.

    Parameters
    ----------
    data : SweepResult, xarray.Dataset or pandas.DataFrame
        A PWM study.
    out : path-like, optional
        Folder to write the figures into as PNG.

    Returns
    -------
    dict
        Figure name to `matplotlib.figure.Figure`, and ``"files"`` (name to path) when
        `out` is given.
    """
    frame = _frame(data).sort_values("f_pwm")
    others = _series_columns(frame)
    groups = list(frame.groupby(others)) if others else [((), frame)]
    series = _Series(groups, series_colours(len(groups)), others)
    figs: dict[str, Any] = _error_figures(series)
    figs["losses_vs_f_pwm"] = _loss_figure(series)
    figs["regen_fraction_vs_f_pwm"] = _regen_figure(series)
    figs["wall_time_vs_f_pwm"] = _wall_time_figure(series, frame)
    if out is not None:
        folder = Path(out)
        folder.mkdir(parents=True, exist_ok=True)
        files = {}
        for name, fig in figs.items():
            path = folder / f"{name}.png"
            fig.savefig(path, dpi=110, bbox_inches="tight")
            files[name] = str(path)
        figs["files"] = files
    return figs


@dataclass(frozen=True)
class _Series:
    """The study's series (one per value of the axes beside f_pwm), their colours, names."""

    groups: list[tuple[Any, Any]]
    colours: list[Any]
    others: list[str]

    def label(self, key: Any) -> str:
        """``"u = 0.5, load.resistance = 25"`` for a group key."""
        key = key if isinstance(key, tuple) else (key,)
        return ", ".join(f"{n} = {v:g}" for n, v in zip(self.others, key, strict=True))

    def coloured(self):
        """``((key, group), colour)`` pairs."""
        return zip(self.groups, self.colours, strict=True)


def _error_figures(series: _Series) -> dict[str, Any]:
    """The averaged model's errors in d and in P_load/ω² against f_pwm and f_pwm·L/R."""
    import matplotlib.pyplot as plt

    figs: dict[str, Any] = {}
    for name, x, xlabel in (
        ("errors_vs_f_pwm", "f_pwm", "f_pwm [Hz]"),
        ("errors_vs_f_L_over_R", "f_pwm_L_over_R", "f_pwm · L/R [1]"),
    ):
        fig, axes = plt.subplots(2, 1, sharex=True, figsize=(8, 6))
        for (key, g), c in series.coloured():
            label = series.label(key)
            axes[0].plot(g[x], 100 * g["err_damping"], "o-", color=c, label=label)
            axes[1].plot(g[x], 100 * g["err_p_load_over_speed2"], "o-", color=c, label=label)
        for ax, what in zip(axes, ("d", "mean(P_load)/mean(ω)²"), strict=True):
            ax.set_xscale("log")
            # Errors span 0.1 % to 10⁴ %: linear within ±1 %, logarithmic beyond.
            ax.set_yscale("symlog", linthresh=1.0)
            ax.axhspan(-5, 5, color="0.9", zorder=0)
            ax.axhline(0, color="k", lw=0.6)
            ax.set_ylabel(f"averaged error in {what} [%]")
        axes[-1].set_xlabel(xlabel)
        legend_outside(axes[0])
        axes[0].set_title("averaged model vs switched circuit (grey: ±5 %)")
        fig.tight_layout()
        figs[name] = fig
    return figs


def _loss_figure(series: _Series):
    """Mean loss power by kind against f_pwm, one panel per series (dashed: averaged)."""
    import matplotlib.pyplot as plt

    n = len(series.groups)
    rows, cols = grid_of(n)  # a grid, not one row of n panels
    fig, axes = plt.subplots(
        rows, cols, sharex=True, sharey=True, figsize=(3.6 * cols + 1.8, 3.0 * rows + 0.6)
    )
    axes = np.atleast_1d(axes).ravel()
    for ax in axes[n:]:
        ax.set_visible(False)
    for ax, (key, g) in zip(axes[:n], series.groups, strict=True):
        for i, kind in enumerate(LOSS_KINDS):
            col = f"loss_{kind}_switched"
            if np.nanmax(np.abs(g[col])) > 0:  # one colour per kind in every panel
                ax.plot(g["f_pwm"], g[col], "o-", color=f"C{i}", label=f"{kind} (switched)")
                ax.plot(g["f_pwm"], g[f"loss_{kind}_averaged"], "--", color=f"C{i}")
        ax.set_xscale("log")
        ax.set_yscale("symlog", linthresh=1e-4)
        ax.set_title(series.label(key) or "losses", fontsize=9)
        ax.tick_params(labelbottom=True)  # every panel keeps its f_pwm ticks
    for ax in axes[:n].reshape(-1)[-cols:]:
        ax.set_xlabel("f_pwm [Hz]")
    for ax in axes[::cols][:rows]:
        ax.set_ylabel("mean loss power [W]\n(dashed: averaged)")
    # One legend for every panel's kinds, beside the top right panel.
    entries = {}
    for ax in axes[:n]:
        entries.update(zip(*reversed(ax.get_legend_handles_labels()), strict=True))
    top_right = axes[min(cols, n) - 1]
    top_right.legend(
        list(entries.values()),
        list(entries),
        loc="upper left",
        bbox_to_anchor=(1.02, 1.0),
        fontsize=7,
        borderaxespad=0.0,
    )
    fig.tight_layout()
    return fig


def _regen_figure(series: _Series):
    """The regenerated fraction of the generated power against f_pwm."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 3.8))
    for (key, g), c in series.coloured():
        ax.plot(g["f_pwm"], g["regen_fraction_switched"], "o-", color=c, label=series.label(key))
        ax.plot(g["f_pwm"], g["regen_fraction_averaged"], "--", color=c)
    ax.set_xscale("log")
    ax.set_xlabel("f_pwm [Hz]")
    ax.set_ylabel("P_rege / P_generated [1] (dashed: averaged)")
    legend_outside(ax)
    fig.tight_layout()
    return fig


def _wall_time_figure(series: _Series, frame: Any):
    """Wall time per point [s] against f_pwm: switched per series, averaged and whole."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 3.8))
    for (key, g), c in series.coloured():
        label = f"switched, {series.label(key)}"
        ax.plot(g["f_pwm"], g["wall_time_switched"], "o-", color=c, label=label)
    ax.plot(frame["f_pwm"], frame["wall_time_averaged"], "k.", label="averaged (all points)")
    if "wall_time" in frame:
        ax.plot(frame["f_pwm"], frame["wall_time"], "kx", label="whole point (all points)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("f_pwm [Hz]")
    ax.set_ylabel("wall time per point [s]")
    legend_outside(ax)
    fig.tight_layout()
    return fig
