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

from cosim.commands.common import add_command, arg, shared
from cosim.errors import CosimError, ParameterError
from cosim.studies.spice_check import compare_with_spice

__all__ = ["register", "run", "compare_with_spice"]


def register(subparsers: Any) -> None:
    """Add the ``spice`` parser to the ``cosim`` command line."""
    initial_speed = arg(
        "--initial-speed",
        type=float,
        default=None,
        help="shaft speed at t = 0 [rad/s] (default: the averaged steady speed)",
    )
    add_command(
        subparsers,
        "spice",
        run,
        [
            shared("system", help="system name (`cosim models` lists them)"),
            shared("f-pwm", help="PWM frequency [Hz] (default: the system's)"),
            shared("u", default=0.2),
            shared("t-end", default=None, help="simulated time [s] (default 20 PWM periods)"),
            initial_speed,
            "param",
            arg("--out", default=None, help="folder for the netlist, table and figure"),
            "json",
        ],
        help="cross-check the switched engine against ngspice on the same netlist",
        description=__doc__.splitlines()[0],
    )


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
    from cosim.control import check_frequency
    from cosim.spice import NGSPICE_MISSING, to_netlist

    out = check_output_dir(args.out) if args.out else None
    params = parse_params(args.param)
    if args.f_pwm is not None:
        params["pwm.frequency"] = check_frequency(args.f_pwm, "--f-pwm")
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
        from cosim.studies.pwm_study import averaged_steady_state

        av = averaged_steady_state(system, args.u, 0.6, 1e-5, max_extensions=5)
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
            writer.writerow(["quantity", "unit", "switched", "ngspice", "relative difference"])
            for name, row in comparison["averages"].items():
                writer.writerow(
                    [name, row["unit"], row["switched"], row["ngspice"], row["relative"]]
                )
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
            f"averages over {comparison['periods']} periods, switched vs ngspice "
            "(difference: (switched − ngspice)/|ngspice|)"
        )
        for name, row in comparison["averages"].items():
            print(
                f"  {name:16s} {row['switched']:+.6g} {row['unit']}  "
                f"{row['ngspice']:+.6g} {row['unit']}  ({100 * row['relative']:+.3f} %)"
            )
        for name, row in comparison["waveforms"].items():
            print(
                f"  waveform {name}: RMS difference {100 * row['rms_relative']:.3f} % of peak "
                f"({row['samples']} samples)"
            )
        for name, path in files.items():
            print(f"  {name}: {path}")
    return finite(summary)
