"""The averaged duty-cycle model, derived from the circuit (the L -> 0 limit).

Within one PWM period the gates pass through a sequence of on/off *patterns*; each
pattern lasts a known fraction of the period (from the duties, the alignment, the
resolution and the dead time). In the limit L -> 0 the armature current settles at once
in every pattern, so each cycle-average quantity is the fraction-weighted mean of its
steady value per pattern — the paper's averaging, applied to the real netlist (switch
on-resistances, body diodes and all). `derive_symbolic` gives the same averages as sympy
expressions; with zero switch resistance they reduce to the paper's closed forms.
"""

from __future__ import annotations

import time as _time
from dataclasses import dataclass

import numpy as np
import sympy as sp
from scipy.integrate import solve_ivp

from cosim.compiled import CompiledSystem, compile_system
from cosim.control import PWM
from cosim.inputs import Schedule
from cosim.system import System

__all__ = ["pattern_fractions", "AveragedModel", "simulate_averaged", "derive_symbolic"]


def pattern_fractions(pwm: PWM, duties: dict[str, float]) -> list[tuple[dict[str, bool], float]]:
    """Gate patterns of one PWM period and the fraction of the period each lasts.

    Parameters
    ----------
    pwm : PWM
        The carrier.
    duties : dict
        Gate name -> duty in [0, 1].

    Returns
    -------
    list of (dict, float)
        ``(gate states, fraction)``; fractions sum to one.
    """
    T = pwm.period
    intervals = {g: pwm.on_interval(d) for g, d in duties.items()}
    cuts = sorted({0.0, T, *(x for iv in intervals.values() for x in iv)})
    out: dict[tuple, float] = {}
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        if b - a <= 0:
            continue
        mid = 0.5 * (a + b)
        pat = tuple((g, on <= mid < off) for g, (on, off) in intervals.items())
        out[pat] = out.get(pat, 0.0) + (b - a) / T
    return [(dict(p), f) for p, f in out.items()]


@dataclass
class PatternState:
    """Steady (L -> 0) solution of one gate pattern."""

    fraction: float
    X: np.ndarray  # full state with the settled inductor currents
    z: np.ndarray  # node voltages, branch currents
    power: np.ndarray  # absorbed power per branch [W]
    diodes: tuple[bool, ...]


class AveragedModel:
    """Cycle-average electrical response of a compiled system at a given state."""

    def __init__(self, cs: CompiledSystem) -> None:
        self.cs = cs
        cc = cs.circuit
        self.ind = np.array([j for j, b in enumerate(cc.states) if b.kind == "inductor"], dtype=int)
        self._diodes_memo: dict[tuple, tuple[bool, ...]] = {}

    def settle(self, X: np.ndarray, gates: dict[str, bool], t: float = 0.0) -> PatternState:
        """Settle the inductor currents of ``X`` under one gate pattern (L -> 0)."""
        cs, cc = self.cs, self.cs.circuit
        memo_key = tuple(sorted(gates.items())) + (X[cs.shaft_index] >= 0,)
        diodes = self._diodes_memo.get(memo_key, tuple([False] * cs.diode_count))
        Xs = X.copy()
        for _ in range(50):
            cfg = cc.configuration(cs.key(gates, diodes))
            if len(self.ind):
                A = cfg.Ae[self.ind][:, self.ind]
                rest = cfg.Ae[self.ind] @ np.where(np.isin(np.arange(cs.n), self.ind), 0.0, Xs)
                Xs[self.ind] = np.linalg.solve(A, -(rest + cfg.be[self.ind]))
            new, cfg = cs.consistent_diodes(Xs, gates, diodes, t)
            if new == diodes:
                break
            diodes = new
        self._diodes_memo[memo_key] = diodes
        z = cfg.G @ Xs + cfg.h
        v = cfg.v_rows @ z
        i = z[cc.nv :]
        return PatternState(0.0, Xs, z, v * i, diodes)

    def average(
        self, X: np.ndarray, inputs: dict[str, float], direction: int, t: float = 0.0
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[PatternState]]:
        """Cycle averages at state ``X``: ``(X with mean currents, mean z, mean branch power)``."""
        system = self.cs.system
        duties = system.damper.gate_duties(inputs["u"], direction)
        pats = pattern_fractions(system.pwm, duties)
        Xa = np.zeros_like(X)
        za = None
        pa = None
        states = []
        for gates, frac in pats:
            ps = self.settle(X, gates, t)
            ps.fraction = frac
            states.append(ps)
            Xa += frac * ps.X
            za = frac * ps.z if za is None else za + frac * ps.z
            pa = frac * ps.power if pa is None else pa + frac * ps.power
        return Xa, za, pa, states  # type: ignore[return-value]


def simulate_averaged(
    system: System,
    schedule: Schedule,
    t_span: tuple[float, float],
    *,
    rtol: float = 1e-9,
    atol: float = 1e-12,
    max_step: float = np.inf,
    n_samples: int = 400,
):
    """Integrate the averaged model with SciPy ``solve_ivp`` (LSODA/Radau-free: DOP853).

    The state integrated is the mechanism's plus any capacitor voltages, together with
    the energy integrals of the ledger; inductor currents are algebraic (L -> 0).
    """
    from cosim.result import build_result

    t_wall = _time.perf_counter()
    cs = compile_system(system)
    model = AveragedModel(cs)
    cc = cs.circuit
    ind = model.ind
    slow = np.array([j for j in range(cs.n) if j not in set(ind.tolist())], dtype=int)
    n_pow = cc.nb + len(cs.mech_power_names) + len(cs.couplings)
    X0 = cs.x0.copy()
    nfev = [0]

    def direction_of(X: np.ndarray) -> int:
        return 1 if X[cs.shaft_index] >= 0 else -1

    sslow = list(slow).index(cs.shaft_index)

    def accel(t: float, y: np.ndarray, inputs, uvec, dirn: int) -> float:
        """Shaft acceleration [rad/s²] if friction acted for direction ``dirn``."""
        X = _full(X0, slow, y)
        Xa = model.average(X, inputs, dirn, t)[0]
        return float(cs.mech_rhs(X[cs.ns :], cs.motor_currents(Xa), uvec, dirn)[sidx_m])

    sidx_m = cs.shaft_index - cs.ns

    def rhs(t: float, y: np.ndarray, inputs: dict[str, float], uvec: np.ndarray, mode: int):
        nfev[0] += 1
        X = X0.copy()
        X[slow] = y[: len(slow)]
        # mode 0: the shaft is held by Coulomb friction (speed 0, no acceleration).
        dirn = mode if mode != 0 else gate_dir[0]
        Xa, za, pa, _ = model.average(X, inputs, dirn, t)
        dX = np.zeros(cs.n)
        # Capacitor states: mean capacitor current over C.
        for j, b in enumerate(cc.states):
            if b.kind == "capacitor":
                k = cc.state_branch_index[j]
                dX[j] = za[cc.nv + k] / cc.dyn_values[j]
        xm = X[cs.ns :]
        dX[cs.ns :] = cs.mech_rhs(xm, cs.motor_currents(Xa), uvec, mode)
        if mode == 0:
            dX[cs.shaft_index] = 0.0
        mp = cs.mech_powers(xm, uvec, mode)
        w = X[cs.shaft_index]
        shaft = [c.torque_per_amp * Xa[c.state_index] * w for c in cs.couplings]
        return np.concatenate([dX[slow], pa, mp, shaft])

    t0, t1 = t_span
    breaks = [t for t in schedule.times if t0 < t < t1] + [t1]
    y = np.concatenate([X0[slow], np.zeros(n_pow)])
    ts, ys = [np.array([t0])], [y[None, :]]
    ta = t0
    n_events = 0
    w0 = X0[cs.shaft_index]
    mode = 0 if w0 == 0.0 else (1 if w0 > 0 else -1)
    gate_dir = [mode or 1]
    from cosim.switched import A_HYST

    for tb in breaks:
        inputs = schedule.at(ta)
        uvec = cs.input_vector(inputs)
        while ta < tb:
            if mode == 0:
                # Break away at once if the net torque already overcomes friction.
                if accel(ta, y, inputs, uvec, 1) > A_HYST:
                    mode = gate_dir[0] = 1
                elif accel(ta, y, inputs, uvec, -1) < -A_HYST:
                    mode = gate_dir[0] = -1
            if mode != 0:

                def ev(t, yy, *_args, m=mode):
                    return m * _full(X0, slow, yy)[cs.shaft_index]

                ev.direction = -1
                events = [ev]
            else:

                def ev_p(t, yy, inp, uv, _m):
                    return accel(t, yy, inp, uv, 1) - A_HYST

                def ev_m(t, yy, inp, uv, _m):
                    return accel(t, yy, inp, uv, -1) + A_HYST

                ev_p.direction, ev_m.direction = 1, -1
                events = [ev_p, ev_m]
            for e in events:
                e.terminal = True
            te = np.linspace(ta, tb, max(int(n_samples * (tb - ta) / (t1 - t0)), 2))
            sol = solve_ivp(
                rhs,
                (ta, tb),
                y,
                method="DOP853",
                rtol=rtol,
                atol=atol,
                max_step=max_step,
                t_eval=te,
                events=events,
                args=(inputs, uvec, mode),
            )
            if sol.status == -1:
                raise RuntimeError(f"averaged integration failed: {sol.message}")
            ts.append(sol.t[1:])
            ys.append(sol.y.T[1:])
            y = sol.y[:, -1]
            if sol.status == 1:
                n_events += 1
                j = next(k for k, e in enumerate(sol.t_events) if len(e))
                ta = float(sol.t_events[j][0])
                y = sol.y_events[j][0].copy()
                if mode != 0:  # the speed reached zero: hold, then decide at once
                    y[sslow] = 0.0
                    mode = 0
                else:  # broke away
                    mode = gate_dir[0] = 1 if j == 0 else -1
                if n_events > 10000:
                    from cosim.errors import ChatteringError

                    raise ChatteringError(
                        f"{system.name}: the shaft direction flipped more than 10000 times "
                        f"before t = {ta:.6g} s (sticking?)"
                    )
            else:
                ta = tb
    T = np.concatenate(ts)
    Y = np.vstack(ys)
    X = np.repeat(X0[None, :], len(T), axis=0)
    X[:, slow] = Y[:, : len(slow)]
    # Recover algebraic signals at each sample.
    Z = np.zeros((len(T), cc.nv + cc.nb))
    P = np.zeros((len(T), cc.nb))
    for k, (t, x) in enumerate(zip(T, X, strict=True)):
        inp = schedule.at(t)
        Xa, za, pa, _ = model.average(x, inp, direction_of(x), t)
        X[k, ind] = Xa[ind]
        Z[k] = za
        P[k] = pa
    energy_integrals = Y[:, len(slow) :]
    stats = {
        "wall_time": _time.perf_counter() - t_wall,
        "rhs_calls": nfev[0],
        "direction_events": n_events,
        "configurations": cc.cache_size,
    }
    return build_result(
        system,
        "averaged",
        T,
        X,
        Z,
        P,
        energy_integrals,
        schedule,
        stats,
        cycle=None,
        events=None,
    )


def _full(X0: np.ndarray, slow: np.ndarray, y: np.ndarray) -> np.ndarray:
    X = X0.copy()
    X[slow] = y[: len(slow)]
    return X


# -- symbolic derivation ---------------------------------------------------------------
def derive_symbolic(
    system: System,
    *,
    direction: int = 1,
    speed: float | None = None,
    zero_switch_resistance: bool = False,
) -> dict[str, sp.Expr]:
    """Averaged damping and regeneration power as sympy expressions of the duties.

    For each gate pattern of the damper (S1..S4 on/off as the bridge logic sets them), the
    conducting diodes are found numerically at a reference shaft speed, then the
    resistive network with inductors shorted (L -> 0) and blocking branches open is solved
    symbolically. Averaging over the patterns with the edge-aligned overlap fractions
    (``D_r`` and ``D_d`` pulses start together) gives

    - ``damping``: cycle-average damper torque over speed, ``-τ/ω`` [N·m·s/rad];
    - ``p_rege``: cycle-average power into the storage element [W], in terms of ω;
    - ``d_bar1``, ``d_bar2``, ``alpha``: the paper's constants for this circuit.

    Parameters
    ----------
    system : System
        The system whose damper is derived.
    direction : int
        Shaft direction ±1 (the bridge logic swaps S1/S2 roles for −1).
    speed : float, optional
        Reference speed magnitude used to decide which diodes conduct [rad/s].
    zero_switch_resistance : bool
        Set every channel and diode on-resistance and threshold to zero (the paper's
        ideal switches).
    """
    cs = compile_system(system)
    circuit = system.circuit
    values = system.values
    damper = next(m for m in system.motors if m.name == system.damper.motor)
    omega = sp.Symbol("omega", real=True)
    Dr, Dd = sp.symbols("D_r D_d", nonnegative=True)
    ref = (
        speed
        if speed is not None
        else 10.0 / max(float(damper.n.subs(values)) * float(damper.k.subs(values)), 1e-12) * 0.5
    )
    other_motors = [m for m in system.motors if m.name != damper.name]
    storage = system.damper.storage

    def pattern(dr_on: bool, dd_on: bool) -> dict[str, bool]:
        duties = system.damper.gate_logic(
            float(dr_on), float(dd_on), direction, system.damper.control.scheme
        )
        return {g: d >= 0.5 for g, d in duties.items()}

    results = {}
    for label, (a, b) in {
        "both": (1, 1),
        "r_only": (1, 0),
        "d_only": (0, 1),
        "none": (0, 0),
    }.items():
        gates = pattern(bool(a), bool(b))
        X = cs.x0.copy()
        X[cs.shaft_index] = direction * ref
        model = AveragedModel(cs)
        ps = model.settle(X, gates)
        on_state = {}
        it = iter(ps.diodes)
        for k in cs.circuit.switch_index:
            br = circuit.branches[k]
            on_state[br.name] = gates[br.gate] if br.control == "gate" else next(it)
        results[label] = _solve_pattern(
            circuit,
            on_state,
            damper,
            other_motors,
            storage,
            omega,
            zero_switch_resistance,
            system.mechanism.shaft_speed,
        )
    tau = {k: v[0] for k, v in results.items()}
    pst = {k: v[1] for k, v in results.items()}
    # Edge-aligned overlap: both on for min(Dr, Dd); with the paper's map Dd <= Dr.
    frac = {"both": Dd, "r_only": Dr - Dd, "none": 1 - Dr}
    damping = sp.cancel(-sum(frac[k] * tau[k] for k in frac) / omega)
    p_rege = sp.cancel(sum(frac[k] * pst[k] for k in frac))
    R_m = damper.R
    n, k = damper.n, damper.k
    R_l = sp.Symbol(f"{storage}.resistance", real=True)
    return {
        "damping": damping,
        "p_rege": p_rege,
        "omega": omega,
        "D_r": Dr,
        "D_d": Dd,
        "d_bar1": n**2 * k**2 / R_m,
        "d_bar2": n**2 * k**2 / (R_m + R_l),
        "alpha": R_l / (R_m + R_l),
        "tau_patterns": tau,
    }


def _solve_pattern(circuit, on_state, damper, other_motors, storage, omega, zero_r, shaft):
    """Symbolic L -> 0 solution of one conduction pattern: (damper torque, storage power)."""
    live = []
    for b in circuit.branches:
        if b.element in {m.name for m in other_motors} or b.role == "source":
            continue  # the damper loop is electrically separate from the driver
        if b.switchable and not on_state[b.name]:
            continue  # blocking: open in the limit R_off -> oo
        live.append(b)
    # Keep the part connected to the damper motor.
    nodes = {damper.nodes[0]}
    changed = True
    while changed:
        changed = False
        for b in live:
            if (b.pos in nodes) != (b.neg in nodes):
                nodes |= {b.pos, b.neg}
                changed = True
    live = [b for b in live if b.pos in nodes]
    ground = sorted(nodes)[0]
    free = [n for n in sorted(nodes) if n != ground]
    V = {n: sp.Symbol(f"V_{n}") for n in free}
    V[ground] = sp.Integer(0)
    currents = {b.name: sp.Symbol(f"I_{b.name}") for b in live}
    eqs = []
    for n in free:
        eqs.append(
            sum(currents[b.name] for b in live if b.pos == n)
            - sum(currents[b.name] for b in live if b.neg == n)
        )
    for b in live:
        v = V[b.pos] - V[b.neg]
        if b.kind == "inductor":
            eqs.append(v)  # shorted in the L -> 0 limit
            continue
        if b.kind == "capacitor":
            raise NotImplementedError("symbolic averaging with capacitor storage")
        idx = 1 if b.switchable else 0
        r = b.resistance[idx]
        e = b.emf[idx]
        if zero_r and b.role in ("channel", "body_diode", "avalanche", "diode"):
            r, e = sp.Integer(0), sp.Integer(0)
        e = sp.sympify(e).subs({damper.speed: omega})
        eqs.append(v - r * currents[b.name] - e)
    unknowns = [V[n] for n in free] + list(currents.values())
    sol = sp.solve(eqs, unknowns, dict=True)
    if len(sol) != 1:
        return sp.Integer(0), sp.Integer(0)
    s = sol[0]
    i_m = (
        s.get(currents.get(f"{damper.name}.inductance"), sp.Integer(0))
        if f"{damper.name}.inductance" in currents
        else sp.Integer(0)
    )
    tau = damper.torque(i_m)
    p = sp.Integer(0)
    for b in live:
        if b.element == storage:
            vb = (V[b.pos] - V[b.neg]).subs(s)
            p += vb * s[currents[b.name]]
    # cancel: a rational normal form, orders of magnitude faster than simplify here.
    return sp.cancel(tau), sp.cancel(p)
