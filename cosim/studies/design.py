"""Design curves of the damper: what damping range and recovery a bridge really gives.

For every point of a grid of gear ratio, load resistance and PWM frequency, for each
motor, the test rig (paper §Experiment: the damper driven by a motor on a fixed supply)
is brought to periodic steady state by both engines at a few commands ``u``. From the
switched engine's cycle averages, with the paper's formulas (`cosim.studies.rig`):

* the damping range ``[d_min, d_max]`` (``u = 0`` and ``u = 1``) [N·m·s/rad];
* at a required damping ``d_req`` (linear interpolation of ``d(u)``): the command, the
  regenerated (load) power and ``η = P_load / (d ω²)``, the share of the damper's
  mechanical power that reaches the load;
* the averaged model's damping error (largest over the commands at which a gate
  switches; at the others both fidelities integrate one configuration) and the avalanche
  loss as a share of the regenerated power (largest over the commands).

A point whose periodic steady state did not converge at some command has
``converged = 0``: it is kept in the CSV, drawn hollow in the figure and left out of
the recommendations. The grid runs on `cosim.studies.sweep_engine` (resumable store,
local processes or Dask).
"""

from __future__ import annotations

import functools
import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cosim.compiled import compile_system
from cosim.engines.pss import periodic_steady_state
from cosim.errors import ParameterError
from cosim.models.paper import ARDUINO_PWM_HZ
from cosim.output import atomic_path
from cosim.studies.grid import Grid, parse_axis
from cosim.studies.rig import rig_point
from cosim.studies.sweep_engine import run_sweep
from cosim.studies.sweep_store import load_sweep, with_unit_headers
from cosim.system import System

__all__ = ["design", "design_point", "DesignStudy", "DESIGN_US", "MOTOR_PARAMETERS"]

#: Commands evaluated per point: the range ends and two inside the paper's two branches.
DESIGN_US = (0.0, 0.25, 0.5, 0.75, 1.0)
#: Damper-motor parameters a motor definition replaces on the rig (gear ratio is an axis).
MOTOR_PARAMETERS = (
    "resistance",
    "inductance",
    "torque_constant",
    "rotor_inertia",
    "coulomb_friction",
    "viscous_friction",
    "gear_efficiency",
)
#: Thresholds of the recommendation: averaged-model error and avalanche share [1].
TRUST = 0.05

#: Units of the design grid's axes.
AXIS_UNITS = {"gear_ratio": "1", "load_resistance": "Ω", "f_pwm": "Hz"}

RESULT_UNITS = {
    "d_min": "N·m·s/rad",
    "d_max": "N·m·s/rad",
    "d_req": "N·m·s/rad",
    "u_req": "1",
    "p_rege_req": "W",
    "eta_req": "1",
    "averaged_error": "1",
    "avalanche_share": "1",
    "converged": "1",
}


def design_point(
    system: System,
    us: Sequence[float],
    d_req: float | None,
    *,
    gear_ratio: float,
    load_resistance: float,
    f_pwm: float,
) -> dict[str, float]:
    """One design point at periodic steady state (see the module docstring).

    Parameters
    ----------
    system : System
        The test rig with the motor and gate logic of the study.
    us : sequence of float
        Commands [1], ascending, from 0 to 1.
    d_req : float or None
        Required damping [N·m·s/rad]; None: the middle of the point's range.
    gear_ratio, load_resistance, f_pwm : float
        The point [1, Ω, Hz].
    """
    s = system.with_parameters(
        {
            "damper.gear_ratio": gear_ratio,
            f"{system.damper.storage}.resistance": load_resistance,
            "pwm.frequency": f_pwm,
        }
    )
    cs = compile_system(s)
    driver = next(c for c in cs.couplings if c.name != s.damper.motor)
    state = {cs.state_names[cs.shaft_index]: s.value("supply.voltage") / driver.emf_per_speed}
    T = s.pwm.period
    d_sw, d_av, p_norm, aval, speeds = [], [], [], [], []
    converged = True
    for u in us:
        # The averaged equilibrium (milliseconds) starts the switched shooting; where no
        # gate switches it is the switched steady state itself (one configuration: zero
        # inductor voltage at rest, as in the L -> 0 limit), so one period confirms it.
        av = periodic_steady_state(s, u=u, fidelity="averaged", initial_state=state)
        sw = periodic_steady_state(s, u=u, fidelity="switched", initial_state=av.state)
        if _switching(s, u):
            converged &= bool(av.converged and sw.converged)
            d_av.append(rig_point(s, av, u).damping)
        else:  # one configuration: nothing for the average to differ in
            converged &= bool(sw.converged)
            d_av.append(math.nan)
        state = sw.state
        ps = rig_point(s, sw, u)
        d_sw.append(ps.damping)
        p_norm.append(ps.p_load_over_speed2)
        speeds.append(ps.speed)
        p_load = ps.p_load_over_speed2 * ps.speed**2
        p_aval = sw.result.ledger.losses_by_kind().get("avalanche", 0.0) / T
        aval.append((p_aval, p_load))
    d_sw_a = np.array(d_sw)
    scale = max(float(np.max(np.abs(d_sw_a))), 1e-300)
    err = [
        abs(a / b - 1.0)
        for a, b in zip(d_av, d_sw, strict=True)
        if abs(b) > 1e-3 * scale and not math.isnan(a)
    ]
    d_min, d_max = float(d_sw_a[0]), float(d_sw_a[-1])
    target = 0.5 * (d_min + d_max) if d_req is None else float(d_req)
    u_req = _crossing(np.asarray(us, dtype=float), d_sw_a, target)
    if math.isnan(u_req):
        p_req = eta = math.nan
    else:
        p_req_norm = float(np.interp(u_req, us, p_norm))
        eta = p_req_norm / target
        p_req = p_req_norm * float(np.interp(u_req, us, speeds)) ** 2  # [W]
    return {
        "d_min": d_min,
        "d_max": d_max,
        "d_req": target,
        "u_req": u_req,
        "p_rege_req": p_req,
        "eta_req": eta,
        "averaged_error": max(err) if err else math.nan,
        "avalanche_share": _avalanche_share(aval),
        "converged": 1.0 if converged else 0.0,
    }


def _switching(system: System, u: float) -> bool:
    """Whether any gate switches within a PWM period at command ``u`` (either direction)."""
    return any(
        0.0 < float(d) < 1.0
        for direction in (1, -1)
        for d in system.damper.gate_duties(u, direction).values()
    )


def _avalanche_share(aval: list[tuple[float, float]]) -> float:
    """Largest avalanche-to-load power ratio over the commands that regenerate at least
    1 % of the most regenerating one's power (the others divide leakage by ~0) [1]."""
    p_max = max(p for _, p in aval)
    if p_max <= 0.0:
        return math.nan
    return max(a / p for a, p in aval if p >= 0.01 * p_max)


def _crossing(us: np.ndarray, d: np.ndarray, target: float) -> float:
    """First command at which the piecewise-linear ``d(u)`` reaches ``target`` [1]."""
    for k in range(len(us) - 1):
        a, b = d[k] - target, d[k + 1] - target
        if a == 0.0:
            return float(us[k])
        if a * b < 0.0 or b == 0.0:
            return float(us[k] + (us[k + 1] - us[k]) * a / (a - b))
    return math.nan


def _motor_overrides(path: str) -> dict[str, float]:
    """Damper-motor parameters of a model file's damper, as rig overrides [SI]."""
    from cosim.models import get_system

    other = get_system(path)
    name = other.damper.motor
    return {f"damper.{q}": other.value(f"{name}.{q}") for q in MOTOR_PARAMETERS}


@dataclass
class DesignStudy:
    """The study's table and its recommendation per motor."""

    frame: Any  # pandas.DataFrame: one row per motor and grid point
    gate_logic: str
    d_req: float | None

    def recommendations(self) -> dict[str, dict[str, Any]]:
        """Per motor: PWM frequencies at which every converged point of the grid keeps the
        averaged model within 5 % and the avalanche loss below 5 % of the regenerated power,
        and the converged point with the largest recovery at the required damping."""
        out: dict[str, dict[str, Any]] = {}
        for motor, g in self.frame.groupby("motor"):
            ok = g[g.converged == 1.0]
            good = ok[(ok.averaged_error <= TRUST) & (ok.avalanche_share <= TRUST)]
            band = sorted(
                float(f)
                for f, gf in ok.groupby("f_pwm")
                if len(gf) and set(gf.index) <= set(good.index)
            )
            best = ok.dropna(subset=["eta_req"]).sort_values("eta_req").tail(1)
            out[str(motor)] = {
                "trusted_f_pwm": band,
                "trusted_points": int(len(good)),
                "converged_points": int(len(ok)),
                "points": int(len(g)),
                "best": best.iloc[0][["gear_ratio", "load_resistance", "f_pwm", "eta_req"]]
                .astype(float)
                .to_dict()
                if len(best)
                else None,
            }
        return out

    def figure(self):
        """Pareto figure: damping range against η at the required damping, every point
        labelled with its gear ratio and load resistance; returns the Figure."""
        from matplotlib import colormaps
        from matplotlib.figure import Figure  # no pyplot: leaves the caller's backend alone

        from cosim.studies.figures import label_points, legend_outside

        fig = Figure(figsize=(9, 6))
        ax = fig.subplots()
        markers = "osD^v"
        fs = sorted(self.frame.f_pwm.unique())
        cmap = colormaps["viridis"].resampled(max(len(fs), 2))
        shown = []
        for mi, (motor, g) in enumerate(self.frame.groupby("motor")):
            for fi, f in enumerate(fs):
                h = g[g.f_pwm == f]
                for conv, face in ((1.0, cmap(fi)), (0.0, "none")):
                    k = h[h.converged == conv]
                    if len(k):
                        ax.scatter(
                            k.d_max - k.d_min,
                            k.eta_req,
                            # Shrinking with f_pwm: equal points show as concentric rings.
                            s=90.0 * 0.55**fi,
                            marker=markers[mi % len(markers)],
                            facecolors=face,
                            edgecolors=cmap(fi),
                            label=f"{motor}, {f:g} Hz" + ("" if conv else " (NOT converged)"),
                        )
                        shown.append(k)
            ok = g[(g.converged == 1.0)].dropna(subset=["eta_req"])
            front = _pareto(ok.d_max - ok.d_min, ok.eta_req)
            if len(front):
                p = ok.iloc[front].sort_values("d_max")
                ax.plot(p.d_max - p.d_min, p.eta_req, "k:", lw=0.8)
        ax.set_xscale("log")
        from matplotlib.ticker import FormatStrFormatter, LogLocator, NullFormatter

        # 1-2-5 ticks in plain numbers: log minor labels overprint each other.
        ax.xaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
        ax.xaxis.set_major_formatter(FormatStrFormatter("%g"))
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xlabel("damping range d_max − d_min [N·m·s/rad]")
        ax.set_ylabel("η at the required damping [1]")
        ax.set_title(
            f"design points, gate logic {self.gate_logic!r} (dotted: Pareto front)\n"
            "label: gear ratio n, load resistance R_l [Ω]",
            fontsize=9,
        )
        legend_outside(ax)
        ax.margins(x=0.25, y=0.08)  # room for the labels right of the points
        fig.subplots_adjust(left=0.09, right=0.78, bottom=0.1, top=0.9)
        import pandas as pd

        pts = pd.concat(shown) if shown else self.frame.iloc[:0]
        label_points(
            ax,
            (pts.d_max - pts.d_min).to_numpy(),
            pts.eta_req.to_numpy(),
            [f"n={n:g}, {r:g} Ω" for n, r in zip(pts.gear_ratio, pts.load_resistance, strict=True)],
        )
        return fig

    def plot(self, path: str | os.PathLike[str]) -> Path:
        """`figure`, saved as PNG at ``path``; returns the path."""
        path = Path(path)
        with atomic_path(path) as tmp:
            self.figure().savefig(tmp, dpi=120)
        return path

    def write(self, out: str | os.PathLike[str]) -> dict[str, str]:
        """``design.csv`` (headers with units), ``design.png`` and ``design.json``
        (recommendations) in ``out``, each written whole."""
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        csv = out / "design.csv"
        table = self.frame.assign(valid=self.frame.converged == 1.0)
        units = {**AXIS_UNITS, **RESULT_UNITS, "wall_time": "s"}
        with atomic_path(csv) as tmp:
            with_unit_headers(table, units).to_csv(tmp, index=False)
        png = self.plot(out / "design.png")
        js = out / "design.json"
        with atomic_path(js) as tmp:
            tmp.write_text(json.dumps(self.recommendations(), indent=1))
        return {"csv": str(csv), "figure": str(png), "recommendations": str(js)}


def _pareto(x, y) -> list[int]:
    """Positions of the points not dominated in (larger x, larger y)."""
    xs, ys = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    return [
        i
        for i in range(len(xs))
        if not np.any((xs >= xs[i]) & (ys >= ys[i]) & ((xs > xs[i]) | (ys > ys[i])))
    ]


def _axis(name: str, values: Sequence[float] | str) -> np.ndarray:
    vals = parse_axis(name, values) if isinstance(values, str) else np.asarray(values, float)
    if vals.size == 0 or not np.all(np.isfinite(vals)) or np.any(vals <= 0):
        raise ParameterError(f"{name} = {values!r}; accepted: one or more values > 0")
    return vals


def design(
    system: System | None = None,
    *,
    gear_ratio: Sequence[float] | str = (10.0, 20.0, 40.0),
    load_resistance: Sequence[float] | str = (10.0, 25.0, 50.0),
    f_pwm: Sequence[float] | str = (ARDUINO_PWM_HZ, 5000.0, 20000.0),
    motors: Mapping[str, str | None] | None = None,
    d_req: float | None = None,
    us: Sequence[float] = DESIGN_US,
    gate_logic: str | None = None,
    store: str | os.PathLike[str] = "design_store",
    workers: int | None = None,
    scheduler: Any = None,
    progress: bool = False,
) -> DesignStudy:
    """Design curves over gear ratio, load resistance, PWM frequency and motor.

    Parameters
    ----------
    system : System, optional
        The test rig (default `cosim.models.paper.test_rig`); its damper is redesigned.
    gear_ratio, load_resistance, f_pwm : sequence of float or axis spec
        Grid axes [1, Ω, Hz].
    motors : mapping, optional
        Label -> model file whose damper motor replaces the rig's (None: the rig's own);
        default ``{"rig": None}``.
    d_req : float, optional
        Required damping [N·m·s/rad] (default: the middle of each point's range).
    us : sequence of float
        Commands evaluated per point [1], ascending from 0 to 1.
    gate_logic : str, optional
        Gate logic of the bridge (`cosim.models.dampers.GATE_LOGICS`).
    store : path-like
        Store folder; one sub-store per motor, resumed when rerun.
    workers, scheduler, progress
        As `cosim.studies.sweep_engine.run_sweep`.

    Returns
    -------
    DesignStudy
    """
    from cosim.models import paper

    base = paper.test_rig() if system is None else system
    if "supply.voltage" not in base.parameters or len(base.motors) != 2:
        raise ParameterError(
            f"system {base.name!r}: design curves need the test rig (a driver motor on a "
            "supply turning the damper); use test_rig or a copy of its model file"
        )
    if gate_logic is not None:
        base = base.with_gate_logic(gate_logic)
    us = sorted(float(u) for u in us)
    if not us or us[0] != 0.0 or us[-1] != 1.0:
        raise ParameterError(f"us = {us!r}; accepted: ascending commands from 0 to 1")
    if d_req is not None and not (math.isfinite(d_req) and d_req > 0):
        raise ParameterError(f"d_req = {d_req!r} N·m·s/rad; accepted: > 0")
    motors = dict(motors or {"rig": None})
    overrides = {m: (_motor_overrides(p) if p else {}) for m, p in motors.items()}
    grid = Grid(
        {
            "gear_ratio": _axis("gear_ratio", gear_ratio),
            "load_resistance": _axis("load_resistance", load_resistance),
            "f_pwm": _axis("f_pwm", f_pwm),
        },
        AXIS_UNITS,
    )
    frames = []
    for motor, ov in overrides.items():
        s = base.with_parameters(ov) if ov else base
        fn = functools.partial(design_point, s, tuple(us), d_req)
        # One sub-store per setting that changes the results, so a rerun never mixes them.
        tag = f"{motor}_{s.damper.gate_logic_name}" + ("" if d_req is None else f"_d{d_req:g}")
        sub = Path(store) / (tag + "_u" + "-".join(f"{u:g}" for u in us))
        kw: dict[str, Any] = {"executor": "serial"} if workers == 1 and scheduler is None else {}
        run_sweep(
            fn,
            grid,
            sub,
            workers=workers,
            scheduler=scheduler,
            progress=progress,
            units=RESULT_UNITS,
            **kw,
        )
        df = load_sweep(sub).to_pandas().reset_index()
        df.insert(0, "motor", motor)
        frames.append(df)
    import pandas as pd

    frame = pd.concat(frames, ignore_index=True)
    frame["converged"] = frame["converged"].fillna(0.0)
    return DesignStudy(frame=frame, gate_logic=base.damper.gate_logic_name, d_req=d_req)
