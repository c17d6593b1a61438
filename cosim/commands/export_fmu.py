"""``cosim export-fmu``: write a native FMI 2.0 / 3.0 FMU of a system or its damper."""

from __future__ import annotations

from typing import Any

from cosim.commands.common import (
    add_gate_logic_argument,
    add_json_argument,
    add_param_argument,
    with_gate_logic,
)

__all__ = ["register", "run"]


def register(subparsers) -> None:
    """Add the ``export-fmu`` parser."""
    p = subparsers.add_parser("export-fmu", help="export a system (or its damper module) as an FMU")
    p.add_argument("system", help="system name (`cosim models`) or a model file (.toml)")
    p.add_argument(
        "--fidelity",
        default="switched",
        help="switched or averaged: PWM-resolved circuit or the duty-cycle averaged (L -> 0) model",
    )
    p.add_argument("--fmi", default="2", help="FMI version: 2 or 3")
    p.add_argument(
        "--interface",
        default="both",
        help="me (Model Exchange), cs (Co-Simulation) or both",
    )
    p.add_argument(
        "--kind",
        default="system",
        help="system (the whole system) or damper (the damper module alone)",
    )
    add_param_argument(p)
    p.add_argument("-o", "--output", required=True, help="the .fmu file to write")
    add_json_argument(p)
    add_gate_logic_argument(p)
    p.set_defaults(func=run)


def run(args) -> dict[str, Any]:
    """Export the FMU; returns its path, size and variables in the JSON object."""
    from cosim.commands.common import build_system, check_output_file, parse_params
    from cosim.fmu import export

    output = check_output_file(args.output, "--output")
    params = parse_params(args.param)
    system = with_gate_logic(build_system(args.system, params), args)
    path = export(
        system,
        output,
        fidelity=args.fidelity,
        fmi=args.fmi,
        interface=args.interface,
        kind=args.kind,
    )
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
