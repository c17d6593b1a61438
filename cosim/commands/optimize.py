"""``cosim optimize SYSTEM --scheme ...``: one case of the paper's optimal-reaching study."""

from __future__ import annotations

from typing import Any

from cosim.commands.common import (
    add_command,
    arg,
    build_system,
    parse_params,
    sensitivity_tolerance,
    shared,
)

__all__ = ["register", "run"]

#: `cosim.optimal.cases.SCHEMES`, kept here so that `cosim` starts without importing the
#: optimiser (a test checks the two agree).
SCHEMES = ("dynamic", "regenerative", "hybrid", "fixed", "critical")
VARIANTS = ("test_rig_damper", "strong")
#: `cosim.optimal.cases.FIDELITIES` (the same check as SCHEMES).
FIDELITIES = ("averaged", "cycle")


def register(subparsers) -> None:
    """Add the ``optimize`` parser."""
    case = [
        arg("--scheme", required=True, choices=SCHEMES, help="damping case"),
        arg("--map", default="paper", choices=("paper", "smooth"), help="hybrid u -> duty map"),
        arg("--variant", default=None, choices=VARIANTS, help="maccepa_vd damper variant"),
    ]
    iterations = arg("--max-iterations", type=int, default=300, help="iLQR iterations at most")
    u_max = arg(
        "--u-max",
        type=float,
        default=None,
        help="upper limit of the damper command u [1] (the paper's MACCEPA-VD hybrid "
        "case: 0.8; default: 1)",
    )
    fidelity = arg(
        "--fidelity",
        default="averaged",
        choices=FIDELITIES,
        help="damper model planned on: the paper's ideal-switch averaged one, or 'cycle' "
        "(the switched circuit's exact cycle averages at the one --f-pwm, default the "
        "system's; its --replay then runs cycle and switched at that frequency)",
    )
    add_command(
        subparsers,
        "optimize",
        run,
        [
            shared("system", help="pendulum_ideal_via or maccepa_vd"),
            *case,
            "param",
            iterations,
            u_max,
            fidelity,
            "replay",
            "json",
        ],
        help="iLQR optimal reaching of the paper's evaluation, one damping case",
        description="Optimise the paper's reaching task (pendulum_ideal_via: q* = π/3, "
        "t_f = 1 s; maccepa_vd: q* = π/4, t_f = 2 s) for one damping case and print its "
        "convergence, cost, energies and accuracy.",
    )


def _build(args):
    from cosim.errors import ParameterError

    kw = {}
    if args.variant is not None:
        if args.system != "maccepa_vd":
            raise ParameterError(
                f"--variant = {args.variant!r} applies to maccepa_vd only; got system "
                f"{args.system!r}"
            )
        kw["variant"] = args.variant
    return build_system(args.system, parse_params(args.param), **kw)


def _planned_system(args, system):
    """The system planned on and the replay frequencies [Hz] (None: the default pair).

    A cycle plan is made at one PWM frequency (its tables are the circuit's at that
    frequency): ``--f-pwm`` once, or the system's own.
    """
    from cosim.control import check_frequency
    from cosim.errors import ParameterError

    for f in args.f_pwm or ():
        check_frequency(f, "--f-pwm")
    if args.fidelity != "cycle":
        return system, args.f_pwm
    if args.f_pwm and len(args.f_pwm) > 1:
        raise ParameterError(
            f"--f-pwm given {len(args.f_pwm)} times with --fidelity cycle; accepted: once "
            "(a cycle plan is the circuit's at one PWM frequency)"
        )
    if args.sensitivity:
        raise ParameterError(
            "--sensitivity needs the symbolic damper; accepted: --fidelity averaged"
        )
    if args.f_pwm:
        system = system.with_parameters({"pwm.frequency": float(args.f_pwm[0])})
    return system, (float(system.pwm.frequency),)


def run(args) -> dict[str, Any]:
    """Optimise one case; returns the JSON object (see `cosim.optimal.cases.OptimalCase`)."""
    from cosim.errors import ParameterError
    from cosim.models.paper import ARDUINO_PWM_HZ
    from cosim.optimal.cases import optimize

    if args.max_iterations < 1:
        raise ParameterError(
            f"--max-iterations = {args.max_iterations!r}; accepted: an integer >= 1"
        )
    tol = sensitivity_tolerance(args, args.scheme)
    system, frequencies = _planned_system(args, _build(args))
    case = optimize(
        system,
        scheme=args.scheme,
        control_map=args.map,
        max_iterations=args.max_iterations,
        u_max=args.u_max,
        fidelity=args.fidelity,
    )
    out = case.to_dict()
    if tol is not None:
        from cosim.optimal.sensitivity import eta_range

        sens = eta_range(case, tol)
        out["eta_range"] = sens["eta_range"]
        out["cost_tolerance"] = sens["cost_tolerance"]
        out["sensitivity"] = sens
    if args.replay:
        from cosim.optimal.replay import replay_case

        out["replay"] = replay_case(
            case,
            cycle=args.fidelity == "cycle",
            frequencies=frequencies or (ARDUINO_PWM_HZ, 20e3),
            t_end=args.replay_t_end,
            gate_logic=args.gate_logic,
        )
    if not args.json:
        e = out["energy"]
        ttt = out["time_to_target"]
        print(
            f"{out['system']} {out['scheme']} ({out['map']} map, "
            + (
                f"cycle model at {out['f_pwm']:g} Hz): "
                if out["fidelity"] == "cycle"
                else "averaged model): "
            )
            + f"{'converged' if out['converged'] else 'NOT converged'} after "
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
                + (f" — DEPARTS from the plan: {row['departure']}" if row["replay_departs"] else "")
            )
    return out
