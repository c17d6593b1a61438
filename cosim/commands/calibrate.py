"""``cosim calibrate``: fit named parameters to recorded experiments."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from cosim.commands.common import (
    add_command,
    arg,
    check_output_file,
    names,
    options_of,
    parse_params,
    several,
)

__all__ = ["register", "run"]


def register(subparsers) -> None:
    """Add the ``calibrate`` parser."""
    fit = several(
        "--fit",
        kind="names",
        required=True,
        metavar="NAME",
        help="parameters to fit (system parameters, or sensor.<signal>.<field>)",
    )
    holdout = arg(
        "--holdout", type=float, default=0.0, help="fraction of experiments kept out of the fit"
    )
    seed = arg("--seed", type=int, default=0, help="seed of the hold-out split")
    model_file = arg(
        "--model-file",
        default=None,
        help="where to write the fitted model (default: DATASET/fitted.toml)",
    )
    start = several(
        "--start",
        kind="pairs",
        metavar="NAME=VALUE[unit]",
        help="start value of a fitted name (default: the model's); a bare number is SI",
    )
    starts = arg("--starts", type=int, default=1, help="starts of the search (the best is kept)")
    max_nfev = arg("--max-nfev", type=int, default=None, help="most model evaluations per start")
    jobs = arg(
        "--jobs", type=int, default=1, help="worker processes running experiments side by side"
    )
    report = arg(
        "--report",
        action="store_true",
        help="print the correlation of the fitted parameters and flag pairs the data "
        "cannot separate",
    )
    add_command(
        subparsers,
        "calibrate",
        run,
        [
            "dataset",
            fit,
            holdout,
            seed,
            "data-fidelity",
            model_file,
            start,
            starts,
            max_nfev,
            jobs,
            report,
            "json",
        ],
        help="fit parameters to recorded experiments (least squares, 95 %% intervals, "
        "held-out error) and write the fitted model file",
    )


def run(args) -> dict[str, Any]:
    """Fit; returns ``{"fitted", "train", "holdout", "baseline", "model_file", ...}``.

    A fit that is not to be trusted (``"converged": false``, with its ``"reason"``)
    sets the exit status 1 (`EXIT_NOT_CONVERGED`).
    """
    from cosim.calibration import calibrate
    from cosim.experiments import load
    from cosim.parameters import check_value

    fit = names(args.fit, "--fit")
    check_value("--starts", args.starts, 1)
    check_value("--jobs", args.jobs, 1, 256)
    if args.max_nfev is not None:
        check_value("--max-nfev", args.max_nfev, 1)
    start = parse_params(args.start, "--start")
    data = load(args.dataset)
    target = Path(args.model_file) if args.model_file else data.path / "fitted.toml"
    check_output_file(target, "--model-file")
    cal = calibrate(
        data,
        fit,
        model_file=target,
        start=start,
        **options_of(args, "holdout", "seed", "fidelity", "starts", "max_nfev", "jobs"),
    )
    out = cal.to_dict()
    if not out["converged"]:
        args.exit_status = EXIT_NOT_CONVERGED
    if not args.json:
        print_summary(out, args.report)
    return out


#: Exit status of a fit that is not to be trusted (bad input exits 2).
EXIT_NOT_CONVERGED = 1


def print_summary(out: dict[str, Any], report: bool) -> None:
    """The fitted values, errors, verdict and (``report``) the correlation matrix."""
    for n, f in out["fitted"].items():
        note = f" [{f['note']}]" if f["note"] else ""
        print(f"{n} = {f['value']:.6g} ± {f['ci95']:.3g} (95 %){note}")
    for key in ("train", "holdout", "baseline"):
        if out[key]:
            print(f"{key:>8} rms: " + ", ".join(f"{s} {v:.4g}" for s, v in out[key].items()))
    for exp, c in out["clipped"].items():
        print(f"NOTE: {exp}: commands clipped to their declared range: {c}")
    if not out["converged"]:
        print(f"WARNING: not converged: {out['reason']}")
    if report:
        corr = out["correlation"]
        short = [f"p{i}" for i in range(len(corr["names"]))]
        print("correlation of the fitted parameters:")
        for s, n in zip(short, corr["names"], strict=True):
            print(f"  {s} = {n}")
        print("      " + " ".join(f"{s:>6}" for s in short))
        for s, row in zip(short, corr["matrix"], strict=True):
            print(f"{s:>6} " + " ".join(f"{v:6.2f}" for v in row))
        for a, b, r in corr["flagged"]:
            print(f"NOT SEPARATED: {a} and {b} (correlation {r:+.3f})")
        if not corr["flagged"]:
            print("no pair correlates beyond 0.95")
    print(f"model file: {out['model_file']}")
