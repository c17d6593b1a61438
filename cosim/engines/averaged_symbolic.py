"""The averaged damper as sympy expressions of the duties (`derive_symbolic`): the L -> 0
solution of each gate pattern solved symbolically, the conducting diodes found by the
numeric model (`cosim.engines.averaged_forms.AveragedModel`); with zero switch resistance
they reduce to the paper's closed forms.
"""

from __future__ import annotations

import sympy as sp

from cosim.compiled import compile_system
from cosim.engines.averaged_forms import AveragedModel
from cosim.system import System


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
