"""The switched engine: the circuit at PWM resolution, coupled to the link.

Between two known instants (PWM edges, computed in advance from the carrier; command
updates) the configuration of the gates is fixed and SciPy ``solve_ivp`` integrates the
full state — circuit and mechanism in one vector — with state events for every diode and
avalanche clamp that could commute and for the shaft direction (which drives the
bridge's role swap). Each event is located to solver tolerance, the diode states are
made consistent again, and integration restarts. Energies are integrated alongside as
extra states, so every result carries a ledger whose residual measures the error.
"""

from __future__ import annotations

import time as _time

import numpy as np
from scipy.integrate import solve_ivp

from cosim.compiled import CompiledSystem, compile_system
from cosim.errors import ChatteringError
from cosim.inputs import Schedule
from cosim.result import EventLog, build_result
from cosim.system import System

__all__ = ["simulate_switched"]

#: Hysteresis of diode commutation: current [A] and voltage [V] margins.
I_HYST = 1e-9
V_HYST = 1e-9
#: Events closer together than this fraction of a PWM period count as piling up.
PILE_WINDOW = 1e-9
PILE_LIMIT = 60


def _period_edges(system: System, duties: dict[str, float], t_start: float):
    """On/off instants of every gate in the period starting at ``t_start`` [s]."""
    pwm = system.pwm
    cuts = {t_start, t_start + pwm.period}
    ivs = {}
    for g, d in duties.items():
        on, off = pwm.on_interval(d)
        ivs[g] = (t_start + on, t_start + off)
        cuts.update(ivs[g])
    return sorted(cuts), ivs


def _gates_at(ivs: dict[str, tuple[float, float]], t_mid: float) -> dict[str, bool]:
    return {g: on <= t_mid < off for g, (on, off) in ivs.items()}


def simulate_switched(
    system: System,
    schedule: Schedule,
    t_span: tuple[float, float],
    *,
    rtol: float = 1e-8,
    atol: float = 1e-11,
    method: str = "auto",
):
    """Simulate the switched circuit and mechanism over ``t_span`` [s]; see module docstring."""
    t_wall = _time.perf_counter()
    cs: CompiledSystem = compile_system(system)
    cc = cs.circuit
    n, nb = cs.n, cc.nb
    nmp = len(cs.mech_power_names)
    ncp = len(cs.couplings)
    n_e = nb + nmp + ncp  # energy integrals
    X = cs.x0.copy()
    init_e = getattr(system, "_initial_electrical", {})
    for k, v in init_e.items():
        X[cs.state_names.index(k)] = v
    y = np.concatenate([X, np.zeros(n_e), np.zeros(n)])  # state, energies, ∫X dt
    t0, t1 = t_span
    T = system.pwm.period
    diodes = tuple([False] * cs.diode_count)
    direction = 1 if X[cs.shaft_index] >= 0 else -1
    rows_t, rows_y, rows_key = [t0], [y.copy()], []
    event_times: list[float] = []
    event_kinds: list[str] = []
    counts: dict[str, int] = {}
    stats = {"segments": 0, "events": 0, "rhs_calls": 0, "pwm_periods": 0}
    # Cycle-average accumulators.
    cyc_t, cyc_int_X, cyc_int_z, cyc_E = [], [], [], []
    diode_k = cc.diode_index
    nv = cc.nv
    sidx = cs.shaft_index
    tq = np.array([c.torque_per_amp for c in cs.couplings])
    ci = np.array([c.state_index for c in cs.couplings], dtype=int)

    N = n + n_e + n
    affine = cs.mech_affine

    def make_jac(cfg, uvec, dirn):
        if not affine:
            return None
        A, _ = cs.full_matrices(cfg, uvec, dirn)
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

    def make_rhs(cfg, uvec, dirn):
        G, h, Ae, be, vr = cfg.G, cfg.h, cfg.Ae, cfg.be, cfg.v_rows

        def rhs(t, yy):
            stats["rhs_calls"] += 1
            Xc = yy[:n]
            z = G @ Xc + h
            dX = np.empty(n)
            dX[: cs.ns] = Ae @ Xc + be
            xm = Xc[cs.ns :]
            dX[cs.ns :] = cs.mech_rhs(xm, Xc[ci], uvec, dirn)
            pb = (vr @ z) * z[nv:]
            pm = cs.mech_powers(xm, uvec, dirn)
            ps = tq * Xc[ci] * Xc[sidx]
            return np.concatenate([dX, pb, pm, ps, Xc])

        return rhs

    def make_events(cfg, diodes_now, dirn):
        evs = []
        G, h, vr = cfg.G, cfg.h, cfg.v_rows
        for j, k in enumerate(diode_k):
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

        def flip(t, yy):
            return yy[sidx]

        flip.terminal = True
        flip.direction = -dirn
        evs.append(flip)
        return evs

    t_period = t0
    pile_t, pile_n = -np.inf, 0
    while t_period < t1 - 1e-15 * max(1.0, abs(t1)):
        inputs = schedule.at(t_period)
        uvec = cs.input_vector(inputs)
        duties = system.damper.gate_duties(inputs["u"], direction)
        cuts, ivs = _period_edges(system, duties, t_period)
        p_end = min(t_period + T, t1)
        cuts = [c for c in cuts if c < p_end] + [p_end]
        y_start = y.copy()
        int_z = np.zeros(nv + nb)
        for ta, tb in zip(cuts[:-1], cuts[1:], strict=True):
            if tb <= ta:
                continue
            t = ta
            while t < tb:
                gates = _gates_at(ivs, 0.5 * (t + tb))
                diodes, cfg = cs.consistent_diodes(y[:n], gates, diodes, t)
                rhs = make_rhs(cfg, uvec, direction)
                evs = make_events(cfg, diodes, direction)
                # The leakage of blocking switches makes some configurations very
                # stiff (L / R_off ~ ns): an implicit method with the exact Jacobian.
                sol = solve_ivp(
                    rhs,
                    (t, tb),
                    y,
                    method="Radau",
                    jac=make_jac(cfg, uvec, direction),
                    rtol=rtol,
                    atol=atol,
                    events=evs,
                )
                stats["segments"] += 1
                if sol.status == -1:
                    raise RuntimeError(
                        f"switched integration failed at t = {t:.9g} s: {sol.message}"
                    )
                fired = [j for j, te in enumerate(sol.t_events) if len(te)]
                y_prev = y
                if sol.status == 1 and fired:
                    j = min(fired, key=lambda jj: sol.t_events[jj][0])
                    te = float(sol.t_events[j][0])
                    y = sol.y_events[j][0].copy()
                    kind = (
                        "direction"
                        if j == len(evs) - 1
                        else (
                            f"{cc.circuit.branches[diode_k[j]].name}:{'off' if diodes[j] else 'on'}"
                        )
                    )
                    event_times.append(te)
                    event_kinds.append(kind)
                    counts[kind.split(":")[0] if kind == "direction" else kind] = (
                        counts.get(kind, 0) + 1
                    )
                    stats["events"] += 1
                    if kind == "direction":
                        direction = -direction
                        y[sidx] = direction * 1e-12
                        duties = system.damper.gate_duties(inputs["u"], direction)
                        _, ivs = _period_edges(system, duties, t_period)
                    else:
                        d = list(diodes)
                        d[j] = not d[j]
                        diodes = tuple(d)
                    if te - pile_t < PILE_WINDOW * T:
                        pile_n += 1
                        if pile_n > PILE_LIMIT:
                            raise ChatteringError(
                                f"{system.name}: {pile_n} commutations within "
                                f"{PILE_WINDOW * T:.3g} s at t = {te:.9g} s ({kind}); the circuit chatters"
                            )
                    else:
                        pile_t, pile_n = te, 0
                    t_new = te
                else:
                    y = sol.y[:, -1].copy()
                    t_new = tb
                # ∫z over the piece: affine in X within one configuration.
                dIX = y[n + n_e :] - y_prev[n + n_e :]
                int_z += cfg.G @ dIX + cfg.h * (t_new - t)
                rows_t.append(t_new)
                rows_y.append(y.copy())
                rows_key.append(cfg.key)
                t = t_new
        stats["pwm_periods"] += 1
        dt = p_end - t_period
        cyc_t.append(t_period)
        cyc_int_X.append((y[n + n_e :] - y_start[n + n_e :]) / dt)
        cyc_int_z.append(int_z / dt)
        cyc_E.append((y[n : n + n_e] - y_start[n : n + n_e]) / dt)
        t_period = p_end
    Tm = np.array(rows_t)
    Y = np.array(rows_y)
    Xs = Y[:, :n]
    keys = [
        rows_key[0] if rows_key else cs.key({g: False for g in cs.gate_names}, diodes)
    ] + rows_key
    Z = np.empty((len(Tm), nv + nb))
    P = np.empty((len(Tm), nb))
    for r, (x, key) in enumerate(zip(Xs, keys, strict=True)):
        cfg = cc.configuration(key)
        z = cfg.G @ x + cfg.h
        Z[r] = z
        P[r] = (cfg.v_rows @ z) * z[nv:]
    stats["wall_time"] = _time.perf_counter() - t_wall
    stats["configurations"] = cc.cache_size
    stats["periods_per_second"] = stats["pwm_periods"] / stats["wall_time"]
    cycle = {"t": np.array(cyc_t)}
    CX = np.array(cyc_int_X)
    CZ = np.array(cyc_int_z)
    CE = np.array(cyc_E)
    for j, name in enumerate(cs.state_names):
        cycle[name] = CX[:, j]
    for k, b in enumerate(cc.circuit.branches):
        cycle[f"{b.name}.i"] = CZ[:, nv + k]
        cycle[f"{b.name}.p"] = CE[:, k]
    for _m, c in enumerate(cs.couplings):
        cycle[f"{c.name}.torque"] = c.torque_per_amp * CX[:, c.state_index]
    st_idx = [
        k
        for k, b in enumerate(cc.circuit.branches)
        if b.element == system.damper.storage and b.role in ("load", "storage")
    ]
    cycle["p_rege"] = CE[:, st_idx].sum(axis=1)
    events = EventLog(np.array(event_times), event_kinds, counts)
    return build_result(
        system,
        "switched",
        Tm,
        Xs,
        Z,
        P,
        Y[:, n : n + n_e],
        schedule,
        stats,
        cycle=cycle,
        events=events,
    )
