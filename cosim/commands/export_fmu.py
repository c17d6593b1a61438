"""``cosim export-fmu``: write a native FMI 2.0 / 3.0 FMU of a system or its damper."""

from __future__ import annotations

from typing import Any

from cosim.commands.common import add_command, arg, options_of, system_from_args
from cosim.errors import ParameterError

__all__ = ["register", "run"]


def register(subparsers) -> None:
    """Add the ``export-fmu`` parser."""
    fidelity = arg(
        "--fidelity",
        default="switched",
        help="switched, averaged or cycle: PWM-resolved circuit, the duty-cycle averaged"
        " (L -> 0) model, or the switched circuit's exact cycle averages (tables in the FMU)",
    )
    speed_max = arg(
        "--speed-max",
        type=float,
        default=None,
        help="cycle: shaft speed [rad/s] the FMU's tables cover in both directions (default:"
        " the reach of in-process cycle runs at u = 0 and u = 1 over 0.5 s); beyond it the"
        " FMU clamps and sets its output cycle.out_of_table",
    )
    fmi = arg("--fmi", default="2", help="FMI version: 2 or 3")
    interface = arg(
        "--interface", default="both", help="me (Model Exchange), cs (Co-Simulation) or both"
    )
    kind = arg(
        "--kind",
        default="system",
        help="system (the whole system) or damper (the damper module alone)",
    )
    output = arg("-o", "--output", required=True, help="the .fmu file to write")
    add_command(
        subparsers,
        "export-fmu",
        run,
        [
            "system",
            fidelity,
            fmi,
            interface,
            kind,
            speed_max,
            "param",
            output,
            "json",
            "gate-logic",
        ],
        help="export a system (or its damper module) as an FMU",
    )


def run(args) -> dict[str, Any]:
    """Export the FMU; returns its path, size and variables in the JSON object."""
    from cosim.commands.common import check_output_file
    from cosim.fmu import export

    output = check_output_file(args.output, "--output")
    if args.speed_max is not None and not (0.0 < args.speed_max < float("inf")):
        raise ParameterError(f"--speed-max = {args.speed_max!r}; accepted: (0, inf) rad/s")
    if args.speed_max is not None and args.fidelity != "cycle":
        raise ParameterError("--speed-max is for --fidelity cycle only")
    system = system_from_args(args)
    options = options_of(args, "fidelity", "fmi", "interface", "kind")
    if args.fidelity == "cycle":
        options["speed_max"] = args.speed_max
    path = export(system, output, **options)
    out = {
        "fmu": str(path),
        "bytes": path.stat().st_size,
        "system": args.system,
        "kind": args.kind,
        "fidelity": args.fidelity,
        "fmi": args.fmi,
        "interface": args.interface,
    }
    if not args.json:
        print(f"wrote {path} ({out['bytes']} bytes): {args.system} {args.kind}, {args.fidelity}")
    return out
