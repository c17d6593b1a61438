"""The ``cosim`` command line: ``models``, ``simulate``, ``demo`` and `cosim.commands`.

Every command takes ``--json`` and then prints one JSON object. Bad input prints one line
``error: ...`` naming the parameter, its value and the accepted range, and exits with
status 2.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from cosim.errors import CosimError, ParameterError

__all__ = ["main"]


def _parse_params(items: list[str] | None) -> dict[str, float]:
    out: dict[str, float] = {}
    for item in items or []:
        if "=" not in item:
            raise ParameterError(f"--param {item!r} must be NAME=VALUE")
        name, value = item.split("=", 1)
        try:
            out[name.strip()] = float(value)
        except ValueError:
            raise ParameterError(f"--param {name} = {value!r} is not a number") from None
    return out


def _system(name: str, params: dict[str, float], gate_logic: str | None = None):
    from cosim.models import get_system

    system = get_system(name)
    system = system.with_parameters(params) if params else system
    return system.with_gate_logic(gate_logic) if gate_logic else system


def add_gate_logic_argument(p: argparse.ArgumentParser) -> None:
    """``--gate-logic NAME``: the bridge's gate logic (`cosim models` lists them)."""
    from cosim.models.dampers import GATE_LOGICS

    p.add_argument(
        "--gate-logic",
        default=None,
        choices=list(GATE_LOGICS),
        help="gate logic of the damper bridge (default: the system's, 'paper')",
    )


def _finite(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_finite(v) for v in x]
    if isinstance(x, float | np.floating):
        x = float(x)
        return x if math.isfinite(x) else None
    return x


def summary(result) -> dict[str, Any]:
    """The JSON summary of a run (shape kept stable across versions)."""
    led = result.ledger
    return _finite(
        {
            "system": result.system,
            "fidelity": result.fidelity,
            "parameters": result.parameters,
            "steady_state": {
                k: v
                for k, v in result.steady_state().items()
                if k in ("speed", "damper_current", "damping", "p_rege")
            },
            "energy": {
                "E": led.E,
                "E_rege": led.E_rege,
                "E_net": led.E_net,
                "eta": led.eta,
                "residual": led.residual,
                "losses": led.losses_by_kind(),
            },
            "events": result.events.summary() if result.events else {},
            "stats": {k: v for k, v in result.stats.items()},
        }
    )


def cmd_models(args) -> dict[str, Any]:
    from cosim.models import SYSTEMS, get_system

    out = {}
    for name in SYSTEMS:
        s = get_system(name)
        out[name] = {
            "description": s.description,
            "parameters": {
                p.name: {
                    "value": p.value,
                    "unit": p.unit,
                    "description": p.description,
                    "source": p.source,
                    "range": p.range_text,
                }
                for p in s.parameters.values()
            },
            "inputs": {
                i.name: {"range": [i.lower, i.upper], "unit": i.unit, "description": i.description}
                for i in s.inputs
            },
        }
    from cosim.models.dampers import GATE_LOGICS

    logics = {
        n: {"description": t.description, "damping_range": t.damping_range}
        for n, t in GATE_LOGICS.items()
    }
    if not args.json:
        for name, info in out.items():
            print(f"{name}: {info['description']}")
            for pn, p in info["parameters"].items():
                print(f"  {pn} = {p['value']:g} {p['unit']}  ({p['source']})")
        print("gate logics (--gate-logic):")
        for n, info in logics.items():
            print(f"  {n}: {info['description']}")
    return {"systems": out, "gate_logics": logics}


def cmd_simulate(args) -> dict[str, Any]:
    from cosim.simulation import simulate

    params = _parse_params(args.param)
    if args.f_pwm is not None:
        params["pwm.frequency"] = args.f_pwm
    system = _system(args.system, params, args.gate_logic)
    result = simulate(system, u=args.u, t_span=(0.0, args.t_end), fidelity=args.fidelity)
    out = summary(result)
    if args.out:
        files = write_timeseries(result, Path(args.out))
        out["files"] = files
    if not args.json:
        ss = out["steady_state"]
        print(
            f"{args.system} {args.fidelity}: " + ", ".join(f"{k} = {v:.6g}" for k, v in ss.items())
        )
        e = out["energy"]
        print(
            f"E = {e['E']:.6g} J, E_rege = {e['E_rege']:.6g} J, eta = {e['eta']:.4f}, "
            f"residual = {e['residual']:.3g} J"
        )
    return out


def write_timeseries(result, out: Path) -> dict[str, str]:
    """Write CSV, MATLAB .mat and a figure of a run into ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from scipy.io import savemat

    out.mkdir(parents=True, exist_ok=True)
    stem = f"{result.system}_{result.fidelity}"
    df = result.to_pandas()
    cols = [c for c in df.columns if not c.startswith(("S1_", "S2_", "S3.", "S4."))]
    csv = out / f"{stem}.csv"
    df[cols].to_csv(csv, header=[f"{c} [{result.signals.get(c, '')}]" for c in cols])
    mat = out / f"{stem}.mat"
    savemat(mat, {"t": result.t, **{c.replace(".", "_"): df[c].to_numpy() for c in cols}})
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(7, 6))
    ex = result.extra
    for ax, key in zip(axes, ("speed", "damper_current", "damper_torque"), strict=True):
        ax.plot(result.t, result[ex[key]], lw=0.7)
        ax.set_ylabel(f"{ex[key]} [{result.signals.get(ex[key], '')}]")
    axes[-1].set_xlabel("t [s]")
    fig.tight_layout()
    png = out / f"{stem}.png"
    fig.savefig(png, dpi=120)
    plt.close(fig)
    return {"csv": str(csv), "mat": str(mat), "figure": str(png)}


def cmd_demo(args) -> dict[str, Any]:
    """The main job: the test rig's d(u) and P_rege(u), averaged and switched."""
    from cosim.demo import run_demo

    out = run_demo(Path(args.out), quick=args.quick)
    if not args.json:
        print(out["text"])
        print(f"report written to {out['report']}")
    return out


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="cosim", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)
    m = sub.add_parser("models", help="list the systems, their parameters and units")
    m.add_argument("--json", action="store_true")
    m.set_defaults(func=cmd_models)
    s = sub.add_parser("simulate", help="simulate one system")
    s.add_argument("system")
    s.add_argument("--fidelity", default="averaged", choices=["averaged", "switched"])
    s.add_argument("--u", type=float, default=0.5, help="damper command in [0, 1]")
    s.add_argument("--t-end", type=float, default=0.5, help="end time [s]")
    s.add_argument("--f-pwm", type=float, default=None, help="PWM frequency [Hz]")
    s.add_argument("--param", action="append", metavar="NAME=VALUE")
    s.add_argument("--out", default=None, help="folder for CSV, .mat and figure")
    s.add_argument("--json", action="store_true")
    add_gate_logic_argument(s)
    s.set_defaults(func=cmd_simulate)
    d = sub.add_parser("demo", help="the main job on the built-in defaults")
    d.add_argument("--out", default="report")
    d.add_argument("--quick", action="store_true", help="fewer points (for tests)")
    d.add_argument("--json", action="store_true")
    d.set_defaults(func=cmd_demo)
    # Further commands live one per module in `cosim.commands`; each has
    # ``register(subparsers)`` and sets ``func`` (returning the JSON object) on its parser.
    import importlib
    import pkgutil

    import cosim.commands

    for info in sorted(pkgutil.iter_modules(cosim.commands.__path__), key=lambda m: m.name):
        if not info.name.startswith("_"):
            importlib.import_module(f"cosim.commands.{info.name}").register(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``cosim`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        out = args.func(args)
    except (CosimError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if getattr(args, "json", False):
        print(json.dumps(_finite(out)))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
