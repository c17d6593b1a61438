"""``cosim sweep``: PWM-frequency study of a system, stored point by point, resumable.

Example::

    cosim sweep test_rig --f-pwm 100:100000:log:7 --u 0.2,0.5,0.8 --workers 2

Axis values take the forms of `cosim.studies.grid.parse_axis`: ``V``, ``V1,V2,...``,
``START:STOP:STEP``, ``START:STOP:lin:N`` and ``START:STOP:log:N``. Ctrl-C stops the
sweep; running the same command again computes only the missing points.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from cosim.commands.common import add_command, arg, check_workers, shared, system_from_args
from cosim.errors import ParameterError

__all__ = ["register", "run"]


def register(subparsers: Any) -> None:
    """Add the ``sweep`` parser to the ``cosim`` command line."""
    axes = [
        arg("--f-pwm", default="100:100000:log:13", help="PWM frequencies [Hz] (axis spec)"),
        arg("--u", default="0:1:0.1", help="damper commands [1] (axis spec)"),
        arg(
            "--param",
            action="append",
            metavar="NAME=VALUES",
            help="another axis: full parameter name = axis spec [SI]; a single value fixes it",
        ),
    ]
    executor = [
        shared("workers", help="local worker processes (default: one per core)"),
        shared(
            "scheduler", help="Dask scheduler address (tcp://host:port; default: local processes)"
        ),
    ]
    out = arg("--out", default=None, help="store and figures folder (default sweep_SYSTEM)")
    no_figures = arg("--no-figures", action="store_true", help="do not write the figures")
    system = shared("system", help="system name (`cosim models` lists them)")
    add_command(
        subparsers,
        "sweep",
        run,
        [system, *axes, *executor, out, no_figures, "no-progress", "json", "gate-logic"],
        help="PWM-frequency study: switched vs averaged over a grid (resumable)",
        description=__doc__.splitlines()[0],
    )


def _param_axes(items: list[str] | None) -> tuple[dict[str, str], dict[str, float]]:
    """Split ``--param NAME=SPEC`` into axes (several values) and fixed values."""
    from cosim.studies.grid import parse_axis

    axes: dict[str, str] = {}
    fixed: dict[str, float] = {}
    for item in items or []:
        if "=" not in item:
            raise ParameterError(f"--param {item!r} must be NAME=VALUES (an axis spec)")
        name, spec = (s.strip() for s in item.split("=", 1))
        values = parse_axis(name, spec)
        if len(values) == 1:
            fixed[name] = float(values[0])
        else:
            axes[name] = spec
    return axes, fixed


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Run (or resume) the sweep; returns the JSON summary."""
    from cosim.commands.common import check_output_dir, finite
    from cosim.studies.pwm_study import ERROR_DEFINITIONS, error_table, plot_study, sweep

    check_workers(args)
    out = check_output_dir(args.out or f"sweep_{Path(args.system).stem}")
    axes, fixed = _param_axes(args.param)
    system = system_from_args(args, fixed)
    if str(args.system).endswith(".toml"):
        from cosim.models.files import declared_parameters

        own = sorted(set(axes) & set(declared_parameters(args.system)))
        if own:
            raise ParameterError(
                f"--param {own[0]}: a name the model file declares takes one value in a "
                "sweep (it is set before the file is built); sweep the built system's full "
                "name instead (`cosim models` lists them, e.g. load.resistance)"
            )
    store = out / "store"
    try:
        result = sweep(
            system,
            store=store,
            f_pwm=args.f_pwm,
            u=args.u,
            params=axes,
            workers=args.workers,
            scheduler=args.scheduler,
            progress=not args.no_progress,
        )
    except KeyboardInterrupt:
        from cosim.studies.sweep_engine import load_sweep

        stored = len(load_sweep(store).records) if (store / "manifest.json").exists() else 0
        print(
            f"interrupted: {stored} points are stored in {store}; run the same command "
            "again to compute the others",
            file=sys.stderr,
        )
        raise SystemExit(130) from None  # the shell's status for Ctrl-C
    frame = result.to_pandas()
    ok = frame[frame["status"] == "ok"]
    files: dict[str, str] = {}
    if not args.no_figures and len(ok):
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        figs = plot_study(result, out)
        files = figs.pop("files")
        for fig in figs.values():
            plt.close(fig)
    table = out / "points.csv"
    out.mkdir(parents=True, exist_ok=True)
    frame.drop(columns=["traceback"]).to_csv(table, index=False)
    files["table"] = str(table)
    columns = [*result.grid.names, *ERROR_DEFINITIONS, "damping_switched", "damping_averaged"]
    columns += ["p_load_over_speed2_switched", "p_load_over_speed2_averaged"]
    columns += ["p_rege_switched", "p_rege_averaged", "wall_time_switched"]
    summary = {
        "system": args.system,
        "store": str(store),
        "axes": result.grid.to_dict()["axes"],
        "points": result.grid.size,
        "computed": result.computed,
        "skipped": result.skipped,
        "failed": len(result.errors),
        "wall_time": result.wall_time,
        "error_definitions": ERROR_DEFINITIONS,
        "units": {c: result.result_units.get(c, "") for c in columns[len(result.grid.names) :]},
        "rows": ok[columns].to_dict(orient="records"),
        "errors": [{"point": e.point, "message": e.message} for e in result.errors],
        "files": files,
    }
    if not args.json:
        print(
            f"{args.system}: {result.grid.size} points ({result.computed} computed, "
            f"{result.skipped} resumed, {len(result.errors)} failed) in "
            f"{result.wall_time:.1f} s; store {store}"
        )
        if len(ok):
            print("relative errors of the fast models [%] (err_*: averaged, err_cycle_*: cycle):")
            for name, definition in ERROR_DEFINITIONS.items():
                print(f"  {name} = {definition}")
            print((100 * error_table(result)).round(2).to_string())
        for e in result.errors:
            print(f"  failed {e.point}: {e.message}")
    return finite(summary)
