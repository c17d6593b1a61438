"""Replay of an optimal plan through the circuit, and whether the replay departs from it.

The plans of `cosim.optimal.cases` are made on an averaged model of the damper; a replay
runs the same command through the averaged, cycle or switched engine and sets its
energies and angles beside the plan's over the same span.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

from cosim.models.paper import ARDUINO_PWM_HZ
from cosim.optimal.cases import OptimalCase

__all__ = ["replay_case", "replay_departure", "plan_until", "DEPARTURE_Q_FRACTION", "DEPARTURE_ETA"]


#: A replay departs from its plan when its joint angle leaves the plan by more than this
#: fraction of the target angle |q*| [1] at any instant ...
DEPARTURE_Q_FRACTION = 0.1


#: ... or its regenerated fraction η differs from the plan's by more than this [1].
DEPARTURE_ETA = 0.05


def replay_case(
    case: OptimalCase,
    *,
    frequencies: Sequence[float] = (ARDUINO_PWM_HZ, 20e3),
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
