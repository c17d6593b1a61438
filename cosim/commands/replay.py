"""``cosim replay``: recorded experiments through the model, with the baseline's errors."""

from __future__ import annotations

from typing import Any

from cosim.commands.common import add_command, arg, check_output_dir, parse_params

__all__ = ["register", "run"]


def register(subparsers) -> None:
    """Add the ``replay`` parser."""
    out = arg("--out", default=None, help="folder for overlay figures (none if omitted)")
    jobs = arg(
        "--jobs", type=int, default=1, help="worker processes running experiments side by side"
    )
    add_command(
        subparsers,
        "replay",
        run,
        ["dataset", "data-fidelity", "param", out, jobs, "json"],
        help="replay recorded experiments: per-signal RMS, max and final error of the model "
        "and of a first-order-lag baseline",
    )


def run(args) -> dict[str, Any]:
    """Replay; returns ``{"experiments", "model", "baseline", "baseline_tau", ...}``."""
    from cosim.calibration import replay, run_pool
    from cosim.experiments import load
    from cosim.parameters import check_value

    check_value("--jobs", args.jobs, 1, 256)
    folder = check_output_dir(args.out) if args.out else None
    params = parse_params(args.param)
    data = load(args.dataset)
    pool = run_pool(args.jobs)
    try:
        rep = replay(data, params, fidelity=args.fidelity, pool=pool)
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    out = rep.to_dict()
    if args.out:
        out["figures"] = rep.plot(folder)
    if not args.json:
        print(rep.table())
        for f in out.get("figures", []):
            print(f"figure: {f}")
    return out
