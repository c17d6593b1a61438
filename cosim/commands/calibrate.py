"""``cosim calibrate``: fit named parameters to recorded experiments."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from cosim.commands.common import check_output_file

__all__ = ["register", "run"]


def register(subparsers) -> None:
    """Add the ``calibrate`` parser."""
    p = subparsers.add_parser(
        "calibrate",
        help="fit parameters to recorded experiments (least squares, 95 %% intervals, "
        "held-out error) and write the fitted model file",
    )
    p.add_argument("dataset", help="experiment folder, or a folder of experiment folders")
    p.add_argument(
        "--fit",
        required=True,
        metavar="NAME[,NAME...]",
        help="parameters to fit (system parameters, or sensor.<signal>.<field>)",
    )
    p.add_argument(
        "--holdout", type=float, default=0.0, help="fraction of experiments kept out of the fit"
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the hold-out split")
    p.add_argument("--fidelity", default="averaged", choices=["averaged", "switched"])
    p.add_argument(
        "--model-file",
        default=None,
        help="where to write the fitted model (default: DATASET/fitted.toml)",
    )
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)


def run(args) -> dict[str, Any]:
    """Fit; returns ``{"fitted", "train", "holdout", "baseline", "model_file", ...}``."""
    from cosim.calibration import calibrate
    from cosim.experiments import load

    names = [n.strip() for n in args.fit.split(",") if n.strip()]
    data = load(args.dataset)
    target = Path(args.model_file) if args.model_file else data.path / "fitted.toml"
    check_output_file(target, "--model-file")
    cal = calibrate(
        data,
        names,
        holdout=args.holdout,
        seed=args.seed,
        fidelity=args.fidelity,
        model_file=target,
    )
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
