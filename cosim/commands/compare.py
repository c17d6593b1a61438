"""``cosim compare SYSTEM --f-pwm HZ[,HZ...] --u U``: averaged against switched."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

__all__ = ["register", "run", "parse_frequencies"]


def parse_frequencies(text: str, option: str = "--f-pwm") -> list[float]:
    """``"490.2,20000"`` (or any `cosim.studies.grid` axis form) -> frequencies [Hz] > 0."""
    from cosim.parameters import check_value
    from cosim.studies.grid import parse_axis

    values = parse_axis(option, text)
    return [
        check_value(option, f, 0.0, math.inf, lower_open=True, upper_open=True, unit="Hz")
        for f in values
    ]


def register(subparsers) -> None:
    """Add the ``compare`` parser."""
    p = subparsers.add_parser(
        "compare", help="run a system switched and averaged on identical inputs and compare"
    )
    p.add_argument("system")
    p.add_argument(
        "--f-pwm",
        default=None,
        metavar="HZ[,HZ...]",
        help="PWM frequencies [Hz] (default: the system's)",
    )
    p.add_argument("--u", type=float, default=None, help="damper command in [0, 1]")
    p.add_argument("--t-end", type=float, default=0.02, help="end time [s] (default 0.02)")
    p.add_argument("--param", action="append", metavar="NAME=VALUE")
    p.add_argument(
        "--init",
        action="append",
        metavar="STATE=VALUE",
        help="initial state [SI], e.g. shaft.speed=18 (the same for both runs)",
    )
    p.add_argument("--window", type=float, default=0.2, help="final fraction for averages [1]")
    p.add_argument("--out", default=None, help="folder for the figures, CSV and JSON")
    p.add_argument("--json", action="store_true")
    from cosim.cli import add_gate_logic_argument

    add_gate_logic_argument(p)
    p.set_defaults(func=run)


def run(args) -> dict[str, Any]:
    """Run the comparison; returns ``{"system", "comparisons": [...], "files"}``."""
    from cosim.cli import _finite, _parse_params, _system
    from cosim.comparison import compare
    from cosim.parameters import check_value

    params = _parse_params(args.param)
    init = _parse_params(args.init) if args.init else None
    system = _system(args.system, params, args.gate_logic)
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
    out: dict[str, Any] = {"system": system.name, "comparisons": [c.to_dict() for c in comps]}
    if args.out:
        folder = Path(args.out)
        folder.mkdir(parents=True, exist_ok=True)
        files: dict[str, str] = {}
        for c in comps:
            stem = f"compare_{system.name}_{c.f_pwm:g}Hz"
            c.plot(folder / f"{stem}.png")
            c.table().to_csv(folder / f"{stem}.csv")
            files[f"{c.f_pwm:g}"] = str(folder / f"{stem}.png")
        (folder / f"compare_{system.name}.json").write_text(json.dumps(_finite(out), indent=1))
        out["files"] = files
    if not args.json:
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
