"""The paper's optimal-reaching evaluations: five damping cases per system, by iLQR.

Wu & Howard, §Evaluation: a reaching task is solved by iLQR on the duty-cycle averaged
damper model for

* the simple pendulum with an ideal VIA (:func:`cosim.models.paper.pendulum_ideal_via`):
  reach ``q* = π/3`` from rest at ``q = 0``, ``u1 = π/3`` held, ``u2`` (stiffness) and
  the damper command ``u`` optimised at 50 Hz, weights ``w1 = 1000``, ``w2 = w3 = 1``,
  ``w4 = 0.01``.  The paper does not state ``t_f``; we use ``t_f = 1 s`` ("reaching
  within a second");
* the MACCEPA-VD (:func:`cosim.models.paper.maccepa_vd`, both damper variants): reach
  ``q* = π/4`` from ``x0 = 0`` in ``t_f = 2 s``, ``u1``, ``u2`` and ``u`` optimised,
  weights ``w1 = 1e3``, ``w2 = w3 = 1e-4``, ``w4 = 1e-6``.

The cost is ``J = ∫ w1 (q − q*)² + w2 (u1 − q*)² + w3 u2² − w4 P_rege dt`` (paper
eq. cost-function), sampled at the control instants (left rectangle rule, plus the
tracking term at ``t_f``).  The five cases (:data:`SCHEMES`):

``dynamic``, ``regenerative``, ``hybrid``
    Schemes 1-3 of the paper, the damper command optimised.
``fixed``
    Damping held at the maximum-regeneration level ``d = d̄2`` (``D_r = 1``,
    ``D_d = 0``), stiffness (and equilibrium) optimised.  The MACCEPA text says
    ``d = d̄1``, but at ``d̄1`` nothing is regenerated; ``d̄2`` is what the comparison
    needs, and what the pendulum section uses.
``critical``
    Pendulum: ``k = 100 N·m/rad`` and ``d = 20 N·m·s/rad`` held, nothing optimised.
    MACCEPA-VD: ``u1``, ``u2`` optimised while the damping follows
    ``d(t) = 2 sqrt(k(x) m)`` (Radulescu et al. 2012), sampled at each control instant
    and saturated at the damper's range ``[0, d̄3]``.

The optimiser's dynamics are derived from the one system definition: the mechanism's
compiled equations (:class:`cosim.compiled.CompiledSystem`), with the damper torque
``−d(D_r, D_d) q̇`` and ``P_rege`` from :func:`cosim.engines.averaged.derive_symbolic`, never
retyped.  The switches are ideal there (``zero_switch_resistance=True``, diode states
decided below their threshold), which is the paper's model of every scheme; replaying
the optimal commands through the full averaged and switched circuit
(:meth:`OptimalCase.replay`) shows what switch resistances, body diodes and PWM change.
Exact Jacobians of the RK4 step and exact cost derivatives come from sympy; they are
evaluated from C generated from the same expressions when gcc is available (about 16x
faster than lambdify, which remains the fallback and the tests' reference).  The hybrid
scheme's kinked map is solved by continuation from the smooth map's optimum.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import sympy as sp
from numpy.typing import NDArray
from scipy.integrate import solve_ivp

from cosim.codegen import c_expression
from cosim.errors import ParameterError
from cosim.optimal.cycle_plan import CycleCaseModel, CycleDamper
from cosim.optimal.discretize import rk4_discretize
from cosim.optimal.expansion import cost_expansion, lambdify
from cosim.optimal.ilqr import FinalCostExpansion, RunningCostExpansion, ilqr
from cosim.system import System

__all__ = [
    "SCHEMES",
    "MAPS",
    "SETTLING_BAND",
    "FIDELITIES",
    "Task",
    "OptimalCase",
    "paper_task",
    "optimize",
    "reaching_metrics",
]

FloatArray = NDArray[np.float64]

#: The five cases of the paper's evaluation.
SCHEMES = ("dynamic", "regenerative", "hybrid", "fixed", "critical")
#: u -> (D_r, D_d) maps for the hybrid scheme: the paper's piecewise one, or the smooth one.
MAPS = ("paper", "smooth")
#: Damper models a plan is optimised on: the paper's ideal-switch averaged one, or the
#: switched circuit's exact cycle averages (`cosim.optimal.cycle_plan`).
FIDELITIES = ("averaged", "cycle")
#: "Reached" means within this fraction of the target angle, to the end of the run.
SETTLING_BAND = 0.02


@dataclass(frozen=True)
class Task:
    """A reaching task and its cost (paper eq. cost-function).

    Parameters
    ----------
    target : float
        Target joint angle q* [rad].
    t_final : float
        Horizon t_f [s].
    weights : tuple of float
        ``(w1, w2, w3, w4)``: tracking [1/(rad²·s)], equilibrium command [1/(rad²·s)],
        stiffness command [1/(u2-unit²·s)] and regeneration [1/J] weights.
    control_rate : float
        Rate at which the commands are updated and the dynamics discretised [Hz].
    fixed_inputs : mapping
        Mechanism inputs held constant (name -> value, in the input's unit).
    optimised_inputs : tuple of str
        Mechanism inputs the optimiser chooses (the damper command ``u`` is added for the
        schemes that optimise it).
    initial_guess : mapping
        Initial command of every optimised input (including ``u``).
    critical_stiffness : float or None
        Stiffness of the critically damped case [N·m/rad] (pendulum: 100), or None for
        the state-dependent ``d = 2 sqrt(k m)`` with optimised stiffness commands.
    critical_damping : float or None
        Damping of the critically damped case [N·m·s/rad] (pendulum: 20).
    """

    target: float
    t_final: float
    weights: tuple[float, float, float, float]
    control_rate: float = 50.0
    fixed_inputs: Mapping[str, float] = field(default_factory=dict)
    optimised_inputs: tuple[str, ...] = ()
    initial_guess: Mapping[str, float] = field(default_factory=dict)
    critical_stiffness: float | None = None
    critical_damping: float | None = None

    @property
    def steps(self) -> int:
        """Number of control intervals N [1]."""
        return int(round(self.t_final * self.control_rate))

    @property
    def dt(self) -> float:
        """Control interval [s]."""
        return 1.0 / self.control_rate


def paper_task(system: System) -> Task:
    """The paper's reaching task for one of its systems.

    Parameters
    ----------
    system : System
        ``pendulum_ideal_via`` or ``maccepa_vd`` (either damper variant).

    Returns
    -------
    Task
        Target, horizon, weights and the inputs held or optimised (see module docstring).
    """
    if system.name == "pendulum_ideal_via":
        return Task(
            target=math.pi / 3,
            t_final=1.0,  # not stated in the paper: "reaching within a second"
            weights=(1000.0, 1.0, 1.0, 0.01),
            fixed_inputs={"u1": math.pi / 3},
            optimised_inputs=("u2",),
            initial_guess={"u2": 0.5, "u": 0.5},
            critical_stiffness=100.0,
            critical_damping=20.0,
        )
    if system.name == "maccepa_vd":
        return Task(
            target=math.pi / 4,
            t_final=2.0,
            weights=(1e3, 1e-4, 1e-4, 1e-6),
            fixed_inputs={"tau_ext": 0.0},
            optimised_inputs=("u1", "u2"),
            initial_guess={"u1": math.pi / 4, "u2": math.pi / 6, "u": 0.5},
        )
    raise ParameterError(
        f"system = {system.name!r} has no paper reaching task; accepted: "
        "pendulum_ideal_via, maccepa_vd (or pass task=Task(...))"
    )


# ---------------------------------------------------------------------------------------
# The symbolic model
# ---------------------------------------------------------------------------------------


_lambdify = lambdify


_RK4_C = """
/* One classical RK4 step with the control held, and its exact Jacobians by the chain
   rule through the four stages (the same recursion as cosim.optimal.rk4_discretize). */
void rk4_step(const double *x, const double *v, double h, double *x1, double *Fx, double *Fv)
{
    double xs[NX], k[4][NX], a[4][NX * NX], b[4][NX * NV], jx[NX * NX], jv[NX * NV];
    const double c[4] = {0.0, 0.5, 0.5, 1.0};
    for (int s = 0; s < 4; ++s) {
        for (int i = 0; i < NX; ++i) xs[i] = x[i] + (s ? c[s] * h * k[s - 1][i] : 0.0);
        model_fjac(xs, v, k[s], jx, jv);
        for (int i = 0; i < NX; ++i) {
            for (int j = 0; j < NX; ++j) {
                double acc = jx[i * NX + j];
                if (s) {
                    acc = 0.0;
                    for (int l = 0; l < NX; ++l)
                        acc += jx[i * NX + l] * ((l == j ? 1.0 : 0.0) + c[s] * h * a[s - 1][l * NX + j]);
                }
                a[s][i * NX + j] = acc;
            }
            for (int j = 0; j < NV; ++j) {
                double acc = jv[i * NV + j];
                if (s)
                    for (int l = 0; l < NX; ++l) acc += c[s] * h * jx[i * NX + l] * b[s - 1][l * NV + j];
                b[s][i * NV + j] = acc;
            }
        }
    }
    for (int i = 0; i < NX; ++i) {
        x1[i] = x[i] + h / 6.0 * (k[0][i] + 2.0 * k[1][i] + 2.0 * k[2][i] + k[3][i]);
        for (int j = 0; j < NX; ++j)
            Fx[i * NX + j] = (i == j ? 1.0 : 0.0)
                + h / 6.0 * (a[0][i * NX + j] + 2.0 * a[1][i * NX + j] + 2.0 * a[2][i * NX + j] + a[3][i * NX + j]);
        for (int j = 0; j < NV; ++j)
            Fv[i * NV + j] = h / 6.0 * (b[0][i * NV + j] + 2.0 * b[1][i * NV + j] + 2.0 * b[2][i * NV + j] + b[3][i * NV + j]);
    }
}
"""


def _c_function(name: str, x_syms: list, v_syms: list, outputs: list) -> str:
    """C source of ``void name(const double *x, const double *v, double *out...)``."""
    xs = [sp.Symbol(f"x[{i}]") for i in range(len(x_syms))]
    vs = [sp.Symbol(f"v[{i}]") for i in range(len(v_syms))]
    subs = dict(zip(x_syms, xs, strict=True)) | dict(zip(v_syms, vs, strict=True))
    flat: list[list[sp.Expr]] = [[sp.sympify(e).subs(subs) for e in sp.Matrix(o)] for o in outputs]
    temps, reduced = sp.cse([e for block in flat for e in block], symbols=sp.numbered_symbols("t"))
    args = ", ".join(f"double *o{j}" for j in range(len(outputs)))
    lines = [f"void {name}(const double *x, const double *v, {args})", "{"]
    lines += [f"    const double {t} = {c_expression(e)};" for t, e in temps]
    it = iter(reduced)
    for j, block in enumerate(flat):
        for i in range(len(block)):
            lines.append(f"    o{j}[{i}] = {c_expression(next(it))};")
    lines.append("}")
    return "\n".join(lines)


class _CompiledModel:
    """The model's hot functions compiled with gcc and called through ctypes.

    Built from the same sympy expressions as the lambdified ones (checked against them by
    the tests); None is returned where no C compiler is available.
    """

    @classmethod
    def build(cls, x_syms, v_syms, fjac, cost_all) -> _CompiledModel | None:
        import ctypes

        from cosim.codegen import build_shared_library

        n, nv = len(x_syms), len(v_syms)
        src = "\n".join(
            [
                "#include <math.h>",
                f"#define NX {n}",
                f"#define NV {nv}",
                _c_function("model_fjac", x_syms, v_syms, fjac),
                _c_function("model_cost", x_syms, v_syms, cost_all),
                _RK4_C,
            ]
        )
        lib_path = build_shared_library(src, "optimal_model")
        if lib_path is None:
            return None  # no C compiler: the lambdified path serves (tested to agree)
        return cls(ctypes.CDLL(str(lib_path)), n, nv, [np.shape(sp.Matrix(o)) for o in cost_all])

    def __init__(self, lib, n: int, nv: int, cost_shapes) -> None:
        import ctypes

        self.n, self.nv = n, nv
        self._x = np.zeros(n)
        self._v = np.zeros(nv)
        self._x1 = np.zeros(n)
        self._Fx = np.zeros((n, n))
        self._Fv = np.zeros((n, nv))
        self._cost_out = [np.zeros(s) for s in cost_shapes]
        ptr = ctypes.c_void_p
        self._rk4 = lib.rk4_step
        self._rk4.argtypes = [ptr, ptr, ctypes.c_double, ptr, ptr, ptr]
        self._rk4.restype = None
        self._cost = lib.model_cost
        self._cost.argtypes = [ptr] * (2 + len(cost_shapes))
        self._cost.restype = None
        addr = lambda a: a.ctypes.data  # noqa: E731
        self._a_in = (addr(self._x), addr(self._v))
        self._a_rk4 = (addr(self._x1), addr(self._Fx), addr(self._Fv))
        self._a_cost = tuple(addr(a) for a in self._cost_out)

    def rk4(self, x: FloatArray, v: FloatArray, h: float):
        self._x[:] = x
        self._v[:] = v
        self._rk4(*self._a_in, h, *self._a_rk4)
        return self._x1.copy(), self._Fx.copy(), self._Fv.copy()

    def cost(self, x: FloatArray, v: FloatArray):
        self._x[:] = x
        self._v[:] = v
        self._cost(*self._a_in, *self._a_cost)
        val, lx, lv, lxx, lvv, lvx = (a.copy() for a in self._cost_out)
        return float(val[0, 0]), lx.ravel(), lv.ravel(), lxx, lvv, lvx


class _Model:
    """Continuous averaged dynamics, powers and cost of one system and damper scheme.

    Everything is a sympy expression of the mechanism states ``x`` and the full input
    vector ``v = (mechanism inputs..., u)``, lambdified once with its derivatives.
    """

    fidelity = "averaged"

    def __init__(
        self, system: System, damper_scheme: str, task: Task, compiled: bool = True
    ) -> None:
        from cosim.compiled import compile_system

        sysd = system.with_scheme(damper_scheme)
        self.system = sysd
        cs = compile_system(sysd)
        mech = sysd.mechanism
        if len(cs.couplings) != 1 or cs.couplings[0].name != sysd.damper.motor:
            raise ParameterError(
                f"system {system.name!r} has motors {[c.name for c in cs.couplings]}; "
                "accepted: the damper motor only"
            )
        coupling = cs.couplings[0]
        if coupling.coulomb != 0.0:
            raise ParameterError(
                f"{coupling.name}.coulomb_friction = {coupling.coulomb!r} N·m is not smooth; "
                "accepted: 0 for optimisation"
            )
        self.states = list(mech.states)
        self.n = len(self.states)
        shaft = mech.shaft_speed
        self.shaft_index = self.states.index(shaft)
        # The joint angle: the state whose derivative is the shaft speed.
        self.q_index = next(
            i for i, s in enumerate(self.states) if sp.sympify(mech.rhs.get(s, 0)) == shaft
        )
        self.q_name = str(self.states[self.q_index])
        self.input_names = [i.name for i in mech.inputs] + ["u"]
        self.input_specs = {i.name: i for i in sysd.inputs}
        v_syms = [sp.Symbol(name, real=True) for name in self.input_names]
        damping, p_rege = self._damper_expressions(v_syms)
        rhs = self._dynamics(cs, coupling, damping, v_syms)
        self._power_flows(cs, coupling, damping, p_rege, v_syms)
        self._cost_density(task, rhs, p_rege, v_syms, compiled)
        # d(u) at the map's breakpoints (piecewise linear for the paper's maps).
        breaks = [0.0, sysd.damper.control.u_r, 1.0] if damper_scheme == "hybrid" else [0.0, 1.0]
        self.u_breaks = np.array(breaks)
        v0 = np.zeros(len(v_syms))
        self.d_breaks = np.array([self.damping(np.zeros(self.n), _with(v0, -1, b)) for b in breaks])

    def _damper_expressions(self, v_syms: list[sp.Symbol]) -> tuple[sp.Expr, sp.Expr]:
        """The paper's averaged damping d(u) [N·m·s/rad] and P_rege(q̇, u) [W] of the damper."""
        from cosim.engines.averaged import derive_symbolic

        sysd, values = self.system, self.system.values
        shaft = sysd.mechanism.shaft_speed
        damper = next(m for m in sysd.motors if m.name == sysd.damper.motor)
        # Decide the diode states well below any diode threshold (emf of 10 mV): the
        # body diodes of S3/S4 then stay off, as in the paper's ideal circuit of each scheme.
        n_k = float(sp.sympify(damper.n * damper.k).subs(values))
        derived = derive_symbolic(sysd, speed=0.01 / n_k, zero_switch_resistance=True)
        self.d_bar1 = float(sp.sympify(derived["d_bar1"]).subs(values))
        self.d_bar2 = float(sp.sympify(derived["d_bar2"]).subs(values))
        self.alpha = float(sp.sympify(derived["alpha"]).subs(values))
        u = v_syms[-1]
        dr, dd = sysd.damper.control.duty_expressions(u)
        duty_subs = {derived["D_r"]: dr, derived["D_d"]: dd}
        damping = sp.sympify(derived["damping"]).subs(values).subs(duty_subs)
        p_rege = (
            sp.sympify(derived["p_rege"])
            .subs(values)
            .subs({derived["omega"]: shaft})
            .subs(duty_subs)
        )
        if (damping.free_symbols | p_rege.free_symbols) - set(self.states) - set(v_syms):
            raise ParameterError(
                f"{sysd.name}: derived damping depends on "
                f"{sorted(map(str, damping.free_symbols - {u}))}; accepted: duties only"
            )
        self._damping = _lambdify([self.states, v_syms], damping)
        self._p_rege = _lambdify([self.states, v_syms], p_rege)
        return damping, p_rege

    def _dynamics(self, cs, coupling, damping: sp.Expr, v_syms: list[sp.Symbol]) -> sp.Matrix:
        """The compiled shaft equation with the damper current replaced by the averaged
        damper torque −d q̇ (torque = torque_per_amp · current)."""
        mech = self.system.mechanism
        i_sym = sp.Symbol(f"__i_{coupling.name}", real=True)
        current = -damping * mech.shaft_speed / coupling.torque_per_amp
        rhs = sp.Matrix(
            [sp.sympify(e).subs({i_sym: current, mech.direction: 1}) for e in cs.mech_rhs_exprs]
        )
        args = [self.states, v_syms]
        self._jacobians = (rhs.jacobian(self.states), rhs.jacobian(v_syms))
        self._f = _lambdify(args, rhs)
        self._fj = _lambdify(args, [rhs, *self._jacobians])
        return rhs

    def _power_flows(self, cs, coupling, damping, p_rege, v_syms) -> None:
        """Power flows [W]: actuator work, regeneration, damper absorption, friction."""
        mech, values = self.system.mechanism, self.system.values
        shaft, x_syms = mech.shaft_speed, self.states
        args = [x_syms, v_syms]
        work = sum(sp.sympify(w).subs(values) for w in mech.work.values() if w is not None)
        actuator = sp.sympify(mech.work["actuator"]).subs(values)
        friction = sum(sp.sympify(dv).subs(values) for dv in mech.dissipation.values())
        friction += coupling.viscous * shaft**2
        self.inertia = cs.inertia
        self.friction_coefficient = float(
            sp.sympify(friction / shaft**2).subs({s: 0 for s in x_syms}).subs(values)
        )
        self._powers = _lambdify(
            args, [actuator, p_rege, damping * shaft**2, friction, work - actuator]
        )
        self._actuator = actuator
        stiffness = sp.sympify(mech.signals["stiffness"][0]).subs(values)
        self.stiffness_expr = stiffness
        self._stiffness = _lambdify(args, stiffness)
        # Stiffness gradient for the state-dependent critical damping.
        kx = sp.Matrix([stiffness]).jacobian(x_syms)
        self._stiffness_grad = _lambdify(args, [stiffness, kx])

    def _cost_density(self, task: Task, rhs, p_rege, v_syms, compiled: bool) -> None:
        """Running cost density [1/s] and its exact derivatives (lambdified and, with a C
        compiler, compiled)."""
        x_syms = self.states
        args = [x_syms, v_syms]
        w1 = task.weights[0]
        density = self._density(task, p_rege, v_syms)
        self._cost = _lambdify(args, density)
        # The expressions themselves, for other transcriptions (`cosim.optimal.sensitivity`).
        self.expressions = {
            "x": list(x_syms),
            "v": list(v_syms),
            "rhs": rhs,
            "density": density,
            "actuator": self._actuator,
            "p_rege": p_rege,
        }
        cost_all = cost_expansion(density, x_syms, v_syms)
        self._cost_all = _lambdify(args, cost_all)
        # The same expressions compiled to C: ~16x faster step + expansion (None without gcc).
        jx, jv = self._jacobians
        self.compiled = (
            _CompiledModel.build(x_syms, v_syms, [rhs, jx, jv], cost_all) if compiled else None
        )
        self.target = task.target
        self.w1 = w1

    def _density(self, task: Task, p_rege, v_syms: list[sp.Symbol]) -> sp.Expr:
        """The running cost density [1/s] (paper eq. cost-function) with ``p_rege`` [W]."""
        w1, w2, w3, w4 = task.weights
        q = self.states[self.q_index]
        names = dict(zip(self.input_names, v_syms, strict=True))
        density = w1 * (q - task.target) ** 2 - w4 * p_rege
        if "u1" in names and "u1" not in task.fixed_inputs:
            density += w2 * (names["u1"] - task.target) ** 2
        elif "u1" in names:
            density += w2 * (sp.Float(task.fixed_inputs["u1"]) - task.target) ** 2
        if "u2" in names:
            density += w3 * names["u2"] ** 2
        return density

    # -- numeric evaluation --------------------------------------------------------
    def f(self, x: FloatArray, v: FloatArray) -> FloatArray:
        return np.asarray(self._f(x, v), dtype=float).ravel()

    def f_jac(self, x: FloatArray, v: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        f, jx, jv = self._fj(x, v)
        return (
            np.asarray(f, dtype=float).ravel(),
            np.asarray(jx, dtype=float),
            np.asarray(jv, dtype=float),
        )

    def powers(self, x: FloatArray, v: FloatArray) -> FloatArray:
        return np.asarray(self._powers(x, v), dtype=float)

    def damping(self, x: FloatArray, v: FloatArray) -> float:
        return float(self._damping(x, v))

    def stiffness(self, x: FloatArray, v: FloatArray) -> float:
        return float(self._stiffness(x, v))

    def p_rege(self, x: FloatArray, v: FloatArray) -> float:
        return float(self._p_rege(x, v))

    def cost_density(self, x: FloatArray, v: FloatArray) -> float:
        if self.compiled is not None:
            return self.compiled.cost(x, v)[0]
        return float(np.asarray(self._cost(x, v), dtype=float).ravel()[0])

    def cost_expansion(self, x: FloatArray, v: FloatArray):
        if self.compiled is not None:
            return self.compiled.cost(x, v)
        val, lx, lv, lxx, lvv, lvx = self._cost_all(x, v)
        return (
            float(np.asarray(val, dtype=float).ravel()[0]),
            np.asarray(lx, dtype=float).ravel(),
            np.asarray(lv, dtype=float).ravel(),
            np.asarray(lxx, dtype=float),
            np.asarray(lvv, dtype=float),
            np.asarray(lvx, dtype=float),
        )

    def command_for_damping(self, d: float) -> tuple[float, float]:
        """Damper command giving damping ``d`` [N·m·s/rad], and ``du/dd`` (0 if saturated)."""
        db, ub = self.d_breaks, self.u_breaks
        if d <= db[0]:
            return float(ub[0]), 0.0
        if d >= db[-1]:
            return float(ub[-1]), 0.0
        j = int(np.searchsorted(db, d)) - 1
        slope = (ub[j + 1] - ub[j]) / (db[j + 1] - db[j])
        return float(ub[j] + slope * (d - db[j])), float(slope)


class _CycleModel(CycleCaseModel, _Model):
    """`_Model` with the cycle fidelity's damper (`cosim.optimal.cycle_plan`); Python
    RK4 (the damper is a table, not an expression to compile)."""

    def __init__(self, system: System, damper_scheme: str, task: Task, compiled: bool = True):
        super().__init__(system, damper_scheme, task, compiled=False)

    def _dynamics(self, cs, coupling, damping, v_syms):
        self.cycle = CycleDamper(self.system)
        return super()._dynamics(cs, coupling, damping, v_syms)


def _with(v: FloatArray, i: int, value: float) -> FloatArray:
    out = np.array(v, dtype=float)
    out[i] = value
    return out


_MODELS: dict[tuple, _Model] = {}


def _model(
    system: System,
    damper_scheme: str,
    task: Task,
    compiled: bool = True,
    fidelity: str = "averaged",
) -> _Model:
    key = (
        fidelity,
        compiled,
        system.name,
        system.description,
        tuple(sorted(system.overrides.items())),
        repr(system.pwm),  # the case keeps its system: a cycle model is the carrier's too
        damper_scheme,
        system.damper.control,
        repr(task),
    )
    if key not in _MODELS:
        cls = _CycleModel if fidelity == "cycle" else _Model
        _MODELS[key] = cls(system, damper_scheme, task, compiled)
    return _MODELS[key]


# ---------------------------------------------------------------------------------------
# The optimisation problem of one case
# ---------------------------------------------------------------------------------------


class _Problem:
    """Discrete problem of one case: controls ``z`` embedded into the full inputs ``v``."""

    #: Critical damping's sqrt is regularised near k = 0 over this fraction of d̄3.
    CRITICAL_SMOOTHING = 1e-2

    def __init__(self, model: _Model, task: Task, scheme: str) -> None:
        self.model, self.task, self.scheme = model, task, scheme
        names = model.input_names
        self.nv = len(names)
        self.u_index = names.index("u")
        self.base = np.zeros(self.nv)
        for i, name in enumerate(names):
            spec = model.input_specs[name]
            self.base[i] = task.fixed_inputs.get(name, spec.default)
        self.controls = [names.index(n) for n in task.optimised_inputs]
        self.feedback = False
        if scheme in ("dynamic", "regenerative", "hybrid"):
            self.controls.append(self.u_index)
        elif scheme == "fixed":
            # The maximum-regeneration level d = d̄2: D_r = 1, D_d = 0.
            self.base[self.u_index] = model.system.damper.control.u_r
        elif task.critical_damping is not None:
            self.base[self.u_index] = model.command_for_damping(task.critical_damping)[0]
            stiff_input = next(n for n in names if n == "u2")
            k_unit = model.stiffness(np.zeros(model.n), _with(self.base, names.index("u2"), 1.0))
            value = task.critical_stiffness / k_unit
            spec = model.input_specs[stiff_input]
            if not spec.lower <= value <= spec.upper:
                raise ParameterError(
                    f"critical_stiffness = {task.critical_stiffness!r} N·m/rad needs u2 = "
                    f"{value:g}; accepted: u2 in [{spec.lower}, {spec.upper}]"
                )
            self.base[names.index("u2")] = value
            self.controls = []
        else:
            self.feedback = True
        self.m = len(self.controls)
        self.lower = np.array([model.input_specs[names[i]].lower for i in self.controls])
        self.upper = np.array([model.input_specs[names[i]].upper for i in self.controls])
        self.dt = task.dt
        if model.compiled is not None:
            compiled, h = model.compiled, self.dt
            self._step = lambda x, v, k=0: compiled.rk4(x, v, h)
        else:
            self._step = rk4_discretize(self._f, self._fx, self._fv, self.dt)
        self._cache_key: bytes | None = None
        self._cache: tuple | None = None
        self._delta = self.CRITICAL_SMOOTHING * model.d_breaks[-1]

    # RK4 asks for f, f_x and f_v at the same point in turn: evaluate them together once.
    def _eval(self, x: FloatArray, v: FloatArray) -> tuple:
        key = x.tobytes() + v.tobytes()
        if key != self._cache_key:
            self._cache = self.model.f_jac(x, v)
            self._cache_key = key
        return self._cache  # type: ignore[return-value]

    def _f(self, x, v):
        return self._eval(x, v)[0]

    def _fx(self, x, v):
        return self._eval(x, v)[1]

    def _fv(self, x, v):
        return self._eval(x, v)[2]

    def critical_command(self, x: FloatArray, v: FloatArray) -> tuple[float, FloatArray]:
        """Damper command of ``d = 2 sqrt(k m)`` at state ``x`` and its gradient in ``x``."""
        model = self.model
        k, kx = model._stiffness_grad(x, v)
        kx = np.asarray(kx, dtype=float).ravel()
        kp = max(float(k), 0.0)
        delta = self._delta
        # 2 sqrt(k m + δ²) − 2δ: exactly 0 at k = 0 with a finite slope (k(x0) = 0 here).
        root = math.sqrt(kp * model.inertia + delta**2)
        d = 2.0 * root - 2.0 * delta
        u, du_dd = model.command_for_damping(d)
        dd_dk = model.inertia / root if k > 0 else 0.0
        return u, du_dd * dd_dk * kx

    def full_inputs(self, x: FloatArray, z: FloatArray) -> tuple[FloatArray, FloatArray | None]:
        """Full input vector ``v`` for state ``x`` and controls ``z``; ``du/dx`` if feedback."""
        v = self.base.copy()
        v[self.controls] = z
        if self.feedback:
            v[self.u_index], gx = self.critical_command(x, v)
            return v, gx
        return v, None

    def dynamics(self, x: FloatArray, z: FloatArray, k: int = 0):
        v, gx = self.full_inputs(x, z)
        x1, fx, fv = self._step(x, v, k)
        fz = fv[:, self.controls]
        if gx is not None:
            fx = fx + np.outer(fv[:, self.u_index], gx)
        return x1, fx, fz

    # QuadraticizedCost
    def running(self, x: FloatArray, z: FloatArray, k: int) -> float:
        v, _ = self.full_inputs(x, z)
        return self.dt * self.model.cost_density(x, v)

    def running_expansion(self, x: FloatArray, z: FloatArray, k: int) -> RunningCostExpansion:
        v, gx = self.full_inputs(x, z)
        val, lx, lv, lxx, lvv, lvx = self.model.cost_expansion(x, v)
        c = self.controls
        l_x, l_xx = lx, lxx
        l_ux = lvx[c]
        if gx is not None:
            # Chain rule through u = g(x); the g_xx term is dropped (Hessians shape steps only).
            iu = self.u_index
            l_x = lx + lv[iu] * gx
            l_xx = lxx + lvv[iu, iu] * np.outer(gx, gx) + np.outer(lvx[iu], gx)
            l_xx = l_xx + np.outer(gx, lvx[iu])
            l_ux = lvx[c] + np.outer(lvv[c, iu], gx)
        h = self.dt
        return RunningCostExpansion(
            value=h * val,
            l_x=h * l_x,
            l_u=h * lv[c],
            l_xx=h * 0.5 * (l_xx + l_xx.T),
            l_uu=h * lvv[np.ix_(c, c)],
            l_ux=h * l_ux,
        )

    def final(self, x: FloatArray) -> float:
        err = x[self.model.q_index] - self.model.target
        return self.dt * self.model.w1 * err**2

    def final_expansion(self, x: FloatArray) -> FinalCostExpansion:
        n, iq = self.model.n, self.model.q_index
        err = x[iq] - self.model.target
        g = np.zeros(n)
        H = np.zeros((n, n))
        g[iq] = 2.0 * self.dt * self.model.w1 * err
        H[iq, iq] = 2.0 * self.dt * self.model.w1
        return FinalCostExpansion(value=self.dt * self.model.w1 * err**2, l_x=g, l_xx=H)

    def rollout(self, x0: FloatArray, z: FloatArray) -> tuple[FloatArray, FloatArray, float]:
        """States (N+1, n), full inputs (N, nv) and total cost of controls ``z`` (N, m)."""
        N = self.task.steps
        x = np.empty((N + 1, self.model.n))
        V = np.empty((N, self.nv))
        x[0] = x0
        total = 0.0
        for k in range(N):
            V[k], _ = self.full_inputs(x[k], z[k])
            total += self.running(x[k], z[k], k)
            x[k + 1] = self._step(x[k], V[k], k)[0]
        return x, V, total + self.final(x[N])


# ---------------------------------------------------------------------------------------
# Metrics
# ---------------------------------------------------------------------------------------


def reaching_metrics(
    t: FloatArray, q: FloatArray, target: float, *, band: float = SETTLING_BAND
) -> dict[str, float | None]:
    """Overshoot, time to target and final error of a joint trajectory.

    Parameters
    ----------
    t : ndarray
        Times [s].
    q : ndarray
        Joint angle [rad], ``q[0]`` the start.
    target : float
        Target angle q* [rad].
    band : float
        Reached means ``|q − q*| <= band |q*|`` from then to the end [1].

    Returns
    -------
    dict
        ``overshoot`` [rad] (beyond the target, away from the start, >= 0),
        ``time_to_target`` [s] (None if not within the band at the end),
        ``final_error`` [rad] (``|q(t_f) − q*|``).
    """
    t = np.asarray(t, dtype=float)
    q = np.asarray(q, dtype=float)
    sign = 1.0 if target >= q[0] else -1.0
    overshoot = max(0.0, float(np.max(sign * (q - target))))
    inside = np.abs(q - target) <= band * abs(target)
    if not inside[-1]:
        reach = None
    else:
        outside = np.nonzero(~inside)[0]
        reach = float(t[0]) if len(outside) == 0 else float(t[outside[-1] + 1])
    return {
        "overshoot": overshoot,
        "time_to_target": reach,
        "final_error": float(abs(q[-1] - target)),
    }


@dataclass(frozen=True)
class OptimalCase:
    """One optimised (or, for the pendulum's critical case, prescribed) reaching plan.

    Attributes
    ----------
    system : System
        The system as optimised (damper scheme set).
    scheme : str
        One of :data:`SCHEMES`.
    control_map : str
        ``"paper"`` or ``"smooth"`` (hybrid only).
    task : Task
        Target, horizon, weights.
    t : ndarray, shape (N + 1,)
        Control instants [s].
    x : ndarray, shape (N + 1, n)
        RK4 plan at the control instants (mechanism states, SI units).
    commands : dict
        Input name -> command held over each interval, shape (N,) (inputs' units).
    cost : float
        Total cost J of the plan [1].
    converged, iterations, reason, gradient_norm, cost_history, wall_time
        The iLQR record (``iterations = 0``, ``converged = True`` when nothing is
        optimised).
    optimised : bool
        False for the pendulum's prescribed critical case.
    dense : dict
        The plan integrated by DOP853 between the control instants (same model, same
        commands): ``t`` [s], ``x``, ``stiffness`` [N·m/rad], ``damping`` [N·m·s/rad],
        ``p_rege`` [W], and energies ``E``, ``E_rege``, ``E_damper``, ``E_friction`` [J].
    metrics : dict
        ``E``, ``E_rege``, ``E_net``, ``eta`` and :func:`reaching_metrics` of ``dense``.
    eta_bound : float
        ``α d̄2 / (d̄2 + b)``, the largest η viscous link friction b allows [1].
    d_bar : dict
        ``d_bar1``, ``d_bar2``, ``d_bar3`` [N·m·s/rad] and ``alpha`` [1] of the damper.
    """

    system: System
    scheme: str
    control_map: str
    task: Task
    t: FloatArray
    x: FloatArray
    commands: dict[str, FloatArray]
    cost: float
    converged: bool
    iterations: int
    reason: str
    gradient_norm: float
    cost_history: FloatArray
    wall_time: float
    optimised: bool
    dense: dict[str, FloatArray]
    metrics: dict[str, Any]
    eta_bound: float
    d_bar: dict[str, float]
    state_names: list[str]
    q_index: int = 0
    fidelity: str = "averaged"

    @property
    def label(self) -> str:
        """Short name for tables and legends (``hybrid``, ``hybrid (smooth map)``)."""
        return self.scheme + (" (smooth map)" if self.control_map == "smooth" else "")

    def to_dict(self) -> dict[str, Any]:
        """The JSON summary printed by ``cosim optimize --json``."""
        m = self.metrics
        return {
            "system": self.system.name,
            "scheme": self.scheme,
            "converged": bool(self.converged),
            "iterations": int(self.iterations),
            "cost": float(self.cost),
            "energy": {k: float(m[k]) for k in ("E", "E_rege", "E_net", "eta")},
            "overshoot": m["overshoot"],
            "time_to_target": m["time_to_target"],
            "final_error": m["final_error"],
            "map": self.control_map,
            "fidelity": self.fidelity,
            "f_pwm": float(self.system.pwm.frequency),
            "optimised": self.optimised,
            "reason": self.reason,
            "gradient_norm": float(self.gradient_norm),
            "wall_time": float(self.wall_time),
            "eta_bound": float(self.eta_bound),
            "target": float(self.task.target),
            "t_final": float(self.task.t_final),
            "weights": list(self.task.weights),
            "description": self.system.description,
        }

    def replay_system(self, f_pwm: float | None = None, gate_logic: str | None = None) -> System:
        """The system whose bridge realises this case's damper map.

        Parameters
        ----------
        f_pwm : float, optional
            PWM frequency [Hz] (default: the system's).
        gate_logic : str, optional
            Gate logic of the bridge (`cosim.models.dampers.GATE_LOGICS`; default the
            system's).
        """
        system = self.system
        if f_pwm is not None:
            system = system.with_parameters({"pwm.frequency": f_pwm})
        if gate_logic is not None:
            system = system.with_gate_logic(gate_logic)
        return system

    def replay(
        self,
        fidelity: str = "averaged",
        *,
        f_pwm: float | None = None,
        t_end: float | None = None,
        gate_logic: str | None = None,
        **simulate_kw: Any,
    ):
        """Run the plan's commands through the full circuit model.

        Parameters
        ----------
        fidelity : {"averaged", "switched"}
            Engine of :func:`cosim.simulate`.
        f_pwm : float, optional
            PWM frequency [Hz] (default: the system's).
        t_end : float, optional
            End of the replay [s] (default ``t_f``; shorter spans keep the switched
            engine quick).
        gate_logic : str, optional
            Gate logic of the bridge for the replay (default the system's).
        **simulate_kw
            Passed to :func:`cosim.simulate` (``rtol``, ``method``...).

        Returns
        -------
        tuple of (Result, dict)
            The run and its metrics (as :attr:`metrics`, plus ``max_q_deviation`` [rad]
            from the plan over the replayed span).
        """
        from cosim.simulation import simulate

        t_end = self.task.t_final if t_end is None else float(t_end)
        inputs = {k: v for k, v in self.commands.items() if k != "u"}
        res = simulate(
            self.replay_system(f_pwm, gate_logic),
            u=self.commands["u"],
            inputs=inputs,
            t_span=(0.0, t_end),
            fidelity=fidelity,
            control_rate=self.task.control_rate,
            **simulate_kw,
        )
        q = res[self.state_names[self.q_index]]
        led = res.ledger
        out: dict[str, Any] = {"E": led.E, "E_rege": led.E_rege, "E_net": led.E_net}
        out["eta"] = led.eta
        out.update(reaching_metrics(res.t, q, self.task.target))
        plan_q = np.interp(res.t, self.dense["t"], self.dense["x"][:, self.q_index])
        out["max_q_deviation"] = float(np.max(np.abs(q - plan_q)))
        out["t_end"] = t_end
        out["fidelity"] = fidelity
        out["f_pwm"] = res.parameters.get("pwm.frequency", self.system.pwm.frequency)
        out["residual"] = led.residual
        out["gate_logic"] = self.replay_system(None, gate_logic).damper.gate_logic_name
        return res, out


def _evaluate(problem: _Problem, x_plan: FloatArray, V: FloatArray, samples: int = 20) -> dict:
    """Integrate the plan's commands with DOP853 (ZOH), energies alongside."""
    model = problem.model
    n = model.n
    N = len(V)
    h = problem.dt
    ts, xs, es = [np.array([0.0])], [x_plan[:1]], [np.zeros((1, 5))]
    y = np.concatenate([x_plan[0], np.zeros(5)])
    for k in range(N):
        v = V[k]

        def rhs(_t, yy, v=v):
            x = yy[:n]
            return np.concatenate([model.f(x, v), model.powers(x, v)])

        ta, tb = k * h, (k + 1) * h
        te = np.clip(ta + h * np.arange(1, samples + 1) / samples, ta, tb)
        sol = solve_ivp(rhs, (ta, tb), y, method="DOP853", rtol=1e-10, atol=1e-12, t_eval=te)
        ts.append(sol.t)
        xs.append(sol.y[:n].T)
        es.append(sol.y[n:].T)
        y = sol.y[:, -1]
    t = np.concatenate(ts)
    x = np.vstack(xs)
    e = np.vstack(es)
    idx = np.minimum((t / h + 1e-9).astype(int), N - 1)
    vv = V[idx]
    return {
        "t": t,
        "x": x,
        "stiffness": np.array([model.stiffness(a, b) for a, b in zip(x, vv, strict=True)]),
        "damping": np.array([model.damping(a, b) for a, b in zip(x, vv, strict=True)]),
        "p_rege": np.array([model.p_rege(a, b) for a, b in zip(x, vv, strict=True)]),
        "E": e[:, 0],
        "E_rege": e[:, 1],
        "E_damper": e[:, 2],
        "E_friction": e[:, 3],
    }


def _damper_scheme(scheme: str, control_map: str) -> str:
    if control_map not in MAPS:
        raise ParameterError(f"map = {control_map!r} is unknown; accepted: {', '.join(MAPS)}")
    if scheme not in SCHEMES:
        raise ParameterError(f"scheme = {scheme!r} is unknown; accepted: {', '.join(SCHEMES)}")
    if control_map == "smooth":
        if scheme != "hybrid":
            raise ParameterError(
                f"map = 'smooth' applies to scheme 'hybrid' only; got scheme = {scheme!r}"
            )
        return "smooth"
    return scheme if scheme in ("dynamic", "regenerative") else "hybrid"


def optimize(
    system: System,
    *,
    scheme: str,
    control_map: str = "paper",
    task: Task | None = None,
    max_iterations: int = 300,
    tolerance: float = 1e-9,
    tol_grad: float = 1e-7,
    u_init: FloatArray | None = None,
    compiled: bool = True,
    continuation: bool = True,
    u_max: float | None = None,
    fidelity: str = "averaged",
) -> OptimalCase:
    """Optimise one case of the paper's reaching evaluation by control-limited iLQR.

    Parameters
    ----------
    system : System
        ``pendulum_ideal_via`` or ``maccepa_vd`` (any variant), or another one-damper
        system when ``task`` is given.
    scheme : {"dynamic", "regenerative", "hybrid", "fixed", "critical"}
        The case (see the module docstring).
    control_map : {"paper", "smooth"}
        The hybrid scheme's ``u -> (D_r, D_d)`` map: the paper's piecewise-linear one or
        the smooth one with the same ``d(u) = d̄3 u`` (:meth:`ControlMap.smooth_steepness`).
    task : Task, optional
        Default :func:`paper_task`.
    max_iterations : int
        iLQR iteration limit.
    tolerance : float
        iLQR relative cost-decrease tolerance [1].
    tol_grad : float
        iLQR projected-gradient tolerance [cost per control unit].
    u_init : ndarray, shape (N, m), optional
        Initial controls (default: the task's constant guess).
    continuation : bool
        For the hybrid scheme with the paper's (kinked) map and no ``u_init``: solve
        with the smooth map first and start from its optimum.  iLQR started cold on the
        kinked map stalls at a kink (relative-decrease stop, projected gradient ~0.5 on
        the pendulum); the continuation ends at a lower cost.
    compiled : bool
        Evaluate the RK4 step and cost expansions from C code generated from the same
        sympy expressions (gcc, falls back to lambdify without it); False: lambdify and
        :func:`cosim.optimal.rk4_discretize` only.
    u_max : float, optional
        Upper limit of the optimised damper command ``u`` [1], in (0, 1] (default 1).
        The paper's MACCEPA-VD hybrid case caps it at 0.8 (an authors' note in its
        source: with w4 = 1e-6 the optimum is otherwise the dynamic one).
    fidelity : {"averaged", "cycle"}
        The damper model planned on: the paper's ideal-switch averaged one, or the
        switched circuit's exact cycle averages at the system's PWM frequency
        (`cosim.optimal.cycle_plan`; no compiled C, Python RK4).

    Returns
    -------
    OptimalCase
        Plan, convergence record and metrics.

    Raises
    ------
    ParameterError
        (a ``ValueError``) For an unknown scheme or map, a smooth map on a scheme other
        than hybrid, or a system without a paper task.
    """
    damper_scheme = _damper_scheme(scheme, control_map)
    if fidelity not in FIDELITIES:
        raise ParameterError(
            f"fidelity = {fidelity!r} is unknown for optimize; accepted: {', '.join(FIDELITIES)}"
        )
    if u_max is not None and not (0.0 < float(u_max) <= 1.0):
        raise ParameterError(f"u_max = {u_max!r}; accepted: 0 < u_max <= 1")
    task = paper_task(system) if task is None else task
    model = _model(system, damper_scheme, task, compiled, fidelity)
    problem = _Problem(model, task, scheme)
    _cap_damper_command(problem, u_max)
    x0 = np.array([float(system.mechanism.initial.get(s, 0.0)) for s in model.states])
    names = model.input_names
    warm, start = None, "the smooth map's optimum"
    if continuation and fidelity == "cycle" and u_init is None and problem.m:
        # The cycle plan continues from the averaged plan of the same case (model
        # continuation: the averaged optimum, itself from the smooth map, costs seconds
        # in compiled C; the cycle model's Python steps cost about 0.3 s an iteration).
        start = "the averaged model's optimum"
        warm = optimize(
            system,
            scheme=scheme,
            control_map=control_map,
            task=task,
            max_iterations=max_iterations,
            tolerance=tolerance,
            tol_grad=tol_grad,
            compiled=compiled,
            u_max=u_max,
        )
        u_init = np.column_stack([warm.commands[names[i]] for i in problem.controls])
    elif continuation and scheme == "hybrid" and control_map == "paper" and u_init is None:
        warm = optimize(
            system,
            scheme="hybrid",
            control_map="smooth",
            task=task,
            max_iterations=max_iterations,
            tolerance=tolerance,
            tol_grad=tol_grad,
            compiled=compiled,
            u_max=u_max,
            fidelity=fidelity,
        )
        u_init = np.column_stack([warm.commands[names[i]] for i in problem.controls])
    z, record = _solve(problem, x0, u_init, max_iterations, tolerance, tol_grad)
    if warm is not None:
        record["wall_time"] += warm.wall_time
        record["reason"] += f" (started from {start}, {warm.iterations} iterations)"
    return _case(problem, control_map, x0, z, record)


def _cap_damper_command(problem: _Problem, u_max: float | None) -> None:
    """Lower the upper bound of the damper command ``u`` to ``u_max`` [1] (None: keep)."""
    if u_max is not None and problem.u_index in problem.controls:
        j = problem.controls.index(problem.u_index)
        problem.upper[j] = min(problem.upper[j], float(u_max))


def _solve(
    problem: _Problem,
    x0: FloatArray,
    u_init: FloatArray | None,
    max_iterations: int,
    tolerance: float,
    tol_grad: float,
) -> tuple[FloatArray, dict[str, Any]]:
    """The optimised controls ``(N, m)`` and the iLQR record (nothing to do when m = 0).

    ``u_init`` None starts from the task's constant guess; it is clipped to the bounds.
    """
    N = problem.task.steps
    if not problem.m:
        return np.zeros((N, 0)), {
            "converged": True,
            "iterations": 0,
            "reason": "prescribed commands (nothing optimised)",
            "gradient_norm": 0.0,
            "cost_history": np.zeros(0),
            "wall_time": 0.0,
        }
    names = problem.model.input_names
    if u_init is None:
        guess = np.array([problem.task.initial_guess[names[i]] for i in problem.controls])
        u_init = np.tile(guess, (N, 1))
    u_init = np.clip(u_init, problem.lower, problem.upper)
    sol = ilqr(
        problem.dynamics,
        problem,
        x0,
        u_init,
        u_lower=problem.lower,
        u_upper=problem.upper,
        max_iterations=max_iterations,
        tolerance=tolerance,
        tol_grad=tol_grad,
    )
    return np.array(sol.u), {
        "converged": sol.converged,
        "iterations": sol.iterations,
        "reason": sol.reason,
        "gradient_norm": sol.gradient_norm,
        "cost_history": np.array(sol.cost_history),
        "wall_time": sol.wall_time,
    }


def _case(
    problem: _Problem,
    control_map: str,
    x0: FloatArray,
    z: FloatArray,
    record: dict[str, Any],
) -> OptimalCase:
    """The `OptimalCase` of controls ``z`` from ``x0``: rollout, metrics and ``record``.

    The record's last cost becomes the rollout's (the optimiser's own may differ by
    round-off).
    """
    model, task = problem.model, problem.task
    x, V, cost = problem.rollout(x0, z)
    if problem.m:
        record["cost_history"] = np.append(record["cost_history"][:-1], cost)
    return OptimalCase(
        system=model.system,
        scheme=problem.scheme,
        control_map=control_map,
        task=task,
        t=np.arange(task.steps + 1) * task.dt,
        x=x,
        commands={name: V[:, i].copy() for i, name in enumerate(model.input_names)},
        cost=float(cost),
        optimised=bool(problem.m),
        **_plan_metrics(problem, x, V),
        state_names=[str(s) for s in model.states],
        q_index=model.q_index,
        fidelity=model.fidelity,
        **record,
    )


def _plan_metrics(problem: _Problem, x: FloatArray, V: FloatArray) -> dict[str, Any]:
    """The plan's dense evaluation, energies [J], efficiency, reaching metrics and d̄'s.

    The keywords ``dense``, ``metrics``, ``eta_bound`` and ``d_bar`` of `OptimalCase`.
    """
    model, task = problem.model, problem.task
    dense = _evaluate(problem, x, V)
    E, E_rege = float(dense["E"][-1]), float(dense["E_rege"][-1])
    metrics: dict[str, Any] = {
        "E": E,
        "E_rege": E_rege,
        "E_net": E - E_rege,
        "eta": E_rege / E if E != 0 else 0.0,
    }
    metrics.update(reaching_metrics(dense["t"], dense["x"][:, model.q_index], task.target))
    b = model.friction_coefficient
    d_bar = {
        "d_bar1": model.d_bar1,
        "d_bar2": model.d_bar2,
        "d_bar3": float(model.d_breaks[-1]),
        "alpha": model.alpha,
        "friction": b,
    }
    return {
        "dense": dense,
        "metrics": metrics,
        "eta_bound": model.alpha * model.d_bar2 / (model.d_bar2 + b),
        "d_bar": d_bar,
    }
