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

import bisect

import numpy as np
import sympy as sp

from cosim.engines.cycle_table import Axis, CycleTable, cell_weights
from cosim.errors import ParameterError
from cosim.optimal.expansion import cost_expansion, lambdify
from cosim.system import System

__all__ = ["CycleDamper", "derivative_weights"]


def _smooth_cells(axis: Axis) -> np.ndarray:
    n = len(axis.nodes)
    return np.array(
        [c for c in range(n - 1) if not (axis.is_isolated(c) or axis.is_isolated(c + 1))],
        dtype=int,
    )


#: Where a cell's cubic is sampled to read its coefficients in s = (x − x_i)/h.
_S = np.array([0.0, 1.0 / 3.0, 2.0 / 3.0, 1.0])
_TO_POWERS = np.linalg.inv(np.vander(_S, 4, increasing=True))


class _AxisCells:
    """One table axis as polynomial pieces: each cell's cubic as coefficients of powers of
    s = (x − x_i)/h in the node values (read off `cell_weights` at four points, so the
    Hermite rule stays in `cosim.engines.cycle_table`), and the pieces that read a single
    node (an isolated node, its neighbouring cells, and beyond the ends)."""

    def __init__(self, axis: Axis) -> None:
        self.axis = axis
        self.nodes = axis.nodes
        self.smooth = _smooth_cells(axis)
        self._pieces: dict = {}

    def piece(self, key) -> tuple[np.ndarray, np.ndarray, float, float]:
        """``(idx, C (4, len(idx)), x_i, h)`` of a cell ``c`` or of ``("node", j)``."""
        hit = self._pieces.get(key)
        if hit is None:
            if isinstance(key, tuple):
                C = np.zeros((4, 1))
                C[0, 0] = 1.0
                hit = (np.array([key[1]]), C, float(self.nodes[key[1]]), 1.0)
            else:
                x0, h = float(self.nodes[key]), float(self.nodes[key + 1] - self.nodes[key])
                rows = [cell_weights(self.axis, key, x0 + s * h) for s in _S]
                idx = np.unique(np.concatenate([r[0] for r in rows]))
                Wm = np.zeros((4, len(idx)))
                for k, (ii, ww) in enumerate(rows):
                    Wm[k, np.searchsorted(idx, ii)] = ww
                hit = (idx, _TO_POWERS @ Wm, x0, h)
            self._pieces[key] = hit
        return hit

    def value_piece(self, x: float):
        """The piece `hermite_weights` reads at ``x`` (the engine's value)."""
        nodes, n = self.nodes, len(self.nodes)
        if n == 1 or x <= nodes[0]:
            return ("node", 0)
        if x >= nodes[-1]:
            return ("node", n - 1)
        i = int(min(max(bisect.bisect_right(self._list(), x) - 1, 0), n - 2))
        iso = self.axis.is_isolated
        for j in (i, i + 1):
            if iso(j) and abs(x - nodes[j]) <= 1e-12 * max(1.0, abs(x)):
                return ("node", j)
        if iso(i):
            return ("node", i + 1)
        if iso(i + 1):
            return ("node", i)
        return i

    def _list(self) -> list[float]:
        if getattr(self, "_nodes_list", None) is None:
            self._nodes_list = self.nodes.tolist()
        return self._nodes_list

    def slope_piece(self, x: float):
        """The smooth cell whose cubic gives the derivatives at ``x``: the cell holding
        ``x`` if smooth, else the nearest smooth one (a one-sided slope)."""
        if not len(self.smooth):
            return ("node", 0)
        n = len(self.nodes)
        i = int(min(max(bisect.bisect_right(self._list(), x) - 1, 0), n - 2))
        pos = int(np.searchsorted(self.smooth, i))
        if pos < len(self.smooth) and self.smooth[pos] == i:
            return i
        near = [int(self.smooth[p]) for p in (pos - 1, pos) if 0 <= p < len(self.smooth)]
        nodes = self.nodes
        return min(near, key=lambda c: max(nodes[c] - x, x - nodes[c + 1]))

    def powers(self, key, x: float, order: int) -> np.ndarray:
        """``d^order/dx^order (1, s, s², s³)`` at ``x`` (clamped into the piece)."""
        _, _, x0, h = self.piece(key)
        s = 0.0 if isinstance(key, tuple) else min(max((x - x0) / h, 0.0), 1.0)
        if order == 0:
            return np.array([1.0, s, s * s, s**3])
        if isinstance(key, tuple):
            return np.zeros(4)
        if order == 1:
            return np.array([0.0, 1.0, 2 * s, 3 * s * s]) / h
        return np.array([0.0, 0.0, 2.0, 6 * s]) / (h * h)


def derivative_weights(axis: Axis, x: float, order: int) -> tuple[np.ndarray, np.ndarray]:
    """Node indices and weights of the ``order``-th derivative (1 or 2) at ``x``: the cell
    holding ``x`` if it is smooth, else the nearest smooth cell's cubic at ``x`` clamped
    into it (the one-sided slope next to an isolated node or an axis end)."""
    cells = _AxisCells(axis)
    key = cells.slope_piece(x)
    idx, C, _, _ = cells.piece(key)
    return idx, cells.powers(key, x, order) @ C


class _Bicubic:
    """A (speed, command) table's reduced columns as bicubic pieces, with derivatives."""

    def __init__(self, tab: CycleTable, W: np.ndarray) -> None:
        self.values = tab.values
        self.V = tab.values @ W.T  # (n_speed, n_u, k)
        self.axes = [_AxisCells(a) for a in tab.axes]
        self._K: dict = {}

    def _coefficients(self, ka, kb) -> np.ndarray:
        K = self._K.get((ka, kb))
        if K is None:
            ia, Ca, _, _ = self.axes[0].piece(ka)
            ib, Cb, _, _ = self.axes[1].piece(kb)
            K = self._K[(ka, kb)] = np.einsum("pa,abk,qb->pqk", Ca, self.V[np.ix_(ia, ib)], Cb)
        return K

    def value(self, x: float, u: float) -> np.ndarray:
        sa, su = self.axes
        ka, kb = sa.value_piece(x), su.value_piece(u)
        K = self._coefficients(ka, kb)
        return np.einsum("p,q,pqk->k", sa.powers(ka, x, 0), su.powers(kb, u, 0), K)

    def expansion(self, x: float, u: float):
        sa, su = self.axes
        keys = [(sa.value_piece(x), sa.slope_piece(x)), (su.value_piece(u), su.slope_piece(u))]

        def term(a: int, b: int) -> np.ndarray:
            ka, kb = keys[0][min(a, 1)], keys[1][min(b, 1)]
            pa, pb = sa.powers(ka, x, a), su.powers(kb, u, b)
            return np.einsum("p,q,pqk->k", pa, pb, self._coefficients(ka, kb))

        val = term(0, 0)
        grad = np.column_stack([term(1, 0), term(0, 1)])
        hess = np.empty((len(val), 2, 2))
        hess[:, 0, 0], hess[:, 1, 1] = term(2, 0), term(0, 2)
        hess[:, 0, 1] = hess[:, 1, 0] = term(1, 1)
        return val, grad, hess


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
        W = np.zeros((2, max(sl.stop for sl in L.values())))  # every column
        W[0, L["X"].start + coupling.state_index] = 1.0
        branches = cs.circuit.circuit.branches
        for k in delivered_branches(branches, system.damper.storage):
            W[1, L["p"].start + k] = 1.0
        self.W = W
        self.torque_per_amp = float(coupling.torque_per_amp)
        self._reduced: dict[int, _Bicubic] = {}

    def _bicubic(self, speed: float, u: float) -> tuple[_Bicubic, float]:
        sign = 1 if speed >= 0 else -1
        tab = self.model.table(sign, speed)
        bc = self._reduced.get(id(tab))
        if bc is None or bc.values is not tab.values:
            bc = self._reduced[id(tab)] = _Bicubic(tab, self.W)
        return bc, self.model.effective_command(float(u), sign)[0]

    def value(self, speed: float, u: float) -> np.ndarray:
        """``(ī, P_rege)`` at shaft speed [rad/s] and command [1]: the engine's reading."""
        bc, u_eff = self._bicubic(speed, u)
        return bc.value(float(speed), u_eff)

    def expansion(self, speed: float, u: float):
        """Values ``(2,)``, gradients ``(2, 2)`` and Hessians ``(2, 2, 2)`` of ``(ī, P_rege)``
        in ``(speed, u)``.

        The command enters as the modulator realises it (`CycleModel.effective_command`;
        the identity without duty rounding); its derivative is taken as 1.
        """
        bc, u_eff = self._bicubic(speed, u)
        return bc.expansion(float(speed), u_eff)


_lambdify = lambdify


class CycleCaseModel:
    """Mixin of `cosim.optimal.plan_model.PlanModel` for ``fidelity="cycle"``: the shaft
    equation keeps its damper-current symbol, the cost density a symbol for ``P_rege``, and
    both are filled numerically from `CycleDamper` (values and exact derivatives by the chain rule).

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
        self._cost_all_p = lambdify(args, cost_expansion(density, x_syms, v_syms))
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
