"""``cosim optimize SYSTEM --scheme ...``: one case of the paper's optimal-reaching study."""

from __future__ import annotations

from typing import Any

__all__ = ["register", "run"]

SCHEMES = ("dynamic", "regenerative", "hybrid", "fixed", "critical")
VARIANTS = ("test_rig_damper", "strong")


def register(subparsers) -> None:
    """Add the ``optimize`` parser."""
    p = subparsers.add_parser(
        "optimize",
        help="iLQR optimal reaching of the paper's evaluation, one damping case",
        description="Optimise the paper's reaching task (pendulum_ideal_via: q* = π/3, "
        "t_f = 1 s; maccepa_vd: q* = π/4, t_f = 2 s) for one damping case and print its "
        "convergence, cost, energies and accuracy.",
    )
    p.add_argument("system", help="pendulum_ideal_via or maccepa_vd")
    p.add_argument("--scheme", required=True, choices=SCHEMES)
    p.add_argument(
        "--map", default="paper", choices=("paper", "smooth"), help="hybrid u -> duty map"
    )
    p.add_argument("--variant", default=None, choices=VARIANTS, help="maccepa_vd damper variant")
    p.add_argument("--param", action="append", metavar="NAME=VALUE")
    p.add_argument("--max-iterations", type=int, default=300)
    p.add_argument(
        "--u-max",
        type=float,
        default=None,
        help="upper limit of the damper command u (the paper's MACCEPA-VD hybrid case: 0.8)",
    )
    add_replay_arguments(p)
    p.add_argument("--json", action="store_true")
    p.add_argument(
        "--sensitivity",
        action="store_true",
        help="also the η range over plans within --cost-tolerance of the optimum (CasADi/IPOPT)",
    )
    p.add_argument(
        "--cost-tolerance",
        type=float,
        default=None,
        help="relative cost tolerance of --sensitivity [1] (default 0.001)",
    )
    p.set_defaults(func=run)


def add_replay_arguments(p) -> None:
    """``--replay``, ``--replay-t-end`` and ``--f-pwm``: shared with `cosim reproduce`."""
    p.add_argument(
        "--replay",
        action="store_true",
        help="also replay through the averaged and switched engines",
    )
    p.add_argument(
        "--replay-t-end", type=float, default=None, help="end of the switched replays [s]"
    )
    p.add_argument(
        "--f-pwm",
        type=float,
        action="append",
        default=None,
        help="switched replay PWM frequency [Hz] (repeatable; default 490.2 and 20000)",
    )
    from cosim.cli import add_gate_logic_argument

    add_gate_logic_argument(p)


def sensitivity_tolerance(args, scheme: str | None = None) -> float | None:
    """The checked ``--cost-tolerance`` of ``--sensitivity`` (None without it); shared
    with `cosim reproduce`."""
    from cosim.errors import ParameterError
    from cosim.optimal.sensitivity import DEFAULT_TOLERANCE

    if args.cost_tolerance is not None and not args.sensitivity:
        raise ParameterError("--cost-tolerance applies with --sensitivity only")
    if not args.sensitivity:
        return None
    if scheme is not None and scheme not in ("dynamic", "regenerative", "hybrid"):
        raise ParameterError(
            f"--sensitivity with --scheme {scheme}: its commands are prescribed; "
            "accepted: dynamic, regenerative, hybrid"
        )
    tol = DEFAULT_TOLERANCE if args.cost_tolerance is None else args.cost_tolerance
    if not 0.0 < tol < 1.0:
        raise ParameterError(f"--cost-tolerance = {tol!r}; accepted: 0 < tolerance < 1")
    return tol


def _build(args):
    from cosim.cli import _parse_params
    from cosim.errors import ParameterError
    from cosim.models import get_system

    kw = {}
    if args.variant is not None:
        if args.system != "maccepa_vd":
            raise ParameterError(
                f"--variant = {args.variant!r} applies to maccepa_vd only; got system "
                f"{args.system!r}"
            )
        kw["variant"] = args.variant
    system = get_system(args.system, **kw)
    params = _parse_params(args.param)
    return system.with_parameters(params) if params else system


def run(args) -> dict[str, Any]:
    """Optimise one case; returns the JSON object (see `cosim.optimal.cases.OptimalCase`)."""
    from cosim.errors import ParameterError
    from cosim.optimal.cases import optimize

    if args.max_iterations < 1:
        raise ParameterError(
            f"--max-iterations = {args.max_iterations!r}; accepted: an integer >= 1"
        )
    tol = sensitivity_tolerance(args, args.scheme)
    system = _build(args)
    case = optimize(
        system,
        scheme=args.scheme,
        control_map=args.map,
        max_iterations=args.max_iterations,
        u_max=args.u_max,
    )
    out = case.to_dict()
    if tol is not None:
        from cosim.optimal.sensitivity import eta_range

        sens = eta_range(case, tol)
        out["eta_range"] = sens["eta_range"]
        out["cost_tolerance"] = sens["cost_tolerance"]
        out["sensitivity"] = sens
    if args.replay:
        from cosim.optimal.reproduce import replay_case

        out["replay"] = replay_case(
            case,
            frequencies=args.f_pwm or (490.2, 20e3),
            t_end=args.replay_t_end,
            gate_logic=args.gate_logic,
        )
    if not args.json:
        e = out["energy"]
        ttt = out["time_to_target"]
        print(
            f"{out['system']} {out['scheme']} ({out['map']} map): "
            f"{'converged' if out['converged'] else 'NOT converged'} after "
            f"{out['iterations']} iterations ({out['reason']}), J = {out['cost']:.6g}"
        )
        print(
            f"E = {e['E']:.6g} J, E_rege = {e['E_rege']:.6g} J, E_net = {e['E_net']:.6g} J, "
            f"eta = {100 * e['eta']:.1f} % (bound {100 * out['eta_bound']:.1f} %)"
        )
        print(
            f"overshoot = {out['overshoot']:.4g} rad, time to 2 % = "
            f"{'never' if ttt is None else f'{ttt:.3f} s'}, final error = "
            f"{out['final_error']:.3g} rad"
        )
        if "eta_range" in out:
            s = out["sensitivity"]
            lo, hi = out["eta_range"]
            print(
                f"eta over plans with J <= (1 + {s['cost_tolerance']:g}) J*: "
                f"{100 * lo:.1f} % to {100 * hi:.1f} %"
                + ("" if s["verified"] else " (NOT verified: a plan breaks the cost bound)")
                + f"; IPOPT's optimum J = {s['ipopt_cost']:.6g} ({s['ipopt_status']})"
            )
        for row in out.get("replay", []):
            print(
                f"replay {row['fidelity']} {row['f_pwm']:g} Hz to {row['t_end']:g} s: "
                f"E_rege = {row['E_rege']:.6g} J, eta = {100 * row['eta']:.1f} %, "
                f"max |Δq| = {row['max_q_deviation']:.3g} rad"
            )
    return out
