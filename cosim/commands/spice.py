"""``cosim spice``: the system as an ngspice netlist, run and compared with the switched engine.

Both simulators start from the same state: the averaged model's steady shaft speed (or
``--initial-speed``) with every inductor current at zero. The cycle averages over the
whole PWM periods of the second half of the run, and the waveforms there, are compared.
Without ngspice on PATH the command says how to install it.
"""

from __future__ import annotations

import argparse
import math
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from cosim.commands.common import add_json_argument, add_param_argument
from cosim.errors import CosimError, ParameterError

__all__ = ["register", "run", "compare_with_spice"]


def register(subparsers: Any) -> None:
    """Add the ``spice`` parser to the ``cosim`` command line."""
    p = subparsers.add_parser(
        "spice",
        help="cross-check the switched engine against ngspice on the same netlist",
        description=__doc__.splitlines()[0],
    )
    p.add_argument("system", help="system name (`cosim models` lists them)")
    p.add_argument(
        "--f-pwm", type=float, default=None, help="PWM frequency [Hz] (default: the system's)"
    )
    p.add_argument("--u", type=float, default=0.2, help="damper command in [0, 1] [1]")
    p.add_argument(
        "--t-end", type=float, default=None, help="simulated time [s] (default 20 PWM periods)"
    )
    p.add_argument(
        "--initial-speed",
        type=float,
        default=None,
        help="shaft speed at t = 0 [rad/s] (default: the averaged steady speed)",
    )
    add_param_argument(p)
    p.add_argument("--out", default=None, help="folder for the netlist, table and figure")
    add_json_argument(p)
    p.set_defaults(func=run)


def _storage_branch(system) -> str | None:
    """The storage element's branch at its first terminal (the one ngspice's load current
    is read from), or None."""
    storage = system.damper.storage
    branches = [b for b in system.circuit.branches if b.element == storage]
    if not branches:
        return None
    element = system.circuit.element_map[storage]
    pos = getattr(element, "nodes", (branches[0].pos,))[0]
    return next((b for b in branches if b.pos == pos), branches[0]).name


def compare_with_spice(
    system,
    *,
    u: float,
    t_end: float,
    initial_speed: float,
) -> tuple[dict[str, Any], Any, Any]:
    """Run the switched engine and ngspice from the same state and compare them.

    Parameters
    ----------
    system : System
        The system (its PWM frequency is used).
    u : float
        Damper command [1].
    t_end : float
        Simulated time [s]; the comparison window is the whole PWM periods of its second
        half.
    initial_speed : float
        Shaft speed at t = 0 [rad/s]; inductor currents start at zero in both.

    Returns
    -------
    (dict, Result, SpiceResult)
        The comparison (``"averages"``: per quantity the switched and ngspice values and
        the relative difference; ``"waveforms"``: RMS and largest difference of every
        motor current at the switched engine's sample times, relative to the current's
        peak), and both runs.
    """
    from cosim.simulation import simulate
    from cosim.spice import simulate_spice

    spice = simulate_spice(system, u=u, t_stop=t_end, initial_speed=initial_speed)
    ref = spice.cycle_averages(t_end / 2)
    t0, t1 = ref["t0"], ref["t1"]
    # Zero inductor currents are both engines' default initial values.
    sw0 = {str(system.mechanism.shaft_speed): initial_speed}
    sw = simulate(system, u=u, t_span=(0.0, t_end), fidelity="switched", initial_state=sw0)
    period = system.pwm.period
    start = sw.cycle["t"]
    inside = (start >= t0 - 1e-9 * period) & (start + period <= t1 + 1e-9 * period)

    def mine(name: str) -> float:
        return float(np.mean(sw.cycle[name][inside]))

    pairs: dict[str, tuple[str, float]] = {"speed": (sw.extra["speed"], ref["speed"])}
    for m in system.motors:
        pairs[f"{m.name}.current"] = (f"{m.name}.i", ref[f"{m.name}.current"])
    storage = _storage_branch(system)
    if storage is not None:
        pairs["load_current"] = (f"{storage}.i", ref["load_current"])
        pairs["load_power"] = ("p_rege", ref["load_power"])
    averages: dict[str, dict[str, float]] = {}
    for label, (ours, theirs) in pairs.items():
        value = mine(ours)
        rel = (value - theirs) / abs(theirs) if theirs != 0 else math.nan
        averages[label] = {"switched": value, "ngspice": theirs, "relative": rel}
    sources = [b.name for b in system.circuit.branches if b.role == "source"]
    if sources:
        value = -sum(mine(f"{b}.p") for b in sources)
        theirs = ref["supply_power"]
        rel = (value - theirs) / abs(theirs) if theirs != 0 else math.nan
        averages["supply_power"] = {"switched": value, "ngspice": theirs, "relative": rel}

    waveforms: dict[str, dict[str, float]] = {}
    keep = sw.t >= t0
    in_spice = spice.time >= t0
    for m in system.motors:
        theirs_w = spice.currents[m.name]
        peak = float(np.max(np.abs(theirs_w[in_spice])))
        diff = sw[f"{m.name}.i"][keep] - np.interp(sw.t[keep], spice.time, theirs_w)
        waveforms[f"{m.name}.current"] = {
            "rms_relative": float(np.sqrt(np.mean(diff**2))) / peak if peak else math.nan,
            "max_relative": float(np.max(np.abs(diff))) / peak if peak else math.nan,
            "samples": int(keep.sum()),
        }
    out = {
        "window": [t0, t1],
        "periods": int(inside.sum()),
        "averages": averages,
        "waveforms": waveforms,
        "wall_time": {"switched": sw.stats.get("wall_time", math.nan), "ngspice": spice.runtime},
    }
    return out, sw, spice


def _figure(system, sw, spice, window: list[float], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [m.name for m in system.motors]
    fig, axes = plt.subplots(len(names) + 1, 1, sharex=True, figsize=(7, 2.2 * (len(names) + 1)))
    for ax, name in zip(axes, names, strict=False):
        ax.plot(spice.time, spice.currents[name], "-", lw=0.8, label="ngspice")
        ax.plot(sw.t, sw[f"{name}.i"], "o", ms=3, label="cosim switched (samples)")
        ax.set_ylabel(f"{name}.i [A]")
    axes[-1].plot(spice.time, spice.speed, "-", lw=0.8, label="ngspice")
    axes[-1].plot(sw.t, sw[sw.extra["speed"]], "o", ms=3, label="cosim switched")
    axes[-1].set_ylabel("speed [rad/s]")
    axes[-1].set_xlabel("t [s]")
    for ax in axes:
        ax.axvspan(*window, color="0.92", zorder=0)
    axes[0].legend(fontsize=7)
    axes[0].set_title("switched engine vs ngspice (grey: averaging window)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Write the netlist, run ngspice and the switched engine, compare; the JSON summary."""
    from cosim.commands.common import build_system, check_output_dir, finite, parse_params
    from cosim.spice import NGSPICE_MISSING, to_netlist

    out = check_output_dir(args.out) if args.out else None
    params = parse_params(args.param)
    if args.f_pwm is not None:
        if not (math.isfinite(args.f_pwm) and args.f_pwm > 0):
            raise ParameterError(f"--f-pwm = {args.f_pwm!r} Hz; accepted: > 0")
        params["pwm.frequency"] = args.f_pwm
    if not (math.isfinite(args.u) and 0.0 <= args.u <= 1.0):
        raise ParameterError(f"--u = {args.u!r}; accepted: [0, 1]")
    system = build_system(args.system, params)
    period = system.pwm.period
    t_end = 20 * period if args.t_end is None else args.t_end
    if not (math.isfinite(t_end) and t_end >= 4 * period):
        raise ParameterError(
            f"--t-end = {t_end!r} s; accepted: >= 4 PWM periods ({4 * period:g} s)"
        )
    if args.initial_speed is None:
        from cosim.studies.pwm_study import _averaged_steady_state

        av = _averaged_steady_state(system, args.u, 0.6, 1e-5, max_extensions=5)
        w0 = float(av[av.extra["speed"]][-1])
    else:
        w0 = args.initial_speed
        if not math.isfinite(w0):
            raise ParameterError(f"--initial-speed = {w0!r} rad/s; accepted: a finite number")
    files: dict[str, str] = {}
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        netlist = out / f"{system.name}.cir"
        netlist.write_text(
            to_netlist(
                system, u=args.u, t_stop=t_end, t_step=min(period / 50, t_end), initial_speed=w0
            )
        )
        files["netlist"] = str(netlist)
    if shutil.which("ngspice") is None:
        raise CosimError(
            NGSPICE_MISSING + (f"; netlist written to {files['netlist']}" if files else "")
        )
    comparison, sw, spice = compare_with_spice(system, u=args.u, t_end=t_end, initial_speed=w0)
    if out is not None:
        import csv

        table = out / "spice_comparison.csv"
        with table.open("w", newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow(["quantity", "switched", "ngspice", "relative difference"])
            for name, row in comparison["averages"].items():
                writer.writerow([name, row["switched"], row["ngspice"], row["relative"]])
        files["table"] = str(table)
        figure = out / "spice_waveforms.png"
        _figure(system, sw, spice, comparison["window"], figure)
        files["figure"] = str(figure)
    summary = {
        "system": system.name,
        "f_pwm": system.pwm.frequency,
        "u": args.u,
        "t_end": t_end,
        "initial_speed": w0,
        **comparison,
        "files": files,
    }
    if not args.json:
        print(
            f"{system.name} at f_pwm = {system.pwm.frequency:g} Hz, u = {args.u:g}: cycle "
            f"averages over {comparison['periods']} periods, switched vs ngspice"
        )
        for name, row in comparison["averages"].items():
            print(
                f"  {name:16s} {row['switched']:+.6g}  {row['ngspice']:+.6g}  "
                f"({100 * row['relative']:+.3f} %)"
            )
        for name, row in comparison["waveforms"].items():
            print(
                f"  waveform {name}: RMS difference {100 * row['rms_relative']:.3f} % of peak "
                f"({row['samples']} samples)"
            )
        for name, path in files.items():
            print(f"  {name}: {path}")
    return finite(summary)
