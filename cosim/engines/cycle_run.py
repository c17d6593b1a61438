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
from typing import Any

import numpy as np

from cosim.engines.averaged import _AveragedRun
from cosim.engines.cycle import ERROR_LIMIT, CycleModel, cycle_model

__all__ = ["CycleRun", "error_estimate", "latched", "simulate_cycle"]

#: The within-period swings the frozen periods measured, as output signals.
_RIPPLES = (("cycle.ripple", "N·m·s"), ("cycle.ripple_rege", "J"))


class CycleRun(_AveragedRun):
    """`_AveragedRun` with the cycle tables as its circuit average (no held patterns)."""

    #: Fifth order: the tables are 1e-3 accurate, the integrator need not be 1e-9 (on
    #: the MACCEPA-VD reach half the evaluations of DOP853 for the same result to 1e-6).
    method = "RK45"

    def __init__(self, run, model: CycleModel) -> None:
        run = latched(run)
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


def simulate_cycle(run, *, rtol: float = 1e-6, atol: float = 1e-9, n_samples: int = 400):
    """Integrate the slow states with the switched circuit's exact cycle averages.

    Parameters
    ----------
    run : Run
        System, schedule, ``t_span`` [s] and initial state (`cosim.engines.run.make_run`);
        the fast (inductor) states start at their cycle averages whatever ``run.x0`` says.
    rtol, atol : float
        Tolerances of the slow integrator (DOP853).
    n_samples : int
        Output samples over ``t_span``.

    Returns
    -------
    Result
        ``fidelity == "cycle"``; ``stats`` has ``error_estimate`` [1] and its parts
        (`error_estimate`), ``trusted`` (estimate <= `ERROR_LIMIT`) and the tables' sizes.
    """
    t_wall = _time.perf_counter()
    model = cycle_model(run.system)
    b0, bt0 = model.builds, model.build_time
    if not model.tables:
        _reach(model, run)
    cr = CycleRun(run, model)
    cr.integrate(dict(rtol=rtol, atol=atol, max_step=np.inf), n_samples)
    result = cr.result(t_wall)
    result.stats["table_runs"] = model.builds - b0
    result.stats["table_time"] = model.build_time - bt0
    return result


def _reach(model: CycleModel, run) -> None:
    """Load or build the tables a run will read, over the speeds the averaged model
    reaches on the same run (a cheap forecast; a table that falls short is extended)."""
    from cosim.engines.averaged import simulate_averaged

    cs = model.cs
    w0 = float(run.x0[cs.shaft_index])
    try:
        w = np.asarray(simulate_averaged(run)[cs.state_names[cs.shaft_index]], dtype=float)
    except Exception:  # noqa: BLE001 - only a forecast: the run extends what it needs
        w = np.array([w0])
    for sign in (1, -1):
        reach = float(np.max(sign * np.append(w, w0), initial=0.0))
        if reach > 0.0 or (sign > 0 and w0 == 0.0):
            model.table(sign, reach)


def error_estimate(model: CycleModel, result, schedule, x0: np.ndarray) -> dict[str, Any]:
    """Estimated relative error of a cycle run against the switched model [1].

    The sum of three parts, each a relative error the frozen, settled circuit of the
    cycle model leaves out:

    - ``table``: the interpolation error of the tables read (`CycleTable.error`);
    - ``ripple``: half the speed ripple over a PWM period relative to the speed,
      ``ΔΩ / (2|ω|)`` with ``ΔΩ = ∫(τ − τ̄)dt / J`` from the frozen period's torque (the
      largest over the run, speeds floored at a tenth of the run's largest): how far the
      switched trajectory departs from the cycle model's within a period;
    - ``lag``: the circuit does not follow the slow state and the command at once but
      within its slowest fast time constant ``τ_c``: ``τ_c`` times the total variation
      of the motors' shaft power (command steps, and the start from ``x0``'s currents,
      included) over the run's energy ``∫|P| dt``;
    - ``phase``: energies read at an instant inside a PWM period depart from the mean
      rate's by up to the period's swing of ``∫(p_rege − p̄_rege) dt``; at the run's end,
      over the energy regenerated.
    """
    cs = model.cs
    w = np.asarray(result[cs.state_names[cs.shaft_index]], dtype=float)
    t = np.asarray(result.t, dtype=float)
    if len(t) < 2:
        return {"error_estimate": 0.0, "error_parts": {}, "trusted": True}
    floor = max(0.1 * float(np.max(np.abs(w))), 1e-9)
    ripple = np.asarray(result["cycle.ripple"], dtype=float) / cs.inertia
    r_part = float(np.max(0.5 * ripple / np.maximum(np.abs(w), floor)))
    tau_c = model.fast_time_constant()
    P = np.abs(sum(result[f"{c.name}.torque"] for c in cs.couplings) * w)
    energy = float(np.trapezoid(P, t))
    # The start: the switched run begins with x0's currents, the cycle model settled.
    X_first = np.array([result[n][0] for n in cs.state_names])
    p0 = abs(sum(c.torque_per_amp * (X_first - x0)[c.state_index] for c in cs.couplings) * w[0])
    variation = float(np.sum(np.abs(np.diff(P)))) + p0
    lag = tau_c * variation / energy if energy > 0 else 0.0
    # Energies read at an instant inside a period: the within-period swing of the
    # regenerated energy about its mean rate, at the end, over what was regenerated.
    e_rege = abs(float(result.ledger.E_rege))
    swing = float(np.asarray(result["cycle.ripple_rege"])[-1])
    phase = swing / e_rege if e_rege > 0 else 0.0
    tables = [tab.error for tab in model.tables.values()]
    parts = {
        "table": max(tables) if tables else 0.0,
        "ripple": r_part,
        "lag": float(lag),
        "phase": phase,
    }
    total = float(sum(parts.values()))
    return {"error_estimate": total, "error_parts": parts, "trusted": total <= ERROR_LIMIT}
