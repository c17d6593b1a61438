"""``cosim compare SYSTEM --f-pwm HZ[,HZ...] --u U``: averaged against switched."""

from __future__ import annotations

import json
import math
from typing import Any

from cosim.commands.common import (
    add_command,
    arg,
    atomic_path,
    check_output_dir,
    finite,
    initial_state,
    parse_frequencies,
    parse_params,
    several,
    shared,
    system_from_args,
)

__all__ = ["register", "run"]


def register(subparsers) -> None:
    """Add the ``compare`` parser."""
    window = arg("--window", type=float, default=0.2, help="final fraction for averages [1]")
    own_f_pwm = several(
        "--f-pwm", default=None, metavar="HZ", help="PWM frequencies [Hz] (default: the system's)"
    )
    add_command(
        subparsers,
        "compare",
        run,
        [
            "system",
            own_f_pwm,
            shared("u", default=None, help="damper command in [0, 1] [1] (default: the system's)"),
            shared("t-end", default=0.02),
            "param",
            "init",
            window,
            arg("--out", default=None, help="folder for the figures, CSV and JSON"),
            "json",
            "gate-logic",
        ],
        help="run a system switched and averaged on identical inputs and compare",
    )


def run(args) -> dict[str, Any]:
    """Run the comparison; returns ``{"system", "comparisons": [...], "files"}``."""
    from cosim.parameters import check_value
    from cosim.studies.comparison import ERROR_DEFINITION, compare

    folder = check_output_dir(args.out) if args.out else None
    params = parse_params(args.param)
    system = system_from_args(args, params)
    init = initial_state(args.init, system)
    freqs = parse_frequencies(args.f_pwm) if args.f_pwm else [system.pwm.frequency]
    if args.u is not None:
        check_value("--u", args.u, 0.0, 1.0)
    t_end = check_value(
        "--t-end", args.t_end, 0.0, math.inf, lower_open=True, upper_open=True, unit="s"
    )
    comps = compare(
        system,
        f_pwm=freqs,
        u=args.u,
        t_span=(0.0, t_end),
        initial_state=init,
        window=args.window,
    )
    out: dict[str, Any] = {
        "system": system.name,
        "error_definition": ERROR_DEFINITION,
        "units": {"relative_error": "1", "relative_rms_error": "1"},
        "comparisons": [c.to_dict() for c in comps],
    }
    if folder is not None:
        out["files"] = _write(folder, system.name, comps, out)
    if not args.json:
        _print_text(system.name, comps)
        if any(not c.info["steady"]["settled"] for c in comps):
            print(_steady_hint(system, args))
    return out


def _write(folder, name: str, comps, out: dict[str, Any]) -> dict[str, str]:
    """Figure and CSV per frequency, the JSON of all (each written whole, or not at all)."""
    folder.mkdir(parents=True, exist_ok=True)
    files: dict[str, str] = {}
    for c in comps:
        stem = f"compare_{name}_{c.f_pwm:g}Hz"
        with atomic_path(folder / f"{stem}.png") as tmp:
            c.plot(tmp)
        c.to_csv(folder / f"{stem}.csv")
        files[f"{c.f_pwm:g}"] = str(folder / f"{stem}.png")
    with atomic_path(folder / f"compare_{name}.json") as tmp:
        tmp.write_text(json.dumps(finite(out), indent=1))
    return files


def _print_text(name: str, comps) -> None:
    """The comparisons as text: relative errors in percent, warnings for transients."""
    from cosim.studies.comparison import ERROR_DEFINITION

    print(ERROR_DEFINITION + " [%]; trajectory errors: averaged − switched, in the unit")
    for c in comps:
        st = c.info["steady"]
        print(
            f"{name} at f_pwm = {c.f_pwm:g} Hz, window {c.window[0]:.6g}..{c.window[1]:.6g} s "
            f"({st['window_periods']:.3g} PWM periods)"
        )
        table = c.table()
        errors = [k for k in table.columns if k.startswith("relative_error")]  # per fidelity
        table[errors] = 100 * table[errors]
        table = table.rename(columns={k: k.replace("relative_", "") + " [%]" for k in errors})
        print(table.to_string(float_format=lambda x: f"{x:.6g}"))
        for n, tr in c.trajectory.items():
            print(
                f"  {n}: RMS error {tr['rms_error']:.4g} {tr['unit']}, "
                f"max {tr['max_error']:.4g} {tr['unit']}"
            )
        for line in c.info["warnings"]:
            print(line)


def _steady_hint(system, args) -> str:
    """Where the steady state is: the averaged model's equilibrium speed, to start from."""
    from cosim.studies.pwm_study import averaged_steady_state

    try:
        av = averaged_steady_state(system, args.u, 0.6, 1e-5, 5)
    except RuntimeError:
        return "the averaged model has no steady speed within 3.6 s either"
    name = av.extra["speed"]
    w = float(av[name][-1])
    return (
        f"note: the window is not at steady state; the averaged model settles at "
        f"{name} = {w:.4g} rad/s: start there (--init {name}={w:.4g}) or run longer (--t-end)"
    )
