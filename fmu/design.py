"""What the C file of a system FMU needs, derived from one system: its circuit part, parameters, inputs,
states, branch tables, PWM channels and the symbolic mechanics (`Design`)."""

from __future__ import annotations

import math
from dataclasses import replace

import sympy as sp

from cosim.engines.pss import scale_floor
from cosim.errors import ParameterError
from cosim.ledger import branches_in, delivered_branches
from cosim.mechanism import shaft_equation

_T = sp.Symbol("t", real=True)


def _unit(unit: str) -> str:
    """cosim's unit text in the spelling of the model description (``N.m``, ``Ohm``);
    dimensionless is ``"1"`` (declared in UnitDefinitions like every other unit)."""
    return unit.replace("·", ".").replace("²", "2").replace("Ω", "Ohm")


def _torque_and_current_outputs(kind: str, dname: str) -> tuple[str, str]:
    """Names of the damper's torque and current outputs: the system's electromagnetic
    torque ``<damper>.torque``, or the damper module's net torque on its port ``torque``
    (friction included). A name means one quantity in every FMU."""
    return (f"{dname}.torque" if kind == "system" else "torque", f"{dname}.current")


def _state_nominal(d: Design, unit: str) -> float:
    """Nominal [unit] of an FMU state of ``unit``: the scale floor of the engines' own
    convergence test (`cosim.engines.pss.scale_floor`) for currents, voltages, speeds and
    angles, and for the integrals (energies, period integrals) the floors' power, current
    or damper torque over one PWM period. Importers take ``abstol = rtol * nominal``."""
    period = 1.0 / d.system.parameters["pwm.frequency"].value
    i_floor = scale_floor("A")
    if unit == "J":
        return scale_floor("V") * i_floor * period
    if unit == "A.s":
        return i_floor * period
    if unit == "N.m.s":
        torque_per_ampere = float(sp.sympify(d.damper.torque(1)).subs(d.system.values))
        return abs(torque_per_ampere) * i_floor * period
    return scale_floor(unit)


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


class Design:
    """Everything the C file needs, derived from one system."""

    def __init__(self, system, fidelity: str, kind: str) -> None:
        from cosim.models.components import DCMotor

        self.system = system
        self.fidelity = fidelity
        self.kind = kind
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
        self._parameters()
        self._inputs()
        self._states()
        self._branch_tables()

    def _parameters(self) -> None:
        """Parameters: of the elements present, the mechanism (system kind), PWM, control."""
        system, circuit, kind = self.system, self.circuit, self.kind
        mech = system.mechanism
        all_params = system.parameters
        names = [p.name for e in circuit.elements for p in e.parameters()]
        if kind == "system":
            names += [p.name for p in mech.parameters]
        names += ["pwm.frequency", "control.u_r"]
        self.params = [all_params[n] for n in dict.fromkeys(names)]
        if self.fidelity == "cycle":
            # The cycle tables are the circuit's, the carrier's and the control's at
            # these values: the FMU accepts no other (its range is the one value).
            mech_names = {p.name for p in mech.parameters} if kind == "system" else set()
            self.params = [
                p
                if p.name in mech_names
                else replace(p, lower=p.value, upper=p.value, lower_open=False, upper_open=False)
                for p in self.params
            ]
        self.psym = {sp.Symbol(p.name, real=True): f"p[{i}]" for i, p in enumerate(self.params)}
        self.p_index = {p.name: i for i, p in enumerate(self.params)}
        # Tunable during the run where the physics allows a step change: the load or
        # storage, the supply, the PWM frequency and the hand-over point u_r. Inductances,
        # motor constants and inertias stay fixed (a step in them would create or
        # destroy stored energy).
        storage = system.damper.storage
        self.tunable = set() if self.fidelity == "cycle" else {"pwm.frequency", "control.u_r"}
        for e in circuit.elements:
            for p in e.parameters():
                if self.fidelity == "cycle":
                    continue
                if (e.name == storage and p.unit == "Ω") or p.name.endswith(".voltage"):
                    self.tunable.add(p.name)

    def _inputs(self) -> None:
        """Inputs: the mechanism's (system kind) or the shaft speed (damper), then u."""
        system, kind = self.system, self.kind
        mech = system.mechanism
        self.u_sym = sp.Symbol("u", real=True)
        inputs: list[tuple[str, sp.Symbol, float, float, str, str, float, bool]] = []
        switched = self.fidelity == "switched"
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

    def _states(self) -> None:
        """States of the full vector X (circuit, then mechanical) and the C symbol table."""
        from cosim.compiled import CompiledSystem

        mech = self.system.mechanism
        self.cstates = self.circuit.state_branches
        self.nxc = len(self.cstates)
        self.mstates = list(mech.states) if self.kind == "system" else []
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

    def _branch_tables(self) -> None:
        """Switch, diode, gate, motor and ledger-role branch indices."""
        system, circuit = self.system, self.circuit
        branches = circuit.branches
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
        self.storage_branches = delivered_branches(branches, storage)
        self.loss_branches = branches_in(branches, "dissipated")
        self.source_branches = branches_in(branches, "input")

    # -- PWM channels --------------------------------------------------------------------

    def _channels(self) -> None:
        """Distinct PWM duty expressions and, per direction, which drives each gate."""
        control = self.system.damper.control
        u, ur = self.u_sym, sp.Symbol("control.u_r", real=True)
        scheme = control.scheme
        # The map's one home; its pieces stay in [0, 1] and pwm_on_interval (C) takes any duty.
        dr, dd = control.duty_expressions(u, u_r=ur)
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
            # The port's speed is the importer's: at exactly zero speed nothing moves, and
            # Coulomb friction (set-valued there, in [-n tau_c, n tau_c]) is reported as 0,
            # not as the kinetic friction of the direction state's start value (forward),
            # which made the output -n tau_c at rest and +n tau_c at -0.0 rad/s' neighbour.
            # The shaft's stick is the importer's to model; its power is 0 either way.
            out["torque_net"] = [torque[0] - sp.Piecewise((0, sp.Eq(w, 0)), (friction[0], True))]
            out["inertia"] = [self.damper.reflected_inertia()]
        # Electrical stored energy (storage-role capacitors deliver, they do not store;
        # averaged inductors hold none: L -> 0).
        for j, b in enumerate(self.cstates):
            if b.role == "storage":
                continue
            if self.fidelity != "switched" and b.kind == "inductor":
                continue
            stored += sp.sympify(b.value) * self.X_syms[j] ** 2 / 2
        out["stored"] = [stored]
        out["torque"] = torque
        return out


def _branch(circuit, name: str):
    return next(b for b in circuit.branches if b.name == name)


def _mechanics_affine(d: Design, mech: dict) -> bool:
    """Whether the mechanics are affine in their states and the motor currents (then every
    configuration is affine: the FMU's Co-Simulation step propagates it exactly)."""
    if d.kind != "system":
        return True  # the damper module: the shaft speed is an input
    states = set(d.mstates)
    return not any(sp.sympify(e).free_symbols & states for e in (*mech["jx"], *mech["ji"]))
