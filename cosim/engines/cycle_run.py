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

__all__ = ["CycleRun", "latched"]


class CycleRun(_AveragedRun):
    """`_AveragedRun` with the cycle tables as its circuit average (no held patterns)."""

    def __init__(self, run, model: CycleModel) -> None:
        run = latched(run)
        super().__init__(run, hold_diodes=False, exact=False)
        self.model = model  # type: ignore[assignment]
        self._memo: dict = {}

    def rhs(self, t: float, y: np.ndarray, inputs: dict[str, float], uvec: np.ndarray, mode: int):
        """Derivatives of ``y``; with affine mechanics and no capacitor, from matrices
        fixed per command (the same rows as `_AveragedRun.rhs`, without its lookups)."""
        if not self.cs.mech_affine or self.model.caps:
            return super().rhs(t, y, inputs, uvec, mode)
        self.nfev += 1
        key = (float(inputs["u"]), uvec.tobytes(), mode, self.gate_dir)
        fn = self._memo.get(key)
        if fn is None or not fn.covers(y):
            fn = self._memo[key] = _AffineRhs(self, float(inputs["u"]), uvec, mode, y)
        return fn(y)

    def result(self, t_wall: float):
        """The run's `Result` (``fidelity == "cycle"``) with its error estimate."""
        from cosim.result import build_result

        _cs, model = self.cs, self.model
        T, X, Z, P, ripple, energy = self._samples()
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
        result.data.put("cycle.ripple", ripple)
        result.signals["cycle.ripple"] = "N·m·s"
        stats.update(error_estimate(model, result, run.schedule))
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
        cols = np.empty((len(T), L["ripple"].stop))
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
        return T, X, cols[:, L["z"]], cols[:, L["p"]], cols[:, L["ripple"]][:, 0], Y[:, nslow:]


def latched(run):
    """``run`` with every input update moved to the next PWM period start.

    The switched engine reads the inputs once a period, at its start, and holds them to
    its end (`simulate_switched`): an update between period starts acts from the next
    one. The cycle averages are the switched circuit's, so their run does the same (at
    490.2 Hz a 50 Hz command update waits up to 2.04 ms of its 20 ms).
    """
    import dataclasses

    from cosim.inputs import Schedule

    sched, (t0, t1) = run.schedule, run.t_span
    T = run.system.pwm.period
    k = np.ceil((np.asarray(sched.times, dtype=float) - t0) / T - 1e-9)
    times = t0 + np.maximum(k, 0.0) * T
    # Several updates within one period: the last one is what the period start reads.
    last = np.append(np.diff(times) > 0.0, True)
    keep = last & (times < t1)
    keep[0] = True
    times = times[keep]
    if len(times) == len(sched.times) and np.array_equal(times, sched.times):
        return run
    values = {name: np.asarray(v)[keep] for name, v in sched.values.items()}
    return dataclasses.replace(run, schedule=Schedule(times, values))


class _AffineRhs:
    """The cycle right-hand side of affine mechanics under one command and shaft mode."""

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
        dm = self.jx @ xm + self.ji @ im + self.bm
        if self.mode == 0:
            dm[self.shaft_m] = 0.0
        parts = [dm, col[self.p]]
        if len(self.c):
            parts.append((self.H @ xm) @ xm + self.g @ xm + self.c)
        parts.append(self.tpa * im * w)
        return np.concatenate(parts)
