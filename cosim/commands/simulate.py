"""``cosim simulate SYSTEM``: one run, its steady state, energy ledger and exports."""

from __future__ import annotations

import inspect
import math
from typing import Any

from cosim.commands.common import (
    add_command,
    arg,
    check_output_dir,
    finite,
    parse_params,
    shared,
    system_from_args,
)

__all__ = ["register", "run", "summary", "STEADY_KEYS"]

#: Steady-state entries of the JSON summary (see `cosim.result.Result.steady_state`).
STEADY_KEYS = ("speed", "damper_current", "damping", "p_rege", "drift", "settled")
#: Units of the steady-state entries in the text output.
STEADY_UNITS = {
    "speed": "rad/s",
    "damper_current": "A",
    "damping": "N·m·s/rad",
    "p_rege": "W",
    "drift": "1",
}


#: What ``--out`` writes: signals, window, thinning (see `cosim.timeseries`).
EXPORT_OPTIONS = (
    arg("--signals", default=None, metavar="NAME[,NAME...]", help="signals written (default: all)"),
    arg("--window", default=None, metavar="T0:T1", help="time window written [s] (default: all)"),
    arg(
        "--every",
        type=int,
        default=None,
        help="write one row in N [1]; a switched run then computes exact states on a grid "
        "of 20 per PWM period, one in N",
    ),
    arg("--max-rows", type=int, default=None, help="write at most N rows (sets --every)"),
)


def _default_fidelity() -> str:
    """The default of `cosim.simulate` itself: the CLI and Python agree by construction."""
    from cosim.simulation import simulate

    return inspect.signature(simulate).parameters["fidelity"].default


def register(subparsers) -> None:
    """Add the ``simulate`` parser."""
    from cosim.simulation import FIDELITIES

    fidelity = arg(
        "--fidelity",
        default=_default_fidelity(),
        choices=FIDELITIES,
        help="PWM-resolved circuit or the duty-cycle averaged (L -> 0) model",
    )
    add_command(
        subparsers,
        "simulate",
        run,
        [
            "system",
            fidelity,
            shared("u", default=0.5),
            shared("t-end", default=0.5),
            shared("f-pwm", help="PWM frequency [Hz] (default: the system's)"),
            shared(
                "param", help="set a parameter [SI]: a full name or a name the model file declares"
            ),
            arg(
                "--out",
                default=None,
                help="folder for CSV, .mat, the exact per-PWM-period averages (switched) and "
                "a figure; refused before the run above 1e7 rows or 100 MB",
            ),
            *EXPORT_OPTIONS,
            shared("json", help="print one JSON object"),
            "gate-logic",
        ],
        help="simulate one system at one fidelity",
    )


def summary(result) -> dict[str, Any]:
    """The JSON summary of a run (shape kept stable across versions).

    ``steady_state`` carries the marks of `cosim.result.window_marks` (``transient``:
    its window is shorter than a PWM period or not settled) and ``warnings`` their text.
    """
    from cosim.result import window_marks

    led = result.ledger
    ss = result.steady_state()
    t0, t1 = float(result.t[0]), float(result.t[-1])
    window = (t1 - 0.2 * (t1 - t0), t1)  # Result.steady_state's default fraction
    f_pwm = result.parameters.get("pwm.frequency")
    marks, warnings = window_marks(ss, window, 1.0 / f_pwm if f_pwm else None)
    warnings = [w + ("; run longer (--t-end)" if "settled" in w else "") for w in warnings]
    return finite(
        {
            "system": result.system,
            "fidelity": result.fidelity,
            "parameters": result.parameters,
            "steady_state": {**{k: ss[k] for k in STEADY_KEYS if k in ss}, **marks},
            "warnings": warnings,
            "energy": {
                "E": led.E,
                "E_rege": led.E_rege,
                "E_net": led.E_net,
                "eta": led.eta,
                "residual": led.residual,
                "losses": led.losses_by_kind(),
            },
            "events": result.events.summary() if result.events else {},
            "stats": dict(result.stats),
        }
    )


def _print_text(args, out: dict[str, Any]) -> None:
    ss = out["steady_state"]
    shown = ", ".join(
        f"{k} = {ss[k]:.6g} {STEADY_UNITS[k]}"
        for k in STEADY_KEYS
        if k in STEADY_UNITS and k != "drift" and ss.get(k) is not None
    )
    what = "NOT a steady state: " if ss.get("transient") else "steady state, "
    print(f"{args.system} {out['fidelity']} ({what}means over the last 20 % of the run): {shown}")
    for line in out["warnings"]:
        print(line)
    e = out["energy"]
    print(
        f"E = {e['E']:.6g} J, E_rege = {e['E_rege']:.6g} J, eta = {e['eta']:.4f}, "
        f"residual = {e['residual']:.3g} J"
    )


def run(args) -> dict[str, Any]:
    """Simulate; returns the JSON summary (and the written files with ``--out``)."""
    from cosim.control import check_frequency
    from cosim.parameters import check_value
    from cosim.simulation import simulate
    from cosim.timeseries import export_line, plan_export, write_export

    out_dir = check_output_dir(args.out) if args.out else None
    params = parse_params(args.param)
    if args.f_pwm is not None:
        params["pwm.frequency"] = check_frequency(args.f_pwm, "--f-pwm")
    check_value("--u", args.u, 0.0, 1.0)
    t_end = check_value("--t-end", args.t_end, 0.0, math.inf, lower_open=True, unit="s")
    system = system_from_args(args, params)
    plan = plan_export(system, args, t_end)
    result = simulate(
        system, u=args.u, t_span=(0.0, t_end), fidelity=args.fidelity, t_eval=plan.t_eval
    )
    out = summary(result)
    if out_dir is not None:
        out["files"] = write_export(result, plan, out_dir, system)
    if not args.json:
        _print_text(args, out)
        if out_dir is not None:
            print(export_line(out["files"]["export"]))
    return out
