"""The paper's damping experiment (§Experiment) at periodic steady state, found by shooting.

The test rig is driven from a 10 V supply through the driver motor while the damper's
command ``u`` steps from 0 to 1. The paper measures the cycle-average currents I₁
(driver), I₂ (damper) and I_r (load) and infers, from ``V_bb = I₁ R_m + n k ω`` and
``τ_d = n k I₂ = d ω``,

    d(u) = n² k² I₂ / (V_bb − I₁ R_m),
    P_rege / ω² = I_r² R_l / ω² = n² k² I_r² R_l / (V_bb − I₁ R_m)².

Here the same formulas are applied to simulated cycle-average currents
(``p_rege_norm``), beside the true mean load power over the squared mean speed
(``p_load_over_speed2``, which includes the current ripple the formula misses).

Each point is a periodic steady state (`cosim.engines.pss`): Newton shooting on the
one-period map with its exact monodromy. A point whose shooting did not converge
carries ``converged: false`` in every output and is marked in the text and the figure.
The experiment runs on any system with the test rig's roles: a driver motor fed from
``supply.voltage``, the damper, and a storage element with a resistance.
"""

from __future__ import annotations

import copy
import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import sympy as sp

from cosim.comparison import relative_error
from cosim.compiled import compile_system
from cosim.engines.pss import PeriodicSteadyState, periodic_steady_state
from cosim.errors import ParameterError
from cosim.models.paper import ARDUINO_PWM_HZ
from cosim.parameters import check_value
from cosim.simulation import FIDELITIES
from cosim.studies.rig_figure import FigureWriter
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
        The paper's multimeter formula ``P_rege/ω² = n²k² I_r² R_l / (V_bb − I₁ R_m)²``
        on cycle-average currents [W·s²/rad²].
    p_load_over_speed2 : float
        True mean load power over the squared mean speed, ``mean(P_load) / mean(ω)²``
        [W·s²/rad²].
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

    @property
    def converged(self) -> bool:
        """Whether the point's shooting converged and, for the cycle model, its error
        estimate is within `cosim.engines.cycle.ERROR_LIMIT` (if not, not valid)."""
        return bool(self.shooting.get("converged", False)) and bool(
            self.shooting.get("trusted", True)
        )

    def to_dict(self) -> dict[str, Any]:
        """The point in the JSON shape of ``cosim rig``, with ``converged``."""
        keys = ("u", "damping", "p_rege_norm", "p_load_over_speed2", "speed", "i1", "i2", "i_r")
        return {**{k: float(getattr(self, k)) for k in keys}, "converged": self.converged}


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

    def rows(self) -> list[dict[str, Any]]:
        """One row per point (columns with units), with the shooting diagnostics."""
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
                        "converged": p.converged,
                        "wall_time [s]": sh.get("wall_time"),
                    }
                )
        return rows

    def to_pandas(self):
        """`rows` as a pandas DataFrame."""
        import pandas as pd

        return pd.DataFrame(self.rows())

    def failed(self) -> list[dict[str, Any]]:
        """``{"f_pwm", "fidelity", "u"}`` of every point whose shooting did not converge."""
        return [
            {"f_pwm": r.f_pwm, "fidelity": r.fidelity, "u": p.u}
            for r in self.runs
            for p in r.points
            if not p.converged
        ]

    def errors(self) -> list[dict[str, Any]]:
        """The fast models' relative errors against the switched run, per f_pwm and u.

        ``(averaged − switched) / |switched|`` [1] of ``damping`` (the paper's d),
        ``p_rege_norm`` (the paper's formula on cycle-average currents) and
        ``p_load_over_speed2`` (true mean load power over mean speed squared), and the
        same of the cycle model as ``damping_cycle``, ... where it ran; ``converged`` is
        False unless every point of the row converged (and the cycle one is trusted).
        """
        out = []
        by_key = {(r.f_pwm, r.fidelity): r for r in self.runs}
        keys = ("damping", "p_rege_norm", "p_load_over_speed2")
        for (f, fid), run in by_key.items():
            fast = [m for m in ("averaged", "cycle") if (f, m) in by_key]
            if fid != "switched" or not fast:
                continue
            pts = {m: {round(p.u, 9): p for p in by_key[(f, m)].points} for m in fast}
            for p in run.points:
                others = {m: pts[m].get(round(p.u, 9)) for m in fast}
                if any(o is None for o in others.values()):
                    continue
                row: dict[str, Any] = {"f_pwm": f, "u": p.u}
                for m, o in others.items():
                    tag = "" if m == "averaged" else f"_{m}"
                    for k in keys:
                        row[k + tag] = relative_error(getattr(o, k), getattr(p, k))
                row["converged"] = p.converged and all(o.converged for o in others.values())
                out.append(row)
        return out

    def summary(self, threshold: float = 0.05) -> str:
        """Text: where the averaged model is off by more than ``threshold`` [1]."""
        lines = [
            f"{self.system}: averaged model against the switched circuit at periodic steady "
            "state; errors are (averaged − switched)/|switched| of d (the paper's damping) "
            "and of p_rege_norm (the paper's P_rege/ω² formula on cycle-average currents)"
        ]
        for e in self.errors():
            if "damping" not in e:
                continue
            worst = max(abs(e["damping"]), abs(e["p_rege_norm"]))
            flag = f"OFF BY > {100 * threshold:g} %" if worst > threshold else "within"
            if not e["converged"]:
                flag = "NOT CONVERGED: not valid"
            cyc = ""
            if "damping_cycle" in e:
                cyc = (
                    f"; cycle model: d {100 * e['damping_cycle']:+7.3f} %, p_rege_norm "
                    f"{100 * e['p_rege_norm_cycle']:+7.3f} %"
                )
            lines.append(
                f"  f_pwm = {e['f_pwm']:8.1f} Hz, u = {e['u']:.2f}: d error "
                f"{100 * e['damping']:+7.2f} %, p_rege_norm error "
                f"{100 * e['p_rege_norm']:+7.2f} %  [{flag}]{cyc}"
            )
        for f in self.failed():
            lines.append(
                f"  NOT CONVERGED: {f['fidelity']} f_pwm = {f['f_pwm']:g} Hz, u = {f['u']:.2f}"
            )
        return "\n".join(lines)

    def plot(self, path: str | Path | None = None):
        """The paper's figure: d against u and P_rege/ω² against u, every run.

        Switched runs are markers (filled: the paper's formula ``p_rege_norm``; open: the
        true ``p_load_over_speed2``), averaged runs lines; points whose shooting did not
        converge are crossed out in red (`cosim.studies.rig_figure.draw`). Returns the
        figure; saved if ``path``.
        """
        from cosim.studies.rig_figure import draw

        return draw(self.to_dict(), path)

    def write(self, out: str | Path, *, figures: FigureWriter | None = None) -> dict[str, str]:
        """Write ``rig.csv``, ``rig.json`` (with diagnostics) and ``rig.png`` into ``out``.

        ``figures``: a `FigureWriter` started before the computation, which has imported
        matplotlib meanwhile (default: draw in this process).
        """
        import csv
        import json

        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        files = {"csv": out / "rig.csv", "json": out / "rig.json", "figure": out / "rig.png"}
        rows = self.rows()
        with files["csv"].open("w", newline="", encoding="utf-8") as fh:
            # The csv module, not pandas: the command does not pay pandas' import.
            w = csv.DictWriter(fh, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
        files["json"].write_text(json.dumps(self.to_dict(diagnostics=True), indent=1))
        if figures is None:
            self.plot(files["figure"])
        else:
            figures.write(self.to_dict(), files["figure"])
        return {k: str(v) for k, v in files.items()}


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
    i1 = r.mean(f"{driver.name}.i")
    speed = r.mean(r.extra["speed"])
    direction = 1.0 if speed >= 0 else -1.0
    i2 = -direction * r.mean(f"{damper}.i")  # braking current counted positive
    i_r = r.mean(f"{storage}.i")
    p_load = r.mean(r.extra["p_rege"])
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
        shooting={**pss.diagnostics(), **_trust(r)},
    )


def _trust(result) -> dict[str, Any]:
    """A cycle run's error estimate and mark (nothing for the other fidelities)."""
    st = result.stats
    if "error_estimate" not in st:
        return {}
    return {"error_estimate": st["error_estimate"], "trusted": bool(st["trusted"])}


def _check_frequencies(f_pwm: float | Sequence[float]) -> list[float]:
    fs = [f_pwm] if np.isscalar(f_pwm) else list(f_pwm)  # type: ignore[arg-type]
    if not fs:
        raise ParameterError("f_pwm = [] is empty; accepted: one or more values in (0, inf) Hz")
    return [
        check_value("f_pwm", f, 0.0, math.inf, lower_open=True, upper_open=True, unit="Hz")
        for f in fs
    ]


def _check_roles(system: System) -> None:
    """Refuse, by name, a system without the test rig's roles (before any run)."""
    cs = compile_system(system)
    names = {str(k) for k in system.values}
    need = ["supply.voltage", f"{system.damper.storage}.resistance"]
    if not any(c.name != system.damper.motor for c in cs.couplings):
        raise ParameterError(
            f"system {system.name!r} has no driver motor besides the damper "
            f"{system.damper.motor!r}; the rig experiment needs one fed from supply.voltage"
        )
    driver = next(c.name for c in cs.couplings if c.name != system.damper.motor)
    need.append(f"{driver}.resistance")
    missing = [n for n in need if n not in names]
    if missing:
        raise ParameterError(
            f"system {system.name!r} has no parameter {', '.join(missing)}; the rig "
            "experiment needs a driver fed from supply.voltage and a resistive storage"
        )


def _pwm_free(system: System) -> bool:
    """Whether no circuit or mechanism expression reads a ``pwm.*`` parameter."""
    syms: set = set()
    for b in system.circuit.branches:
        for e in (*b.resistance, *b.emf, b.value, b.initial):
            if e is not None:
                syms |= sp.sympify(e).free_symbols
    mech = system.mechanism
    for table in (mech.rhs, mech.work, mech.dissipation, mech.stored):
        for e in table.values():
            syms |= sp.sympify(e).free_symbols
    for e in system.circuit.elements:
        for v in vars(e).values():
            if isinstance(v, sp.Basic):
                syms |= v.free_symbols
    return not any(str(x).startswith("pwm.") for x in syms)


def _at_frequency(base: System, f: float) -> System:
    """``base`` at PWM frequency ``f`` [Hz], sharing its compiled tables when it can.

    The circuit and mechanism tables do not depend on the PWM unless an expression
    reads a ``pwm.*`` parameter; then one compilation serves every frequency.
    """
    system = base.with_parameters({"pwm.frequency": f})
    if "_compiled" not in system.__dict__ and _pwm_free(base):
        shared = copy.copy(compile_system(base))
        shared.system = system
        object.__setattr__(system, "_compiled", shared)
    return system


def rig_experiment(
    *,
    f_pwm: float | Sequence[float] = (ARDUINO_PWM_HZ,),
    us: Sequence[float] = DEFAULT_US,
    params: Mapping[str, float] | None = None,
    fidelities: Sequence[str] = ("switched", "averaged", "cycle"),
    tolerance: float = 1e-7,
    progress: bool | None = False,
    system: System | None = None,
) -> RigExperiment:
    """The paper's damping experiment at periodic steady state (default: the test rig).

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
        Parameter overrides (``cosim models`` lists them) [SI].
    fidelities : sequence of {"switched", "averaged", "cycle"}
        Engines to run (the averaged steady state is always found: it starts the others).
    tolerance : float
        Shooting tolerance (see `periodic_steady_state`) [1].
    progress : bool or None
        Show a tqdm progress bar on stderr; None: only where stderr is a terminal.
    system : System, optional
        The rig (default `cosim.models.paper.test_rig`): a driver motor fed from
        ``supply.voltage``, the damper and a resistive storage element.

    Returns
    -------
    RigExperiment
        Points whose shooting did not converge have ``converged`` False.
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
    base = paper.test_rig() if system is None else system
    if params:
        base = base.with_parameters(dict(params))
    _check_roles(base)
    systems = {f: _at_frequency(base, f) for f in fs}
    bar = None
    if progress or progress is None and sys.stderr.isatty():  # tqdm's disable=None rule
        from tqdm import tqdm

        bar = tqdm(
            total=len(fs) * len(us),
            desc="rig",
            unit="point",
            disable=None if progress is None else False,
        )
    runs: dict[tuple[float, str], list[RigPoint]] = {(f, fid): [] for f in fs for fid in fids}
    for f, sys_f in systems.items():
        cs = compile_system(sys_f)
        driver = next(c for c in cs.couplings if c.name != sys_f.damper.motor)
        # Start at the no-load speed V_bb / (n k) of the driver.
        w0 = sys_f.value("supply.voltage") / driver.emf_per_speed
        for u in us:
            av = periodic_steady_state(
                sys_f,
                u=u,
                fidelity="averaged",
                initial_state={cs.state_names[cs.shaft_index]: w0},
                tolerance=tolerance,
            )
            if "averaged" in fids:
                runs[(f, "averaged")].append(rig_point(sys_f, av, u))
            if "cycle" in fids:
                cy = periodic_steady_state(
                    sys_f, u=u, fidelity="cycle", initial_state=av.state, tolerance=tolerance
                )
                runs[(f, "cycle")].append(rig_point(sys_f, cy, u))
            if "switched" in fids:
                sw = periodic_steady_state(
                    sys_f, u=u, fidelity="switched", initial_state=av.state, tolerance=tolerance
                )
                runs[(f, "switched")].append(rig_point(sys_f, sw, u))
            if bar is not None:
                bar.update()
    if bar is not None:
        bar.close()
    return RigExperiment(
        system=base.name,
        runs=[RigRun(f, fid, pts) for (f, fid), pts in runs.items()],
        parameters={n: p.value for n, p in base.parameters.items()},
    )
