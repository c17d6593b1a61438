"""η as a range: the recovery of the plans whose cost is within a tolerance of the optimum.

The hybrid reaching problem is ill-conditioned in η: plans whose cost differs by 0.1 %
recover very different shares of the work. One η figure is then not a result; the
range over the near-optimal plans is. Here it is found by constrained optimisation,

    max / min  η = E_rege / E   subject to   J ≤ J* + tol |J*|,  the plan's dynamics,
                                             the command bounds,

transcribed by multiple shooting with the iLQR problem's own RK4 step (the energies
integrated by the same RK4 stages) and solved with CasADi's IPOPT. The same
transcription minimising J gives an independent check of the iLQR optimum ``J*``. Each
plan found is re-evaluated by the iLQR problem's rollout (cost) and by the dense
DOP853 integration of `cosim.optimal.cases` (η), and the reported values are those; a
plan whose re-evaluated cost breaks the bound is marked (``verified = False``).

CasADi is an optional dependency (``pip install casadi``), imported on first use.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import sympy as sp

from cosim.errors import ParameterError

__all__ = ["eta_range", "DEFAULT_TOLERANCE", "to_casadi"]

#: Relative cost tolerance of the near-optimal family [1].
DEFAULT_TOLERANCE = 1e-3


def to_casadi(expr: sp.Expr, env: dict[sp.Symbol, Any], smoothing: float = 0.0):
    """A sympy expression as a CasADi one, symbols replaced from ``env``.

    Handles the operations of the mechanisms and the averaged damper: arithmetic, powers,
    the elementary functions, ``Abs``, ``Min``/``Max``, ``Piecewise`` and relations.

    Parameters
    ----------
    smoothing : float
        If > 0, a two-piece ``Piecewise((a, x <= c), (b, True))`` becomes
        ``a + (b - a) S(x - c)`` with the smooth step ``S(s) = (1 + s / sqrt(s² + ε²)) / 2``,
        ``ε = smoothing`` (in the units of ``x``): for pieces that meet at ``c`` (the
        hybrid duty map) it departs from the kinked function by O(ε), and gives IPOPT
        a twice-differentiable problem.
    """
    import casadi as ca

    funcs = {
        sp.sin: ca.sin,
        sp.cos: ca.cos,
        sp.tan: ca.tan,
        sp.exp: ca.exp,
        sp.log: ca.log,
        sp.tanh: ca.tanh,
        sp.Abs: ca.fabs,
        sp.sign: ca.sign,
        sp.atan2: ca.atan2,
    }

    def go(e):
        if e in env:
            return env[e]
        if e.is_Number:
            return float(e)
        if e is sp.true:
            return 1.0
        if e is sp.false:
            return 0.0
        if isinstance(e, sp.Piecewise) and smoothing > 0 and len(e.args) == 2:
            (a, cond), (b, last) = e.args
            if last is sp.true and isinstance(cond, sp.LessThan | sp.StrictLessThan):
                x = go(cond.lhs) - go(cond.rhs)
                step = 0.5 * (1.0 - x / ca.sqrt(x * x + smoothing**2))  # 1 where x < 0
                return go(b) + (go(a) - go(b)) * step
        if isinstance(e, sp.Piecewise):
            out = None
            for value, cond in reversed(e.args):
                v = go(value)
                out = v if out is None or cond is sp.true else ca.if_else(go(cond), v, out)
            return out
        args = [go(a) for a in e.args]
        if e.is_Add:
            return sum(args[1:], args[0])
        if e.is_Mul:
            out = args[0]
            for a in args[1:]:
                out = out * a
            return out
        if e.is_Pow:
            return args[0] ** args[1]
        if e.func in funcs:
            return funcs[e.func](*args)
        if isinstance(e, sp.Min | sp.Max):
            f = ca.fmin if isinstance(e, sp.Min) else ca.fmax
            out = args[0]
            for a in args[1:]:
                out = f(out, a)
            return out
        rel = {
            sp.LessThan: "<=",
            sp.StrictLessThan: "<",
            sp.GreaterThan: ">=",
            sp.StrictGreaterThan: ">",
        }
        if e.func in rel:
            a, b = args
            return {"<=": a <= b, "<": a < b, ">=": a >= b, ">": a > b}[rel[e.func]]
        raise ParameterError(f"expression {e.func.__name__} cannot be transcribed to CasADi")

    return go(sp.sympify(expr))


def _transcribe(case, smoothing: float = 0.0):
    """The case's problem, its CasADi functions and the multiple-shooting NLP pieces."""
    import casadi as ca

    from cosim.optimal.cases import damper_scheme_of
    from cosim.optimal.plan_model import model_of
    from cosim.optimal.plan_problem import PlanProblem

    if not case.optimised:
        raise ParameterError(
            f"scheme {case.scheme!r} has prescribed commands; --sensitivity applies to the "
            "optimised schemes (dynamic, regenerative, hybrid)"
        )
    model = model_of(case.system, damper_scheme_of(case.scheme, case.control_map), case.task)
    problem = PlanProblem(model, case.task, case.scheme)
    if problem.feedback:
        raise ParameterError(f"scheme {case.scheme!r}: feedback commands are not transcribed")
    ex = model.expressions
    xs, vs = ca.SX.sym("x", model.n), ca.SX.sym("v", problem.nv)
    env = {s: xs[i] for i, s in enumerate(ex["x"])}
    env.update({s: vs[i] for i, s in enumerate(ex["v"])})
    rhs = ca.vertcat(*[to_casadi(e, env, smoothing) for e in ex["rhs"]])
    powers = ca.vertcat(
        to_casadi(ex["actuator"], env, smoothing), to_casadi(ex["p_rege"], env, smoothing)
    )
    density = to_casadi(ex["density"], env, smoothing)
    F = ca.Function("F", [xs, vs], [ca.vertcat(rhs, powers)])
    L = ca.Function("L", [xs, vs], [density])
    h = problem.dt
    y = ca.SX.sym("y", model.n + 2)
    k1 = F(y[: model.n], vs)
    k2 = F(y[: model.n] + 0.5 * h * k1[: model.n], vs)
    k3 = F(y[: model.n] + 0.5 * h * k2[: model.n], vs)
    k4 = F(y[: model.n] + h * k3[: model.n], vs)
    step = ca.Function("step", [y, vs], [y + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)])
    return model, problem, step, L


def _nlp(case, model, problem, step, L):
    """Decision vector, constraints, cost J, energies and bounds of the transcription."""
    import casadi as ca

    N, n, m = case.task.steps, model.n, problem.m
    Y = ca.MX.sym("Y", n + 2, N + 1)  # states and the energies E, E_rege [J]
    Z = ca.MX.sym("Z", m, N)
    x0 = np.array([float(case.system.mechanism.initial.get(s, 0.0)) for s in model.states])
    base = ca.DM(problem.base)
    g, J = [Y[:, 0] - ca.DM(np.concatenate([x0, [0.0, 0.0]]))], 0
    for k in range(N):
        v = base
        for j, i in enumerate(problem.controls):
            v = ca.vertcat(v[:i], Z[j, k], v[i + 1 :])
        g.append(Y[:, k + 1] - step(Y[:, k], v))
        J = J + problem.dt * L(Y[:n, k], v)
    J = J + problem.dt * model.w1 * (Y[model.q_index, N] - model.target) ** 2
    w = ca.vertcat(ca.vec(Y), ca.vec(Z))
    lbw = np.concatenate([np.full((n + 2) * (N + 1), -np.inf), np.tile(problem.lower, N)])
    ubw = np.concatenate([np.full((n + 2) * (N + 1), np.inf), np.tile(problem.upper, N)])
    # The start: the iLQR plan with its energies from the same RK4 step.
    Z0 = np.array([case.commands[model.input_names[i]] for i in problem.controls])
    Y0 = np.zeros((n + 2, N + 1))
    Y0[:, 0] = np.concatenate([x0, [0.0, 0.0]])
    for k in range(N):
        v = problem.base.copy()
        v[problem.controls] = Z0[:, k]
        Y0[:, k + 1] = np.asarray(step(Y0[:, k], v)).ravel()
    w0 = np.concatenate([Y0.ravel(order="F"), Z0.ravel(order="F")])
    E, E_rege = Y[n, N], Y[n + 1, N]
    return w, ca.vertcat(*g), J, E, E_rege, (lbw, ubw, w0), (N, n, m)


def eta_range(
    case,
    tolerance: float = DEFAULT_TOLERANCE,
    *,
    max_iterations: int = 3000,
    smoothing: float = 1e-4,
) -> dict[str, Any]:
    """The η range over plans whose cost is within ``tolerance`` of the optimum.

    Parameters
    ----------
    case : OptimalCase
        An optimised case of `cosim.optimal.cases.optimize` (its cost is ``J*``).
    tolerance : float
        Relative cost tolerance, in (0, 1) [1].
    max_iterations : int
        IPOPT iteration limit per solve.
    smoothing : float
        Width of the smoothed kink of the hybrid duty map in ``u`` [1] (see
        `to_casadi`); IPOPT solves the smoothed problem, within 5 % of the tolerance
        inside the bound, and every plan is re-evaluated on the exact one.

    Returns
    -------
    dict
        ``eta_range`` ``[lo, hi]`` [1], ``cost_tolerance`` [1], ``cost_optimum`` (J*),
        ``ipopt_cost`` (IPOPT's minimum of the same problem, the independent check),
        ``plans`` (per bound: cost, η, IPOPT status, ``verified``), ``verified`` (all
        plans keep the bound on re-evaluation), ``wall_time`` [s].
    """
    if not (isinstance(tolerance, float | int) and 0.0 < tolerance < 1.0):
        raise ParameterError(f"tolerance = {tolerance!r}; accepted: 0 < tolerance < 1")
    try:
        import casadi as ca
    except ImportError:  # pragma: no cover - optional dependency
        raise ParameterError(
            "--sensitivity needs CasADi: pip install casadi (the 'optimal' extra)"
        ) from None
    from cosim.optimal.cases import integrate_plan

    start = time.perf_counter()
    model, problem, step, L = _transcribe(case, smoothing)
    w, g, J, E, E_rege, (lbw, ubw, w0), (N, n, m) = _nlp(case, model, problem, step, L)
    opts = {
        "ipopt.print_level": 0,
        "ipopt.sb": "yes",  # no banner on stdout (it would break --json)
        "print_time": False,
        "ipopt.max_iter": int(max_iterations),
        "ipopt.tol": 1e-10,
    }
    ng = int(g.shape[0])
    j_star = float(case.cost)
    bound = j_star + tolerance * abs(j_star)

    def solve(objective, extra=None, w_start=w0):
        gg = g if extra is None else ca.vertcat(g, extra)
        solver = ca.nlpsol("s", "ipopt", {"x": w, "f": objective, "g": gg}, opts)
        lbg = np.zeros(int(gg.shape[0]))
        ubg = np.zeros(int(gg.shape[0]))
        if extra is not None:  # a margin for the smoothing, checked on re-evaluation
            lbg[ng:], ubg[ng:] = -np.inf, bound - 0.05 * tolerance * abs(j_star)
        sol = solver(x0=w_start, lbx=lbw, ubx=ubw, lbg=lbg, ubg=ubg)
        return np.asarray(sol["x"]).ravel(), solver.stats()["return_status"]

    def check(wv, status):
        Z = wv[(n + 2) * (N + 1) :].reshape((m, N), order="F").T
        x0 = wv[:n]
        xr, V, cost = problem.rollout(x0, Z)
        dense = integrate_plan(problem, xr, V)
        e, er = float(dense["E"][-1]), float(dense["E_rege"][-1])
        return {
            "cost": float(cost),
            "eta": er / e if e else 0.0,
            "status": status,
            "verified": bool(cost <= bound + 1e-9 * abs(j_star)),
        }, wv

    best, st = solve(J)
    ipopt_opt, w_best = check(best, st)
    plans = {}
    for label, sign in (("min", 1.0), ("max", -1.0)):
        wv, st = solve(sign * E_rege / E, J, w0)
        plans[label], _ = check(wv, st)
    etas = [plans["min"]["eta"], plans["max"]["eta"], float(case.metrics["eta"])]
    return {
        "eta_range": [min(etas), max(etas)],
        "cost_tolerance": float(tolerance),
        "cost_optimum": j_star,
        "cost_bound": bound,
        "ipopt_cost": ipopt_opt["cost"],
        "ipopt_eta": ipopt_opt["eta"],
        "ipopt_status": ipopt_opt["status"],
        "plans": plans,
        "verified": all(p["verified"] for p in plans.values()),
        "wall_time": time.perf_counter() - start,
    }
