"""``cosim models [SYSTEM]``: the built-in systems, or one system or model file, with its
parameters."""

from __future__ import annotations

from typing import Any

from cosim.commands.common import add_command, arg, shared

__all__ = ["register", "run", "describe"]


def register(subparsers) -> None:
    """Add the ``models`` parser."""
    file = arg(
        "file",
        nargs="?",
        default=None,
        metavar="SYSTEM",
        help="a system name or fitted-model file (as `cosim simulate` takes them) or a model "
        "file (.toml): list its "
        "parameters (names for --param); a file's own declared names too",
    )
    add_command(
        subparsers,
        "models",
        run,
        [file, shared("json", help="print one JSON object")],
        help="list the systems (or a model file's parameters) with units, ranges and sources",
    )


def describe(system) -> dict[str, Any]:
    """A system's description, parameters (full names) and inputs, as plain data."""
    return {
        "description": system.description,
        "parameters": {
            p.name: {
                "value": p.value,
                "unit": p.unit,
                "description": p.description,
                "source": p.source,
                "range": p.range_text,
            }
            for p in system.parameters.values()
        },
        "inputs": {
            i.name: {"range": [i.lower, i.upper], "unit": i.unit, "description": i.description}
            for i in system.inputs
        },
    }


def _print_parameters(params: dict[str, dict[str, Any]], indent: str = "  ") -> None:
    for name, p in params.items():
        unit = "" if p["unit"] in ("", "1") else f" {p['unit']}"
        given = f" (given as {p['given']})" if p.get("given") else ""
        print(f"{indent}{name} = {p['value']:g}{unit}{given}  range {p['range']}  ({p['source']})")


def run(args) -> dict[str, Any]:
    """List the systems; with ``file``, that file's declared parameters and its system."""
    from cosim.calibration import is_override_file
    from cosim.models import SYSTEMS, get_system
    from cosim.models.files import declared_parameters, load

    named = args.file is not None and not str(args.file).endswith(".toml")
    if named or (args.file is not None and is_override_file(args.file)):
        # A built-in name or a fitted-model file, as `cosim simulate` takes them
        # (get_system names the choices).
        system = get_system(args.file)
        out = {"system": system.name, **describe(system)}
        if not args.json:
            print(f"{system.name}: {system.description}")
            _print_parameters(out["parameters"])
        return out
    if args.file is not None:
        declared = declared_parameters(args.file)
        system = load(args.file)
        out = {"file": str(args.file), "system": system.name, "declared": declared}
        out.update(describe(system))
        if not args.json:
            print(f"{args.file}: {system.name}: {system.description}")
            print("parameters the file declares (use as --param NAME=VALUE):")
            _print_parameters(declared)
            print("parameters of the built system (full names, also accepted by --param):")
            _print_parameters(out["parameters"])
        return out
    from cosim.models.dampers import GATE_LOGICS

    systems = {name: describe(get_system(name)) for name in SYSTEMS}
    logics = {
        n: {"description": t.description, "damping_range": t.damping_range}
        for n, t in GATE_LOGICS.items()
    }
    if not args.json:
        for name, info in systems.items():
            print(f"{name}: {info['description']}")
            _print_parameters(info["parameters"])
        print("gate logics of the damper bridge (--gate-logic):")
        for n, info in logics.items():
            print(f"  {n}: {info['description']}")
    return {"systems": systems, "gate_logics": logics}
