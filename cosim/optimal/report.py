"""The §Evaluation report's figures, CSV tables and Markdown summary (`reproduce` writes them).

The figures follow the paper's layout; the tables are the rows `reproduce` gathers, one
per case and one per replay; the summary sets them beside the paper's statements.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

import numpy as np

from cosim.optimal.cases import OptimalCase
from cosim.optimal.replay import DEPARTURE_ETA, DEPARTURE_Q_FRACTION

__all__ = ["PAPER_STATEMENTS", "MACCEPA_U_MAX", "CASE_COLUMNS", "REPLAY_COLUMNS"]


#: Upper limit of u in the MACCEPA-VD hybrid case as the authors ran it (paper source).
MACCEPA_U_MAX = 0.8


#: What the paper states numerically (§Evaluation), by (system, scheme).
PAPER_STATEMENTS = {
    ("pendulum_ideal_via", "hybrid"): ("eta", 0.274),
    ("maccepa_vd", "regenerative"): ("eta", 0.410),
}


_COLOURS = {
    "dynamic": "tab:blue",
    "regenerative": "tab:orange",
    "hybrid": "tab:green",
    "fixed": "tab:red",
    "critical": "tab:purple",
}


def case_figure(label: str, cases: list[OptimalCase], path: Path) -> None:
    """The paper's layout (with its reviewer's fixes): q and energy left, k and d right."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 2, figsize=(10, 7))
    (aq, ak), (ae, ad) = ax
    task = cases[0].task
    for c in cases:
        colour = _COLOURS[c.scheme]
        thick = c.scheme == "dynamic"  # dynamic and hybrid overlap: the lower one wider
        kw = {"color": colour, "lw": 3.0 if thick else 1.4, "alpha": 0.45 if thick else 1.0}
        t = c.dense["t"]
        aq.plot(t, c.dense["x"][:, c.q_index], label=c.scheme, **kw)
        ak.plot(t, c.dense["stiffness"], **kw)
        ad.plot(t, c.dense["damping"], **kw)
    aq.axhline(task.target, color="k", ls="--", lw=0.8, label="target q*")
    aq.axhspan(task.target * 0.98, task.target * 1.02, color="0.85", zorder=0)
    aq.set_ylabel("q [rad]")
    aq.set_xlabel("t [s]")
    aq.legend(fontsize=8)
    ak.set_ylabel("stiffness k [N·m/rad]")
    ak.set_xlabel("t [s]")
    db = cases[0].d_bar
    ad.axhspan(0.0, db["d_bar3"], color="0.92", zorder=0, label="admissible [0, d̄3]")
    ad.axhline(db["d_bar2"], color="k", ls=":", lw=0.8, label="d̄2 (max regeneration)")
    ad.set_ylabel("damping d [N·m·s/rad]")
    ad.set_xlabel("t [s]")
    ad.legend(fontsize=8)
    x = np.arange(len(cases))
    E = [c.metrics["E"] for c in cases]
    Er = [c.metrics["E_rege"] for c in cases]
    En = [c.metrics["E_net"] for c in cases]
    ae.bar(x - 0.27, E, 0.27, label="E", color="0.5")
    ae.bar(x, Er, 0.27, label="E_rege", color="tab:green")
    ae.bar(x + 0.27, En, 0.27, label="E_net", color="tab:red")
    for i, c in enumerate(cases):
        ae.text(
            i, max(E[i], En[i]) * 1.02, f"η={100 * c.metrics['eta']:.1f}%", ha="center", fontsize=8
        )
    ae.set_xticks(x, [c.scheme for c in cases], fontsize=8)
    ae.set_ylabel("energy [J]")
    ae.legend(fontsize=8)
    fig.suptitle(label)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def replay_figure(label: str, cases: list[OptimalCase], rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 3.5))
    for c in cases:
        ax[0].plot(c.dense["t"], c.dense["x"][:, c.q_index], color=_COLOURS[c.scheme], lw=1.2)
    ax[0].set_title("plans (averaged, ideal switches)")
    ax[0].set_xlabel("t [s]")
    ax[0].set_ylabel("q [rad]")
    names = [f"{r['scheme']}\n{r['fidelity'][:3]} {r['f_pwm']:g}" for r in rows]
    dev = [r["max_q_deviation"] for r in rows]
    ax[1].bar(np.arange(len(rows)), dev, color="0.4")
    ax[1].set_xticks(np.arange(len(rows)), names, fontsize=6, rotation=90)
    ax[1].set_ylabel("max |q_replay − q_plan| [rad]")
    fig.suptitle(f"{label}: replay through the circuit")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


CASE_COLUMNS = [
    "system",
    "scheme",
    "map",
    "fidelity",
    "f_pwm",
    "optimised",
    "converged",
    "iterations",
    "reason",
    "gradient_norm",
    "cost",
    "E",
    "E_rege",
    "E_net",
    "eta",
    "eta_bound",
    "overshoot",
    "time_to_target",
    "final_error",
    "wall_time",
]


def case_row(label: str, c: OptimalCase) -> dict[str, Any]:
    d = c.to_dict()
    row = {k: d.get(k) for k in CASE_COLUMNS}
    row.update(d["energy"])
    row["system"] = label
    row["fidelity"] = d.get("fidelity", "averaged")
    # The averaged plan is the L -> 0 average: no PWM frequency of its own.
    row["f_pwm"] = d.get("f_pwm") if row["fidelity"] == "cycle" else None
    return row


def write_csv(path: Path, rows: list[dict], columns: list[str] | None = None) -> None:
    columns = columns or (list(rows[0]) if rows else [])
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=columns, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: _fmt(r.get(k)) for k in columns})


def _fmt(v: Any) -> Any:
    if isinstance(v, float | np.floating):
        return f"{float(v):.6g}" if math.isfinite(v) else ""
    return "" if v is None else v


def write_trajectories(path: Path, cases: list[OptimalCase]) -> None:
    t = cases[0].dense["t"]
    cols = {"t [s]": t}
    for c in cases:
        cols[f"{c.label} q [rad]"] = c.dense["x"][:, c.q_index]
        cols[f"{c.label} k [N·m/rad]"] = c.dense["stiffness"]
        cols[f"{c.label} d [N·m·s/rad]"] = c.dense["damping"]
        cols[f"{c.label} P_rege [W]"] = c.dense["p_rege"]
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(list(cols))
        for i in range(len(t)):
            w.writerow([f"{cols[k][i]:.8g}" for k in cols])


def markdown_table(rows: list[dict], columns: list[str]) -> str:
    head = "| " + " | ".join(columns) + " |\n|" + "---|" * len(columns) + "\n"
    body = ""
    for r in rows:
        cells = []
        for k in columns:
            v = r.get(k)
            if isinstance(v, float):
                # Round-off can leave -1e-18 J of regeneration: print it as 0.0 %.
                v = (
                    f"{100 * v:.1f} %".replace("-0.0 %", "0.0 %")
                    if k.startswith("eta")
                    else f"{v:.4g}"
                )
            if isinstance(v, bool) and k == "replay_departs":
                v = "**yes**" if v else "no"
            cells.append("—" if v is None else str(v))
        body += "| " + " | ".join(cells) + " |\n"
    return head + body


def _range_text(row: dict) -> str:
    """`` (η over plans within tol of J*: lo to hi %)`` when the row has a range."""
    if "eta_range" not in row:
        return ""
    lo, hi = row["eta_range"]
    mark = "" if row.get("eta_range_verified", True) else ", NOT verified"
    return (
        f" (η over plans with J ≤ (1 + {row['cost_tolerance']:g}) J*: "
        f"{100 * lo:.1f} to {100 * hi:.1f} %{mark})"
    )


def write_tables(out: Path, state: dict[str, Any]) -> tuple[list, list, list, list]:
    """``cases.csv``, ``replay.csv``, ``smooth_map.csv``; returns rows and the file list."""
    rows, smooth_rows, replay_rows, files = (
        state[k] for k in ("rows", "smooth", "replay", "files")
    )
    write_csv(out / "cases.csv", rows, CASE_COLUMNS)
    files.append("cases.csv")
    if replay_rows:
        write_csv(out / "replay.csv", replay_rows, REPLAY_COLUMNS)
        files.append("replay.csv")
    if smooth_rows:
        write_csv(out / "smooth_map.csv", smooth_rows, CASE_COLUMNS)
        files.append("smooth_map.csv")
    return rows, smooth_rows, replay_rows, files


REPLAY_COLUMNS = [
    "system",
    "scheme",
    "map",
    "plan_fidelity",
    "fidelity",
    "f_pwm",
    "t_end",
    "plan_E_rege",
    "E_rege",
    "plan_eta",
    "eta",
    "plan_overshoot",
    "overshoot",
    "max_q_deviation",
    "final_error",
    "replay_departs",
    "residual",
    "gate_logic",
    "wall_time",
]


#: The columns of ``cases.csv`` that the summary's table of cases shows.
SUMMARY_COLUMNS = [
    c for c in CASE_COLUMNS if c not in ("map", "optimised", "reason", "gradient_norm", "wall_time")
]


#: The columns of ``smooth_map.csv`` that the summary shows.
SMOOTH_COLUMNS = [
    "system",
    "map",
    "converged",
    "iterations",
    "gradient_norm",
    "cost",
    "eta",
    "overshoot",
    "wall_time",
]


def summary_text(rows, smooth_rows, replay_rows, replay_cols, quick, files) -> str:
    """``summary.md`` but its rig section: the cases, the paper's η, smooth map, replays."""
    text = _cases_section(rows)
    if smooth_rows:
        text += [
            "## Smooth u → (D_r, D_d) map (hybrid)",
            "",
            markdown_table(smooth_rows, SMOOTH_COLUMNS),
        ]
    if replay_rows:
        text += _replay_section(replay_rows, replay_cols)
    if quick:
        text.append("*Quick run: pendulum only, no smooth-map comparison, looser tolerance.*")
    text += ["", "Files: " + ", ".join(files), ""]
    return "\n".join(text)


def _cases_section(rows: list[dict[str, Any]]) -> list[str]:
    """The table of cases and the paper's η statements beside ours, as markdown lines."""
    text = [
        "# Optimal reaching with the five damping cases (paper §Evaluation)",
        "",
        "iLQR (box-QP control limits, LM regularisation, line search) on the averaged "
        "damper model derived from each system's circuit with ideal switches "
        "(`derive_symbolic(..., zero_switch_resistance=True)`), RK4 at the 50 Hz control "
        "rate. Pendulum: q* = π/3, u1 = π/3 held, t_f = 1 s (not stated in the paper), "
        "w = (1000, 1, 1, 0.01). MACCEPA-VD: q* = π/4, t_f = 2 s, "
        "w = (1e3, 1e-4, 1e-4, 1e-6). Fixed case: d = d̄2 (maximum regeneration; the "
        "MACCEPA text says d̄1, which regenerates nothing). Critical: pendulum k = 100, "
        "d = 20 held; MACCEPA d(t) = 2√(k(t)·m) saturated at d̄3, stiffness optimised. "
        "Energies: E = ∫τ_spring·q̇ dt, E_rege = ∫P_rege dt, η = E_rege/E; the bound is "
        "α·d̄2/(d̄2 + b). Overshoot [rad] beyond q*; time to target = entering the 2 % band "
        "for good. Rows of fidelity 'cycle' are planned on the switched circuit's exact "
        "cycle averages at their PWM frequency f_pwm (`cosim.optimal.cycle_plan`) instead "
        "of the ideal-switch average.",
        "",
        markdown_table(rows, SUMMARY_COLUMNS),
        "## Beside the paper's statements",
        "",
    ]
    for (sysname, scheme), (key, value) in PAPER_STATEMENTS.items():
        ours = [r for r in rows if r["system"].startswith(sysname) and r["scheme"] == scheme]
        got = ", ".join(f"{r['system']}: {100 * r[key]:.1f} %{_range_text(r)}" for r in ours)
        got = got or "not run"
        text.append(f"- {sysname} {scheme}: paper η = {100 * value:.1f} %; ours {got}.")
    text += [
        "",
        "Why they differ: the paper's damper constants for the MACCEPA-VD are not given "
        "(we run two variants), t_f of the pendulum is not given, and the regeneration "
        "weight w4 is small beside the tracking weight, so the optimum is set by "
        "accuracy: η follows from how long the plan sits at d ≤ d̄2. No η exceeds the "
        "friction bound α·d̄2/(d̄2 + b). On the MACCEPA-VD the hybrid optimum is the "
        f"dynamic one; the row 'hybrid, u <= {MACCEPA_U_MAX}' caps the command as the "
        "authors did (a note in the paper's source).",
        "",
    ]
    return text


def _replay_section(replay_rows: list[dict[str, Any]], replay_cols: list[str]) -> list[str]:
    """The replays' table and the ones that depart from their plan, as markdown lines."""
    departs = [r for r in replay_rows if r.get("replay_departs")]
    return [
        "## Replay of the plans through the circuit",
        "",
        "Switched: the full netlist (switch resistances, body diodes, avalanche "
        "clamps, inductance) PWM-resolved at each frequency; averaged rows, when "
        "present, are its duty-cycle average. The plan's values over the same span "
        "stand beside each replay.",
        "",
        markdown_table(replay_rows, replay_cols[:-2]),
        f"**Replays that depart from their plan** (|q_replay − q_plan| above "
        f"{100 * DEPARTURE_Q_FRACTION:g} % of |q*| at some instant, or η off the plan's "
        f"by more than {100 * DEPARTURE_ETA:g} points): "
        + (
            f"{len(departs)} of {len(replay_rows)}; their numbers describe the "
            "circuit's run, not the plan."
            if departs
            else "none."
        ),
        "",
        *(
            f"- {r['system']} {r['scheme']}, {r['fidelity']} {r['f_pwm']:g} Hz: {r['departure']}."
            for r in departs
        ),
        "",
    ]
