"""``cosim simulate SYSTEM``: one run, its steady state, energy ledger and exports."""

from __future__ import annotations

import inspect
import math
from pathlib import Path
from typing import Any

from cosim.commands.common import (
    add_command,
    arg,
    check_output_dir,
    finite,
    parse_params,
    shared,
    system_from_args,
)

__all__ = ["register", "run", "summary", "write_timeseries", "STEADY_KEYS"]

#: Steady-state entries of the JSON summary (see `cosim.result.Result.steady_state`).
STEADY_KEYS = ("speed", "damper_current", "damping", "p_rege", "drift", "settled")
#: Units of the steady-state entries in the text output.
STEADY_UNITS = {
    "speed": "rad/s",
    "damper_current": "A",
    "damping": "N·m·s/rad",
    "p_rege": "W",
    "drift": "1",
}


def _default_fidelity() -> str:
    """The default of `cosim.simulate` itself: the CLI and Python agree by construction."""
    from cosim.simulation import simulate

    return inspect.signature(simulate).parameters["fidelity"].default


def register(subparsers) -> None:
    """Add the ``simulate`` parser."""
    from cosim.simulation import FIDELITIES

    fidelity = arg(
        "--fidelity",
        default=_default_fidelity(),
        choices=FIDELITIES,
        help="PWM-resolved circuit, the paper's duty-cycle averaged (L -> 0) model, or the "
        "cycle model (slow states driven by the switched circuit's exact cycle averages)",
    )
    add_command(
        subparsers,
        "simulate",
        run,
        [
            "system",
            fidelity,
            shared("u", default=0.5),
            shared("t-end", default=0.5),
            shared("f-pwm", help="PWM frequency [Hz] (default: the system's)"),
            shared(
                "param", help="set a parameter [SI]: a full name or a name the model file declares"
            ),
            arg("--out", default=None, help="folder for CSV, .mat and figure"),
            shared("json", help="print one JSON object"),
            "gate-logic",
        ],
        help="simulate one system at one fidelity",
    )


def summary(result) -> dict[str, Any]:
    """The JSON summary of a run (shape kept stable across versions)."""
    led = result.ledger
    ss = result.steady_state()
    return finite(
        {
            "system": result.system,
            "fidelity": result.fidelity,
            "parameters": result.parameters,
            "steady_state": {k: ss[k] for k in STEADY_KEYS if k in ss},
            "energy": {
                "E": led.E,
                "E_rege": led.E_rege,
                "E_net": led.E_net,
                "eta": led.eta,
                "residual": led.residual,
                "losses": led.losses_by_kind(),
            },
            "events": result.events.summary() if result.events else {},
            "stats": dict(result.stats),
        }
    )


def write_timeseries(result, out: Path) -> dict[str, str]:
    """Write CSV, MATLAB .mat and a figure of a run into ``out`` (created)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    stem = f"{result.system}_{result.fidelity}"
    csv, mat, png = out / f"{stem}.csv", out / f"{stem}.mat", out / f"{stem}.png"
    result.to_csv(csv)
    result.to_mat(mat)
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(7, 6))
    ex = result.extra
    for ax, key in zip(axes, ("speed", "damper_current", "damper_torque"), strict=True):
        ax.plot(result.t, result[ex[key]], lw=0.7)
        ax.set_ylabel(f"{ex[key]} [{result.signals.get(ex[key], '')}]")
    axes[-1].set_xlabel("t [s]")
    fig.tight_layout()
    fig.savefig(png, dpi=120)
    plt.close(fig)
    return {"csv": str(csv), "mat": str(mat), "figure": str(png)}


def _print_text(args, out: dict[str, Any]) -> None:
    ss = out["steady_state"]
    shown = ", ".join(
        f"{k} = {ss[k]:.6g} {STEADY_UNITS[k]}"
        for k in STEADY_KEYS
        if k in STEADY_UNITS and k != "drift" and ss.get(k) is not None
    )
    print(f"{args.system} {out['fidelity']} (steady state, last 20 % of the run): {shown}")
    if not ss.get("settled", False):
        drift = ss.get("drift")
        how = "cannot tell" if drift is None else f"{100 * drift:.3g} % drift"
        print(
            "warning: not settled: the cycle averages still change between the last two "
            f"windows ({how}, tolerance 1 %); this is a transient, run longer (--t-end)"
        )
    st = out["stats"]
    if out["fidelity"] == "cycle" and not st.get("trusted", True):
        parts = ", ".join(f"{k} {100 * v:.2g} %" for k, v in st.get("error_parts", {}).items())
        print(
            f"warning: not trusted: the cycle model's estimated error is "
            f"{100 * st['error_estimate']:.3g} % (limit 1 %: {parts}); use --fidelity switched"
        )
    e = out["energy"]
    print(
        f"E = {e['E']:.6g} J, E_rege = {e['E_rege']:.6g} J, eta = {e['eta']:.4f}, "
        f"residual = {e['residual']:.3g} J"
    )


def run(args) -> dict[str, Any]:
    """Simulate; returns the JSON summary (and the written files with ``--out``)."""
    from cosim.control import check_frequency
    from cosim.parameters import check_value
    from cosim.simulation import simulate

    out_dir = check_output_dir(args.out) if args.out else None
    params = parse_params(args.param)
    if args.f_pwm is not None:
        params["pwm.frequency"] = check_frequency(args.f_pwm, "--f-pwm")
    check_value("--u", args.u, 0.0, 1.0)
    t_end = check_value("--t-end", args.t_end, 0.0, math.inf, lower_open=True, unit="s")
    system = system_from_args(args, params)
    result = simulate(system, u=args.u, t_span=(0.0, t_end), fidelity=args.fidelity)
    out = summary(result)
    if out_dir is not None:
        out["files"] = write_timeseries(result, out_dir)
    if not args.json:
        _print_text(args, out)
    return out
