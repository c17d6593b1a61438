"""``cosim simulate SYSTEM``: one run, its steady state, energy ledger and exports."""

from __future__ import annotations

import inspect
import math
from pathlib import Path
from typing import Any

from cosim.commands.common import (
    add_command,
    arg,
    check_output_dir,
    finite,
    initial_state,
    parse_params,
    shared,
    system_from_args,
)
from cosim.errors import ParameterError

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
        help="PWM-resolved circuit, the paper's duty-cycle averaged (L -> 0) model, or the "
        "cycle model (slow states driven by the switched circuit's exact cycle averages)",
    )
    add_command(
        subparsers,
        "simulate",
        run,
        [
            "system",
            fidelity,
            shared("u", default=0.5),
            arg(
                "--u-file",
                default=None,
                metavar="CSV",
                help="command profile: a CSV with columns t [s] and u [1] (and any mechanism "
                "input by name), each value held from its row's time on; replaces --u",
            ),
            arg(
                "--control-rate",
                type=float,
                default=None,
                help="rate at which --u-file's profile is sampled [Hz] (default: 1 / the "
                "shortest row spacing)",
            ),
            shared("t-end", default=0.5),
            shared("f-pwm", help="PWM frequency [Hz] (default: the system's)"),
            "param",
            "init",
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
    st = out["stats"]
    if out["fidelity"] == "cycle" and not st.get("trusted", True):
        parts = ", ".join(f"{k} {100 * v:.2g} %" for k, v in st.get("error_parts", {}).items())
        print(
            f"warning: not trusted: the cycle model's estimated error is "
            f"{100 * st['error_estimate']:.3g} % (limit 1 %: {parts}); use --fidelity switched"
        )
    e = out["energy"]
    print(
        f"E = {e['E']:.6g} J, E_rege = {e['E_rege']:.6g} J, eta = {e['eta']:.4f}, "
        f"residual = {e['residual']:.3g} J"
    )


def command_profile(path: Path, system, control_rate: float | None = None) -> dict[str, Any]:
    """The keywords of `cosim.simulate` for a command profile in a CSV file.

    Columns ``t`` [s] and ``u`` [1] and any mechanism input of ``system`` by name; each
    value holds from its row's time until the next row's (zero-order hold; before the
    first row, the first value). The profile is sampled at ``control_rate`` [Hz],
    by default 1 / the shortest row spacing, so a uniform file is reproduced exactly.

    Raises
    ------
    ParameterError
        One line naming the file and, for bad data, the column and row.
    """
    import csv

    import numpy as np

    from cosim.experiments import check_time, read_csv
    from cosim.parameters import check_value

    try:
        with path.open(newline="", encoding="utf-8-sig") as fh:
            header = [h.strip() for h in next(csv.reader(fh), [])]
    except OSError as exc:
        raise ParameterError(f"--u-file {path}: cannot read ({exc.strerror})") from None
    known = ["u", *(i.name for i in system.inputs if i.name != "u")]
    columns = [c for c in header if c in known]
    unknown = [c for c in header if c not in known and c != "t"]
    if "t" not in header or not columns or unknown:
        raise ParameterError(
            f"--u-file {path}: columns {', '.join(header) or '(none)'}; accepted: t and any "
            f"of {', '.join(known)}"
        )
    data = read_csv(path, ["t", *columns])
    t = data["t"]
    check_time(path, "t", t)
    rate = control_rate if control_rate is not None else 1.0 / float(np.min(np.diff(t)))
    rate = check_value("--control-rate", rate, 0.0, lower_open=True, unit="Hz")

    def held(values: np.ndarray):
        def at(time: float) -> float:
            k = int(np.searchsorted(t, time + 1e-9 / rate, side="right")) - 1
            return float(values[max(k, 0)])

        return at

    profile = {c: held(data[c]) for c in columns}
    out: dict[str, Any] = {"control_rate": rate, "u": profile.pop("u", None)}
    if profile:
        out["inputs"] = profile
    return out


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
    init = initial_state(args.init, system)
    commands = {"u": args.u}
    if args.u_file is not None:
        commands = command_profile(Path(args.u_file), system, args.control_rate)
    elif args.control_rate is not None:
        raise ParameterError("--control-rate applies with --u-file only")
    plan = plan_export(system, args, t_end)
    result = simulate(
        system,
        t_span=(0.0, t_end),
        fidelity=args.fidelity,
        initial_state=init,
        t_eval=plan.t_eval,
        **commands,
    )
    out = summary(result)
    if out_dir is not None:
        out["files"] = write_export(result, plan, out_dir, system)
    if not args.json:
        _print_text(args, out)
        if out_dir is not None:
            print(export_line(out["files"]["export"]))
    return out
