"""``cosim demo``: the main job on the built-in defaults (see `cosim.demo`)."""

from __future__ import annotations

from typing import Any

from cosim.commands.common import check_output_dir

__all__ = ["register", "run"]


def register(subparsers) -> None:
    """Add the ``demo`` parser."""
    d = subparsers.add_parser(
        "demo", help="the main job: the rig's d(u), P_rege(u) and averaged vs switched"
    )
    d.add_argument("--out", default="report", help="report folder")
    d.add_argument("--quick", action="store_true", help="fewer points (for tests)")
    d.add_argument("--json", action="store_true", help="print one JSON object")
    d.set_defaults(func=run)


def run(args) -> dict[str, Any]:
    """Run the demo into ``--out``; returns its summary."""
    from cosim.demo import run_demo

    out = run_demo(check_output_dir(args.out), quick=args.quick)
    if not args.json:
        print(out["text"])
        print(f"report written to {out['report']}")
    return out
