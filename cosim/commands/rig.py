"""``cosim rig``: the paper's damping experiment at periodic steady state."""

from __future__ import annotations

from pathlib import Path
from typing import Any

__all__ = ["register", "run"]


def register(subparsers) -> None:
    """Add the ``rig`` parser."""
    p = subparsers.add_parser(
        "rig", help="the paper's test-rig experiment: d(u) and P_rege(u) at periodic steady state"
    )
    p.add_argument(
        "--f-pwm",
        nargs="+",
        metavar="HZ",
        help="PWM frequencies [Hz], also as HZ,HZ or START:STOP:log:N (default 490.2)",
    )
    p.add_argument("--u", default=None, metavar="U[,U...]", help="commands (default 0:1:0.1)")
    p.add_argument("--param", action="append", metavar="NAME=VALUE")
    p.add_argument("--out", default="report", help="folder for rig.csv, rig.json, rig.png")
    p.add_argument("--json", action="store_true")
    from cosim.cli import add_gate_logic_argument

    add_gate_logic_argument(p)
    p.set_defaults(func=run)


def run(args) -> dict[str, Any]:
    """Run the experiment; returns the JSON object ``{"system", "runs"}``."""
    from cosim.cli import _parse_params
    from cosim.commands.compare import parse_frequencies
    from cosim.studies.rig import DEFAULT_US, rig_experiment

    freqs = [f for item in args.f_pwm for f in parse_frequencies(item)] if args.f_pwm else [490.2]
    us = DEFAULT_US
    if args.u:
        from cosim.studies.grid import parse_axis

        us = tuple(float(u) for u in parse_axis("--u", args.u))
    params = _parse_params(args.param)
    ex = rig_experiment(f_pwm=freqs, us=us, params=params, gate_logic=args.gate_logic)
    files = ex.write(Path(args.out)) if args.out else {}
    if not args.json:
        for run_ in ex.runs:
            print(f"{ex.system}: f_pwm = {run_.f_pwm:g} Hz, {run_.fidelity}")
            print("      u   d [N·m·s/rad]   P_rege/ω² [W·s²/rad²]   P_load/ω² [W·s²/rad²]")
            for p in run_.points:
                print(
                    f"  {p.u:5.2f}   {p.damping:13.6g}   {p.p_rege_norm:21.6g}   "
                    f"{p.p_load_over_speed2:21.6g}"
                )
        print(ex.summary())
        for k, v in files.items():
            print(f"{k}: {v}")
    return ex.to_dict()
