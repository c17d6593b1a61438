"""``cosim design``: damping range, recovery and trust of the averaged model over a grid."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from cosim.commands.common import Interrupted, add_command, arg, numbers, several, shared

__all__ = ["register", "run"]


def register(subparsers) -> None:
    """Add the ``design`` parser."""
    grid = [
        several("--gear-ratio", default="10,20,40", help="gear ratios [1]"),
        several("--load-resistance", default="10,25,50", help="load resistances [Ω]"),
        several("--f-pwm", default="490.2,5000,20000", help="PWM frequencies [Hz]"),
    ]
    motor = several(
        "--motor",
        kind="pairs",
        metavar="FILE",
        help="model files whose damper motor is tried too (the rig's is always in)",
    )
    damping = arg("--damping", type=float, default=None, help="required damping [N·m·s/rad]")
    out = arg("--out", default="design", help="folder for design.csv, .png, .json, store")
    system = shared("system", help="test_rig or a copy of its model file")
    executor = ["workers", "scheduler"]
    add_command(
        subparsers,
        "design",
        run,
        [system, *grid, motor, damping, *executor, out, "json", "gate-logic"],
        help="design curves of the damper: damping range, recovery, averaged-model error",
    )


def _trust_line(motor: str, rec: dict[str, Any], frame) -> str:
    """Where the averaged model can be trusted, in one sentence (also when nowhere)."""
    rule = "the averaged model within 5 % and avalanche < 5 % of P_rege"
    count = f"{rec['trusted_points']} of {rec['converged_points']} converged points meet it"
    if rec["trusted_f_pwm"]:
        band = ", ".join(f"{f:g}" for f in rec["trusted_f_pwm"])
        return f"{motor}: {rule} at every point with f_pwm = {band} Hz ({count})"
    grid = ", ".join(f"{f:g}" for f in sorted(frame.f_pwm.unique()))
    return f"{motor}: {rule} at no PWM frequency of the grid ({grid} Hz) at every point ({count})"


def _design(args, system, motors: dict[str, str | None], out: Path):
    from cosim.studies.design import design

    return design(
        system,
        gear_ratio=numbers(args.gear_ratio, "--gear-ratio"),
        load_resistance=numbers(args.load_resistance, "--load-resistance"),
        f_pwm=numbers(args.f_pwm, "--f-pwm"),
        motors=motors,
        d_req=args.damping,
        store=out / "store",
        workers=args.workers,
        scheduler=args.scheduler,
        progress=not args.json,
    )


def run(args) -> dict[str, Any]:
    """Run (or resume) the study; returns the recommendations and the files."""
    from cosim.commands.common import check_output_dir, check_workers, finite, system_from_args
    from cosim.errors import ParameterError

    check_workers(args)
    motors: dict[str, str | None] = {"rig": None}
    for f in args.motor or ():
        if not Path(f).is_file():
            raise ParameterError(f"--motor {f!r}: no such model file")
        motors[Path(f).stem] = f
    out = check_output_dir(args.out)
    system = system_from_args(args, {})
    try:
        study = _design(args, system, motors, out)
    except KeyboardInterrupt:
        if not (out / "store").is_dir():
            raise
        raise Interrupted(
            f"the finished design points are stored in {out / 'store'}; run the same "
            "command again to compute the others"
        ) from None
    files = study.write(out)
    rec = study.recommendations()
    bad = int((study.frame.converged != 1.0).sum())
    if not args.json:
        print(f"{len(study.frame)} design points, {bad} NOT converged (marked, not used)")
        for motor, r in rec.items():
            print(_trust_line(motor, r, study.frame))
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
