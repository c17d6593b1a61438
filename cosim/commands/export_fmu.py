"""``cosim export-fmu``: write a native FMI 2.0 / 3.0 FMU of a system or its damper."""

from __future__ import annotations

from typing import Any

__all__ = ["register", "run"]


def register(subparsers) -> None:
    """Add the ``export-fmu`` parser."""
    p = subparsers.add_parser("export-fmu", help="export a system (or its damper module) as an FMU")
    p.add_argument("system", help="system name (see `cosim models`)")
    p.add_argument("--fidelity", default="switched", help="switched or averaged")
    p.add_argument("--fmi", default="2", help="FMI version: 2 or 3")
    p.add_argument("--interface", default="both", help="me, cs or both")
    p.add_argument("--kind", default="system", help="system or damper")
    p.add_argument("--param", action="append", metavar="NAME=VALUE")
    p.add_argument("-o", "--output", required=True, help="the .fmu file to write")
    p.add_argument("--json", action="store_true")
    from cosim.cli import add_gate_logic_argument

    add_gate_logic_argument(p)
    p.set_defaults(func=run)


def run(args) -> dict[str, Any]:
    """Export the FMU; returns its path, size and variables in the JSON object."""
    from pathlib import Path

    from cosim.cli import _parse_params, _system
    from cosim.fmu import export

    params = _parse_params(args.param)
    system = _system(args.system, params, args.gate_logic)
    path = export(
        system,
        Path(args.output),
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
