"""``cosim gate-logics``: each gate logic of the bridge on the rig and on the optimal plans."""

from __future__ import annotations

from typing import Any

from cosim.commands.common import (
    add_command,
    arg,
    check_output_dir,
    parse_frequencies,
    several,
)

__all__ = ["register", "run"]


def register(subparsers) -> None:
    """Add the ``gate-logics`` parser."""
    add_command(
        subparsers,
        "gate-logics",
        run,
        [
            several("--f-pwm", default="490.2,20000", metavar="HZ", help="[Hz]"),
            arg("--no-replays", action="store_true", help="the rig experiment only"),
            arg("--no-maccepa", action="store_true", help="replay the pendulum's plans only"),
            arg("--out", default="gate_logics", help="folder for the tables and figures"),
            "json",
        ],
        help="evaluate the bridge's gate logics: rig experiment and switched plan replays",
    )


def run(args) -> dict[str, Any]:
    """Write the evaluation; returns the file paths."""
    from cosim.studies.gate_logics import evaluate_gate_logics

    folder = check_output_dir(args.out)
    files = evaluate_gate_logics(
        folder,
        frequencies=parse_frequencies(args.f_pwm),
        maccepa=not args.no_maccepa,
        replays=not args.no_replays,
        say=None if args.json else print,
    )
    return {"files": files}
