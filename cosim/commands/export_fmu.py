"""``cosim export-fmu``: write a native FMI 2.0 / 3.0 FMU of a system or its damper."""

from __future__ import annotations

from typing import Any

from cosim.commands.common import add_command, arg, options_of, system_from_args

__all__ = ["register", "run"]


def register(subparsers) -> None:
    """Add the ``export-fmu`` parser."""
    fidelity = arg(
        "--fidelity",
        default="switched",
        help="switched or averaged: PWM-resolved circuit or the duty-cycle averaged (L -> 0) model",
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
        ["system", fidelity, fmi, interface, kind, "param", output, "json", "gate-logic"],
        help="export a system (or its damper module) as an FMU",
    )


def run(args) -> dict[str, Any]:
    """Export the FMU; returns its path, size and variables in the JSON object."""
    from cosim.commands.common import check_output_file
    from cosim.fmu import export

    output = check_output_file(args.output, "--output")
    system = system_from_args(args)
    path = export(system, output, **options_of(args, "fidelity", "fmi", "interface", "kind"))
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
