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
    add_command(
        subparsers,
        "calibrate",
        run,
        ["dataset", fit, holdout, seed, "data-fidelity", model_file, "json"],
        help="fit parameters to recorded experiments (least squares, 95 %% intervals, "
        "held-out error) and write the fitted model file",
    )


def run(args) -> dict[str, Any]:
    """Fit; returns ``{"fitted", "train", "holdout", "baseline", "model_file", ...}``."""
    from cosim.calibration import calibrate
    from cosim.experiments import load

    fit = names(args.fit, "--fit")
    data = load(args.dataset)
    target = Path(args.model_file) if args.model_file else data.path / "fitted.toml"
    check_output_file(target, "--model-file")
    cal = calibrate(data, fit, model_file=target, **options_of(args, "holdout", "seed", "fidelity"))
    out = cal.to_dict()
    if not args.json:
        for n, f in out["fitted"].items():
            print(f"{n} = {f['value']:.6g} ± {f['ci95']:.3g} (95 %)")
        for key in ("train", "holdout", "baseline"):
            if out[key]:
                print(f"{key:>8} rms: " + ", ".join(f"{s} {v:.4g}" for s, v in out[key].items()))
        if not out["converged"]:
            print(f"WARNING: the fit did not converge: {out['message']}")
        print(f"model file: {out['model_file']}")
    return out
