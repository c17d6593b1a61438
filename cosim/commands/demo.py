"""``cosim demo``: the main job on the built-in defaults (see `cosim.demo`)."""

from __future__ import annotations

from typing import Any

from cosim.commands.common import add_command, arg, check_output_dir, shared

__all__ = ["register", "run"]


def register(subparsers) -> None:
    """Add the ``demo`` parser."""
    out = arg("--out", default="report", help="report folder")
    quick = arg("--quick", action="store_true", help="fewer points (for tests)")
    add_command(
        subparsers,
        "demo",
        run,
        [out, quick, shared("json", help="print one JSON object")],
        help="the main job: the rig's d(u), P_rege(u) and averaged vs switched",
    )


def run(args) -> dict[str, Any]:
    """Run the demo into ``--out``; returns its summary."""
    from cosim.demo import run_demo

    out = run_demo(check_output_dir(args.out), quick=args.quick)
    if not args.json:
        print(out["text"])
        print(f"report written to {out['report']}")
    return out
