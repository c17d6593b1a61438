"""The model a reaching plan is optimised on: averaged damper dynamics, powers and cost.

Everything is a sympy expression of the mechanism states and inputs, derived from the
one system definition (the compiled mechanism, the damper from
`cosim.engines.averaged.derive_symbolic`), lambdified once with its exact derivatives
and, with a C compiler, compiled together with one RK4 step and its Jacobians.
`CyclePlanModel` swaps in the cycle fidelity's damper (`cosim.optimal.cycle_plan`).
"""

from __future__ import annotations

import numpy as np
import sympy as sp
from numpy.typing import NDArray

from cosim.codegen import c_expression
from cosim.errors import ParameterError
from cosim.optimal.cycle_plan import CycleCaseModel, CycleDamper
from cosim.optimal.expansion import cost_expansion, lambdify
from cosim.optimal.task import Task
from cosim.system import System

__all__ = ["PlanModel", "CyclePlanModel", "CompiledPlanModel", "model_of"]

FloatArray = NDArray[np.float64]


RK4_C = """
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


def c_function(name: str, x_syms: list, v_syms: list, outputs: list) -> str:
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


class CompiledPlanModel:
    """The model's hot functions compiled with gcc and called through ctypes.

    Built from the same sympy expressions as the lambdified ones (checked against them by
    the tests); None is returned where no C compiler is available.
    """

    @classmethod
    def build(cls, x_syms, v_syms, fjac, cost_all) -> CompiledPlanModel | None:
        import ctypes

        from cosim.codegen import build_shared_library

        n, nv = len(x_syms), len(v_syms)
        src = "\n".join(
            [
                "#include <math.h>",
                f"#define NX {n}",
                f"#define NV {nv}",
                c_function("model_fjac", x_syms, v_syms, fjac),
                c_function("model_cost", x_syms, v_syms, cost_all),
                RK4_C,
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


class PlanModel:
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
        self.d_breaks = np.array(
            [self.damping(np.zeros(self.n), replaced(v0, -1, b)) for b in breaks]
        )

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
        self._damping = lambdify([self.states, v_syms], damping)
        self._p_rege = lambdify([self.states, v_syms], p_rege)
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
        self._f = lambdify(args, rhs)
        self._fj = lambdify(args, [rhs, *self._jacobians])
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
        self._powers = lambdify(
            args, [actuator, p_rege, damping * shaft**2, friction, work - actuator]
        )
        self._actuator = actuator
        stiffness = sp.sympify(mech.signals["stiffness"][0]).subs(values)
        self.stiffness_expr = stiffness
        self._stiffness = lambdify(args, stiffness)
        # Stiffness gradient for the state-dependent critical damping.
        kx = sp.Matrix([stiffness]).jacobian(x_syms)
        self._stiffness_grad = lambdify(args, [stiffness, kx])

    def _cost_density(self, task: Task, rhs, p_rege, v_syms, compiled: bool) -> None:
        """Running cost density [1/s] and its exact derivatives (lambdified and, with a C
        compiler, compiled)."""
        x_syms = self.states
        args = [x_syms, v_syms]
        w1 = task.weights[0]
        density = self._density(task, p_rege, v_syms)
        self._cost = lambdify(args, density)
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
        self._cost_all = lambdify(args, cost_all)
        # The same expressions compiled to C: ~16x faster step + expansion (None without gcc).
        jx, jv = self._jacobians
        self.compiled = (
            CompiledPlanModel.build(x_syms, v_syms, [rhs, jx, jv], cost_all) if compiled else None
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


class CyclePlanModel(CycleCaseModel, PlanModel):
    """`PlanModel` with the cycle fidelity's damper (`cosim.optimal.cycle_plan`); Python
    RK4 (the damper is a table, not an expression to compile)."""

    def __init__(self, system: System, damper_scheme: str, task: Task, compiled: bool = True):
        super().__init__(system, damper_scheme, task, compiled=False)

    def _dynamics(self, cs, coupling, damping, v_syms):
        self.cycle = CycleDamper(self.system)
        return super()._dynamics(cs, coupling, damping, v_syms)


def replaced(v: FloatArray, i: int, value: float) -> FloatArray:
    """A copy of the input vector ``v`` with entry ``i`` set to ``value``."""
    out = np.array(v, dtype=float)
    out[i] = value
    return out


#: Models built so far, by everything they are derived from (a model costs seconds).
_MODELS: dict[tuple, PlanModel] = {}


def model_of(
    system: System,
    damper_scheme: str,
    task: Task,
    compiled: bool = True,
    fidelity: str = "averaged",
) -> PlanModel:
    """The model of ``system`` with ``damper_scheme`` for ``task`` (built once, then kept).

    ``fidelity`` "cycle" gives the `CyclePlanModel`; ``compiled`` False skips the C.
    """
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
        cls = CyclePlanModel if fidelity == "cycle" else PlanModel
        _MODELS[key] = cls(system, damper_scheme, task, compiled)
    return _MODELS[key]
