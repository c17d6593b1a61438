"""The discrete optimal-control problem of one case: controls, bounds, RK4 step and cost.

`PlanProblem` embeds the optimised controls into the model's full input vector, holds the
prescribed ones (the fixed and critical cases), and gives iLQR its dynamics and its
quadraticized cost.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from cosim.errors import ParameterError
from cosim.optimal.discretize import rk4_discretize
from cosim.optimal.ilqr import FinalCostExpansion, RunningCostExpansion
from cosim.optimal.plan_model import PlanModel, replaced
from cosim.optimal.task import Task

__all__ = ["PlanProblem"]

FloatArray = NDArray[np.float64]


class PlanProblem:
    """Discrete problem of one case: controls ``z`` embedded into the full inputs ``v``."""

    #: Critical damping's sqrt is regularised near k = 0 over this fraction of d̄3.
    CRITICAL_SMOOTHING = 1e-2

    def __init__(self, model: PlanModel, task: Task, scheme: str) -> None:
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
            k_unit = model.stiffness(np.zeros(model.n), replaced(self.base, names.index("u2"), 1.0))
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
