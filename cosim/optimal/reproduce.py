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

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cosim.models.paper import ARDUINO_PWM_HZ
from cosim.optimal.case_cache import CACHE_DIR, CaseCache
from cosim.optimal.cases import SCHEMES, optimize
from cosim.optimal.replay import replay_case
from cosim.optimal.report import (
    MACCEPA_U_MAX,
    PAPER_STATEMENTS,
    REPLAY_COLUMNS,
    case_figure,
    case_row,
    replay_figure,
    summary_text,
    write_tables,
    write_trajectories,
)

__all__ = ["reproduce", "paper_systems"]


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
    frequencies: Sequence[float] = (ARDUINO_PWM_HZ, 20e3),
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
        rows, smooth_rows, replay_rows, files = write_tables(out, job.state)
        rig = _rig_experiment(job)
        files += [Path(f).name for f in rig.write(out).values()]
        job.bar.update()
        job.say("test rig experiment written")
    finally:
        job.bar.close()
    summary = out / "summary.md"
    text = summary_text(rows, smooth_rows, replay_rows, REPLAY_COLUMNS, quick, files)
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
        job.state["rows"].append(case_row(label, c))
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
        r = case_row(label, capped)
        r["scheme"] = f"hybrid, u <= {MACCEPA_U_MAX}"
        job.state["rows"].append(r)
    if job.cycle:
        sys_rows += _cycle_cases(job, label, system)
    png, traj = job.out / f"{label}.png", job.out / f"trajectories_{label}.csv"
    case_figure(label, cases, png)
    write_trajectories(traj, cases)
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
            r = case_row(label, c)
            r["map"] = how
            job.state["smooth"].append(r)
    job.state["replay"] += sys_rows
    if sys_rows:
        png = job.out / f"replay_{label}.png"
        replay_figure(label, cases, sys_rows, png)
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
            r = case_row(label, c)
            if u_max is not None:
                r["scheme"] = f"hybrid, u <= {MACCEPA_U_MAX}"
            job.state["rows"].append(r)
            replay_rows += rows
    return replay_rows
