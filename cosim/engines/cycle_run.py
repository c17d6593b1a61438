"""One cycle-fidelity run: the averaged engine's slow integrator reading the cycle tables.

The averaged engine integrates the slow states (mechanics, capacitor voltages) and the
ledger's energy integrals, with the shaft's stick/slip as events and the integration
split at every command change. Its circuit averages come from a model with an
``average(X, inputs, direction, t)`` method; here that model is the `CycleModel` (exact
cycle averages of the switched circuit) instead of the L → 0 pattern average. Nothing
else differs, so the two fast fidelities differ only where the physics does.
"""

from __future__ import annotations

import time as _time

import numpy as np

from cosim.engines.averaged import _AveragedRun
from cosim.engines.cycle import CycleModel, error_estimate

__all__ = ["CycleRun"]

#: The within-period swings the frozen periods measured, as output signals.
_RIPPLES = (("cycle.ripple", "N·m·s"), ("cycle.ripple_rege", "J"))


class CycleRun(_AveragedRun):
    """`_AveragedRun` with the cycle tables as its circuit average (no held patterns)."""

    #: Fifth order: the tables are 1e-3 accurate, the integrator need not be 1e-9 (on
    #: the MACCEPA-VD reach half the evaluations of DOP853 for the same result to 1e-6).
    method = "RK45"

    def __init__(self, run, model: CycleModel) -> None:
        super().__init__(run, hold_diodes=False, exact=False)
        self.model = model  # type: ignore[assignment]
        self._memo: dict = {}

    def rhs(self, t: float, y: np.ndarray, inputs: dict[str, float], uvec: np.ndarray, mode: int):
        """Derivatives of ``y``; without capacitors, from a form fixed per command
        (`_SlowRhs`: the same rows as `_AveragedRun.rhs`, without its lookups)."""
        if self.model.caps:
            return super().rhs(t, y, inputs, uvec, mode)
        self.nfev += 1
        key = (float(inputs["u"]), uvec.tobytes(), mode, self.gate_dir)
        fn = self._memo.get(key)
        if fn is None or not fn.covers(y):
            fn = self._memo[key] = _SlowRhs(self, float(inputs["u"]), uvec, mode, y)
        return fn(y)

    def result(self, t_wall: float):
        """The run's `Result` (``fidelity == "cycle"``) with its error estimate."""
        from cosim.result import build_result

        _cs, model = self.cs, self.model
        T, X, Z, P, ripples, energy = self._samples()
        stats = {
            "wall_time": 0.0,
            "rhs_calls": self.nfev,
            "direction_events": self.n_events,
            "tables": {
                ("+" if s > 0 else "-"): {**tab.stats, "error": tab.error}
                for s, tab in model.tables.items()
            },
        }
        run = self.run
        result = build_result(
            run.system, "cycle", T, X, Z, P, energy, run.schedule, stats, cycle=None, events=None
        )
        for (name, unit), col in zip(_RIPPLES, ripples.T, strict=True):
            result.data.put(name, col)
            result.signals[name] = unit
        stats.update(error_estimate(model, result, run.schedule, run.x0))
        stats["wall_time"] = _time.perf_counter() - t_wall
        return result

    def _samples(self):
        """Output arrays ``(T, X, Z, P, ripple, energy integrals)`` of the pieces."""
        model, cs = self.model, self.cs
        slow, nslow = self.slow, self.nslow
        L = model.layout
        T = np.concatenate([p[0] for p in self.pieces])
        Y = np.vstack([p[1] for p in self.pieces])
        X = np.repeat(self.X0[None, :], len(T), axis=0)
        X[:, slow] = Y[:, :nslow]
        cols = np.empty((len(T), L["ripple_rege"].stop))
        r = 0
        for t, _y, _form, inputs in self.pieces:
            rows = slice(r, r + len(t))
            sign = np.where(X[rows, cs.shaft_index] >= 0, 1, -1)
            for sg in (1, -1):
                sel = np.flatnonzero(sign == sg) + r
                if len(sel):
                    cols[sel] = model.columns_many(X[sel], float(inputs["u"]), sg)
            r += len(t)
        fast = model.fast
        X[:, fast] = cols[:, L["X"]][:, fast]
        ripples = cols[:, L["ripple"].start : L["ripple_rege"].stop]
        return T, X, cols[:, L["z"]], cols[:, L["p"]], ripples, Y[:, nslow:]


class _SlowRhs:
    """The cycle right-hand side under one command and shaft mode (no capacitors).

    Affine mechanics as matrices (`CompiledSystem.mech_linear`), others through their
    compiled right-hand side; the circuit's averages from the table's speed slice.
    """

    def __init__(self, run: CycleRun, u: float, uvec: np.ndarray, mode: int, y: np.ndarray):
        cs, model = run.cs, run.model
        nslow, L = run.nslow, model.layout
        sign = mode if mode != 0 else run.gate_dir
        self.sslow = run.sslow
        speed = float(y[self.sslow])
        self.table = model.table(sign, speed)
        self.top = float(np.max(np.abs(self.table.axes[0].nodes)))
        self.slice = model.speed_slice(self.table, u, sign)
        self.zero = float(self.table.axes[0].nodes[0 if sign > 0 else -1])
        self.sign, self.mode = sign, mode
        self.coup = L["X"].start + np.array([c.state_index for c in cs.couplings], dtype=int)
        self.p = L["p"]
        self.mrows = np.arange(nslow - cs.nm, nslow)
        self.cs, self.uvec = cs, uvec
        self.affine = cs.mech_affine
        if not self.affine:
            self.shaft_m = cs.shaft_index - cs.ns
            self.tpa = np.array([c.torque_per_amp for c in cs.couplings])
            self.nslow = nslow
            return
        self.jx, self.ji, self.bm = cs.mech_linear(uvec, mode)
        quads = cs.mech_power_quadratics(uvec, mode)
        self.H = np.array([q[0] for q in quads]).reshape(len(quads), cs.nm, cs.nm)
        self.g = np.array([q[1] for q in quads]).reshape(len(quads), cs.nm)
        self.c = np.array([q[2] for q in quads])
        self.tpa = np.array([c.torque_per_amp for c in cs.couplings])
        self.shaft_m = cs.shaft_index - cs.ns
        self.nslow = nslow

    def covers(self, y: np.ndarray) -> bool:
        return abs(float(y[self.sslow])) <= self.top

    def __call__(self, y: np.ndarray) -> np.ndarray:
        w = float(y[self.sslow])
        col = self.slice.at(self.zero if self.sign * w < 0 else w)
        im = col[self.coup]
        xm = y[self.mrows]
        if not self.affine:
            cs = self.cs
            dm = cs.mech_rhs(xm, im, self.uvec, self.mode)
            mp = cs.mech_powers(xm, self.uvec, self.mode)
        else:
            dm = self.jx @ xm + self.ji @ im + self.bm
            mp = (self.H @ xm) @ xm + self.g @ xm + self.c if len(self.c) else np.zeros(0)
        if self.mode == 0:
            dm[self.shaft_m] = 0.0
        return np.concatenate([dm, col[self.p], mp, self.tpa * im * w])
