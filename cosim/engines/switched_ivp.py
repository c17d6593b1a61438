"""The switched engine's general path: SciPy ``solve_ivp`` between edges and events.

Between two known instants (PWM edges, computed in advance from the carrier; command
updates) the configuration of the gates is fixed and Radau integrates the full state —
circuit and mechanism in one vector — with state events for every diode and avalanche
clamp that could commute and for the shaft's stick / slip (`cosim.engines.events`:
a moving shaft stops where its speed reaches zero, a held one breaks away where the net
torque overcomes friction; the direction drives the bridge's role swap). Each event is
located to solver tolerance, the diode states are made consistent again, and
integration restarts. Energies are integrated alongside as extra states, so
every result carries a ledger whose residual measures the error.

Any system takes this path (nonlinear mechanics, time-dependent sources); the exact
propagator of `cosim.engines.switched` falls back to it, and it is its reference.
"""

from __future__ import annotations

import time as _time

import numpy as np
from scipy.integrate import solve_ivp

from cosim.control import PWM
from cosim.engines.events import (
    I_HYST,
    V_HYST,
    EventBook,
    breakaway,
    breakaway_margins,
    consistent_diodes,
    shaft_mode,
    stop_margin,
)
from cosim.engines.run import Run
from cosim.engines.switched_common import (
    CycleSums,
    Sampler,
    finish,
    period_cuts,
    periods,
)
from cosim.result import Result

__all__ = ["run_solve_ivp"]


def run_solve_ivp(run: Run, *, rtol: float, atol: float) -> Result:
    """Simulate ``run`` with ``solve_ivp`` (Radau, exact Jacobian) between edges and events.

    Parameters
    ----------
    run : Run
        System, schedule, ``t_span`` [s] and initial state.
    rtol, atol : float
        Relative [1] and absolute [SI] tolerances of ``solve_ivp``.
    """
    return _IvpRun(run, rtol, atol).result()


class _IvpRun:
    """The state of one run on this path: the extended state, diodes, shaft mode.

    The shaft mode is +1 / -1 moving, 0 held by friction (a shaft at rest starts held);
    ``gate_dir`` is the direction the bridge's gates are laid for (the last one moved).

    The integrated vector ``y`` is the state ``X`` (``n``), the energy integrals
    (``n_e``: every branch's absorbed power, the mechanism's power terms, every motor's
    shaft power) and ``∫X dt`` (``n``, for the cycle averages).
    """

    def __init__(self, run: Run, rtol: float, atol: float) -> None:
        self.t_wall = _time.perf_counter()
        self.run, self.rtol, self.atol = run, rtol, atol
        cs = self.cs = run.compiled
        cc = self.cc = cs.circuit
        n = self.n = cs.n
        self.nb, self.nv = cc.nb, cc.nv
        self.nmp = len(cs.mech_power_names)
        self.n_e = self.nb + self.nmp + len(cs.couplings)
        X = run.x0.copy()
        self.y = np.concatenate([X, np.zeros(self.n_e), np.zeros(n)])
        self.diodes = tuple([False] * cs.diode_count)
        self.direction = shaft_mode(X[cs.shaft_index])
        self.gate_dir = self.direction or 1  # the bridge logic needs a direction when held
        self.out = Sampler(run)
        self.key = None
        self.book = EventBook(run.system.name, run.system.pwm.period)
        self.stats = {"segments": 0, "events": 0, "rhs_calls": 0, "pwm_periods": 0}
        self.cycles = CycleSums()
        self.tq = np.array([c.torque_per_amp for c in cs.couplings])
        self.ci = np.array([c.state_index for c in cs.couplings], dtype=int)
        self.ivs: dict[str, tuple[float, float]] = {}
        self.int_z = np.zeros(self.nv + self.nb)

    def jacobian(self, cfg, uvec, dirn):
        """``jac(t, y)`` of `rhs` in configuration ``cfg`` (None: nonlinear mechanics)."""
        cs = self.cs
        if not cs.mech_affine:
            return None
        n, nb, nv, nmp, n_e = self.n, self.nb, self.nv, self.nmp, self.n_e
        tq, sidx = self.tq, cs.shaft_index
        N = n + n_e + n
        A, _ = cs.full_matrices(cfg, uvec, dirn)
        if dirn == 0:  # held: the speed is exactly zero, and stays so
            A[sidx], A[:, sidx] = 0.0, 0.0
        G, h, vr = cfg.G, cfg.h, cfg.v_rows
        VG, Vh = vr @ G, vr @ h
        Gi, hi = G[nv:], h[nv:]
        quads = cs.mech_power_quadratics(uvec, dirn)
        J = np.zeros((N, N))
        J[:n, :n] = A
        J[n + n_e :, :n] = np.eye(n)

        def jac(t, yy):
            Xc = yy[:n]
            v = VG @ Xc + Vh
            i = Gi @ Xc + hi
            J[n : n + nb, :n] = v[:, None] * Gi + i[:, None] * VG
            xm = Xc[cs.ns :]
            for r, (H, g, _c) in enumerate(quads):
                J[n + nb + r, :] = 0.0
                J[n + nb + r, cs.ns : n] = (H + H.T) @ xm + g
            for m, c in enumerate(cs.couplings):
                row = n + nb + nmp + m
                J[row, :] = 0.0
                J[row, c.state_index] += tq[m] * Xc[sidx]
                J[row, sidx] += tq[m] * Xc[c.state_index]
            return J

        return jac

    def rhs(self, cfg, uvec, dirn):
        """``rhs(t, y)``: the extended state's derivative in configuration ``cfg``."""
        cs, n, nv, stats = self.cs, self.n, self.nv, self.stats
        tq, ci, sidx = self.tq, self.ci, cs.shaft_index
        G, h, Ae, be, vr = cfg.G, cfg.h, cfg.Ae, cfg.be, cfg.v_rows

        def rhs(t, yy):
            stats["rhs_calls"] += 1
            Xc = yy[:n]
            z = G @ Xc + h
            dX = np.empty(n)
            dX[: cs.ns] = Ae @ Xc + be
            xm = Xc[cs.ns :]
            dX[cs.ns :] = cs.mech_rhs(xm, Xc[ci], uvec, dirn)
            if dirn == 0:
                dX[sidx] = 0.0  # held by friction
            pb = (vr @ z) * z[nv:]
            pm = cs.mech_powers(xm, uvec, dirn)
            ps = tq * Xc[ci] * Xc[sidx]
            return np.concatenate([dX, pb, pm, ps, Xc])

        return rhs

    def accel(self, y: np.ndarray, uvec, dirn: int) -> float:
        """Shaft acceleration [rad/s²] at ``y`` were friction acting for direction ``dirn``."""
        cs, n = self.cs, self.n
        rhs = cs.mech_rhs(y[cs.ns : n], y[self.ci], uvec, dirn)
        return float(rhs[cs.shaft_index - cs.ns])

    def events(self, cfg, diodes_now, dirn, uvec) -> list:
        """Terminal events: every diode / clamp that could commute, then the shaft's:
        its stop (moving) or its two break-aways, forwards and backwards (held)."""
        n, nv, cc = self.n, self.nv, self.cc
        evs = []
        G, h, vr = cfg.G, cfg.h, cfg.v_rows
        for j, k in enumerate(cc.diode_index):
            if diodes_now[j]:
                gi, hi = G[nv + k], h[nv + k]

                def ev(t, yy, gi=gi, hi=hi):
                    return gi @ yy[:n] + hi + I_HYST

                ev.direction = -1
            else:
                gv, hv = vr[k] @ G, vr[k] @ h - cc.e_states[k, 1]

                def ev(t, yy, gv=gv, hv=hv):
                    return gv @ yy[:n] + hv - V_HYST

                ev.direction = 1
            ev.terminal = True
            evs.append(ev)
        sidx = self.cs.shaft_index
        if dirn != 0:

            def stop(t, yy):
                return stop_margin(dirn, yy[sidx])

            stop.direction = -1
            shaft = [stop]
        else:

            def ahead(t, yy):
                return breakaway_margins(self.accel(yy, uvec, 1), 0.0)[0]

            def back(t, yy):
                return breakaway_margins(0.0, self.accel(yy, uvec, -1))[1]

            ahead.direction, back.direction = 1, -1
            shaft = [ahead, back]
        for ev in shaft:
            ev.terminal = True
        return evs + shaft

    def period(self, t_period: float, p_end: float) -> None:
        """Integrate one PWM period ``[t_period, p_end]`` [s] and book its cycle averages."""
        system, cs, n, n_e = self.run.system, self.cs, self.n, self.n_e
        inputs = self.run.schedule.at(t_period)
        uvec = cs.input_vector(inputs)
        duties = system.damper.gate_duties(inputs["u"], self.gate_dir)
        cuts, self.ivs = system.pwm.edges(duties, t_period)
        y_start = self.y.copy()
        self.int_z = np.zeros(self.nv + self.nb)
        for ta, tb in period_cuts(cuts, p_end):
            t = ta
            while t < tb:
                t = self.piece(t, tb, uvec, inputs, t_period)
        self.stats["pwm_periods"] += 1
        y = self.y
        self.cycles.add(
            t_period,
            p_end - t_period,
            y[n + n_e :] - y_start[n + n_e :],
            self.int_z,
            y[n : n + n_e] - y_start[n : n + n_e],
        )

    def piece(self, t: float, tb: float, uvec, inputs, t_period: float) -> float:
        """Integrate from ``t`` to the edge ``tb`` or the first event before it [s]; its end."""
        cs, n, n_e = self.cs, self.n, self.n_e
        if self.direction == 0:
            mode = breakaway(self.accel(self.y, uvec, 1), self.accel(self.y, uvec, -1))
            if mode:  # the net torque overcomes friction already: break away at once
                self.book.record(t, "breakaway")
                self.stats["events"] += 1
                self.set_mode(mode, inputs, t_period)
        gates = PWM.gates_at(self.ivs, 0.5 * (t + tb))
        self.diodes, cfg = consistent_diodes(cs, self.y[:n], gates, self.diodes, t)
        evs = self.events(cfg, self.diodes, self.direction, uvec)
        # The leakage of blocking switches makes some configurations very
        # stiff (L / R_off ~ ns): an implicit method with the exact Jacobian.
        sol = solve_ivp(
            self.rhs(cfg, uvec, self.direction),
            (t, tb),
            self.y,
            method="Radau",
            jac=self.jacobian(cfg, uvec, self.direction),
            rtol=self.rtol,
            atol=self.atol,
            events=evs,
            dense_output=self.out.pending(tb),
        )
        self.stats["segments"] += 1
        if sol.status == -1:
            raise RuntimeError(f"switched integration failed at t = {t:.9g} s: {sol.message}")
        fired = [j for j, te in enumerate(sol.t_events) if len(te)]
        y_prev = self.y
        if sol.status == 1 and fired:
            t_new = self.commute(sol, fired, inputs, t_period)
        else:
            self.y = sol.y[:, -1].copy()
            t_new = tb
        # ∫z over the piece: affine in X within one configuration.
        dIX = self.y[n + n_e :] - y_prev[n + n_e :]
        self.int_z += cfg.G @ dIX + cfg.h * (t_new - t)
        ts = self.out.take(t_new)
        if len(ts):  # the solver's dense output (at its tolerance)
            Xs = sol.sol(ts)[:n].T
            Xs[ts == t] = y_prev[:n]
            self.out.add(ts, Xs, cfg.key)
        self.out.end(t_new, self.y[:n], cfg.key)
        self.key = cfg.key
        return t_new

    def set_mode(self, mode: int, inputs, t_period: float) -> None:
        """Shaft mode ``mode``; a new direction lays the bridge's gates for it."""
        self.direction = mode
        if mode and mode != self.gate_dir:
            self.gate_dir = mode
            duties = self.run.system.damper.gate_duties(inputs["u"], mode)
            _, self.ivs = self.run.system.pwm.edges(duties, t_period)

    def commute(self, sol, fired: list[int], inputs, t_period: float) -> float:
        """Take the earliest of the ``fired`` events: book it, flip its diode or the
        shaft's mode (and the bridge's gate pattern); its instant [s]."""
        j = min(fired, key=lambda jj: sol.t_events[jj][0])
        te = float(sol.t_events[j][0])
        y = sol.y_events[j][0].copy()
        nd = len(self.diodes)
        if j >= nd:
            kind = "direction" if self.direction != 0 else "breakaway"
        else:
            name = self.cc.circuit.branches[self.cc.diode_index[j]].name
            kind = f"{name}:{'off' if self.diodes[j] else 'on'}"
        self.book.record(te, kind)
        self.stats["events"] += 1
        if kind == "direction":
            # Speed reached zero: hold the shaft; the break-away rule decides at the
            # start of the next piece whether it reverses or sticks.
            self.direction = 0
            y[self.cs.shaft_index] = 0.0
        elif kind == "breakaway":
            self.set_mode(1 if j == nd else -1, inputs, t_period)
        else:
            d = list(self.diodes)
            d[j] = not d[j]
            self.diodes = tuple(d)
        self.y = y
        return te

    def result(self) -> Result:
        """Integrate every period of the run and assemble its `Result`."""
        for t_period, p_end in periods(self.run):
            self.period(t_period, p_end)
        cs, n, n_e, y = self.cs, self.n, self.n_e, self.y
        self.stats["method"] = "solve_ivp"
        key = self.key
        if key is None:
            key = cs.key({g: False for g in cs.gate_names}, self.diodes)
        return finish(
            self.run,
            *self.out.result(y[:n], key),
            y[n : n + n_e].copy(),
            y[:n].copy(),
            self.stats,
            self.t_wall,
            self.cycles.lists(),
            self.book.log(),
        )
