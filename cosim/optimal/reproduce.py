"""Report writer for the paper's §Evaluation: figures, CSV tables and a Markdown summary.

:func:`reproduce` runs the five damping cases (:data:`cosim.optimal.cases.SCHEMES`) on
the ideal-VIA pendulum and on the MACCEPA-VD with both damper variants, the hybrid
scheme also with the smooth map, replays every plan through the averaged circuit model
and, on request, through the switched one at 490.2 Hz and 20 kHz, and writes one folder:

* ``<system>.png`` -- the paper's four panels: joint angle with the target and the 2 %
  band, stiffness, energy bars with η on each, damping with its admissible range;
* ``cases.csv`` -- one row per case: convergence, cost, E, E_rege, E_net, η and its
  bound, overshoot, time to target, final error;
* ``trajectories_<system>.csv`` -- the dense plans;
* ``smooth_map.csv``, ``replay.csv`` (and ``replay_<system>.png``);
* ``summary.md`` -- the tables beside the paper's statements.
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from cosim.models.paper import ARDUINO_PWM_HZ
from cosim.optimal.cases import SCHEMES, OptimalCase, optimize

__all__ = [
    "reproduce",
    "replay_case",
    "replay_departure",
    "paper_systems",
    "PAPER_STATEMENTS",
    "MACCEPA_U_MAX",
    "DEPARTURE_Q_FRACTION",
    "DEPARTURE_ETA",
]

#: Upper limit of u in the MACCEPA-VD hybrid case as the authors ran it (paper source).
MACCEPA_U_MAX = 0.8

#: What the paper states numerically (§Evaluation), by (system, scheme).
PAPER_STATEMENTS = {
    ("pendulum_ideal_via", "hybrid"): ("eta", 0.274),
    ("maccepa_vd", "regenerative"): ("eta", 0.410),
}

ARDUINO_HZ = ARDUINO_PWM_HZ  # the paper's hardware PWM

#: A replay departs from its plan when its joint angle leaves the plan by more than this
#: fraction of the target angle |q*| [1] at any instant ...
DEPARTURE_Q_FRACTION = 0.1
#: ... or its regenerated fraction η differs from the plan's by more than this [1].
DEPARTURE_ETA = 0.05


def paper_systems(*, quick: bool = False) -> list[tuple[str, Any]]:
    """``(label, system)`` of the evaluation: the pendulum, MACCEPA-VD in both variants."""
    from cosim.models import paper

    out = [("pendulum_ideal_via", paper.pendulum_ideal_via())]
    if not quick:
        out += [
            ("maccepa_vd-test_rig_damper", paper.maccepa_vd(variant="test_rig_damper")),
            ("maccepa_vd-strong", paper.maccepa_vd(variant="strong")),
        ]
    return out


def replay_case(
    case: OptimalCase,
    *,
    frequencies: Sequence[float] = (ARDUINO_HZ, 20e3),
    t_end: float | None = None,
    averaged: bool = True,
    gate_logic: str | None = None,
    cycle: bool = False,
) -> list[dict[str, Any]]:
    """Replay one plan through the circuit: averaged engine, then switched per frequency.

    Parameters
    ----------
    case : OptimalCase
        The plan.
    frequencies : sequence of float
        PWM frequencies of the switched replays [Hz].
    t_end : float, optional
        End of the switched replays [s] (default ``t_f``); the averaged one always runs
        to ``t_f``.
    averaged : bool
        Include the averaged-engine replay first (about a second per plan).
    gate_logic : str, optional
        Gate logic of the bridge in the replays (default: the system's).
    cycle : bool
        Also a cycle-fidelity replay at the plan's own PWM frequency, after the
        averaged one (for a cycle plan: the plan's own model, so it must agree).

    Returns
    -------
    list of dict
        One row per replay (see :meth:`OptimalCase.replay`), with the plan's values over
        the same span (``plan_E_rege``, ``plan_eta``, ``plan_overshoot``) for comparison.
    """
    rows = []
    runs: list[tuple[str, float | None, float | None]] = []
    if averaged:
        runs.append(("averaged", None, None))
    if cycle:
        runs.append(("cycle", None, None))
    runs += [("switched", float(f), t_end) for f in frequencies]
    for fidelity, f_pwm, span in runs:
        wall = time.perf_counter()
        _, m = case.replay(fidelity, f_pwm=f_pwm, t_end=span, gate_logic=gate_logic)
        m["wall_time"] = time.perf_counter() - wall
        plan = plan_until(case, m["t_end"])
        m.update({f"plan_{k}": v for k, v in plan.items()})
        m["system"], m["scheme"], m["map"] = case.system.name, case.scheme, case.control_map
        m["plan_fidelity"] = getattr(case, "fidelity", "averaged")
        m.update(replay_departure(m, case.task.target))
        rows.append(m)
    return rows


def replay_departure(row: dict[str, Any], target: float) -> dict[str, Any]:
    """Whether a replay departs from its plan, and by how much.

    Parameters
    ----------
    row : dict
        A replay row: ``max_q_deviation`` [rad], ``eta`` and ``plan_eta`` [1],
        ``final_error`` [rad].
    target : float
        The task's target angle q* [rad].

    Returns
    -------
    dict
        ``replay_departs`` (bool), ``q_deviation_limit`` [rad] (`DEPARTURE_Q_FRACTION`
        of |q*|), ``eta_deviation`` (replay − plan) [1] and ``departure``: one line
        saying which limit is exceeded and by how much ("" when none is).
    """
    limit = DEPARTURE_Q_FRACTION * abs(target)
    dq = float(row["max_q_deviation"])
    d_eta = float(row["eta"]) - float(row["plan_eta"])
    why = []
    if not dq <= limit:
        why.append(f"max |q_replay − q_plan| = {dq:.3g} rad > {limit:.3g} rad")
    if not abs(d_eta) <= DEPARTURE_ETA:
        why.append(
            f"η = {100 * float(row['eta']):.1f} % against the plan's "
            f"{100 * float(row['plan_eta']):.1f} %"
        )
    departs = bool(why)
    if departs:
        why.append(f"final error {float(row['final_error']):.3g} rad")
    return {
        "replay_departs": departs,
        "q_deviation_limit": limit,
        "eta_deviation": d_eta,
        "departure": "; ".join(why),
    }


def plan_until(case: OptimalCase, t_end: float) -> dict[str, float]:
    """The plan's energies and overshoot over ``[0, t_end]``."""
    from cosim.optimal.cases import reaching_metrics

    d = case.dense
    sel = d["t"] <= t_end + 1e-12
    E = float(d["E"][sel][-1])
    E_rege = float(d["E_rege"][sel][-1])
    m = reaching_metrics(d["t"][sel], d["x"][sel, case.q_index], case.task.target)
    return {"E": E, "E_rege": E_rege, "eta": E_rege / E if E else 0.0, "overshoot": m["overshoot"]}


# ---------------------------------------------------------------------------------------
# Figures and tables
# ---------------------------------------------------------------------------------------

_COLOURS = {
    "dynamic": "tab:blue",
    "regenerative": "tab:orange",
    "hybrid": "tab:green",
    "fixed": "tab:red",
    "critical": "tab:purple",
}


def _figure(label: str, cases: list[OptimalCase], path: Path) -> None:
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


def _replay_figure(label: str, cases: list[OptimalCase], rows: list[dict], path: Path) -> None:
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


def _case_row(label: str, c: OptimalCase) -> dict[str, Any]:
    d = c.to_dict()
    row = {k: d.get(k) for k in CASE_COLUMNS}
    row.update(d["energy"])
    row["system"] = label
    row["fidelity"] = d.get("fidelity", "averaged")
    # The averaged plan is the L -> 0 average: no PWM frequency of its own.
    row["f_pwm"] = d.get("f_pwm") if row["fidelity"] == "cycle" else None
    return row


def _write_csv(path: Path, rows: list[dict], columns: list[str] | None = None) -> None:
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


def _trajectories(path: Path, cases: list[OptimalCase]) -> None:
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


def _md_table(rows: list[dict], columns: list[str]) -> str:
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


# ---------------------------------------------------------------------------------------
# The report
# ---------------------------------------------------------------------------------------


#: Folder of finished cases inside the report folder: a rerun with the same settings
#: loads them instead of optimising again.
CACHE_DIR = ".cache"
#: Bumped whenever what a cache entry holds changes; older entries are then recomputed.
CACHE_VERSION = 1


@dataclass
class StoredCase:
    """What the report needs of a finished case, as read back from the cache.

    Has the attributes `_figure`, `_trajectories` and `_replay_figure` read (``scheme``,
    ``label``, ``q_index``, ``dense``, ``metrics``, ``d_bar``, ``task.target``) and the
    case's `OptimalCase.to_dict`.
    """

    scheme: str
    label: str
    q_index: int
    dense: dict[str, np.ndarray]
    metrics: dict[str, Any]
    d_bar: dict[str, float]
    task: SimpleNamespace
    summary: dict[str, Any]

    def to_dict(self) -> dict[str, Any]:
        """The stored `OptimalCase.to_dict`."""
        return self.summary


class CaseCache:
    """Finished cases (plan, metrics, replay rows) stored one file each, written atomically.

    The key of an entry holds everything its result depends on: the system label, the
    case, the optimiser options and the replay settings. A killed run loses at most the
    case it was computing.
    """

    def __init__(self, folder: Path, settings: dict[str, Any], enabled: bool = True) -> None:
        self.folder = folder
        self.settings = settings
        self.enabled = enabled

    def _path(self, key: str) -> Path:
        text = json.dumps([CACHE_VERSION, key, self.settings], sort_keys=True, default=str)
        digest = hashlib.sha256(text.encode()).hexdigest()[:16]
        safe = "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in key)
        return self.folder / f"{safe}-{digest}.npz"

    def load(self, key: str) -> tuple[StoredCase, list[dict[str, Any]]] | None:
        """The stored case and its replay rows, or None if absent or unreadable."""
        path = self._path(key)
        if not self.enabled or not path.exists():
            return None
        try:
            with np.load(path, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"]))
                dense = {k[len("dense_") :]: z[k] for k in z.files if k.startswith("dense_")}
        except (OSError, ValueError, KeyError):
            return None  # a damaged entry is recomputed
        case = StoredCase(
            scheme=meta["scheme"],
            label=meta["label"],
            q_index=meta["q_index"],
            dense=dense,
            metrics=meta["metrics"],
            d_bar=meta["d_bar"],
            task=SimpleNamespace(target=meta["target"]),
            summary=meta["summary"],
        )
        return case, meta["replay"]

    def store(self, key: str, case: OptimalCase, replay: list[dict[str, Any]]) -> None:
        """Write one finished case (atomically: a temporary file, then a rename)."""
        if not self.enabled:
            return
        self.folder.mkdir(parents=True, exist_ok=True)
        meta = {
            "scheme": case.scheme,
            "label": case.label,
            "q_index": int(case.q_index),
            "metrics": _plain(case.metrics),
            "d_bar": _plain(case.d_bar),
            "target": float(case.task.target),
            "summary": _plain(case.to_dict()),
            "replay": _plain(replay),
        }
        path = self._path(key)
        tmp = path.with_suffix(".tmp.npz")
        np.savez(
            tmp,
            meta=np.array(json.dumps(meta)),
            **{f"dense_{k}": np.asarray(v) for k, v in case.dense.items()},
        )
        os.replace(tmp, path)


def _plain(x: Any) -> Any:
    """JSON-ready copy (NumPy scalars as Python numbers)."""
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_plain(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    return x


def _steps(quick: bool, cycle_frequencies: int = 0) -> int:
    """Number of progress steps: every case of every system, the extras, the cycle plans
    at each of ``cycle_frequencies`` PWM frequencies, the rig."""
    n = 0
    for _label, system in paper_systems(quick=quick):
        capped = system.name == "maccepa_vd" and not quick
        n += len(SCHEMES) + cycle_frequencies * (len(SCHEMES) + capped)
        if not quick:
            n += 2 + capped  # smooth map and cold start; the cap
    return n + 1


def reproduce(
    out: Path | str,
    *,
    quick: bool = False,
    replay: bool = False,
    replay_t_end: float | None = None,
    frequencies: Sequence[float] = (ARDUINO_HZ, 20e3),
    progress: Callable[[str], None] | None = None,
    gate_logic: str | None = None,
    sensitivity: float | None = None,
    progress_bar: bool = False,
    cache: bool = True,
    cycle: bool = False,
) -> dict[str, Any]:
    """Run the paper's evaluation and write the report folder.

    Parameters
    ----------
    out : path
        Report folder (created).
    quick : bool
        The pendulum only, no smooth-map comparison, looser iLQR tolerance (1e-6, at most
        80 iterations) and five rig commands instead of eleven: a first look in a few
        minutes, and the tests' setting.
    replay : bool
        Also replay every plan through the averaged circuit model and the switched
        engine at each of ``frequencies`` (seconds per plan and frequency).
    replay_t_end : float, optional
        End of the switched replays [s] (default: each task's ``t_f``).
    frequencies : sequence of float
        Switched replay PWM frequencies [Hz].
    progress : callable, optional
        Called with one line per finished step.
    gate_logic : str, optional
        Gate logic of the bridge in the replays and the rig experiment (default 'paper').
    sensitivity : float, optional
        Relative cost tolerance: for the cases the paper states an η for, also the η range
        over plans within it of the optimum (`cosim.optimal.sensitivity.eta_range`).
    progress_bar : bool
        Show a progress bar (on stderr) advancing per case, with the case in progress
        and the estimated time left.
    cache : bool
        Keep every finished case in ``out/.cache`` and load the ones a previous run with
        the same settings finished (an interrupted run resumes); False recomputes all.
    cycle : bool
        Also plan every case on the cycle model (the switched circuit's exact cycle
        averages, `cosim.optimal.cycle_plan`) at each of ``frequencies``: rows beside
        the averaged plans in ``cases.csv``, and, with ``replay``, each replayed on the
        cycle model and the switched circuit at its own frequency.

    Returns
    -------
    dict
        ``cases`` (rows of ``cases.csv``), ``smooth_map``, ``replay``, ``files``,
        ``summary`` (path of ``summary.md``), ``resumed`` (cases loaded from the cache),
        ``wall_time`` [s].
    """
    from tqdm.auto import tqdm

    start = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    job = _Job(out, quick, replay, replay_t_end, frequencies, gate_logic, sensitivity, cycle)
    job.store = CaseCache(out / CACHE_DIR, job.settings(), enabled=cache)
    job.bar = tqdm(
        total=_steps(quick, len(frequencies) if cycle else 0),
        unit="case",
        disable=None if progress_bar else True,
        leave=False,
    )
    job.say = _reporter(progress, job.bar)
    try:
        for label, system in paper_systems(quick=quick):
            _one_system(job, label, system)
        rows, smooth_rows, replay_rows, files = _write_tables(out, job.state)
        rig = _rig_experiment(job)
        files += [Path(f).name for f in rig.write(out).values()]
        job.bar.update()
        job.say("test rig experiment written")
    finally:
        job.bar.close()
    summary = out / "summary.md"
    text = _summary_text(rows, smooth_rows, replay_rows, REPLAY_COLUMNS, quick, files)
    text += "\n## The damping test rig (paper's experiment)\n\n```\n" + rig.summary() + "\n```\n"
    summary.write_text(text)
    files.append(summary.name)
    return {
        "cases": rows,
        "smooth_map": smooth_rows,
        "replay": replay_rows,
        "files": files,
        "summary": str(summary),
        "out": str(out),
        "resumed": job.state["resumed"],
        "wall_time": time.perf_counter() - start,
    }


@dataclass
class _Job:
    """One `reproduce` run: its settings, case cache, progress and the rows gathered."""

    out: Path
    quick: bool
    replay: bool
    t_end: float | None
    frequencies: Sequence[float]
    gate_logic: str | None
    sensitivity: float | None
    cycle: bool = False
    store: Any = None
    bar: Any = None
    say: Callable[[str], None] = print
    state: dict[str, Any] = field(
        default_factory=lambda: {"rows": [], "smooth": [], "replay": [], "files": [], "resumed": 0}
    )

    @property
    def opts(self) -> dict[str, Any]:
        """iLQR options of every case: looser and shorter for a quick run."""
        return {"tolerance": 1e-6, "max_iterations": 80} if self.quick else {}

    def settings(self) -> dict[str, Any]:
        """Everything a cached case depends on beyond its key (see `CaseCache`)."""
        return {
            "opts": self.opts,
            "replay": self.replay,
            "t_end": self.t_end,
            "f": list(self.frequencies),
            "gate_logic": self.gate_logic,
            "sensitivity": self.sensitivity,
        }


def _rig_experiment(job: _Job):
    """The paper's experiment (the damping test rig) at periodic steady state."""
    from cosim.models import paper
    from cosim.studies.rig import rig_experiment

    job.bar.set_postfix_str("test rig experiment")
    quick_us = (0.0, 0.2, 0.5, 0.8, 1.0)
    us = quick_us if job.quick else tuple(round(0.1 * k, 10) for k in range(11))
    bench = paper.test_rig().with_gate_logic(job.gate_logic) if job.gate_logic else None
    return rig_experiment(f_pwm=tuple(job.frequencies), us=us, system=bench)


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


def _write_tables(out: Path, state: dict[str, Any]) -> tuple[list, list, list, list]:
    """``cases.csv``, ``replay.csv``, ``smooth_map.csv``; returns rows and the file list."""
    rows, smooth_rows, replay_rows, files = (
        state[k] for k in ("rows", "smooth", "replay", "files")
    )
    _write_csv(out / "cases.csv", rows, CASE_COLUMNS)
    files.append("cases.csv")
    if replay_rows:
        _write_csv(out / "replay.csv", replay_rows, REPLAY_COLUMNS)
        files.append("replay.csv")
    if smooth_rows:
        _write_csv(out / "smooth_map.csv", smooth_rows, CASE_COLUMNS)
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


def _reporter(progress: Callable[[str], None] | None, bar: Any) -> Callable[[str], None]:
    """One line per finished step: through the bar when it is shown (keeps it intact)."""
    if progress is None:
        return lambda _msg: None
    if bar.disable:
        return progress
    return bar.write


def _case(job: _Job, key: str, compute: Callable, replay_of: Callable):
    """A case from the cache, or computed (then its replays) and stored; advances the bar."""
    job.bar.set_postfix_str(key)
    hit = job.store.load(key)
    if hit is not None:
        case, rows = hit
        job.state["resumed"] += 1
        job.say(f"{key}: loaded from {job.store.folder} (finished by an earlier run)")
    else:
        case = compute()
        rows = replay_of(case)
        job.store.store(key, case, rows)
        job.say(
            f"{key}: {case.to_dict()['iterations']} iterations, "
            f"eta = {100 * case.metrics['eta']:.1f} %"
        )
    job.bar.update()
    return case, rows


def _add_eta_range(job: _Job, label: str, scheme: str, case: Any) -> None:
    """The η range over plans within ``job.sensitivity`` of the optimum, on its row."""
    from cosim.optimal.sensitivity import eta_range

    sens = eta_range(case, job.sensitivity)
    job.state["rows"][-1].update(
        eta_range=sens["eta_range"],
        cost_tolerance=sens["cost_tolerance"],
        eta_range_verified=sens["verified"],
    )
    lo, hi = sens["eta_range"]
    job.say(f"{label} {scheme}: eta range {100 * lo:.1f} to {100 * hi:.1f} %")


def _one_system(job: _Job, label: str, system: Any) -> None:
    """The five cases of one system (and its extras): rows, figures, replays."""

    def replays(case):
        if not job.replay:
            return []
        rows = replay_case(
            case, frequencies=job.frequencies, t_end=job.t_end, gate_logic=job.gate_logic
        )
        for r in rows:
            r["system"] = label
        return rows

    cases, sys_rows = [], []
    for scheme in SCHEMES:
        c, rows = _case(
            job,
            f"{label} {scheme}",
            lambda s=scheme: optimize(system, scheme=s, **job.opts),
            replays,
        )
        cases.append(c)
        job.state["rows"].append(_case_row(label, c))
        if job.sensitivity is not None and (system.name, scheme) in PAPER_STATEMENTS:
            _add_eta_range(job, label, scheme, c)
        sys_rows += rows
    if system.name == "maccepa_vd" and not job.quick:
        # The authors capped u at 0.8 for this case (a note in the paper's source):
        # with w4 = 1e-6 the uncapped optimum is the dynamic one.
        capped, _ = _case(
            job,
            f"{label} hybrid u_max",
            lambda: optimize(system, scheme="hybrid", u_max=MACCEPA_U_MAX, **job.opts),
            lambda _c: [],
        )
        r = _case_row(label, capped)
        r["scheme"] = f"hybrid, u <= {MACCEPA_U_MAX}"
        job.state["rows"].append(r)
    if job.cycle:
        sys_rows += _cycle_cases(job, label, system)
    png, traj = job.out / f"{label}.png", job.out / f"trajectories_{label}.csv"
    _figure(label, cases, png)
    _trajectories(traj, cases)
    job.state["files"] += [png.name, traj.name]
    if not job.quick:
        sm, _ = _case(
            job,
            f"{label} hybrid smooth",
            lambda: optimize(system, scheme="hybrid", control_map="smooth", **job.opts),
            lambda _c: [],
        )
        cold, _ = _case(
            job,
            f"{label} hybrid cold",
            lambda: optimize(system, scheme="hybrid", continuation=False, **job.opts),
            lambda _c: [],
        )
        paper_case = cases[SCHEMES.index("hybrid")]
        for c, how in (
            (cold, "paper, cold start"),
            (sm, "smooth"),
            (paper_case, "paper, from smooth"),
        ):
            r = _case_row(label, c)
            r["map"] = how
            job.state["smooth"].append(r)
    job.state["replay"] += sys_rows
    if sys_rows:
        png = job.out / f"replay_{label}.png"
        _replay_figure(label, cases, sys_rows, png)
        job.state["files"].append(png.name)


def _cycle_cases(job: _Job, label: str, system: Any) -> list[dict[str, Any]]:
    """The cases planned on the cycle model at each PWM frequency; their replay rows."""
    replay_rows: list[dict[str, Any]] = []
    capped = system.name == "maccepa_vd" and not job.quick
    variants = [(s, None) for s in SCHEMES] + ([("hybrid", MACCEPA_U_MAX)] if capped else [])
    for f in job.frequencies:
        at_f = system.with_parameters({"pwm.frequency": float(f)})

        def replays(case, f=f):
            if not job.replay:
                return []
            rows = replay_case(
                case,
                frequencies=(float(f),),
                t_end=job.t_end,
                averaged=False,
                cycle=True,
                gate_logic=job.gate_logic,
            )
            for r in rows:
                r["system"] = label
            return rows

        for scheme, u_max in variants:
            c, rows = _case(
                job,
                f"{label} {scheme}{' u_max' if u_max else ''} cycle {float(f):g} Hz",
                lambda s=scheme, um=u_max, sy=at_f: optimize(
                    sy, scheme=s, u_max=um, fidelity="cycle", **job.opts
                ),
                replays,
            )
            r = _case_row(label, c)
            if u_max is not None:
                r["scheme"] = f"hybrid, u <= {MACCEPA_U_MAX}"
            job.state["rows"].append(r)
            replay_rows += rows
    return replay_rows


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


def _summary_text(rows, smooth_rows, replay_rows, replay_cols, quick, files) -> str:
    """``summary.md`` but its rig section: the cases, the paper's η, smooth map, replays."""
    text = _cases_section(rows)
    if smooth_rows:
        text += [
            "## Smooth u → (D_r, D_d) map (hybrid)",
            "",
            _md_table(smooth_rows, SMOOTH_COLUMNS),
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
        _md_table(rows, SUMMARY_COLUMNS),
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
        _md_table(replay_rows, replay_cols[:-2]),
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
