"""``cosim reproduce``: every figure and table of the paper's §Evaluation in one folder."""

from __future__ import annotations

from typing import Any

from cosim.commands.common import (
    Interrupted,
    add_command,
    arg,
    check_output_dir,
    parse_frequencies,
    sensitivity_tolerance,
)

__all__ = ["register", "run"]


def register(subparsers) -> None:
    """Add the ``reproduce`` parser."""
    quick = arg(
        "--quick",
        action="store_true",
        help="the pendulum only, looser iLQR tolerance (1e-6, at most 80 iterations), no "
        "smooth-map comparison, five rig commands: a first look in minutes (and the tests')",
    )
    cycle = arg(
        "--cycle",
        action="store_true",
        help="also plan every case on the cycle model at each --f-pwm (default 490.2 and "
        "20000 Hz), beside the averaged plans",
    )
    fresh = arg("--fresh", action="store_true", help="ignore the cases a previous run finished")
    add_command(
        subparsers,
        "reproduce",
        run,
        [
            arg("--out", default="report/evaluation", help="report folder"),
            quick,
            cycle,
            fresh,
            "no-progress",
            "replay",
            "json",
        ],
        help="the paper's evaluation: five damping cases per system, figures, tables",
        description="Optimise the five damping cases on the ideal-VIA pendulum and the "
        "MACCEPA-VD (both damper variants), replay them through the circuit and write "
        "PNG + CSV + summary.md into one folder. A progress bar advances per case; every "
        "finished case is kept in OUT/.cache, so a rerun of the same command (after "
        "Ctrl-C, say) resumes where it stopped. The full run takes tens of minutes; "
        "--quick gives a first look in a few.",
    )


def run(args) -> dict[str, Any]:
    """Write the report; returns its tables and file list."""
    from cosim.errors import ParameterError

    if args.replay_t_end is not None and not args.replay_t_end > 0:
        raise ParameterError(f"--replay-t-end = {args.replay_t_end!r} s; accepted: > 0")
    folder = check_output_dir(args.out)
    try:
        out = _reproduce(args, folder)
    except KeyboardInterrupt:
        kept = _kept(folder, cache=not args.fresh)
        if kept is None:
            raise  # nothing finished: the half-made folder goes (cosim.cli.main)
        raise Interrupted(kept) from None
    if not args.json:
        resumed = f", {out['resumed']} cases resumed from the cache" if out["resumed"] else ""
        print(f"report written to {out['summary']} ({out['wall_time']:.0f} s{resumed})")
    return out


def _kept(folder, cache: bool) -> str | None:
    """What a stopped run leaves: the finished cases in ``OUT/.cache`` (None: nothing)."""
    from cosim.optimal.case_cache import CACHE_DIR

    cases = folder / CACHE_DIR
    n = sum(1 for _ in cases.iterdir()) if cache and cases.is_dir() else 0
    if not n:
        return None
    return (
        f"{n} finished cache entries are kept in {cases}; run the same command again "
        "(without --fresh) to resume where it stopped"
    )


def _reproduce(args, folder) -> dict[str, Any]:
    from cosim.models.paper import ARDUINO_PWM_HZ
    from cosim.optimal.reproduce import reproduce

    freqs = parse_frequencies(args.f_pwm) if args.f_pwm else (ARDUINO_PWM_HZ, 20e3)
    return reproduce(
        folder,
        quick=args.quick,
        replay=args.replay,
        replay_t_end=args.replay_t_end,
        frequencies=freqs,
        progress=None if args.json else print,
        gate_logic=args.gate_logic,
        sensitivity=sensitivity_tolerance(args),
        progress_bar=not args.no_progress,
        cache=not args.fresh,
        cycle=args.cycle,
    )
