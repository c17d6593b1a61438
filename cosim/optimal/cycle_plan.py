"""The optimiser's damper on the cycle fidelity: the switched circuit's exact cycle averages.

`cosim.optimal.cases` plans on the paper's ideal-switch averaged damper (``−d(u) q̇`` and
its ``P_rege``). With ``fidelity="cycle"`` the damper is the same `CycleModel` that
``cosim.simulate(..., fidelity="cycle")`` integrates (`cosim.engines.cycle`): the mean
motor current ``ī(q̇, u)`` drives the shaft through the compiled mechanism (torque =
torque_per_amp · ī), and the regenerated power ``P_rege(q̇, u)`` of the cost and of η is
the sum of the cycle-mean powers of the storage's delivered branches
(`cosim.ledger.delivered_branches`, as the ledger counts them). Nothing of the circuit is
written again here.

Derivatives come in closed form from the tables' own Hermite cubics
(`cosim.engines.cycle_table.cell_weights`, the basis differentiated once or twice): the
interpolant is C¹, so the first derivatives are exact derivatives of what the engine
integrates, with no step size to choose, and cost one more contraction of the same
nodes. Differencing the interpolant would cost two table reads per direction and carry
a truncation error that jumps where a difference straddles a node. Where the interpolant
is constant — an isolated command node (a duty of exactly 0 or 1, or the duty map's
kink, whose value the modulator realises exactly) or outside the speed range at the
zero-speed node — the derivatives are those of the nearest smooth cell's cubic at its
end: a one-sided slope, which lets a box-constrained step leave a bound that the
constant piece would hide. The second derivatives (the cost's Hessian in speed and
command) are the cubic's, piecewise linear and discontinuous at nodes; iLQR uses them
only to shape its steps.
"""

from __future__ import annotations

import numpy as np
import sympy as sp

from cosim.engines.cycle_table import Axis, CycleTable, cell_weights, hermite_weights
from cosim.errors import ParameterError
from cosim.system import System

__all__ = ["CycleDamper", "derivative_weights"]


def _smooth_cells(axis: Axis) -> np.ndarray:
    n = len(axis.nodes)
    return np.array(
        [c for c in range(n - 1) if not (axis.is_isolated(c) or axis.is_isolated(c + 1))],
        dtype=int,
    )


def derivative_weights(axis: Axis, x: float, order: int) -> tuple[np.ndarray, np.ndarray]:
    """Node indices and weights of the ``order``-th derivative (1 or 2) at ``x``.

    The cell holding ``x`` if it is smooth; else the nearest smooth cell, at ``x``
    clamped into it (the one-sided slope next to an isolated node or an axis end).
    """
    nodes = axis.nodes
    if len(nodes) == 1:
        return np.zeros(1, dtype=int), np.zeros(1)
    smooth = _smooth_cells(axis)
    if not len(smooth):
        return np.zeros(1, dtype=int), np.zeros(1)
    xc = min(max(x, float(nodes[0])), float(nodes[-1]))
    lo, hi = nodes[smooth], nodes[smooth + 1]
    inside = np.flatnonzero((lo <= xc) & (xc <= hi))
    if len(inside):
        cell = int(smooth[inside[0]])
    else:
        cell = int(smooth[np.argmin(np.maximum(lo - xc, xc - hi))])
    xc = min(max(xc, float(nodes[cell])), float(nodes[cell + 1]))
    return cell_weights(axis, cell, xc, order)


class CycleDamper:
    """Mean damper current [A] and regenerated power [W] of a system's `CycleModel`, with
    their derivatives in shaft speed and command.

    Parameters
    ----------
    system : System
        The system as planned (damper scheme and PWM frequency set); one damper motor,
        no capacitor state in its circuit (the tables are then functions of speed and
        command only).
    """

    def __init__(self, system: System) -> None:
        from cosim.engines.cycle import cycle_model
        from cosim.ledger import delivered_branches

        self.model = cycle_model(system)
        cs = self.model.cs
        if self.model.caps:
            raise ParameterError(
                f"{system.name}: fidelity = 'cycle' plans need a damper circuit without "
                "capacitor states (its tables then depend on speed and command only); "
                "accepted: a voltage-source storage"
            )
        if len(cs.couplings) != 1:
            raise ParameterError(
                f"{system.name}: {len(cs.couplings)} motors; accepted: the damper motor only"
            )
        coupling = cs.couplings[0]
        L = self.model.layout
        W = np.zeros((2, L["ripple"].stop))
        W[0, L["X"].start + coupling.state_index] = 1.0
        branches = cs.circuit.circuit.branches
        for k in delivered_branches(branches, system.damper.storage):
            W[1, L["p"].start + k] = 1.0
        self.W = W
        self.torque_per_amp = float(coupling.torque_per_amp)
        self._reduced: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def _values(self, tab: CycleTable) -> np.ndarray:
        """``(n_speed, n_u, 2)``: the current and P_rege at the table's nodes."""
        hit = self._reduced.get(id(tab))
        if hit is None or hit[0] is not tab.values:
            hit = self._reduced[id(tab)] = (tab.values, tab.values @ self.W.T)
        return hit[1]

    def _read(self, speed: float, u: float):
        sign = 1 if speed >= 0 else -1
        tab = self.model.table(sign, speed)
        u_eff = self.model.effective_command(float(u), sign)[0]
        return tab, self._values(tab), u_eff

    def value(self, speed: float, u: float) -> np.ndarray:
        """``(ī, P_rege)`` at shaft speed [rad/s] and command [1]: the engine's reading."""
        tab, V, u_eff = self._read(speed, u)
        ia, wa = hermite_weights(tab.axes[0], float(speed))
        iu, wu = hermite_weights(tab.axes[1], u_eff)
        return np.einsum("a,b,abk->k", wa, wu, V[np.ix_(ia, iu)])

    def expansion(self, speed: float, u: float):
        """Values ``(2,)``, gradients ``(2, 2)`` and Hessians ``(2, 2, 2)`` of ``(ī, P_rege)``
        in ``(speed, u)``.

        The command enters as the modulator realises it (`CycleModel.effective_command`;
        the identity without duty rounding); its derivative is taken as 1.
        """
        tab, V, u_eff = self._read(speed, u)
        sa, ua = tab.axes
        w_speed = [hermite_weights(sa, float(speed))] + [
            derivative_weights(sa, float(speed), k) for k in (1, 2)
        ]
        w_u = [hermite_weights(ua, u_eff)] + [derivative_weights(ua, u_eff, k) for k in (1, 2)]

        def contract(a: int, b: int) -> np.ndarray:
            (ia, wa), (iu, wu) = w_speed[a], w_u[b]
            return np.einsum("a,b,abk->k", wa, wu, V[np.ix_(ia, iu)])

        val = contract(0, 0)
        grad = np.column_stack([contract(1, 0), contract(0, 1)])
        d_su = contract(1, 1)
        hess = np.empty((2, 2, 2))
        hess[:, 0, 0], hess[:, 1, 1] = contract(2, 0), contract(0, 2)
        hess[:, 0, 1] = hess[:, 1, 0] = d_su
        return val, grad, hess


def _lambdify(args: list, expr):
    return sp.lambdify(args, expr, modules="numpy", cse=True)


class CycleCaseModel:
    """Mixin of `cosim.optimal.cases._Model` for ``fidelity="cycle"``: the shaft equation
    keeps its damper-current symbol, the cost density a symbol for ``P_rege``, and both are
    filled numerically from `CycleDamper` (values and exact derivatives by the chain rule).

    The mechanism's symbolic rows, the stiffness, the actuator work and friction are the
    averaged plan's; the paper's d̄1, d̄2 and α stay as its labels (the η bound).
    """

    fidelity = "cycle"
    cycle: CycleDamper

    def _dynamics(self, cs, coupling, damping, v_syms):
        """The compiled shaft equation with its damper current as an argument."""
        mech = self.system.mechanism
        i_sym = sp.Symbol(f"__i_{coupling.name}", real=True)
        rhs = sp.Matrix([sp.sympify(e).subs({mech.direction: 1}) for e in cs.mech_rhs_exprs])
        args = [self.states, v_syms, [i_sym]]
        jac = [rhs.jacobian(self.states), rhs.jacobian(v_syms), rhs.jacobian([i_sym])]
        self._jacobians = tuple(jac[:2])
        self._f_i = _lambdify(args, rhs)
        self._fj_i = _lambdify(args, [rhs, *jac])
        return rhs

    def _cost_density(self, task, rhs, p_rege, v_syms, compiled: bool) -> None:
        """The cost density with ``P_rege`` a symbol, linear in it (checked)."""
        x_syms = self.states
        p_sym = sp.Symbol("__p_rege", real=True)
        density = self._density(task, p_sym, v_syms)
        slope = sp.diff(density, p_sym)
        if slope.free_symbols:
            raise ParameterError("the cost density must be linear in P_rege with a constant weight")
        self._density_slope = float(slope)
        args = [x_syms, v_syms, [p_sym]]
        lx = sp.Matrix([density]).jacobian(x_syms)
        lv = sp.Matrix([density]).jacobian(v_syms)
        self._cost_all_p = _lambdify(
            args,
            [
                sp.Matrix([density]),
                lx,
                lv,
                sp.hessian(density, x_syms),
                sp.hessian(density, v_syms),
                lv.T.jacobian(x_syms),
            ],
        )
        self.expressions = None  # no symbolic form of the cycle damper (no IPOPT check)
        self.compiled = None
        self.target = task.target
        self.w1 = task.weights[0]

    # -- numeric evaluation ----------------------------------------------------------------
    def _speed_u(self, x, v) -> tuple[float, float]:
        return float(x[self.shaft_index]), float(v[-1])

    def f(self, x, v):
        current = self.cycle.value(*self._speed_u(x, v))[0]
        return np.asarray(self._f_i(x, v, [current]), dtype=float).ravel()

    def f_jac(self, x, v):
        val, grad, _ = self.cycle.expansion(*self._speed_u(x, v))
        f, jx, jv, ji = (np.asarray(a, dtype=float) for a in self._fj_i(x, v, [val[0]]))
        jx, jv = jx.copy(), jv.copy()
        jx[:, self.shaft_index] += ji[:, 0] * grad[0, 0]
        jv[:, -1] += ji[:, 0] * grad[0, 1]
        return f.ravel(), jx, jv

    def powers(self, x, v):
        """Actuator, regenerated, damper-absorbed, friction and other powers [W]."""
        out = np.asarray(self._powers(x, v), dtype=float).copy()
        speed, u = self._speed_u(x, v)
        current, p_rege = self.cycle.value(speed, u)
        out[1] = p_rege
        out[2] = -self.cycle.torque_per_amp * current * speed
        return out

    def damping(self, x, v) -> float:
        """Mean damper torque over speed [N·m·s/rad]; at rest, its slope in speed."""
        speed, u = self._speed_u(x, v)
        if abs(speed) < 1e-9:
            return float(-self.cycle.torque_per_amp * self.cycle.expansion(speed, u)[1][0, 0])
        return float(-self.cycle.torque_per_amp * self.cycle.value(speed, u)[0] / speed)

    def p_rege(self, x, v) -> float:
        return float(self.cycle.value(*self._speed_u(x, v))[1])

    def cost_density(self, x, v) -> float:
        p = self.p_rege(x, v)
        return float(np.asarray(self._cost_all_p(x, v, [p])[0], dtype=float).ravel()[0])

    def cost_expansion(self, x, v):
        val, grad, hess = self.cycle.expansion(*self._speed_u(x, v))
        c, lx, lv, lxx, lvv, lvx = (
            np.asarray(a, dtype=float).copy() for a in self._cost_all_p(x, v, [val[1]])
        )
        lx, lv = lx.ravel(), lv.ravel()
        k, iw = self._density_slope, self.shaft_index
        lx[iw] += k * grad[1, 0]
        lv[-1] += k * grad[1, 1]
        lxx[iw, iw] += k * hess[1, 0, 0]
        lvv[-1, -1] += k * hess[1, 1, 1]
        lvx[-1, iw] += k * hess[1, 0, 1]
        return float(c.ravel()[0]), lx, lv, lxx, lvv, lvx
