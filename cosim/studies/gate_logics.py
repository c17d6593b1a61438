"""Evaluation of the bridge's gate logics: the rig experiment and the optimal plans' replays.

Two questions, a table and a figure each:

* **What does each gate logic do to the damper?** The test rig (paper §Experiment) at
  periodic steady state at each PWM frequency and command: damping by the paper's
  formula, switched and averaged, load power, avalanche and body-diode losses
  (``rig_gate_logics.csv``, ``rig_gate_logics.png``).
* **What does it do to the optimal plans?** Every optimised reaching plan replayed by
  the switched engine with each gate logic at each frequency: E_rege and η beside the
  plan's, the largest departure from the planned angle and the final error
  (``replay_gate_logics.csv``, ``replay_gate_logics.png``).

Rows whose periodic steady state did not converge carry ``converged = False``.
"""

from __future__ import annotations

import csv
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from cosim.compiled import compile_system
from cosim.engines.pss import periodic_steady_state
from cosim.models.dampers import GATE_LOGICS
from cosim.models.paper import ARDUINO_PWM_HZ
from cosim.studies.rig import rig_point

__all__ = ["rig_by_gate_logic", "replays_by_gate_logic", "evaluate_gate_logics"]

RIG_COLUMNS = [
    "gate_logic",
    "f_pwm",
    "u",
    "speed",
    "damping",
    "damping_averaged",
    "averaged_error",
    "p_load",
    "p_avalanche",
    "p_body_diode",
    "converged",
]
REPLAY_COLUMNS = [
    "system",
    "scheme",
    "gate_logic",
    "f_pwm",
    "plan_E_rege",
    "E_rege",
    "plan_eta",
    "eta",
    "max_q_deviation",
    "final_error",
    "residual",
]


def rig_by_gate_logic(
    logics: Sequence[str] = tuple(GATE_LOGICS),
    frequencies: Sequence[float] = (ARDUINO_PWM_HZ, 20e3),
    us: Sequence[float] = tuple(round(0.1 * k, 10) for k in range(11)),
) -> list[dict[str, Any]]:
    """The rig experiment per gate logic, frequency and command (see the module docstring).

    Returns
    -------
    list of dict
        Rows of `RIG_COLUMNS`: damping [N·m·s/rad], powers [W], ``averaged_error`` [1].
    """
    from cosim.models import paper

    rows = []
    for name in logics:
        for f in frequencies:
            s = paper.test_rig(f_pwm=f).with_gate_logic(name)
            cs = compile_system(s)
            driver = next(c for c in cs.couplings if c.name != s.damper.motor)
            w0 = s.value("supply.voltage") / driver.emf_per_speed
            start = {cs.state_names[cs.shaft_index]: w0}
            for u in us:
                av = periodic_steady_state(s, u=u, fidelity="averaged", initial_state=start)
                sw = periodic_steady_state(s, u=u, fidelity="switched", initial_state=av.state)
                pa, ps = rig_point(s, av, u), rig_point(s, sw, u)
                losses = sw.result.ledger.losses_by_kind()
                T = s.pwm.period
                rows.append(
                    {
                        "gate_logic": name,
                        "f_pwm": f,
                        "u": u,
                        "speed": ps.speed,
                        "damping": ps.damping,
                        "damping_averaged": pa.damping,
                        "averaged_error": pa.damping / ps.damping - 1.0
                        if abs(ps.damping) > 1e-9
                        else float("nan"),
                        "p_load": ps.p_load_over_speed2 * ps.speed**2,
                        "p_avalanche": losses.get("avalanche", 0.0) / T,
                        "p_body_diode": losses.get("diode", 0.0) / T,
                        "converged": bool(av.converged and sw.converged),
                    }
                )
    return rows


def replays_by_gate_logic(
    logics: Sequence[str] = tuple(GATE_LOGICS),
    frequencies: Sequence[float] = (ARDUINO_PWM_HZ, 20e3),
    *,
    maccepa: bool = True,
    say: Callable[[str], None] | None = None,
) -> list[dict[str, Any]]:
    """Switched replays of the optimised plans (pendulum, MACCEPA-VD) per gate logic.

    Returns
    -------
    list of dict
        Rows of `REPLAY_COLUMNS` (energies [J], angles [rad]).
    """
    from cosim.models import paper
    from cosim.optimal.cases import SCHEMES, optimize
    from cosim.optimal.replay import plan_until

    systems = [("pendulum_ideal_via", paper.pendulum_ideal_via())]
    if maccepa:
        systems.append(("maccepa_vd", paper.maccepa_vd()))
    rows = []
    for label, system in systems:
        for scheme in SCHEMES:
            case = optimize(system, scheme=scheme)
            if not case.optimised:
                continue
            for name in logics:
                for f in frequencies:
                    _, m = case.replay("switched", f_pwm=f, gate_logic=name)
                    plan = plan_until(case, m["t_end"])
                    rows.append(
                        {
                            "system": label,
                            "scheme": scheme,
                            "gate_logic": name,
                            "f_pwm": f,
                            **{f"plan_{k}": v for k, v in plan.items()},
                            **{k: m[k] for k in REPLAY_COLUMNS if k in m},
                        }
                    )
                    if say:
                        say(f"{label} {scheme} {name} {f:g} Hz: eta = {100 * m['eta']:.1f} %")
    return rows


def _write(path: Path, rows: list[dict], columns: list[str]) -> None:
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=columns, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)


def _rig_figure(rows: list[dict], path: Path) -> None:
    from matplotlib.figure import Figure  # no pyplot: leaves the caller's backend alone

    fs = sorted({r["f_pwm"] for r in rows})
    fig = Figure(figsize=(5 * len(fs), 6.5))
    axes = fig.subplots(2, len(fs), squeeze=False)
    for j, f in enumerate(fs):
        for name in dict.fromkeys(r["gate_logic"] for r in rows):
            rr = [r for r in rows if r["f_pwm"] == f and r["gate_logic"] == name]
            u = [r["u"] for r in rr]
            (line,) = axes[0, j].plot(u, [r["damping"] for r in rr], "o-", label=name)
            axes[0, j].plot(u, [r["damping_averaged"] for r in rr], "--", color=line.get_color())
            axes[1, j].plot(u, [r["p_load"] for r in rr], "o-", color=line.get_color())
            axes[1, j].plot(u, [r["p_avalanche"] for r in rr], ":", color=line.get_color())
        axes[0, j].set_title(f"{f:g} Hz: damping (solid switched, dashed averaged)")
        axes[1, j].set_title("load power (solid), avalanche loss (dotted)")
        axes[1, j].set_xlabel("u [1]")
        axes[0, j].set_ylabel("d [N·m·s/rad]")
        axes[1, j].set_ylabel("P [W]")
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def _replay_figure(rows: list[dict], path: Path) -> None:
    from matplotlib.figure import Figure  # no pyplot: leaves the caller's backend alone

    keys = list(dict.fromkeys((r["system"], r["scheme"], r["f_pwm"]) for r in rows))
    logics = list(dict.fromkeys(r["gate_logic"] for r in rows))
    fig = Figure(figsize=(max(8, 0.6 * len(keys)), 7))
    axes = fig.subplots(2, 1, sharex=True)
    width = 0.8 / max(len(logics), 1)
    for i, name in enumerate(logics):
        by = {(r["system"], r["scheme"], r["f_pwm"]): r for r in rows if r["gate_logic"] == name}
        xs = [k + (i - len(logics) / 2 + 0.5) * width for k in range(len(keys))]
        axes[0].bar(xs, [by[k]["eta"] - by[k]["plan_eta"] for k in keys], width, label=name)
        axes[1].bar(xs, [by[k]["final_error"] for k in keys], width)
    axes[0].set_ylabel("η replayed − η planned [1]")
    axes[1].set_ylabel("final error [rad]")
    axes[1].set_yscale("log")
    axes[1].set_xticks(range(len(keys)))
    axes[1].set_xticklabels([f"{s[:4]} {c}\n{f:g} Hz" for s, c, f in keys], fontsize=7)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def evaluate_gate_logics(
    out: str | os.PathLike[str],
    *,
    logics: Sequence[str] = tuple(GATE_LOGICS),
    frequencies: Sequence[float] = (ARDUINO_PWM_HZ, 20e3),
    maccepa: bool = True,
    replays: bool = True,
    say: Callable[[str], None] | None = None,
) -> dict[str, str]:
    """Both evaluations written to ``out``; returns the file paths by name."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files = {}
    rig = rig_by_gate_logic(logics, frequencies)
    _write(out / "rig_gate_logics.csv", rig, RIG_COLUMNS)
    _rig_figure(rig, out / "rig_gate_logics.png")
    files.update(rig_csv=str(out / "rig_gate_logics.csv"), rig_png=str(out / "rig_gate_logics.png"))
    if say:
        say("rig experiment per gate logic written")
    if replays:
        rep = replays_by_gate_logic(logics, frequencies, maccepa=maccepa, say=say)
        _write(out / "replay_gate_logics.csv", rep, REPLAY_COLUMNS)
        _replay_figure(rep, out / "replay_gate_logics.png")
        files.update(
            replay_csv=str(out / "replay_gate_logics.csv"),
            replay_png=str(out / "replay_gate_logics.png"),
        )
    return files
