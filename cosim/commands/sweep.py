"""``cosim sweep``: PWM-frequency study of a system, stored point by point, resumable.

Example::

    cosim sweep test_rig --f-pwm 100:100000:log:7 --u 0.2,0.5,0.8 --workers 2

Axis values take the forms of `cosim.studies.grid.parse_axis`: ``V``, ``V1,V2,...``,
``START:STOP:STEP``, ``START:STOP:lin:N`` and ``START:STOP:log:N``. Ctrl-C stops the
sweep; running the same command again computes only the missing points.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from cosim.commands.common import (
    Interrupted,
    add_command,
    arg,
    atomic_path,
    check_workers,
    numbers,
    several,
    shared,
    system_from_args,
)
from cosim.errors import ParameterError

__all__ = ["register", "run"]


def register(subparsers: Any) -> None:
    """Add the ``sweep`` parser to the ``cosim`` command line."""
    axes = [
        several("--f-pwm", default="100:100000:log:13", help="PWM frequencies [Hz]"),
        several("--u", default="0:1:0.1", help="damper commands [1]"),
        several(
            "--param",
            kind="pairs",
            metavar="NAME=VALUES",
            help="another axis: full parameter name = axis spec [SI]; a single value fixes it",
        ),
    ]
    executor = [
        shared("workers", help="local worker processes (default: one per core)"),
        shared(
            "scheduler",
            help="Dask scheduler address (tcp://host:port; default: local processes); a "
            "scheduler not reached within 10 s is an error, before anything is written",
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


def _speed_table(frame, axes: list[str]):
    """The speed at which each fidelity was evaluated, by f_pwm and the other axes."""
    speeds = [c for c in frame.columns if c.startswith("speed_")]  # one per fidelity
    others = [a for a in axes if a != "f_pwm"]
    return frame.pivot_table(index="f_pwm", columns=others or None, values=speeds)


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Run (or resume) the sweep; returns the JSON summary."""
    from cosim.commands.common import check_output_dir, finite
    from cosim.studies.pwm_study import (
        ERROR_DEFINITIONS,
        OPERATING_POINT,
        error_table,
        plot_study,
        sweep,
    )
    from cosim.studies.sweep_store import with_unit_headers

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
            f_pwm=numbers(args.f_pwm, "--f-pwm"),
            u=numbers(args.u, "--u"),
            params=axes,
            workers=args.workers,
            scheduler=args.scheduler,
            progress=not args.no_progress,
        )
    except KeyboardInterrupt:
        from cosim.studies.sweep_store import load_sweep

        stored = len(load_sweep(store).records) if (store / "manifest.json").exists() else 0
        if not stored:
            raise  # nothing to resume from: a folder this run made goes (cosim.cli.main)
        raise Interrupted(
            f"{stored} points are stored in {store}; run the same command again to "
            "compute the others"
        ) from None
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
    with atomic_path(table) as tmp:
        with_unit_headers(frame.drop(columns=["traceback"]), result.column_units()).to_csv(
            tmp, index=False
        )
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
        "operating_point": OPERATING_POINT,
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
            print(
                "operating point: both fidelities at the averaged model's steady speed "
                "(the switched run starts there; `cosim rig` runs each at its own steady "
                "state); speeds [rad/s]:"
            )
            print(_speed_table(ok, result.grid.names).round(3).to_string())
        for e in result.errors:
            print(f"  failed {e.point}: {e.message}")
    return finite(summary)
