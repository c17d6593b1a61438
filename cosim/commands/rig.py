"""``cosim rig``: the paper's damping experiment at periodic steady state."""

from __future__ import annotations

import json
import sys
from contextlib import nullcontext
from typing import Any

from cosim.commands.common import (
    add_command,
    arg,
    check_output_dir,
    finite,
    numbers,
    parse_frequencies,
    several,
    shared,
    system_from_args,
)

__all__ = ["register", "run"]

#: Points from which ``cosim rig`` shows a progress bar (on a terminal).
PROGRESS_FROM = 8


def register(subparsers) -> None:
    """Add the ``rig`` parser."""
    system = shared(
        "system",
        nargs="?",
        default="test_rig",
        help="system name or model file (.toml) with the rig's roles: a driver fed from "
        "supply.voltage, the damper, a resistive storage (default test_rig)",
    )
    frequencies = several(
        "--f-pwm", metavar="HZ", help="PWM frequencies [Hz], also START:STOP:log:N (default 490.2)"
    )
    commands = several("--u", default=None, metavar="U", help="commands [1] (default 0:1:0.1)")
    out = arg(
        "--out", default="report", help="folder for rig.csv, rig.json, rig.png (default report)"
    )
    add_command(
        subparsers,
        "rig",
        run,
        [system, frequencies, commands, "param", out, "json", "gate-logic"],
        help="the paper's test-rig experiment: d(u) and P_rege(u) at periodic steady state",
    )


def run(args) -> dict[str, Any]:
    """Run the experiment; returns the JSON object ``{"system", "runs"}``.

    Exits with status 1 (after printing everything) if any point did not converge.
    """
    from cosim.models.paper import ARDUINO_PWM_HZ
    from cosim.studies.rig import DEFAULT_US, rig_experiment
    from cosim.studies.rig_figure import FigureWriter

    freqs = [ARDUINO_PWM_HZ]
    if args.f_pwm:
        freqs = parse_frequencies(args.f_pwm)
    us = DEFAULT_US
    if args.u:
        us = tuple(numbers(args.u, "--u"))
    folder = check_output_dir(args.out) if args.out else None
    system = system_from_args(args)
    many = len(freqs) * len(us) >= PROGRESS_FROM
    files: dict[str, str] = {}
    # The figure's child process imports matplotlib while the points compute.
    with FigureWriter() if folder else nullcontext() as figures:
        ex = rig_experiment(f_pwm=freqs, us=us, system=system, progress=None if many else False)
        if folder:
            files = ex.write(folder, figures=figures)
    if not args.json:
        _print_text(ex, files)
    out = ex.to_dict()
    failed = ex.failed()
    if failed:
        if args.json:
            print(json.dumps(finite(out)))
        which = ", ".join(f"{f['fidelity']} {f['f_pwm']:g} Hz u = {f['u']:g}" for f in failed)
        print(
            f"error: {len(failed)} of {sum(len(r.points) for r in ex.runs)} points did not "
            f"converge (marked converged: false; not valid): {which}",
            file=sys.stderr,
        )
        raise SystemExit(1)
    return out


def _print_text(ex, files: dict[str, str]) -> None:
    from cosim.studies.rig import OPERATING_POINT

    print(
        "p_rege_norm: the paper's n²k²I_r²R_l/(V_bb − I₁R_m)² on cycle-average currents; "
        "p_load_over_speed2: mean load power / (mean speed)²"
    )
    print(f"operating point: {OPERATING_POINT}")
    for run_ in ex.runs:
        print(f"{ex.system}: f_pwm = {run_.f_pwm:g} Hz, {run_.fidelity}")
        print(
            "      u   ω [rad/s]   d [N·m·s/rad]   p_rege_norm [W·s²/rad²]   "
            "p_load_over_speed2 [W·s²/rad²]"
        )
        for p in run_.points:
            mark = "" if p.converged else "   NOT CONVERGED (not valid)"
            print(
                f"  {p.u:5.2f}   {p.speed:9.4g}   {p.damping:13.6g}   {p.p_rege_norm:23.6g}   "
                f"{p.p_load_over_speed2:30.6g}{mark}"
            )
    print(ex.summary())
    for k, v in files.items():
        print(f"{k}: {v}")
