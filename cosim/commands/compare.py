"""``cosim compare SYSTEM --f-pwm HZ[,HZ...] --u U``: averaged against switched."""

from __future__ import annotations

import json
import math
from typing import Any

from cosim.commands.common import (
    add_command,
    arg,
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
        "comparisons": [c.to_dict() for c in comps],
    }
    if folder is not None:
        folder.mkdir(parents=True, exist_ok=True)
        files: dict[str, str] = {}
        for c in comps:
            stem = f"compare_{system.name}_{c.f_pwm:g}Hz"
            c.plot(folder / f"{stem}.png")
            c.table().to_csv(folder / f"{stem}.csv")
            files[f"{c.f_pwm:g}"] = str(folder / f"{stem}.png")
        (folder / f"compare_{system.name}.json").write_text(json.dumps(finite(out), indent=1))
        out["files"] = files
    if not args.json:
        print(ERROR_DEFINITION + "; trajectory errors: averaged − switched, in the unit")
        for c in comps:
            print(
                f"{system.name} at f_pwm = {c.f_pwm:g} Hz, window {c.window[0]:.6g}..{c.window[1]:.6g} s"
            )
            print(c.table().to_string(float_format=lambda x: f"{x:.6g}"))
            for n, tr in c.trajectory.items():
                print(
                    f"  {n}: RMS error {tr['rms_error']:.4g} {tr['unit']}, "
                    f"max {tr['max_error']:.4g} {tr['unit']}"
                )
    return out
