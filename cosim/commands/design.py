"""``cosim design``: damping range, recovery and trust of the averaged model over a grid."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from cosim.commands.common import (
    add_gate_logic_argument,
    add_json_argument,
    build_system,
    check_output_dir,
    finite,
    with_gate_logic,
)

__all__ = ["register", "run"]


def register(subparsers) -> None:
    """Add the ``design`` parser."""
    p = subparsers.add_parser(
        "design",
        help="design curves of the damper: damping range, recovery, averaged-model error",
    )
    p.add_argument("system", help="test_rig or a copy of its model file")
    p.add_argument("--gear-ratio", default="10,20,40", help="gear ratios [1] (axis spec)")
    p.add_argument("--load-resistance", default="10,25,50", help="load resistances [Ω]")
    p.add_argument("--f-pwm", default="490.2,5000,20000", help="PWM frequencies [Hz]")
    p.add_argument(
        "--motor",
        action="append",
        metavar="FILE",
        help="model file whose damper motor is tried too (repeatable; the rig's is always in)",
    )
    p.add_argument("--damping", type=float, default=None, help="required damping [N·m·s/rad]")
    p.add_argument("--workers", type=int, default=None, help="local worker processes")
    p.add_argument("--scheduler", default=None, help="Dask scheduler address")
    p.add_argument("--out", default="design", help="folder for design.csv, .png, .json, store")
    add_json_argument(p)
    add_gate_logic_argument(p)
    p.set_defaults(func=run)


def run(args) -> dict[str, Any]:
    """Run (or resume) the study; returns the recommendations and the files."""
    from cosim.errors import ParameterError
    from cosim.studies.design import design

    if args.workers is not None and args.workers < 1:
        raise ParameterError(f"--workers = {args.workers}; accepted: an integer >= 1")
    motors: dict[str, str | None] = {"rig": None}
    for f in args.motor or ():
        if not Path(f).is_file():
            raise ParameterError(f"--motor {f!r}: no such model file")
        motors[Path(f).stem] = f
    out = check_output_dir(args.out)
    system = with_gate_logic(build_system(args.system), args)
    study = design(
        system,
        gear_ratio=args.gear_ratio,
        load_resistance=args.load_resistance,
        f_pwm=args.f_pwm,
        motors=motors,
        d_req=args.damping,
        store=out / "store",
        workers=args.workers,
        scheduler=args.scheduler,
        progress=not args.json,
    )
    files = study.write(out)
    rec = study.recommendations()
    bad = int((study.frame.converged != 1.0).sum())
    if not args.json:
        print(f"{len(study.frame)} design points, {bad} NOT converged (marked, not used)")
        for motor, r in rec.items():
            band = ", ".join(f"{f:g}" for f in r["trusted_f_pwm"]) or "none of the grid's"
            print(
                f"{motor}: averaged model within 5 % and avalanche < 5 % of P_rege at f_pwm = "
                f"{band} Hz ({r['trusted_points']} of {r['converged_points']} points)"
            )
        print(f"wrote {files['csv']}, {files['figure']}")
    return finite(
        {
            "system": system.name,
            "gate_logic": study.gate_logic,
            "not_converged": bad,
            "recommendations": rec,
            "files": files,
        }
    )
