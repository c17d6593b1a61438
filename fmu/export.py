"""FMUs of cosim systems: `export` turns a `System` into a native FMI 2.0 / 3.0 FMU.

The netlist has too many conduction configurations to enumerate (6 gated channels and
12 diodes or clamps in the paper's bridge: 2^18), so the generated C carries the
netlist itself — node incidence, per-branch resistance and EMF per conduction state as C
expressions of the parameters, inductor and capacitor values — and assembles and
inverts the tableau of a configuration when it is first met (``runtime/circuit_core.h``,
cached per instance). The mechanism's equations, the motor coupling and the ledger
terms are written by sympy code generation from the same symbolic definitions the
engines compile; their Jacobian is differentiated symbolically.

Fidelities
----------
``switched``
    PWM channels are time-driven switches whose edges are time events (the duties
    ``D_r, D_d`` follow from the held command ``u`` through the system's control map;
    the bridge's direction logic assigns channels to MOSFETs). The shaft direction and
    every diode / avalanche clamp are state-driven switches with event indicators and
    hysteresis; after an event the diodes are made consistent by flipping the most
    violated one at a time, as the Python engine does. A whole system also has the
    shaft's stick state (switch ``shaft``: moving / held), with the semantics of
    `cosim.switched`: the speed reaching zero holds the shaft (speed set exactly to 0,
    no acceleration), and it breaks away when the acceleration with friction opposing
    +1 exceeds ``A_HYST`` [rad/s²] (or with friction opposing -1 is below ``-A_HYST``);
    ``direction`` keeps the last moving direction for the bridge logic while held, and
    a shaft starting at exactly 0 rad/s starts held. The same holds for ``averaged``. Co-Simulation integrates with an
    L-stable Rosenbrock-W method (the blocking leakage makes some configurations stiff).
``averaged``
    The L -> 0 duty-cycle average of `cosim.averaged`: per gate pattern of a PWM period
    the inductor currents are settled and the diodes made consistent, and the results
    are weighted by the pattern fractions, at every derivative evaluation.

Kinds
-----
``system``
    Circuit + mechanism, with the mechanism's inputs and the damper command ``u``.
``damper``
    The part of the circuit connected to the damper motor (motor, bridge, storage); its
    port is the shaft: input ``shaft_speed`` [rad/s], output ``torque`` [N·m] (the
    damper's torque on the shaft, friction included; its reflected rotor inertia is
    the output ``reflected_inertia`` [kg·m²], for the mechanism to add).
"""

from __future__ import annotations

import hashlib
import math
import os
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import sympy as sp

from cosim.errors import ParameterError
from cosim.mechanism import shaft_equation
from cosim.switched import A_HYST

from .generate import (
    _CAUSALITY_ENUM,
    _ROLE_ENUM,
    _VARIABILITY_ENUM,
    DefaultExperiment,
    GeneratedModel,
    VariableInfo,
    _c_comment,
    _c_double,
    _c_string,
    _range_text,
    c_assignments,
)

__all__ = ["export", "ExportedModel", "generate_system_model", "FIDELITIES", "KINDS"]

FIDELITIES = ("switched", "averaged")
KINDS = ("system", "damper")
_INTERFACES = ("me", "cs", "both")
_FMI = {"2": "2.0", "2.0": "2.0", "3": "3.0", "3.0": "3.0"}
_TOKEN_PLACEHOLDER = "@@INSTANTIATION_TOKEN@@"
_T = sp.Symbol("t", real=True)
#: Cache slots of solved configurations per instance (a PWM period meets a handful).
_CACHE = 48


def _unit(unit: str) -> str:
    """cosim's unit text in the spelling of the model description (``N.m``, ``Ohm``)."""
    text = unit.replace("·", ".").replace("²", "2").replace("Ω", "Ohm")
    return "" if text == "1" else text


@dataclass(frozen=True)
class _DescriptionSpec:
    """What `model_description_xml` reads besides the variable table."""

    name: str
    description: str
    transitions: tuple
    default_experiment: DefaultExperiment | None


@dataclass
class ExportedModel:
    """The generated model of one system: C code, variables and what they mean."""

    name: str
    description: str
    code: str
    token: str
    variables: list[VariableInfo]
    n_indicators: int
    default_experiment: DefaultExperiment | None
    outputs: list[str] = field(default_factory=list)

    @property
    def generated(self) -> GeneratedModel:
        """The form `cosim.fmu.model_description` reads."""
        return GeneratedModel(code=self.code, token=self.token, variables=self.variables)

    @property
    def description_spec(self) -> _DescriptionSpec:
        """The form `cosim.fmu.model_description` reads."""
        return _DescriptionSpec(
            self.name, self.description, (None,) * self.n_indicators, self.default_experiment
        )


def _one_of(name: str, value: object, accepted: tuple[str, ...]) -> str:
    if value not in accepted:
        raise ParameterError(f"{name} = {value!r} is unknown; accepted: {', '.join(accepted)}")
    return str(value)


def export(
    system_or_name,
    path: str | os.PathLike[str],
    *,
    fidelity: str = "switched",
    fmi: str = "2",
    interface: str = "both",
    params: dict[str, float] | None = None,
    kind: str = "system",
) -> Path:
    """Export a cosim system as a native FMU.

    Parameters
    ----------
    system_or_name : System or str
        The system, or the name of one of `cosim.models.SYSTEMS`.
    path : path-like
        The ``.fmu`` file to write (an existing folder: ``<folder>/<model>.fmu``).
    fidelity : {"switched", "averaged"}
        PWM-resolved circuit or the duty-cycle averaged (L -> 0) model.
    fmi : {"2", "3"}
        FMI version (``"2.0"`` and ``"3.0"`` are accepted too).
    interface : {"me", "cs", "both"}
        Model Exchange, Co-Simulation or both.
    params : dict, optional
        Parameter overrides by full name [SI] (become the start values).
    kind : {"system", "damper"}
        The whole system, or the damper module alone with the shaft as its port.

    Returns
    -------
    Path
        The written FMU.

    Raises
    ------
    ParameterError
        On an unknown option, system or parameter, or a value out of range.
    """
    from .build import build_generated_fmu

    fidelity = _one_of("fidelity", fidelity, FIDELITIES)
    kind = _one_of("kind", kind, KINDS)
    interface = _one_of("interface", interface, _INTERFACES)
    version = _FMI.get(str(fmi))
    if version is None:
        raise ParameterError(f"fmi = {fmi!r} is unknown; accepted: 2, 3")
    if isinstance(system_or_name, str):
        from cosim.models import get_system

        system = get_system(system_or_name)
    else:
        system = system_or_name
    if params:
        system = system.with_parameters(params)
    model = generate_system_model(system, fidelity=fidelity, kind=kind, interface=interface)
    return build_generated_fmu(
        model, path, fmi_version=version, interface=interface, headers=("circuit_core.h",)
    )


# ---- the design of one FMU -----------------------------------------------------------------


def _damper_part(circuit, motor_name: str):
    """Elements connected to the damper motor, and the ground nodes among them."""
    from cosim.circuit import Circuit

    elements = circuit.elements
    motor = circuit.element_map[motor_name]
    nodes = set(motor.terminals)
    changed = True
    while changed:
        changed = False
        for e in elements:
            t = set(e.terminals)
            if t & nodes and not t <= nodes:
                nodes |= t
                changed = True
    part = [e for e in elements if set(e.terminals) <= nodes]
    ground = tuple(g for g in circuit.ground if g in nodes)
    return Circuit(part, ground=ground)


class _Design:
    """Everything the C file needs, derived from one system."""

    def __init__(self, system, fidelity: str, kind: str) -> None:
        from cosim.models.components import DCMotor

        from cosim.compiled import CompiledSystem

        self.system = system
        self.fidelity = fidelity
        self.kind = kind
        mech = system.mechanism
        damper_name = system.damper.motor
        if kind == "damper":
            circuit = _damper_part(system.circuit, damper_name)
        else:
            circuit = system.circuit
        self.circuit = circuit
        branches = circuit.branches
        for b in branches:
            for e in b.emf:
                if _T in sp.sympify(e).free_symbols:
                    raise ParameterError(
                        f"{b.name}: time-dependent sources cannot be exported yet; "
                        "accepted: constant sources"
                    )
        self.motors = [e for e in circuit.elements if isinstance(e, DCMotor)]
        self.damper = next(m for m in self.motors if m.name == damper_name)
        # Parameters: of the elements present, the mechanism (system kind), PWM, control.
        all_params = system.parameters
        names = [p.name for e in circuit.elements for p in e.parameters()]
        if kind == "system":
            names += [p.name for p in mech.parameters]
        names += ["pwm.frequency", "control.u_r"]
        self.params = [all_params[n] for n in dict.fromkeys(names)]
        self.psym = {sp.Symbol(p.name, real=True): f"p[{i}]" for i, p in enumerate(self.params)}
        self.p_index = {p.name: i for i, p in enumerate(self.params)}
        # Tunable during the run where the physics allows a step change: the load or
        # storage, the supply, the PWM frequency and the hand-over point u_r. Inductances,
        # motor constants and inertias stay fixed (a step in them would create or
        # destroy stored energy).
        storage = system.damper.storage
        self.tunable = {"pwm.frequency", "control.u_r"}
        for e in circuit.elements:
            for p in e.parameters():
                if (e.name == storage and p.unit == "Ω") or p.name.endswith(".voltage"):
                    self.tunable.add(p.name)
        # Inputs.
        self.u_sym = sp.Symbol("u", real=True)
        inputs: list[tuple[str, sp.Symbol, float, float, str, str, float, bool]] = []
        switched = fidelity == "switched"
        if kind == "system":
            for spec in mech.inputs:
                inputs.append(
                    (
                        spec.name,
                        spec.symbol,
                        spec.lower,
                        spec.upper,
                        spec.unit,
                        spec.description,
                        spec.default,
                        switched,
                    )
                )
            self.omega = mech.shaft_speed
        else:
            self.omega = sp.Symbol("shaft_speed", real=True)
            inputs.append(
                (
                    "shaft_speed",
                    self.omega,
                    -math.inf,
                    math.inf,
                    "rad/s",
                    "angular velocity of the shaft the damper brakes (output side of the gearhead)",
                    0.0,
                    False,
                )
            )
        inputs.append(
            ("u", self.u_sym, 0.0, 1.0, "1", "damper command u -> (D_r, D_d)", system.u, switched)
        )
        self.inputs = inputs
        self.usym = {s: f"u[{i}]" for i, (_, s, *_rest) in enumerate(inputs)}
        # States of the full vector X: circuit states, then mechanical states.
        self.cstates = circuit.state_branches
        self.nxc = len(self.cstates)
        self.mstates = list(mech.states) if kind == "system" else []
        self.nm = len(self.mstates)
        self.X_syms = [sp.Symbol(f"__X{j}", real=True) for j in range(self.nxc)]
        self.xsym = {s: f"X[{j}]" for j, s in enumerate(self.X_syms)}
        for j, s in enumerate(self.mstates):
            self.xsym[s] = f"X[{self.nxc + j}]"
        self.cstate_names = [CompiledSystem._state_signal(b) for b in self.cstates]
        self.I_syms = [sp.Symbol(f"__I{m}", real=True) for m in range(len(self.motors))]
        self.Pemf_syms = [sp.Symbol(f"__Pemf{m}", real=True) for m in range(len(self.motors))]
        self.dirn = mech.direction
        self.symbols: dict[sp.Symbol, str] = {
            **self.psym,
            **self.usym,
            **self.xsym,
            _T: "t",
            self.dirn: "dirn",
        }
        for m, s in enumerate(self.I_syms):
            self.symbols[s] = f"I[{m}]"
        for m, s in enumerate(self.Pemf_syms):
            self.symbols[s] = f"Pemf[{m}]"
        self.speed_subs = {m.speed: self.omega for m in self.motors}
        # Branch tables.
        self.node_index = {n: k for k, n in enumerate(circuit.free_nodes)}
        self.switch_index = [k for k, b in enumerate(branches) if b.switchable]
        self.diode_branches = [k for k, b in enumerate(branches) if b.control == "diode"]
        self.gate_branches = [k for k, b in enumerate(branches) if b.control == "gate"]
        if len(self.switch_index) > 60:
            raise ParameterError(
                f"{system.name}: {len(self.switch_index)} switchable branches; accepted: <= 60"
            )
        self.gates = circuit.gates
        self._channels()
        self.state_of_branch = {circuit.branches.index(b): j for j, b in enumerate(self.cstates)}
        self.motor_state = [
            self.state_of_branch[branches.index(_branch(circuit, m.current_branch))]
            for m in self.motors
        ]
        self.motor_emf = [branches.index(_branch(circuit, f"{m.name}.emf")) for m in self.motors]
        storage = system.damper.storage
        self.storage_branches = [
            k
            for k, b in enumerate(branches)
            if b.element == storage and b.role in ("load", "storage")
        ]
        self.loss_branches = [
            k
            for k, b in enumerate(branches)
            if b.kind == "resistive" and b.role not in ("source", "emf", "load", "storage")
        ]
        self.source_branches = [k for k, b in enumerate(branches) if b.role == "source"]

    # -- PWM channels --------------------------------------------------------------------

    def _channels(self) -> None:
        """Distinct PWM duty expressions and, per direction, which drives each gate."""
        control = self.system.damper.control
        u, ur = self.u_sym, sp.Symbol("control.u_r", real=True)
        scheme = control.scheme
        if scheme == "dynamic":
            dr, dd = sp.Integer(1), u
        elif scheme == "regenerative":
            dr, dd = u, sp.Integer(0)
        elif scheme == "hybrid":
            dr = sp.Piecewise((u / ur, u <= ur), (sp.Integer(1), True))
            dd = sp.Piecewise((sp.Integer(0), u <= ur), ((u - ur) / (1 - ur), True))
        else:
            a = control.alpha
            c = control._smooth_steepness(a)
            dr = sp.tanh(c * u) / math.tanh(c)
            dd = sp.Min(sp.Max((u - (1 - a) * dr) / a, 0), 1)
        self.d_r, self.d_d = dr, dd
        channels: list[sp.Expr] = []
        gate_map: dict[int, list[int]] = {}
        for direction in (-1, 1):
            duties = self.system.damper.gate_logic(dr, dd, direction, scheme)
            row = []
            for g in self.gates:
                d = sp.sympify(duties[g])
                if not d.free_symbols and float(d) <= 0.0:
                    row.append(-1)
                elif not d.free_symbols and float(d) >= 1.0:
                    row.append(-2)
                else:
                    if d not in channels:
                        channels.append(d)
                    row.append(channels.index(d))
            gate_map[direction] = row
        self.channels = channels
        self.gate_map = gate_map
        self.channel_names = []
        for c in channels:
            if c == dr:
                self.channel_names.append("pwm_r")
            elif c == dd:
                self.channel_names.append("pwm_d")
            else:
                self.channel_names.append(f"pwm_{len(self.channel_names)}")

    # -- symbolic pieces -----------------------------------------------------------------

    def mechanics(self) -> dict[str, list[sp.Expr]]:
        """Mechanical rhs, Jacobians, ledger terms, stored energy and signals."""
        mech = self.system.mechanism
        w, dirn = self.omega, self.dirn
        torque = [m.torque(i) for m, i in zip(self.motors, self.I_syms, strict=True)]
        friction = [m.friction_torque(w, dirn) for m in self.motors]
        gear = sum(
            (pe - t * w for pe, t in zip(self.Pemf_syms, torque, strict=True)), sp.Integer(0)
        )
        fric_power = sum((f * w for f in friction), sp.Integer(0))
        out: dict[str, list[sp.Expr]] = {}
        if self.kind == "system":
            # The same shaft equation as the Python engines (cosim.mechanism).
            accel, _inertia = shaft_equation(mech, self.motors, self.I_syms, w, dirn)
            rhs = [
                accel if s == mech.shaft_speed else sp.sympify(mech.rhs[s]) for s in self.mstates
            ]
            out["rhs"] = rhs
            out["jx"] = [sp.diff(e, s) for e in rhs for s in self.mstates]
            out["ji"] = [sp.diff(e, s) for e in rhs for s in self.I_syms]
            work = sum((sp.sympify(v) for v in mech.work.values()), sp.Integer(0))
            diss = sum((sp.sympify(v) for v in mech.dissipation.values()), sp.Integer(0))
            out["ledger"] = [work, diss + fric_power + gear]
            stored = sum((sp.sympify(v) for v in mech.stored.values()), sp.Integer(0))
            stored += sum(m.reflected_inertia() for m in self.motors) * w**2 / 2
            q = next((s for s in self.mstates if sp.sympify(mech.rhs.get(s, 0)) == w), None)
            out["q"] = [q if q is not None else sp.Integer(0)]
            out["signals"] = [sp.sympify(v[0]) for v in mech.signals.values()]
        else:
            t_net = torque[0] - friction[0]
            out["ledger"] = [-t_net * w, fric_power + gear]
            stored = sp.Integer(0)
            out["torque_net"] = [t_net]
            out["inertia"] = [self.damper.reflected_inertia()]
        # Electrical stored energy (storage-role capacitors deliver, they do not store;
        # averaged inductors hold none: L -> 0).
        for j, b in enumerate(self.cstates):
            if b.role == "storage":
                continue
            if self.fidelity == "averaged" and b.kind == "inductor":
                continue
            stored += sp.sympify(b.value) * self.X_syms[j] ** 2 / 2
        out["stored"] = [stored]
        out["torque"] = torque
        return out


def _branch(circuit, name: str):
    return next(b for b in circuit.branches if b.name == name)


# ---- C generation -----------------------------------------------------------------------------


def _array(ctype: str, name: str, values: list[str], dummy: str = "0") -> str:
    body = ", ".join(values) if values else f"{dummy} /* unused */"
    return f"static const {ctype} {name}[{max(len(values), 1)}] = {{{body}}};"


def _function(signature: str, targets: list[str], exprs: list, symbols, unused: str) -> str:
    body = c_assignments(targets, exprs, symbols, indent="    ") if targets else ""
    return f"{signature}\n{{\n    {unused}\n{body}\n}}\n"


def generate_system_model(
    system, *, fidelity: str = "switched", kind: str = "system", interface: str = "both"
) -> ExportedModel:
    """Generate the model C file and variable table of one system (see module docstring).

    Parameters
    ----------
    system : System
        The system.
    fidelity : {"switched", "averaged"}
        Model fidelity.
    kind : {"system", "damper"}
        Whole system or damper module.
    interface : {"me", "cs", "both"}
        Declared interfaces.

    Returns
    -------
    ExportedModel
        Code, instantiation token and variables.
    """
    d = _Design(system, fidelity, kind)
    mech = d.mechanics()
    switched = fidelity == "switched"
    circuit = d.circuit
    branches = circuit.branches
    nb, nv = len(branches), len(circuit.free_nodes)
    nch = len(d.channels)
    nd = len(d.diode_branches)
    nmot = len(d.motors)
    name = f"{system.name}_{kind}_{fidelity}"
    symbols = d.symbols

    # ---- variables --------------------------------------------------------------------
    table: list[VariableInfo] = []

    def add(**kw) -> VariableInfo:
        info = VariableInfo(value_reference=len(table), **kw)
        table.append(info)
        return info

    add(
        name="time",
        role="time",
        index=0,
        causality="independent",
        variability="continuous",
        initial=None,
        type="Real",
        unit="s",
        description="Simulation time",
    )
    for i, p in enumerate(d.params):
        add(
            name=p.name,
            role="parameter",
            index=i,
            causality="parameter",
            variability="tunable" if p.name in d.tunable else "fixed",
            initial="exact",
            type="Real",
            unit=_unit(p.unit),
            description=(p.description + (f" ({p.source})" if p.source else "")).strip(),
            start=float(p.value),
            min=p.lower if math.isfinite(p.lower) else None,
            max=p.upper if math.isfinite(p.upper) else None,
        )
    for i, (iname, _s, lo, hi, unit, desc, default, sampled) in enumerate(d.inputs):
        add(
            name=iname,
            role="input",
            index=i,
            causality="input",
            variability="continuous",
            initial=None,
            type="Real",
            unit=_unit(unit),
            description=desc + ("; held: sampled at each PWM period start" if sampled else ""),
            start=float(default),
            min=lo if math.isfinite(lo) else None,
            max=hi if math.isfinite(hi) else None,
        )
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
    state_vr = []
    for i, (sname, unit, desc, start, _j) in enumerate(fmu_states):
        state_vr.append(
            add(
                name=sname,
                role="state",
                index=i,
                causality="local",
                variability="continuous",
                initial="exact",
                type="Real",
                unit=unit,
                description=desc,
                start=start,
                nominal=1.0,
            ).value_reference
        )
    for k, (sname, desc) in enumerate(ledger_states):
        state_vr.append(
            add(
                name=sname,
                role="state",
                index=e0 + k,
                causality="local",
                variability="continuous",
                initial="exact",
                type="Real",
                unit="J",
                description=desc,
                start=0.0,
                nominal=1.0,
            ).value_reference
        )
    all_states = [(s[0], s[1]) for s in fmu_states] + [(s[0], "J") for s in ledger_states]
    nx = len(all_states)
    for i, (sname, unit) in enumerate(all_states):
        add(
            name=f"der({sname})",
            role="derivative",
            index=i,
            causality="local",
            variability="continuous",
            initial="calculated",
            type="Real",
            unit=(f"{unit}/s" if unit not in ("", "J") else ("W" if unit == "J" else "1/s")),
            description=f"derivative of {sname}",
            derivative_of=state_vr[i],
        )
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
        sym_outputs.append(
            (
                "torque",
                mech["torque_net"][0],
                "N.m",
                "torque of the damper on the shaft (friction included)",
            )
        )
        sym_outputs.append(("damper.current", d.I_syms[0], "A", "armature current"))
        sym_outputs.append(
            (
                "reflected_inertia",
                mech["inertia"][0],
                "kg.m2",
                "rotor inertia seen at the shaft, for the mechanism to add",
            )
        )
    sym_outputs.append(("D_r", d.d_r, "", "regenerative duty cycle D_r (held)"))
    sym_outputs.append(("D_d", d.d_d, "", "dynamic duty cycle D_d (held)"))
    c_outputs = [
        ("P_rege", "P_rege", "W", "power into the load or storage"),
        ("P_loss", "P_loss", "W", "dissipated power"),
        ("P_in", "P_in", "W", "supplied power"),
        ("E_rege", "x[E0]", "J", "regenerated energy"),
        ("E_loss", "x[E0 + 1]", "J", "dissipated energy (losses)"),
        ("E_in", "x[E0 + 2]", "J", "supplied energy"),
        ("E_stored", "E_st", "J", "stored energy (inductors, capacitors, kinetic)"),
        (
            "ledger.residual",
            "x[E0 + 2] - x[E0 + 1] - x[E0] - (E_st - x[E0 + 3])",
            "J",
            "energy balance residual E_in - E_loss - E_rege - change of stored energy",
        ),
        (
            "load.voltage" if "load" in circuit.element_map else "storage.voltage",
            "V_store",
            "V",
            "voltage across the load or storage",
        ),
    ]
    outputs = [(n, u, desc) for n, _e, u, desc in sym_outputs] + [
        (n, u, desc) for n, _c, u, desc in c_outputs
    ]
    for i, (oname, unit, desc) in enumerate(outputs):
        add(
            name=oname,
            role="output",
            index=i,
            causality="output",
            variability="continuous",
            initial="calculated",
            type="Real",
            unit=unit,
            description=desc,
        )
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
    # conditions of cosim.switched (acceleration with friction opposing +1 above A_HYST,
    # or with friction opposing -1 below -A_HYST). The direction switch keeps the last
    # moving direction while held (the bridge logic needs one).
    stick = kind == "system"
    if stick:
        switch_names.append("shaft")
        switch_modes.append(("moving", "held"))
        transitions += [("shaft", "held", "forward"), ("shaft", "held", "reverse")]
    nz_ind = len(transitions)
    for j, (sw, a, b) in enumerate(transitions):
        add(
            name=f"indicator.{sw}.{a}_to_{b}",
            role="indicator",
            index=j,
            causality="local",
            variability="continuous",
            initial="calculated",
            type="Real",
            unit="",
            description=f"event indicator: {sw} {a} -> {b} when < 0 (guard plus hysteresis)",
        )
    for k, (sw, modes) in enumerate(zip(switch_names, switch_modes, strict=True)):
        add(
            name=f"mode.{sw}",
            role="mode",
            index=k,
            causality="local",
            variability="discrete",
            initial="calculated",
            type="Integer",
            unit="",
            description="mode: " + ", ".join(f"{i} {m}" for i, m in enumerate(modes)),
        )
    # Start modes: direction forward unless the initial speed is negative.
    w0 = 0.0
    if kind == "system":
        w0 = float(system.mechanism.initial.get(system.mechanism.shaft_speed, 0.0))
    switch_start = [0] * nch + [0 if w0 < 0 else 1] + ([0] * nd if switched else [])
    if stick:
        switch_start.append(1 if w0 == 0.0 else 0)  # a shaft starting at rest starts held
    shaft_full = d.nxc + d.mstates.index(d.omega) if stick else 0
    shaft_x = [j for *_r, j in fmu_states].index(shaft_full) if stick else 0

    # ---- C code ------------------------------------------------------------------------------
    parts: list[str] = []
    f_index = d.p_index["pwm.frequency"]
    pwm = system.pwm
    parts.append(
        f"""/*
 * Model {name}: generated by cosim.fmu.export from the cosim system '{_c_comment(system.name)}'
 * ({kind}, {fidelity}) -- do not edit. Contracts: model.h, circuit_core.h.
 */
#include <math.h>
#include <string.h>

#include "model.h"

#define CC_NP {len(d.params)}
#define CC_NV {max(nv, 0)}
#define CC_NB {nb}
#define CC_NSW {len(d.switch_index)}
#define CC_CACHE {_CACHE}
#define NXC {d.nxc}
#define NM {d.nm}
#define NX {nx}
#define NXF (NXC + NM)
#define E0 {e0}
#define NCH {nch}
#define ND {nd}
#define NMOT {nmot}
#define NIN {len(d.inputs)}
#define NY {len(outputs)}
#define NZI {nz_ind}
#define MODE_DIR {nch}
#define MODE_D0 {nch + 1}
#define HAS_STICK {1 if stick else 0}
#define NSWITCH {len(switch_names)}
#define MODE_HELD {len(switch_names) - 1 if stick else 0}
#define SHAFT_X {shaft_x}
#define SHAFT_M {shaft_full - d.nxc if stick else 0}
#define A_HYST {_c_double(A_HYST)}
#define IS_HELD(mode) (HAS_STICK && (mode)[MODE_HELD] == 1)
#define PWM_PERIOD(p) (1.0 / (p)[{f_index}])
#define MODEL_SAMPLED {1 if switched else 0}
{"" if switched else "#define CC_WITH_MEMO 1"}
"""
    )
    parts.append(
        _array("int", "cc_branch_pos", [str(d.node_index.get(b.pos, -1)) for b in branches])
    )
    parts.append(
        _array("int", "cc_branch_neg", [str(d.node_index.get(b.neg, -1)) for b in branches])
    )
    kinds = {"resistive": "0", "inductor": "1", "capacitor": "2"}
    parts.append(_array("int", "cc_branch_kind", [kinds[b.kind] for b in branches]))
    parts.append(
        _array("int", "cc_branch_state", [str(d.state_of_branch.get(k, -1)) for k in range(nb)])
    )
    sw_pos = {k: s for s, k in enumerate(d.switch_index)}
    parts.append(_array("int", "cc_branch_switch", [str(sw_pos.get(k, -1)) for k in range(nb)]))
    parts.append(
        _array(
            "int",
            "sw_gate",
            [
                str(d.gates.index(branches[k].gate)) if branches[k].control == "gate" else "-1"
                for k in d.switch_index
            ],
        )
    )
    diode_pos = {k: j for j, k in enumerate(d.diode_branches)}
    parts.append(_array("int", "sw_diode", [str(diode_pos.get(k, -1)) for k in d.switch_index]))
    parts.append(_array("int", "diode_branch", [str(k) for k in d.diode_branches]))
    ng = len(d.gates)
    rows = ", ".join("{" + ", ".join(str(v) for v in d.gate_map[dr]) + "}" for dr in (-1, 1))
    parts.append(
        f"/* gate -> channel per direction (reverse, forward); -1 off, -2 on */\n"
        f"static const int gate_map[2][{max(ng, 1)}] = {{{rows}}};"
    )
    parts.append(_array("int", "motor_state", [str(v) for v in d.motor_state]))
    parts.append(_array("int", "motor_emf", [str(v) for v in d.motor_emf]))
    parts.append(_array("int", "storage_branches", [str(v) for v in d.storage_branches]))
    parts.append(f"#define N_STORAGE {len(d.storage_branches)}")
    parts.append(_array("int", "loss_branches", [str(v) for v in d.loss_branches]))
    parts.append(f"#define N_LOSS {len(d.loss_branches)}")
    parts.append(_array("int", "source_branches", [str(v) for v in d.source_branches]))
    parts.append(f"#define N_SOURCE {len(d.source_branches)}")
    fmu_x = [j for *_r, j in fmu_states]
    if not switched:
        parts.append(_array("int", "fmu_state_x", [str(j) for j in fmu_x]))
    store_all = [k for k, b in enumerate(branches) if b.element == system.damper.storage]
    parts.append(_array("int", "store_all_branches", [str(k) for k in store_all]))
    parts.append(f"#define N_STORE_ALL {len(store_all)}")
    # Branch resistances and EMFs per conduction state.
    r_t, r_e, e_t, e_e = [], [], [], []
    for k, b in enumerate(branches):
        if b.kind != "resistive":
            continue
        for s, label in ((0, "r_off"), (1, "r_on")):
            idx = min(s, len(b.resistance) - 1)
            r_t.append(f"{label}[{k}]")
            r_e.append(sp.sympify(b.resistance[idx]))
        for s, label in ((0, "e_off"), (1, "e_on")):
            idx = min(s, len(b.emf) - 1)
            e_t.append(f"{label}[{k}]")
            e_e.append(sp.sympify(b.emf[idx]).xreplace(d.speed_subs))
    parts.append(
        "static void cc_branch_resistance(const double *p, double *r_off, double *r_on)\n{\n"
        "    int k;\n    for (k = 0; k < CC_NB; k++) { r_off[k] = 0.0; r_on[k] = 0.0; }\n"
        + c_assignments(r_t, r_e, symbols, indent="    ")
        + "\n    (void)p;\n}\n"
    )
    parts.append(
        "static void cc_branch_emf(const double *p, const double *u, const double *X, double t,\n"
        "                          double *e_off, double *e_on)\n{\n"
        "    int k;\n    for (k = 0; k < CC_NB; k++) { e_off[k] = 0.0; e_on[k] = 0.0; }\n"
        "    (void)p; (void)u; (void)X; (void)t;\n"
        + c_assignments(e_t, e_e, symbols, indent="    ")
        + "\n}\n"
    )
    # d e / d X (mechanical states): EMFs are linear in them.
    de_t, de_e = [], []
    for k, b in enumerate(branches):
        if b.kind != "resistive":
            continue
        for s, label in ((0, "de_off"), (1, "de_on")):
            idx = min(s, len(b.emf) - 1)
            e = sp.sympify(b.emf[idx]).xreplace(d.speed_subs)
            for j, ms in enumerate(d.mstates):
                de = sp.diff(e, ms)
                if de != 0:
                    de_t.append(f"{label}[{k} * NXF + {d.nxc + j}]")
                    de_e.append(de)
    parts.append(
        "static void cc_branch_demf(const double *p, double *de_off, double *de_on)\n{\n"
        "    memset(de_off, 0, sizeof(double) * CC_NB * (NXF > 0 ? NXF : 1));\n"
        "    memset(de_on, 0, sizeof(double) * CC_NB * (NXF > 0 ? NXF : 1));\n    (void)p;\n"
        + c_assignments(de_t, de_e, symbols, indent="    ")
        + "\n}\n"
    )
    parts.append(
        _function(
            "static void state_values(const double *p, double *val)",
            [f"val[{j}]" for j in range(d.nxc)],
            [sp.sympify(b.value) for b in d.cstates],
            symbols,
            "(void)p; (void)val;",
        )
    )
    parts.append(
        _function(
            "static void channel_duties(const double *p, const double *u, double *duty)",
            [f"duty[{c}]" for c in range(nch)],
            d.channels,
            symbols,
            "(void)p; (void)u; (void)duty;",
        )
    )
    bits = pwm.resolution_bits
    steps = f"{float(2**bits - 1)!r}" if bits is not None else "0.0"
    parts.append(
        f"""/* On interval of a channel within the period (cosim.control.PWM.on_interval):
 * duty rounded half-to-even to {bits} bits, {pwm.alignment}-aligned, dead time {pwm.dead_time!r} s. */
static void pwm_interval(double duty, double period, double *on, double *off)
{{
    const double steps = {steps};
    double a;
    double b;

    if (steps > 0.0) {{
        duty = nearbyint(duty * steps) / steps;
    }}
    if (!(duty > 0.0)) {{
        *on = 0.0;
        *off = 0.0;
        return;
    }}
    if (duty >= 1.0) {{
        *on = 0.0;
        *off = period;
        return;
    }}
    {"a = 0.0; b = duty * period;" if pwm.alignment == "edge" else "a = 0.5 * (1.0 - duty) * period; b = 0.5 * (1.0 + duty) * period;"}
    a += {float(pwm.dead_time)!r};
    if (a > b) {{
        a = b;
    }}
    *on = a;
    *off = b;
}}
"""
    )
    # Mechanics and ledger terms.
    sig = "(const double *p, const double *u, const double *X, const double *I, const double *Pemf, double dirn"
    unused = "(void)p; (void)u; (void)X; (void)I; (void)Pemf; (void)dirn;"
    parts.append(
        _function(
            f"static void mech_rhs{sig}, double *dxm)",
            [f"dxm[{j}]" for j in range(d.nm)],
            mech.get("rhs", []),
            symbols,
            unused + " (void)dxm;",
        )
    )
    jx_t, jx_e = [], []
    for a in range(d.nm):
        for b in range(d.nm):
            e = mech["jx"][a * d.nm + b]
            if e != 0:
                jx_t.append(f"jx[{a * d.nm + b}]")
                jx_e.append(e)
        for m in range(nmot):
            e = mech["ji"][a * nmot + m]
            if e != 0:
                jx_t.append(f"ji[{a * nmot + m}]")
                jx_e.append(e)
    parts.append(
        f"static void mech_jacobian{sig}, double *jx, double *ji)\n{{\n    {unused}\n"
        f"    memset(jx, 0, sizeof(double) * (NM * NM > 0 ? NM * NM : 1));\n"
        f"    memset(ji, 0, sizeof(double) * (NM * NMOT > 0 ? NM * NMOT : 1));\n"
        + c_assignments(jx_t, jx_e, symbols, indent="    ")
        + "\n}\n"
    )
    parts.append(
        _function(
            f"static void ledger_terms{sig}, double *lt)",
            ["lt[0]", "lt[1]"],
            mech["ledger"],
            symbols,
            unused,
        )
    )
    lj_t, lj_e = [], []
    xf_syms = d.X_syms + d.mstates
    for j, e in enumerate(mech["ledger"]):
        for c, xs in enumerate(xf_syms):
            de = sp.diff(e, xs)
            if de != 0:
                lj_t.append(f"lx[{j} * NXF + {c}]")
                lj_e.append(de)
        for m in range(nmot):
            for arr, syms in (("li", d.I_syms), ("lp", d.Pemf_syms)):
                de = sp.diff(e, syms[m])
                if de != 0:
                    lj_t.append(f"{arr}[{j} * NMOT + {m}]")
                    lj_e.append(de)
    parts.append(
        f"static void ledger_jacobian{sig}, double *lx, double *li, double *lp)\n{{\n"
        f"    {unused}\n"
        "    memset(lx, 0, sizeof(double) * 2 * (NXF > 0 ? NXF : 1));\n"
        "    memset(li, 0, sizeof(double) * 2 * (NMOT > 0 ? NMOT : 1));\n"
        "    memset(lp, 0, sizeof(double) * 2 * (NMOT > 0 ? NMOT : 1));\n"
        + c_assignments(lj_t, lj_e, symbols, indent="    ")
        + "\n}\n"
    )
    parts.append(
        _function(
            f"static void stored_energy{sig}, double *es)",
            ["es[0]"],
            mech["stored"],
            symbols,
            unused,
        )
    )
    parts.append(
        _function(
            f"static void sym_outputs{sig}, double *ys)",
            [f"ys[{i}]" for i in range(len(sym_outputs))],
            [e for _n, e, _u, _d in sym_outputs],
            symbols,
            unused,
        )
    )
    shaft_c = f"X[{d.nxc + d.mstates.index(d.omega)}]" if kind == "system" else f"u[{0}]"
    parts.append(f"#define SHAFT_SPEED(u, X) ({shaft_c})")
    parts.append('#include "circuit_core.h"\n')
    c_out_lines = "\n".join(
        f"    y[{len(sym_outputs) + i}] = {expr}; /* {_c_comment(n)} */"
        for i, (n, expr, _u, _d) in enumerate(c_outputs)
    )
    parts.append(_OUTPUTS_C.replace("@@C_OUTPUTS@@", c_out_lines))
    parts.append(_COMMON_C)
    parts.append(_SWITCHED_C if switched else _AVERAGED_C)
    # Parameter and input range checks.
    lines = [
        "int model_check_parameter(int vr, double value, const char **message)",
        "{",
        "    switch (vr) {",
    ]
    for v in table:
        if v.role == "parameter":
            p = d.params[v.index]
            lo, hi, lo_open, hi_open, unit = p.lower, p.upper, p.lower_open, p.upper_open, p.unit
        elif v.role == "input":
            _n, _s, lo, hi, unit, *_rest = d.inputs[v.index]
            lo_open = hi_open = False
        else:
            continue
        conds = []
        if math.isfinite(lo):
            conds.append(f"value {'>' if lo_open else '>='} {_c_double(lo)}")
        if math.isfinite(hi):
            conds.append(f"value {'<' if hi_open else '<='} {_c_double(hi)}")
        if not conds:
            continue
        text = _range_text(lo, hi, lo_open, hi_open, _unit(unit))
        lines += [
            f"    case {v.value_reference}: /* {_c_comment(v.name)} */",
            f"        if (!({' && '.join(conds)})) {{",
            f"            *message = {_c_string(text)};",
            "            return 1;",
            "        }",
            "        return 0;",
        ]
    lines += [
        "    default:",
        "        (void)value; (void)message;",
        "        return 0;",
        "    }",
        "}",
    ]
    parts.append("\n".join(lines) + "\n")
    # Metadata tables of model.h.
    parts.append(
        _metadata(
            name,
            interface,
            table,
            nx,
            len(outputs),
            len(d.inputs),
            len(d.params),
            switch_names,
            switch_modes,
            switch_start,
            [f"indicator.{sw}.{a}_to_{b}" for sw, a, b in transitions],
            [bool(s) for *_r, s in d.inputs],
            switched,
        )
    )
    code = "\n".join(parts)
    digest = hashlib.sha256(code.encode("utf-8")).digest()
    token = "{" + str(uuid.UUID(bytes=digest[:16], version=5)) + "}"
    code = code.replace(_TOKEN_PLACEHOLDER, token)
    period = system.pwm.period
    experiment = DefaultExperiment(
        start_time=0.0,
        stop_time=0.02 if switched else 0.5,
        tolerance=1e-6 if switched else 1e-8,
        step_size=period if switched else 1e-3,
    )
    return ExportedModel(
        name=name,
        description=f"{system.description} ({kind}, {fidelity} fidelity; exported by cosim)",
        code=code,
        token=token,
        variables=table,
        n_indicators=nz_ind,
        default_experiment=experiment,
        outputs=[o[0] for o in outputs],
    )


def _metadata(
    name,
    interface,
    table,
    nx,
    ny,
    nu,
    np_,
    switch_names,
    switch_modes,
    switch_start,
    indicator_names,
    sampled,
    switched,
) -> str:
    rows = []
    for v in table:
        start = v.start if v.start is not None else 0.0
        rows.append(
            f"    {{{_c_string(v.name)}, {v.value_reference}u, {_ROLE_ENUM[v.role]}, "
            f"{v.index}, {_CAUSALITY_ENUM[v.causality]}, {_VARIABILITY_ENUM[v.variability]}, "
            f"{'MODEL_TYPE_INTEGER' if v.type == 'Integer' else 'MODEL_TYPE_REAL'}, "
            f"{_c_string(v.unit)}, {_c_string(v.description)}, {_c_double(float(start))}}},"
        )
    offsets, acc = [], 0
    for modes in switch_modes:
        offsets.append(str(acc))
        acc += len(modes)

    def arr(ctype: str, aname: str, values: list[str], dummy: str) -> str:
        body = ", ".join(values) if values else f"{dummy} /* unused */"
        return f"const {ctype} {aname}[{max(len(values), 1)}] = {{{body}}};"

    nz = len(indicator_names)
    # Guards are currents [A] and voltages [V] (direction: speed [rad/s]); nominal 1
    # gives the Python engine's 1e-9 hysteresis.
    return "\n".join(
        [
            f"const char model_identifier[] = {_c_string(name)};",
            f'const char model_instantiation_token[] = "{_TOKEN_PLACEHOLDER}";',
            f"const int model_provides_model_exchange = {1 if interface in ('me', 'both') else 0};",
            f"const int model_provides_co_simulation = {1 if interface in ('cs', 'both') else 0};",
            f"const int model_n_states = {nx};",
            f"const int model_n_outputs = {ny};",
            f"const int model_n_inputs = {nu};",
            f"const int model_n_params = {np_};",
            f"const int model_n_switches = {len(switch_names)};",
            f"const int model_n_indicators = {nz};",
            f"const int model_n_variables = {len(table)};",
            "const int model_workspace_doubles = CC_WORK_DOUBLES;",
            f"const int model_stiff = {1 if switched else 0};",
            f"const ModelVariable model_variables[{len(table)}] = {{",
            *rows,
            "};",
            arr("double", "model_state_nominals", ["1.0"] * nx, "1.0"),
            arr("double", "model_indicator_nominals", ["1.0"] * nz, "1.0"),
            arr("int", "model_input_sampled", ["1" if s else "0" for s in sampled], "0"),
            arr("int", "model_switch_n_modes", [str(len(m)) for m in switch_modes], "2"),
            arr("int", "model_switch_start", [str(s) for s in switch_start], "0"),
            arr("char *const", "model_switch_names", [_c_string(s) for s in switch_names], '""'),
            arr("int", "model_switch_mode_offset", offsets, "0"),
            arr(
                "char *const",
                "model_mode_names",
                [_c_string(m) for modes in switch_modes for m in modes],
                '""',
            ),
            arr(
                "char *const",
                "model_indicator_names",
                [_c_string(s) for s in indicator_names],
                '""',
            ),
            "",
        ]
    )


# ---- fixed C parts ------------------------------------------------------------------------------

_COMMON_C = r"""
/* ---- shared by both fidelities ----------------------------------------------------- */

/* Configuration key: gates from the channels and the direction, diodes from their bits. */
static unsigned long make_key(int dir, const int *channel_on, unsigned long diodes)
{
    unsigned long key = 0UL;
    int s;

    for (s = 0; s < CC_NSW; s++) {
        int on;
        if (sw_gate[s] >= 0) {
            int g = gate_map[dir ? 1 : 0][sw_gate[s]];
            on = g == -1 ? 0 : (g == -2 ? 1 : channel_on[g]);
        } else {
            on = (int)((diodes >> sw_diode[s]) & 1UL);
        }
        if (on) {
            key |= 1UL << s;
        }
    }
    return key;
}

/* Branch powers summed by ledger role, and the EMF power of each motor. */
static void branch_powers(const double *v, const double *i, double *P_rege, double *P_res,
                          double *P_src, double *Pemf)
{
    int k;

    *P_rege = 0.0;
    *P_res = 0.0;
    *P_src = 0.0;
    for (k = 0; k < N_STORAGE; k++) {
        *P_rege += v[storage_branches[k]] * i[storage_branches[k]];
    }
    for (k = 0; k < N_LOSS; k++) {
        *P_res += v[loss_branches[k]] * i[loss_branches[k]];
    }
    for (k = 0; k < N_SOURCE; k++) {
        *P_src -= v[source_branches[k]] * i[source_branches[k]];
    }
    for (k = 0; k < NMOT; k++) {
        Pemf[k] = v[motor_emf[k]] * i[motor_emf[k]];
    }
}

/* A held shaft has speed exactly 0; a nonzero speed there was set by the importer (a
 * start value or a state it set): the shaft moves that way. Returns the mode changes. */
static int shaft_unpin(int *mode, const double *x)
{
    if (IS_HELD(mode) && x[SHAFT_X] != 0.0) {
        mode[MODE_HELD] = 0;
        mode[MODE_DIR] = x[SHAFT_X] > 0.0 ? 1 : 0;
        return 1;
    }
    return 0;
}

/* One shaft transition at guards g, if one is due (cosim.switched semantics): moving ->
 * held when the speed crosses zero (the speed is set exactly to rest), held -> moving
 * when the net torque overcomes friction one way. Without a stick state the direction
 * flips with the sign of the speed. Returns 1 if the modes changed. */
static int shaft_transition(int *mode, double *x, const double *g, const double *band)
{
    const int moving = !IS_HELD(mode);
    if (moving && ((mode[MODE_DIR] == 1 && g[0] < -band[0])
                   || (mode[MODE_DIR] == 0 && g[1] < -band[1]))) {
        if (HAS_STICK) {
            mode[MODE_HELD] = 1;
            x[SHAFT_X] = 0.0;
        } else {
            mode[MODE_DIR] = !mode[MODE_DIR];
        }
        return 1;
    }
    if (!moving && g[NZI - 2] < -band[NZI - 2]) {
        mode[MODE_HELD] = 0;
        mode[MODE_DIR] = 1;
        return 1;
    }
    if (!moving && g[NZI - 1] < -band[NZI - 1]) {
        mode[MODE_HELD] = 0;
        mode[MODE_DIR] = 0;
        return 1;
    }
    return 0;
}

/* Everything at one point: derivatives dx (may be NULL) and outputs y (may be NULL). */
static int evaluate(const double *p, const double *u, const int *mode, double t,
                    const double *x, double *dx, double *y);

int model_derivatives(const double *p, const double *u, const int *mode, double t,
                      const double *x, double *dx)
{
    return evaluate(p, u, mode, t, x, dx, NULL);
}

int model_outputs(const double *p, const double *u, const int *mode, double t,
                  const double *x, double *y)
{
    return evaluate(p, u, mode, t, x, NULL, y);
}

double model_next_sample_time(const double *p, double t)
{
    return NCH > 0 && MODEL_SAMPLED ? cosim_clock_next(t, PWM_PERIOD(p), 0.0) : INFINITY;
}

/* Finite-difference columns of f and y for the blocks without a symbolic form. */
static int fd_jacobian(const double *p, const double *u, const int *mode, double t,
                       const double *x, double *dfdx, double *dfdu, double *dydx, double *dydu)
{
    double xp[NX > 0 ? NX : 1];
    double up[NIN > 0 ? NIN : 1];
    double f0[NX > 0 ? NX : 1];
    double f1[NX > 0 ? NX : 1];
    double y0[NY > 0 ? NY : 1];
    double y1[NY > 0 ? NY : 1];
    int rc;
    int c;
    int r;

    double *yy = (dydx != NULL || dydu != NULL) ? y1 : NULL;

    if (dfdx == NULL && dfdu == NULL && dydx == NULL && dydu == NULL) {
        return 0;
    }
    rc = evaluate(p, u, mode, t, x, f0, yy != NULL ? y0 : NULL);
    if (rc != 0) {
        return rc;
    }
    memcpy(xp, x, sizeof(double) * NX);
    for (c = 0; c < NX && (dfdx != NULL || dydx != NULL); c++) {
        double h = 1e-7 * (1.0 + fabs(x[c]));
        xp[c] = x[c] + h;
        rc = evaluate(p, u, mode, t, xp, f1, yy);
        xp[c] = x[c];
        if (rc != 0) {
            return rc;
        }
        for (r = 0; r < NX && dfdx != NULL; r++) {
            dfdx[r * NX + c] = (f1[r] - f0[r]) / h;
        }
        for (r = 0; r < NY && dydx != NULL; r++) {
            dydx[r * NX + c] = (y1[r] - y0[r]) / h;
        }
    }
    memcpy(up, u, sizeof(double) * NIN);
    for (c = 0; c < NIN && (dfdu != NULL || dydu != NULL); c++) {
        double h = 1e-7 * (1.0 + fabs(u[c]));
        up[c] = u[c] + h;
        rc = evaluate(p, up, mode, t, x, f1, yy);
        up[c] = u[c];
        if (rc != 0) {
            return rc;
        }
        for (r = 0; r < NX && dfdu != NULL; r++) {
            dfdu[r * NIN + c] = (f1[r] - f0[r]) / h;
        }
        for (r = 0; r < NY && dydu != NULL; r++) {
            dydu[r * NIN + c] = (y1[r] - y0[r]) / h;
        }
    }
    return 0;
}
"""

_SWITCHED_C = r"""
/* ---- switched fidelity ------------------------------------------------------------ */

static unsigned long mode_key(const int *mode)
{
    unsigned long diodes = 0UL;
    int d;

    for (d = 0; d < ND; d++) {
        if (mode[MODE_D0 + d]) {
            diodes |= 1UL << d;
        }
    }
    return make_key(mode[MODE_DIR], mode, diodes);
}

static int evaluate_circuit(const double *p, const double *u, const int *mode, double t,
                            const double *x, CcEval *ev)
{
    return cc_evaluate(p, u, x, t, mode_key(mode), ev);
}

static int evaluate(const double *p, const double *u, const int *mode, double t,
                    const double *x, double *dx, double *y)
{
    CcEval ev;
    double val[NXC > 0 ? NXC : 1];
    double I[NMOT > 0 ? NMOT : 1];
    double Pemf[NMOT > 0 ? NMOT : 1];
    double lt[2];
    double P_rege;
    double P_res;
    double P_src;
    const double *X = x; /* the full state leads the state vector */
    const double dirn = mode[MODE_DIR] ? 1.0 : -1.0;
    int j;
    int rc = evaluate_circuit(p, u, mode, t, x, &ev);

    if (rc != 0) {
        return rc;
    }
    state_values(p, val);
    for (j = 0; j < NMOT; j++) {
        I[j] = X[motor_state[j]];
    }
    branch_powers(ev.v, ev.i, &P_rege, &P_res, &P_src, Pemf);
    ledger_terms(p, u, X, I, Pemf, dirn, lt);
    if (dx != NULL) {
        int k;
        for (k = 0; k < CC_NB; k++) {
            int s = cc_branch_state[k];
            if (s >= 0) {
                dx[s] = cc_branch_kind[k] == 1 ? ev.v[k] / val[s] : ev.i[k] / val[s];
            }
        }
        mech_rhs(p, u, X, I, Pemf, dirn, dx + NXC);
        if (IS_HELD(mode)) {
            dx[SHAFT_X] = 0.0; /* held by friction: no acceleration */
        }
        dx[E0] = P_rege;
        dx[E0 + 1] = P_res + lt[1];
        dx[E0 + 2] = P_src + lt[0];
        dx[E0 + 3] = 0.0;
    }
    if (y != NULL) {
        const double P_loss = P_res + lt[1];
        const double P_in = P_src + lt[0];
        fill_outputs(p, u, X, I, Pemf, dirn, x, ev.v, P_rege, P_loss, P_in, y);
    }
    return 0;
}

int model_initialize(const double *p, const double *u, const int *mode, double t, double *x)
{
    double I[NMOT > 0 ? NMOT : 1];
    double Pemf[NMOT > 0 ? NMOT : 1];
    double es;
    int j;

    (void)mode;
    (void)t;
    for (j = 0; j < NMOT; j++) {
        I[j] = x[motor_state[j]];
        Pemf[j] = 0.0;
    }
    stored_energy(p, u, x, I, Pemf, 1.0, &es);
    x[E0 + 3] = es;
    return 0;
}

int model_event_indicators(const double *p, const double *u, const int *mode, double t,
                           const double *x, double *g)
{
    double e_off[CC_NB];
    double e_on[CC_NB];
    CcEval ev;
    const double w = SHAFT_SPEED(u, x);
    int d;
    int rc = evaluate_circuit(p, u, mode, t, x, &ev);

    if (rc != 0) {
        return rc;
    }
    cc_branch_emf(p, u, x, t, e_off, e_on);
    g[0] = !IS_HELD(mode) && mode[MODE_DIR] == 1 ? w : 1.0;
    g[1] = !IS_HELD(mode) && mode[MODE_DIR] == 0 ? -w : 1.0;
    for (d = 0; d < ND; d++) {
        const int k = diode_branch[d];
        const int on = mode[MODE_D0 + d];
        g[2 + 2 * d] = on ? 1.0 : e_on[k] - ev.v[k];
        g[3 + 2 * d] = on ? ev.i[k] : 1.0;
    }
#if HAS_STICK
    if (IS_HELD(mode)) {
        double I[NMOT > 0 ? NMOT : 1];
        double Pemf[NMOT > 0 ? NMOT : 1];
        double dm[NM > 0 ? NM : 1];
        double P_rege;
        double P_res;
        double P_src;
        for (d = 0; d < NMOT; d++) {
            I[d] = x[motor_state[d]];
        }
        branch_powers(ev.v, ev.i, &P_rege, &P_res, &P_src, Pemf);
        mech_rhs(p, u, x, I, Pemf, 1.0, dm); /* friction opposing forward motion */
        g[NZI - 2] = A_HYST - dm[SHAFT_M];
        mech_rhs(p, u, x, I, Pemf, -1.0, dm); /* friction opposing reverse motion */
        g[NZI - 1] = dm[SHAFT_M] + A_HYST;
    } else {
        g[NZI - 2] = 1.0;
        g[NZI - 1] = 1.0;
    }
#endif
    return 0;
}

int model_update_modes(const double *p, const double *u, int *mode, double t,
                       double *x, const double *band, int max_passes)
{
    double g[NZI];
    double duty[NCH > 0 ? NCH : 1];
    const double period = PWM_PERIOD(p);
    const int max_flips = max_passes > 400 ? max_passes : 400;
    int total = 0;
    int flips;
    int k;

    for (k = 0; k < model_n_switches; k++) {
        if (mode[k] < 0 || mode[k] >= model_switch_n_modes[k]) {
            return -2;
        }
    }
    channel_duties(p, u, duty);
    for (k = 0; k < NCH; k++) {
        double on;
        double off;
        int next;
        pwm_interval(duty[k], period, &on, &off);
        next = cosim_pwm_gate(t, period, 0.0, on, off);
        if (next != mode[k]) {
            mode[k] = next;
            total++;
        }
    }
    total += shaft_unpin(mode, x);
    /* Direction first (it reassigns the channels), then the diodes: flip the most
     * violated one at a time (currents weigh per mA, voltages per V), as the Python
     * engine's consistent_diodes does, until none is violated. */
    for (flips = 0; flips < max_flips; flips++) {
        double worst = 0.0;
        int worst_d = -1;
        int d;
        if (model_event_indicators(p, u, mode, t, x, g) != 0) {
            return -3;
        }
        if (shaft_transition(mode, x, g, band)) {
            total++;
            continue;
        }
        for (d = 0; d < ND; d++) {
            double violation;
            if (mode[MODE_D0 + d]) {
                violation = (-g[3 + 2 * d] - band[3 + 2 * d]) / 1e-3;
            } else {
                violation = -g[2 + 2 * d] - band[2 + 2 * d];
            }
            if (violation > worst) {
                worst = violation;
                worst_d = d;
            }
        }
        if (worst_d < 0) {
            return total;
        }
        mode[MODE_D0 + worst_d] = !mode[MODE_D0 + worst_d];
        total++;
    }
    return -1;
}

double model_next_time_event(const double *p, const double *u, double t)
{
    double duty[NCH > 0 ? NCH : 1];
    const double period = PWM_PERIOD(p);
    double next = INFINITY;
    int c;

    channel_duties(p, u, duty);
    for (c = 0; c < NCH; c++) {
        double on;
        double off;
        double edge;
        pwm_interval(duty[c], period, &on, &off);
        edge = cosim_pwm_next_edge(t, period, 0.0, on, off);
        if (edge < next) {
            next = edge;
        }
    }
    return next;
}

/* Jacobian: circuit rows from the tableau (dz/dX = M^-1 db/dX), mechanical rows from
 * sympy, ledger rows and the input / output blocks by finite differences. */
int model_jacobian(const double *p, const double *u, const int *mode, double t,
                   const double *x, double *dfdx, double *dfdu, double *dydx, double *dydu)
{
    static const int nxf = NXF;
    CcEval ev;
    double de_off[CC_NB * (NXF > 0 ? NXF : 1)];
    double de_on[CC_NB * (NXF > 0 ? NXF : 1)];
    double val[NXC > 0 ? NXC : 1];
    double I[NMOT > 0 ? NMOT : 1];
    double Pemf[NMOT > 0 ? NMOT : 1];
    double jx[NM * NM > 0 ? NM * NM : 1];
    double ji[NM * NMOT > 0 ? NM * NMOT : 1];
    double dz[CC_NZ];
    const double dirn = mode[MODE_DIR] ? 1.0 : -1.0;
    unsigned long key = mode_key(mode);
    double lx[2 * (NXF > 0 ? NXF : 1)];
    double li[2 * (NMOT > 0 ? NMOT : 1)];
    double lp[2 * (NMOT > 0 ? NMOT : 1)];
    int rc = fd_jacobian(p, u, mode, t, x, NULL, dfdu, dydx, dydu);
    int c;
    int r;
    int k;

    if (rc != 0 || dfdx == NULL) {
        return rc;
    }
    memset(dfdx, 0, sizeof(double) * NX * NX);
    for (k = 0; k < NMOT; k++) {
        I[k] = x[motor_state[k]];
        Pemf[k] = 0.0;
    }
    rc = cc_evaluate(p, u, x, t, key, &ev);
    if (rc != 0) {
        return rc;
    }
    cc_branch_demf(p, de_off, de_on);
    state_values(p, val);
    for (c = 0; c < nxf; c++) {
        for (r = 0; r < CC_NZ; r++) {
            double sum = 0.0;
            for (k = 0; k < CC_NB; k++) {
                double db;
                if (cc_branch_kind[k] == 0) {
                    db = cc_branch_on(key, k) ? de_on[k * nxf + c] : de_off[k * nxf + c];
                } else {
                    db = cc_branch_state[k] == c ? 1.0 : 0.0;
                }
                if (db != 0.0) {
                    sum += ev.minv[r * CC_NZ + CC_NV + k] * db;
                }
            }
            dz[r] = sum;
        }
        {
            double dv_all[CC_NB];
            double dp_rege = 0.0;
            double dp_res = 0.0;
            double dp_src = 0.0;
            int j;
            for (k = 0; k < CC_NB; k++) {
                int s = cc_branch_state[k];
                double dv = (cc_branch_pos[k] >= 0 ? dz[cc_branch_pos[k]] : 0.0)
                            - (cc_branch_neg[k] >= 0 ? dz[cc_branch_neg[k]] : 0.0);
                dv_all[k] = dv;
                if (s >= 0) {
                    dfdx[s * NX + c] = cc_branch_kind[k] == 1 ? dv / val[s]
                                                               : dz[CC_NV + k] / val[s];
                }
            }
            /* Ledger rows: d(v i) = v di + i dv per branch, chained through the
             * symbolic derivatives of the ledger terms. */
            for (k = 0; k < N_STORAGE; k++) {
                int b = storage_branches[k];
                dp_rege += ev.v[b] * dz[CC_NV + b] + ev.i[b] * dv_all[b];
            }
            for (k = 0; k < N_LOSS; k++) {
                int b = loss_branches[k];
                dp_res += ev.v[b] * dz[CC_NV + b] + ev.i[b] * dv_all[b];
            }
            for (k = 0; k < N_SOURCE; k++) {
                int b = source_branches[k];
                dp_src -= ev.v[b] * dz[CC_NV + b] + ev.i[b] * dv_all[b];
            }
            if (c == 0) {
                for (k = 0; k < NMOT; k++) {
                    Pemf[k] = ev.v[motor_emf[k]] * ev.i[motor_emf[k]];
                }
                ledger_jacobian(p, u, x, I, Pemf, dirn, lx, li, lp);
            }
            for (j = 0; j < 2; j++) {
                double dl = lx[j * nxf + c];
                for (k = 0; k < NMOT; k++) {
                    int b = motor_emf[k];
                    if (motor_state[k] == c) {
                        dl += li[j * NMOT + k];
                    }
                    dl += lp[j * NMOT + k] * (ev.v[b] * dz[CC_NV + b] + ev.i[b] * dv_all[b]);
                }
                if (j == 0) {
                    dp_src += dl;
                } else {
                    dp_res += dl;
                }
            }
            dfdx[E0 * NX + c] = dp_rege;
            dfdx[(E0 + 1) * NX + c] = dp_res;
            dfdx[(E0 + 2) * NX + c] = dp_src;
        }
    }
    mech_jacobian(p, u, x, I, Pemf, dirn, jx, ji);
    for (r = 0; r < NM; r++) {
        for (c = 0; c < NM; c++) {
            dfdx[(NXC + r) * NX + NXC + c] = jx[r * NM + c];
        }
        for (k = 0; k < NMOT; k++) {
            dfdx[(NXC + r) * NX + motor_state[k]] += ji[r * NMOT + k];
        }
    }
    if (IS_HELD(mode)) {
        /* Held: the speed neither changes nor acts (it is exactly zero). */
        for (k = 0; k < NX; k++) {
            dfdx[SHAFT_X * NX + k] = 0.0;
            dfdx[k * NX + SHAFT_X] = 0.0;
        }
    }
    return 0;
}
"""

_AVERAGED_C = r"""
/* ---- averaged fidelity (cosim.averaged: L -> 0, pattern-weighted) ------------------- */

/* Settle the inductor currents of X under one gate pattern and make the diodes
 * consistent (cosim.averaged.AveragedModel.settle). */
static int settle(const double *p, const double *u, double t, int dir, const int *channel_on,
                  double *X, CcEval *ev)
{
    double val[NXC > 0 ? NXC : 1];
    unsigned long memo_key = (unsigned long)dir;
    unsigned long diodes = 0UL;
    int outer;
    int c;

    for (c = 0; c < NCH; c++) {
        memo_key |= (unsigned long)(channel_on[c] ? 1 : 0) << (c + 1);
    }
    cc_memo_get(p, memo_key, &diodes);
    state_values(p, val);
    for (outer = 0; outer < 50; outer++) {
        unsigned long start = diodes;
        unsigned long key = make_key(dir, channel_on, diodes);
        double A[NXC > 0 ? NXC * NXC : 1];
        double rhs[NXC > 0 ? NXC : 1];
        int ind[NXC > 0 ? NXC : 1];
        int n_ind = 0;
        int k;
        int flips;
        int rc;

        for (k = 0; k < CC_NB; k++) {
            if (cc_branch_kind[k] == 1) {
                ind[n_ind++] = k;
                X[cc_branch_state[k]] = 0.0;
            }
        }
        rc = cc_evaluate(p, u, X, t, key, ev);
        if (rc != 0) {
            return rc;
        }
        /* dX_ind / dt = A X_ind + f0 = 0 with A from the tableau inverse. */
        for (k = 0; k < n_ind; k++) {
            int kb = ind[k];
            int s = cc_branch_state[kb];
            int m;
            rhs[k] = -ev->v[kb] / val[s];
            for (m = 0; m < n_ind; m++) {
                int km = ind[m];
                double dv = (cc_branch_pos[kb] >= 0 ? ev->minv[cc_branch_pos[kb] * CC_NZ + CC_NV + km] : 0.0)
                            - (cc_branch_neg[kb] >= 0 ? ev->minv[cc_branch_neg[kb] * CC_NZ + CC_NV + km] : 0.0);
                A[k * n_ind + m] = dv / val[s];
            }
        }
        /* Gaussian elimination with partial pivoting (n_ind is the number of motors). */
        for (k = 0; k < n_ind; k++) {
            int best = k;
            int m;
            int q;
            for (m = k + 1; m < n_ind; m++) {
                if (fabs(A[m * n_ind + k]) > fabs(A[best * n_ind + k])) {
                    best = m;
                }
            }
            if (!(fabs(A[best * n_ind + k]) > 0.0)) {
                return 5;
            }
            if (best != k) {
                double tmp;
                for (q = 0; q < n_ind; q++) {
                    tmp = A[k * n_ind + q];
                    A[k * n_ind + q] = A[best * n_ind + q];
                    A[best * n_ind + q] = tmp;
                }
                tmp = rhs[k];
                rhs[k] = rhs[best];
                rhs[best] = tmp;
            }
            for (m = k + 1; m < n_ind; m++) {
                double f = A[m * n_ind + k] / A[k * n_ind + k];
                for (q = k; q < n_ind; q++) {
                    A[m * n_ind + q] -= f * A[k * n_ind + q];
                }
                rhs[m] -= f * rhs[k];
            }
        }
        for (k = n_ind - 1; k >= 0; k--) {
            int q;
            double s = rhs[k];
            for (q = k + 1; q < n_ind; q++) {
                s -= A[k * n_ind + q] * rhs[q];
            }
            rhs[k] = s / A[k * n_ind + k];
        }
        for (k = 0; k < n_ind; k++) {
            X[cc_branch_state[ind[k]]] = rhs[k];
        }
        /* Consistent diodes at the settled state (cosim.compiled.consistent_diodes). */
        for (flips = 0; flips < 200; flips++) {
            double e_off[CC_NB];
            double e_on[CC_NB];
            double worst = 0.0;
            int worst_d = -1;
            int dd;
            key = make_key(dir, channel_on, diodes);
            rc = cc_evaluate(p, u, X, t, key, ev);
            if (rc != 0) {
                return rc;
            }
            cc_branch_emf(p, u, X, t, e_off, e_on);
            for (dd = 0; dd < ND; dd++) {
                int kb = diode_branch[dd];
                double violation = ((diodes >> dd) & 1UL) ? -ev->i[kb] / 1e-3
                                                          : ev->v[kb] - e_on[kb];
                if (violation > worst) {
                    worst = violation;
                    worst_d = dd;
                }
            }
            if (worst_d < 0) {
                break;
            }
            diodes ^= 1UL << worst_d;
        }
        if (flips >= 200) {
            return 6;
        }
        if (diodes == start) {
            break;
        }
    }
    cc_memo_put(p, memo_key, diodes);
    return 0;
}

/* Cycle averages at x: full state with mean currents, mean branch v, i and power. */
static int average(const double *p, const double *u, const int *mode, double t,
                   const double *x, double *Xa, double *va, double *ia, double *pa)
{
    double duty[NCH > 0 ? NCH : 1];
    double on[NCH > 0 ? NCH : 1];
    double off[NCH > 0 ? NCH : 1];
    double cuts[2 * NCH + 2];
    double X[NXF > 0 ? NXF : 1];
    const double period = PWM_PERIOD(p);
    const int dir = mode[MODE_DIR];
    int n_cuts = 0;
    int a;
    int k;

    memset(X, 0, sizeof X);
    for (k = 0; k < (int)(sizeof fmu_state_x / sizeof fmu_state_x[0]) && k < E0; k++) {
        X[fmu_state_x[k]] = x[k];
    }
    memset(Xa, 0, sizeof(double) * (NXF > 0 ? NXF : 1));
    memset(va, 0, sizeof(double) * CC_NB);
    memset(ia, 0, sizeof(double) * CC_NB);
    memset(pa, 0, sizeof(double) * CC_NB);
    channel_duties(p, u, duty);
    cuts[n_cuts++] = 0.0;
    cuts[n_cuts++] = period;
    for (k = 0; k < NCH; k++) {
        pwm_interval(duty[k], period, &on[k], &off[k]);
        cuts[n_cuts++] = on[k];
        cuts[n_cuts++] = off[k];
    }
    for (a = 1; a < n_cuts; a++) { /* insertion sort */
        double v = cuts[a];
        int b = a - 1;
        while (b >= 0 && cuts[b] > v) {
            cuts[b + 1] = cuts[b];
            b--;
        }
        cuts[b + 1] = v;
    }
    for (a = 0; a + 1 < n_cuts; a++) {
        int channel_on[NCH > 0 ? NCH : 1];
        double frac = (cuts[a + 1] - cuts[a]) / period;
        double mid = 0.5 * (cuts[a] + cuts[a + 1]);
        double Xs[NXF > 0 ? NXF : 1];
        CcEval ev;
        int rc;
        if (!(cuts[a + 1] > cuts[a])) {
            continue;
        }
        for (k = 0; k < NCH; k++) {
            channel_on[k] = on[k] <= mid && mid < off[k];
        }
        memcpy(Xs, X, sizeof Xs);
        rc = settle(p, u, t, dir, channel_on, Xs, &ev);
        if (rc != 0) {
            return rc;
        }
        for (k = 0; k < NXF; k++) {
            Xa[k] += frac * Xs[k];
        }
        for (k = 0; k < CC_NB; k++) {
            va[k] += frac * ev.v[k];
            ia[k] += frac * ev.i[k];
            pa[k] += frac * ev.v[k] * ev.i[k];
        }
    }
    return 0;
}

static int evaluate(const double *p, const double *u, const int *mode, double t,
                    const double *x, double *dx, double *y)
{
    double Xa[NXF > 0 ? NXF : 1];
    double va[CC_NB];
    double ia[CC_NB];
    double pa[CC_NB];
    double ones[CC_NB];
    double val[NXC > 0 ? NXC : 1];
    double I[NMOT > 0 ? NMOT : 1];
    double Pemf[NMOT > 0 ? NMOT : 1];
    double lt[2];
    double P_rege;
    double P_res;
    double P_src;
    const double dirn = mode[MODE_DIR] ? 1.0 : -1.0;
    const double *X = Xa;
    int j;
    int k;
    int rc = average(p, u, mode, t, x, Xa, va, ia, pa);

    if (rc != 0) {
        return rc;
    }
    for (k = 0; k < CC_NB; k++) {
        ones[k] = 1.0;
    }
    state_values(p, val);
    for (j = 0; j < NMOT; j++) {
        I[j] = Xa[motor_state[j]];
    }
    branch_powers(pa, ones, &P_rege, &P_res, &P_src, Pemf);
    ledger_terms(p, u, Xa, I, Pemf, dirn, lt);
    if (dx != NULL) {
        double dX[NXF > 0 ? NXF : 1];
        memset(dX, 0, sizeof dX);
        for (k = 0; k < CC_NB; k++) {
            int s = cc_branch_state[k];
            if (s >= 0 && cc_branch_kind[k] == 2) {
                dX[s] = ia[k] / val[s];
            }
        }
        mech_rhs(p, u, Xa, I, Pemf, dirn, dX + NXC);
        if (IS_HELD(mode)) {
            dX[NXC + SHAFT_M] = 0.0; /* held by friction: no acceleration */
        }
        for (k = 0; k < E0; k++) {
            dx[k] = dX[fmu_state_x[k]];
        }
        dx[E0] = P_rege;
        dx[E0 + 1] = P_res + lt[1];
        dx[E0 + 2] = P_src + lt[0];
        dx[E0 + 3] = 0.0;
    }
    if (y != NULL) {
        const double P_loss = P_res + lt[1];
        const double P_in = P_src + lt[0];
        fill_outputs(p, u, X, I, Pemf, dirn, x, va, P_rege, P_loss, P_in, y);
    }
    return 0;
}

int model_initialize(const double *p, const double *u, const int *mode, double t, double *x)
{
    double X[NXF > 0 ? NXF : 1];
    double I[NMOT > 0 ? NMOT : 1];
    double Pemf[NMOT > 0 ? NMOT : 1];
    double es;
    int k;

    (void)mode;
    (void)t;
    memset(X, 0, sizeof X);
    for (k = 0; k < E0; k++) {
        X[fmu_state_x[k]] = x[k];
    }
    for (k = 0; k < NMOT; k++) {
        I[k] = 0.0;
        Pemf[k] = 0.0;
    }
    stored_energy(p, u, X, I, Pemf, 1.0, &es);
    x[E0 + 3] = es;
    return 0;
}

int model_event_indicators(const double *p, const double *u, const int *mode, double t,
                           const double *x, double *g)
{
    double X[NXF > 0 ? NXF : 1];
    double w;
    int k;

    (void)p;
    (void)t;
    memset(X, 0, sizeof X);
    for (k = 0; k < E0; k++) {
        X[fmu_state_x[k]] = x[k];
    }
    w = SHAFT_SPEED(u, X);
    g[0] = !IS_HELD(mode) && mode[MODE_DIR] == 1 ? w : 1.0;
    g[1] = !IS_HELD(mode) && mode[MODE_DIR] == 0 ? -w : 1.0;
#if HAS_STICK
    g[NZI - 2] = 1.0;
    g[NZI - 1] = 1.0;
    if (IS_HELD(mode)) {
        /* Break-away accelerations, each with the bridge logic and the friction of that
         * direction (cosim.averaged: accel(dirn)). */
        int md[NSWITCH];
        int s;
        for (s = 0; s < 2; s++) {
            double Xa[NXF > 0 ? NXF : 1];
            double va[CC_NB];
            double ia[CC_NB];
            double pa[CC_NB];
            double ones[CC_NB];
            double I[NMOT > 0 ? NMOT : 1];
            double Pemf[NMOT > 0 ? NMOT : 1];
            double dm[NM > 0 ? NM : 1];
            double P_rege;
            double P_res;
            double P_src;
            int rc;
            memcpy(md, mode, sizeof md);
            md[MODE_DIR] = s == 0 ? 1 : 0;
            rc = average(p, u, md, t, x, Xa, va, ia, pa);
            if (rc != 0) {
                return rc;
            }
            for (k = 0; k < CC_NB; k++) {
                ones[k] = 1.0;
            }
            for (k = 0; k < NMOT; k++) {
                I[k] = Xa[motor_state[k]];
            }
            branch_powers(pa, ones, &P_rege, &P_res, &P_src, Pemf);
            mech_rhs(p, u, Xa, I, Pemf, s == 0 ? 1.0 : -1.0, dm);
            g[NZI - 2 + s] = s == 0 ? A_HYST - dm[SHAFT_M] : dm[SHAFT_M] + A_HYST;
        }
    }
#endif
    return 0;
}

int model_update_modes(const double *p, const double *u, int *mode, double t,
                       double *x, const double *band, int max_passes)
{
    double g[NZI];
    int total = 0;
    int pass;
    int k;

    for (k = 0; k < model_n_switches; k++) {
        if (mode[k] < 0 || mode[k] >= model_switch_n_modes[k]) {
            return -2;
        }
    }
    total += shaft_unpin(mode, x);
    for (pass = 0; pass < max_passes; pass++) {
        if (model_event_indicators(p, u, mode, t, x, g) != 0) {
            return -3;
        }
        if (!shaft_transition(mode, x, g, band)) {
            return total;
        }
        total++;
    }
    return -1;
}

double model_next_time_event(const double *p, const double *u, double t)
{
    (void)p;
    (void)u;
    (void)t;
    return INFINITY;
}

int model_jacobian(const double *p, const double *u, const int *mode, double t,
                   const double *x, double *dfdx, double *dfdu, double *dydx, double *dydu)
{
    return fd_jacobian(p, u, mode, t, x, dfdx, dfdu, dydx, dydu);
}
"""

_OUTPUTS_C = r"""
/* ---- outputs ------------------------------------------------------------------------- */
static void fill_outputs(const double *p, const double *u, const double *X, const double *I,
                         const double *Pemf, double dirn, const double *x, const double *v,
                         double P_rege, double P_loss, double P_in, double *y)
{
    double E_st;
    double V_store = 0.0;
    int k;

    sym_outputs(p, u, X, I, Pemf, dirn, y);
    stored_energy(p, u, X, I, Pemf, dirn, &E_st);
    for (k = 0; k < N_STORE_ALL; k++) {
        V_store += v[store_all_branches[k]];
    }
@@C_OUTPUTS@@
}
"""
