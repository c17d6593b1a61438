"""The variable table of a system FMU (parameters, inputs, states, outputs, switches) and the
structural dependencies of its derivatives and outputs."""

from __future__ import annotations

from dataclasses import replace
from types import SimpleNamespace

import sympy as sp

from cosim.engines.events import shaft_mode

from .cycle_export import _declare_cycle_outputs
from .design import _state_nominal, _torque_and_current_outputs, _unit
from .variable_table import VariableTable, bounds

#: Switched FMUs: integral states of the period means (unit, unit of the rate); their
#: rates are the damper's torque and current outputs, whose names they carry
#: (``period.<output>_integral``; the means are ``<output>_avg``).
_PERIOD_STATES = [("N.m.s", "N.m"), ("A.s", "A")]


def _declare_dependencies(
    table, d, mech, fmu_states, sym_outputs, c_outputs, ledger_powers, period_sources=()
):
    """Structural dependencies of every derivative and output on the states and inputs.

    A symbol's knowns: a state that is an FMU state is itself; the motor currents and EMF
    powers, and everything computed by the circuit, depend on all circuit states and on
    whatever the branch EMFs (and, averaged, the duties) read. Conservative across
    configurations: the union over all of them.
    """
    state_vr = {v.index: v.value_reference for v in table if v.role == "state"}
    input_vr = {v.index: v.value_reference for v in table if v.role == "input"}
    fmu_of_x = {j: i for i, (*_r, j) in enumerate(fmu_states)}
    e0 = len(fmu_states)
    switched = d.fidelity == "switched"
    knowns: dict[sp.Symbol, frozenset[int]] = {}
    for i, (_n, sym, *_r) in enumerate(d.inputs):
        knowns[sym] = frozenset({input_vr[i]})
    for j, sym in enumerate(d.X_syms + d.mstates):
        if j in fmu_of_x:
            knowns[sym] = frozenset({state_vr[fmu_of_x[j]]})

    def deps(expr) -> frozenset[int]:
        out: set[int] = set()
        for sym in sp.sympify(expr).free_symbols:
            out |= knowns.get(sym, frozenset())
        return frozenset(out)

    circuit = {state_vr[fmu_of_x[j]] for j in range(d.nxc) if j in fmu_of_x}
    for b in d.circuit.branches:
        for e in b.emf:
            circuit |= deps(sp.sympify(e).xreplace(d.speed_subs))
    if not switched:
        for duty in d.channels:
            circuit |= deps(duty)
    circuit = frozenset(circuit)
    for m, (i_sym, p_sym) in enumerate(zip(d.I_syms, d.Pemf_syms, strict=True)):
        knowns[p_sym] = circuit
        j = d.motor_state[m]
        knowns[i_sym] = knowns[d.X_syms[j]] if switched else circuit
    ledger = [deps(e) for e in mech["ledger"]]  # work in, dissipation
    rows: list[frozenset[int]] = [circuit if j < d.nxc else frozenset() for *_r, j in fmu_states]
    rhs = mech.get("rhs", [])
    for i, (*_r, j) in enumerate(fmu_states):
        if j >= d.nxc:
            rows[i] = deps(rhs[j - d.nxc])
    rows += [circuit, circuit | ledger[1], circuit | ledger[0], frozenset()]
    assert len(rows) == e0 + 4
    sym_deps = [deps(e) for _n, e, _u, _d in sym_outputs]
    rows += [sym_deps[k] for k in period_sources]  # integrals of symbolic outputs
    # Outputs: the C-side ones read the ledger powers, the energy states, the stored energy.
    p_loss, p_in = ledger_powers
    c_knowns = {s: circuit for s in sp.symbols("P_rege V_store")}
    c_knowns[p_loss] = circuit | ledger[1]
    c_knowns[p_in] = circuit | ledger[0]
    c_knowns[sp.Symbol("E_st")] = deps(mech["stored"][0])
    for k in range(4):
        c_knowns[sp.Symbol(f"__xE{k}")] = frozenset({state_vr[e0 + k]})
    for k, dep in enumerate(sym_deps):
        c_knowns[sp.Symbol(f"__ys{k}")] = dep
    outs = list(sym_deps)
    for _n, e, _u, _d in c_outputs:
        outs.append(frozenset().union(*(c_knowns.get(s, frozenset()) for s in e.free_symbols)))
    for pos, v in enumerate(table):
        if v.role == "derivative":
            table[pos] = replace(v, dependencies=tuple(sorted(rows[v.index])))
        elif v.role == "output":
            table[pos] = replace(v, dependencies=tuple(sorted(outs[v.index])))


def _declare_parameters_and_inputs(g: SimpleNamespace) -> None:
    """Parameters and inputs of the variable table."""
    d = g.d
    # ---- variables --------------------------------------------------------------------
    variables = VariableTable()
    for i, p in enumerate(d.params):
        desc = (p.description + (f" ({p.source})" if p.source else "")).strip()
        variables.parameter(
            i,
            p.name,
            _unit(p.unit),
            desc,
            bounds(p.value, p.lower, p.upper, p.lower_open, p.upper_open),
            tunable=p.name in d.tunable,
        )
    for i, (iname, _s, lo, hi, unit, desc, default, sampled) in enumerate(d.inputs):
        held = "; held: sampled at each PWM period start" if sampled else ""
        variables.input(i, iname, _unit(unit), desc + held, bounds(default, lo, hi))
    g.variables = variables


def _declare_states(g: SimpleNamespace) -> None:
    """FMU states: circuit and mechanics, ledger, period integrals; their derivatives."""
    d, switched, system, variables = g.d, g.switched, g.system, g.variables
    # FMU states: switched: X (circuit + mechanics); averaged: capacitors + mechanics.
    fmu_states: list[tuple[str, str, str, float, int]] = []  # name, unit, desc, start, X index
    values = system.values
    for j, b in enumerate(d.cstates):
        if not switched and b.kind == "inductor":
            continue
        unit = "A" if b.kind == "inductor" else "V"
        what = "current" if b.kind == "inductor" else "voltage"
        start = float(sp.sympify(b.initial).subs(values))
        fmu_states.append((d.cstate_names[j], unit, f"{what} of {b.name}", start, j))
    for j, s in enumerate(d.mstates):
        unit = system.mechanism.units[s]
        start = float(system.mechanism.initial.get(s, 0.0))
        fmu_states.append((str(s), _unit(unit), f"mechanism state {s}", start, d.nxc + j))
    ledger_states = [
        ("ledger.E_rege", "energy delivered to the load or storage (E_rege)"),
        ("ledger.E_loss", "energy dissipated: switches, diodes, windings, gears, friction"),
        ("ledger.E_in", "energy supplied: sources and work done on the mechanism or shaft"),
        ("ledger.E_stored_start", "stored energy at the start (computed at initialization)"),
    ]
    e0 = len(fmu_states)
    states = [
        variables.state(i, sname, unit, desc, start, _state_nominal(d, unit))
        for i, (sname, unit, desc, start, _j) in enumerate(fmu_states)
    ]
    # The stored energy at the start is computed when initialization ends (initial
    # "calculated", no start value); the other ledger states start at 0.
    states += [
        variables.state(
            e0 + k,
            sname,
            "J",
            desc,
            0.0,
            _state_nominal(d, "J"),
            calculated=sname.endswith("_start"),
        )
        for k, (sname, desc) in enumerate(ledger_states)
    ]
    # Switched: integrals of the damper's torque and current, whose increments over a PWM
    # period the runtime reports as period means (model.h, "Period means").
    dname = system.damper.motor
    sources = _torque_and_current_outputs(g.kind, dname)
    period_states = (
        [
            (f"period.{out}_integral", unit, rate, f"time integral of {out}")
            for out, (unit, rate) in zip(sources, _PERIOD_STATES, strict=True)
        ]
        if switched
        else []
    )
    pm0 = len(states)
    states += [
        variables.state(pm0 + k, sname, unit, desc, 0.0, _state_nominal(d, unit))
        for k, (sname, unit, _rate, desc) in enumerate(period_states)
    ]
    rate_units = {sname: rate for sname, _u, rate, _d in period_states}
    nx = len(states)
    for i, st in enumerate(states):
        unit = st.unit
        variables.derivative(
            i,
            st,
            rate_units.get(st.name) or ("W" if unit == "J" else f"{unit}/s"),
        )
    g.dname, g.e0, g.fmu_states, g.ledger_states, g.nx = dname, e0, fmu_states, ledger_states, nx
    g.period_states, g.pm0 = period_states, pm0


def _declare_symbolic_outputs(g: SimpleNamespace) -> None:
    """Outputs computed from sympy expressions."""
    d, kind, mech, system = g.d, g.kind, g.mech, g.system
    # Outputs: symbolic ones (sym) then the ledger ones computed in C.
    sym_outputs: list[tuple[str, sp.Expr, str, str]] = []
    if kind == "system":
        w = d.omega
        sym_outputs.append(("q", mech["q"][0], "rad", "shaft (joint) angle q"))
        sym_outputs.append(("q_dot", w, "rad/s", "shaft (joint) speed q_dot"))
        for m, motor in enumerate(d.motors):
            sym_outputs.append((f"{motor.name}.current", d.I_syms[m], "A", "armature current"))
            sym_outputs.append(
                (
                    f"{motor.name}.torque",
                    mech["torque"][m],
                    "N.m",
                    "electromagnetic torque on the shaft",
                )
            )
        for sig, (expr, unit) in system.mechanism.signals.items():
            sym_outputs.append(
                (f"{system.mechanism.name}.{sig}", sp.sympify(expr), _unit(unit), sig)
            )
    else:
        torque_name, current_name = _torque_and_current_outputs(kind, d.damper.name)
        sym_outputs.append(
            (
                torque_name,
                mech["torque_net"][0],
                "N.m",
                "torque of the damper on the shaft (friction included)",
            )
        )
        sym_outputs.append((current_name, d.I_syms[0], "A", "armature current"))
        sym_outputs.append(
            (
                "reflected_inertia",
                mech["inertia"][0],
                "kg.m2",
                "rotor inertia seen at the shaft, for the mechanism to add",
            )
        )
    sym_outputs.append(("D_r", d.d_r, "1", "regenerative duty cycle D_r (held)"))
    sym_outputs.append(("D_d", d.d_d, "1", "dynamic duty cycle D_d (held)"))
    g.sym_outputs = sym_outputs


def _declare_c_outputs(g: SimpleNamespace) -> None:
    """Outputs computed in C (ledger, period means) and every declared dependency."""
    circuit, d, dname, e0, fmu_states, kind = g.circuit, g.d, g.dname, g.e0, g.fmu_states, g.kind
    mech, period_states, pm0, switched = g.mech, g.period_states, g.pm0, g.switched
    sym_outputs, variables = g.sym_outputs, g.variables
    # Outputs computed in C from the ledger powers, the energy states, the stored energy
    # and the storage voltage (linear in them; their tangents use the same expressions).
    P_rege, P_loss, P_in, E_st, V_store = sp.symbols("P_rege P_loss P_in E_st V_store")
    xe = sp.symbols("__xE0:4")
    c_outputs = [
        ("P_rege", P_rege, "W", "power into the load or storage"),
        ("P_loss", P_loss, "W", "dissipated power"),
        ("P_in", P_in, "W", "supplied power"),
        ("E_rege", xe[0], "J", "regenerated energy"),
        ("E_loss", xe[1], "J", "dissipated energy (losses)"),
        ("E_in", xe[2], "J", "supplied energy"),
        ("E_stored", E_st, "J", "stored energy (inductors, capacitors, kinetic)"),
        (
            "ledger.residual",
            xe[2] - xe[1] - xe[0] - (E_st - xe[3]),
            "J",
            "energy balance residual E_in - E_loss - E_rege - change of stored energy",
        ),
        (
            "load.voltage" if "load" in circuit.element_map else "storage.voltage",
            V_store,
            "V",
            "voltage across the load or storage",
        ),
    ]
    # Period means: switched, the runtime fills them from the integral states (the model's
    # value 0 is a placeholder); averaged, every signal already is a period mean.
    names = [n for n, *_r in sym_outputs]
    torque_name, current_name = _torque_and_current_outputs(kind, dname)
    torque_out, current_out = names.index(torque_name), names.index(current_name)
    ys = {k: sp.Symbol(f"__ys{k}") for k in (torque_out, current_out)}
    mean_note = " over the last completed PWM period (mean since the start until one has completed)"
    c_outputs += [
        (
            f"{torque_name}_avg",
            sp.Integer(0) if switched else ys[torque_out],
            "N.m",
            f"mean of {names[torque_out]}{mean_note}",
        ),
        (
            f"{current_name}_avg",
            sp.Integer(0) if switched else ys[current_out],
            "A",
            f"mean of {names[current_out]}{mean_note}",
        ),
        ("P_rege_avg", sp.Integer(0) if switched else P_rege, "W", f"mean of P_rege{mean_note}"),
    ]
    n_base_outputs = len(sym_outputs) + len(c_outputs) - 3
    period_means = (
        [(pm0, n_base_outputs), (pm0 + 1, n_base_outputs + 1), (e0, n_base_outputs + 2)]
        if switched
        else []
    )
    c_out_primal = {sym: str(sym) for sym in (P_rege, P_loss, P_in, E_st, V_store)}
    c_out_primal.update({v: f"y[{k}]" for k, v in ys.items()})
    c_out_primal.update({xe[k]: f"x[E0 + {k}]" for k in range(4)})
    c_out_seed = {sym: f"d{sym}" for sym in (P_rege, P_loss, P_in, E_st, V_store)}
    c_out_seed.update({xe[k]: f"sx[E0 + {k}]" for k in range(4)})
    c_out_seed.update({v: f"ty[{k}]" for k, v in ys.items()})
    outputs = [(n, u, desc) for n, _e, u, desc in sym_outputs] + [
        (n, u, desc) for n, _c, u, desc in c_outputs
    ]
    for i, (oname, unit, desc) in enumerate(outputs):
        variables.output(i, oname, unit, desc)
    table = variables.variables
    _declare_dependencies(
        table,
        d,
        mech,
        fmu_states,
        sym_outputs,
        c_outputs,
        (P_loss, P_in),
        [torque_out, current_out][: len(period_states)],
    )
    _declare_period_mean_dependencies(table, period_means)
    if g.cycle is not None:
        outputs += _declare_cycle_outputs(g, variables, len(outputs))
    g.c_out_primal, g.c_out_seed, g.c_outputs = c_out_primal, c_out_seed, c_outputs
    g.current_out, g.outputs, g.period_means, g.table = current_out, outputs, period_means, table
    g.torque_out = torque_out


def _declare_period_mean_dependencies(table, period_means) -> None:
    """Switched: a period mean is (integral now - integral at the period start) / elapsed
    time until the first period completes, so it depends on its integral state (and then
    stays constant between sampling instants); the model's placeholder 0 reads nothing."""
    state_vr = {v.index: v.value_reference for v in table if v.role == "state"}
    sources = {output: state for state, output in period_means}
    for pos, v in enumerate(table):
        if v.role == "output" and v.index in sources:
            table[pos] = replace(v, dependencies=(state_vr[sources[v.index]],))


def _declare_switches(g: SimpleNamespace) -> None:
    """Switches, their modes and transitions (diodes, direction, stick/slip), start modes."""
    branches, d, fmu_states, kind, nch, nd = g.branches, g.d, g.fmu_states, g.kind, g.nch, g.nd
    switched, system, variables = g.switched, g.system, g.variables
    # Switches and transitions.
    switch_names = list(d.channel_names) + ["direction"]
    switch_modes = [("off", "on")] * nch + [("reverse", "forward")]
    if switched:
        switch_names += [branches[k].name for k in d.diode_branches]
        switch_modes += [("off", "on")] * nd
    transitions = [("direction", "forward", "reverse"), ("direction", "reverse", "forward")]
    if switched:
        for k in d.diode_branches:
            transitions += [(branches[k].name, "off", "on"), (branches[k].name, "on", "off")]
    # Stick / slip of the shaft (system kind: the shaft speed is a state): mode "held"
    # while Coulomb friction holds it at rest; the two guards are the break-away
    # conditions of cosim.engines.switched (acceleration with friction opposing +1 above A_HYST,
    # or with friction opposing -1 below -A_HYST). The direction switch keeps the last
    # moving direction while held (the bridge logic needs one).
    stick = kind == "system"
    if stick:
        switch_names.append("shaft")
        switch_modes.append(("moving", "held"))
        transitions += [("shaft", "held", "forward"), ("shaft", "held", "reverse")]
    nz_ind = len(transitions)
    for j, (sw, a, b) in enumerate(transitions):
        variables.indicator(
            j,
            f"indicator.{sw}.{a}_to_{b}",
            f"event indicator: {sw} {a} -> {b} when < 0 (guard plus hysteresis)",
        )
    for k, (sw, modes) in enumerate(zip(switch_names, switch_modes, strict=True)):
        modes_text = ", ".join(f"{i} {m}" for i, m in enumerate(modes))
        variables.mode(k, f"mode.{sw}", f"mode: {modes_text}")
    # Start modes: direction forward unless the initial speed is negative.
    w0 = 0.0
    if kind == "system":
        w0 = float(system.mechanism.initial.get(system.mechanism.shaft_speed, 0.0))
    mode0 = shaft_mode(w0)  # the engines' rule: a shaft starting at rest starts held
    switch_start = [0] * nch + [0 if mode0 < 0 else 1] + ([0] * nd if switched else [])
    if stick:
        switch_start.append(1 if mode0 == 0 else 0)
    shaft_full = d.nxc + d.mstates.index(d.omega) if stick else 0
    shaft_x = [j for *_r, j in fmu_states].index(shaft_full) if stick else 0
    g.nz_ind, g.shaft_full, g.shaft_x, g.stick = nz_ind, shaft_full, shaft_x, stick
    g.switch_modes, g.switch_names, g.switch_start = switch_modes, switch_names, switch_start
    g.transitions = transitions
