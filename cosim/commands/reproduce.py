"""``cosim reproduce``: every figure and table of the paper's §Evaluation in one folder."""

from __future__ import annotations

from typing import Any

from cosim.commands.common import (
    add_json_argument,
    add_replay_arguments,
    check_output_dir,
    sensitivity_tolerance,
)

__all__ = ["register", "run"]


def register(subparsers) -> None:
    """Add the ``reproduce`` parser."""
    p = subparsers.add_parser(
        "reproduce",
        help="the paper's evaluation: five damping cases per system, figures, tables",
        description="Optimise the five damping cases on the ideal-VIA pendulum and the "
        "MACCEPA-VD (both damper variants), replay them through the circuit and write "
        "PNG + CSV + summary.md into one folder.",
    )
    p.add_argument("--out", default="report/evaluation", help="report folder")
    p.add_argument("--quick", action="store_true", help="pendulum only (for tests)")
    add_replay_arguments(p)
    add_json_argument(p)
    p.set_defaults(func=run)


def run(args) -> dict[str, Any]:
    """Write the report; returns its tables and file list."""
    from cosim.errors import ParameterError
    from cosim.optimal.reproduce import reproduce

    if args.replay_t_end is not None and not args.replay_t_end > 0:
        raise ParameterError(f"--replay-t-end = {args.replay_t_end!r} s; accepted: > 0")
    for f in args.f_pwm or ():
        if not f > 0:
            raise ParameterError(f"--f-pwm = {f!r} Hz; accepted: > 0")
    folder = check_output_dir(args.out)
    out = reproduce(
        folder,
        quick=args.quick,
        replay=args.replay,
        replay_t_end=args.replay_t_end,
        frequencies=args.f_pwm or (490.2, 20e3),
        progress=None if args.json else print,
        gate_logic=args.gate_logic,
        sensitivity=sensitivity_tolerance(args),
    )
    if not args.json:
        print(f"report written to {out['summary']} ({out['wall_time']:.0f} s)")
    return out
