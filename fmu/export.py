"""FMUs of cosim systems: `export` turns a `System` into a native FMI 2.0 / 3.0 FMU.

The netlist has too many conduction configurations to enumerate (6 gated channels and
12 diodes or clamps in the paper's bridge: 2^18), so the generated C carries the
netlist itself — node incidence, per-branch resistance and EMF per conduction state as C
expressions of the parameters, inductor and capacitor values — and assembles and
inverts the tableau of a configuration when it is first met (``runtime/circuit_core.h``,
cached per instance). The mechanism's equations, the motor coupling and the ledger terms
are written by sympy code generation from the same symbolic definitions the engines
compile, with their Jacobians. The fixed algorithm of the fidelities (events, averaging,
tangents) is C in ``runtime/netlist_*.h``, included by the generated file and shipped in
``sources/``.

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
    `cosim.engines.switched`: the speed reaching zero holds the shaft (speed set exactly to 0,
    no acceleration), and it breaks away when the acceleration with friction opposing
    +1 exceeds ``A_HYST`` [rad/s²] (or with friction opposing -1 is below ``-A_HYST``);
    ``direction`` keeps the last moving direction for the bridge logic while held, and
    a shaft starting at exactly 0 rad/s starts held. The same holds for ``averaged``.
    Co-Simulation propagates exactly between events when the mechanics are affine
    (``model_exact``; see ``runtime/exact.h``), else integrates with an L-stable
    Rosenbrock-W method (the blocking leakage makes some configurations stiff).
``cycle``
    The exact cycle averages of the switched circuit at the frozen slow state
    (`cosim.engines.cycle`): the export builds (or loads) the system's cycle tables over
    ``|speed| <= speed_max`` and writes them as bicubic patches over (speed, command)
    (`cosim.engines.cycle_table.patch_table`, with the modulator's rounding as a
    staircase of the command); the C reads them (``runtime/cycle_table.h``,
    ``runtime/netlist_cycle.h``) inside the averaged slow model (states: the slow ones
    and the ledger energies; the same stick/slip). No PWM time events. The circuit's
    parameters, the PWM frequency and u_r are fixed at their export values (the tables
    are theirs); outputs ``cycle.table_error``, ``cycle.speed_ripple`` and
    ``cycle.out_of_table`` (1 where the speed lies beyond the tables: clamped, not to be
    trusted). Systems without capacitor states, kind ``system`` only.
``averaged``
    The L -> 0 duty-cycle average of `cosim.engines.averaged`: per gate pattern of a PWM period
    the inductor currents are settled and the diodes made consistent, and the results
    are weighted by the pattern fractions, at every derivative evaluation.

Directional derivatives
-----------------------
Exact forward tangents, no finite differences: within a configuration the circuit's
solution is ``z = M^-1 b(X, u)`` with the tableau ``M`` fixed, so ``dz = M^-1 db`` with
``db`` from the sympy Jacobian of the branch EMFs; the mechanics, ledger terms and
outputs chain the sympy Jacobians of their definitions. The averaged fidelity carries the
tangents through the settled inductor currents (implicit function of ``v_L = 0``) and
the pattern fractions (the duty's tangent; zero where the duty is quantised, and at a
kink of the control map, a duty of exactly 0 or 1, the saturated side's). Held
(sampled) inputs have zero partial derivatives: they act at the next sampling instant.

Kinds
-----
``system``
    Circuit + mechanism, with the mechanism's inputs and the damper command ``u``.
``damper``
    The part of the circuit connected to the damper motor (motor, bridge, storage); its
    port is the shaft: input ``shaft_speed`` [rad/s], output ``torque`` [N·m] (the
    damper's torque on the shaft, friction included; its reflected rotor inertia is
    the output ``reflected_inertia`` [kg·m²], for the mechanism to add). At exactly zero
    speed the friction in ``torque`` is 0: Coulomb friction is set-valued at rest and
    the shaft's stick belongs to the importer, who owns its inertia.
"""

from __future__ import annotations

import hashlib
import math
import os
import uuid
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import sympy as sp

from cosim.engines.events import A_HYST, DIODE_CURRENT_UNIT, MAX_DIODE_FLIPS, shaft_mode
from cosim.engines.propagator import MAX_CONDITION, SAMPLE_FRACTIONS
from cosim.engines.pss import scale_floor
from cosim.errors import ParameterError
from cosim.ledger import branches_in, delivered_branches
from cosim.mechanism import shaft_equation

from .build import runtime_file
from .generate import (
    DefaultExperiment,
    GeneratedModel,
    VariableInfo,
    VariableTable,
    _c_comment,
    _c_double,
    _c_string,
    c_array,
    c_assignments,
    c_check_parameter,
    c_switch_tables,
    c_variable_table,
)

__all__ = ["export", "ExportedModel", "generate_system_model", "FIDELITIES", "KINDS"]

FIDELITIES = ("switched", "averaged", "cycle")
KINDS = ("system", "damper")
_INTERFACES = ("me", "cs", "both")
_FMI = {"2": "2.0", "2.0": "2.0", "3": "3.0", "3.0": "3.0"}
_TOKEN_PLACEHOLDER = "@@INSTANTIATION_TOKEN@@"
_T = sp.Symbol("t", real=True)
#: Cache slots of solved configurations per instance (a PWM period meets a handful).
_CACHE = 48
#: Switched FMUs: the sampling pitfall, in the model description.
_STROBE_NOTE = (
    ". Default communication step: one PWM period (DefaultExperiment stepSize). A step"
    " equal to the PWM period samples an instantaneous output (torque, current, P_rege) at"
    " the same phase of every period; the *_avg outputs are means over the last completed"
    " PWM period."
)
#: Switched FMUs: integral states of the period means (unit, unit of the rate); their
#: rates are the damper's torque and current outputs, whose names they carry
#: (``period.<output>_integral``; the means are ``<output>_avg``).
_PERIOD_STATES = [("N.m.s", "N.m"), ("A.s", "A")]


def _unit(unit: str) -> str:
    """cosim's unit text in the spelling of the model description (``N.m``, ``Ohm``);
    dimensionless is ``"1"`` (declared in UnitDefinitions like every other unit)."""
    return unit.replace("·", ".").replace("²", "2").replace("Ω", "Ohm")


def _torque_and_current_outputs(kind: str, dname: str) -> tuple[str, str]:
    """Names of the damper's torque and current outputs: the system's electromagnetic
    torque ``<damper>.torque``, or the damper module's net torque on its port ``torque``
    (friction included). A name means one quantity in every FMU."""
    return (f"{dname}.torque" if kind == "system" else "torque", f"{dname}.current")


def _state_nominal(d: _Design, unit: str) -> float:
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
    headers: tuple[str, ...] = ()  # runtime headers the code includes (fmu/runtime)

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
    speed_max: float | None = None,
) -> Path:
    """Export a cosim system as a native FMU.

    Parameters
    ----------
    system_or_name : System or str
        The system, or the name of one of `cosim.models.SYSTEMS`.
    path : path-like
        The ``.fmu`` file to write (an existing folder: ``<folder>/<model>.fmu``).
    fidelity : {"switched", "averaged", "cycle"}
        PWM-resolved circuit, the duty-cycle averaged (L -> 0) model or the exact cycle
        averages of the switched circuit.
    fmi : {"2", "3"}
        FMI version (``"2.0"`` and ``"3.0"`` are accepted too).
    interface : {"me", "cs", "both"}
        Model Exchange, Co-Simulation or both.
    params : dict, optional
        Parameter overrides by full name [SI] (become the start values).
    kind : {"system", "damper"}
        The whole system, or the damper module alone with the shaft as its port.
    speed_max : float, optional
        ``cycle``: the shaft speed [rad/s] the tables must cover in both directions
        (default: the largest reached by in-process cycle runs at u = 0 and u = 1 over
        the FMU's default experiment).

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
    model = generate_system_model(
        system, fidelity=fidelity, kind=kind, interface=interface, speed_max=speed_max
    )
    return build_generated_fmu(
        model, path, fmi_version=version, interface=interface, headers=model.headers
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


# ---- C generation -----------------------------------------------------------------------------


def _array(ctype: str, name: str, values: list[str], dummy: str = "0") -> str:
    return c_array(ctype, name, values, dummy, storage="static ")


def _function(signature: str, targets: list[str], exprs: list, symbols, unused: str) -> str:
    body = c_assignments(targets, exprs, symbols, indent="    ") if targets else ""
    return f"{signature}\n{{\n    {unused}\n{body}\n}}\n"


def _jacobian_function(
    signature: str, blocks: list[tuple[str, list]], args: list, symbols, unused: str
) -> str:
    """C function filling row-major Jacobian blocks ``name[row * NA + a]`` by sympy.

    Derivatives are taken almost everywhere: a Dirac delta (the derivative of a sign or a
    step, e.g. of Coulomb friction) is zero away from its kink, where the engines switch
    modes by events instead.
    """
    targets, exprs = [], []
    for name, rows in blocks:
        for r, e in enumerate(rows):
            e = sp.sympify(e)
            for a, sym in enumerate(args):
                de = sp.diff(e, sym)
                if de.has(sp.DiracDelta):
                    de = de.replace(sp.DiracDelta, lambda *_a: sp.Integer(0))
                if de != 0:
                    targets.append(f"{name}[{r} * NA + {a}]")
                    exprs.append(de)
    clear = "".join(f"    memset({name}, 0, sizeof({name}));\n" for name, _rows in blocks)
    body = c_assignments(targets, exprs, symbols, indent="    ") if targets else ""
    return f"{signature}\n{{\n    {unused}\n{clear}{body}\n}}\n"


def _netlist_headers(fidelity: str) -> tuple[str, ...]:
    """The fixed C of a netlist model (fmu/runtime and the native core, cosim/native),
    shipped with the generated file."""
    cycle = ("netlist_averaged.h", "cycle_table.h") if fidelity == "cycle" else ()
    return (
        "linalg.h",
        "circuit_core.h",
        "netlist_jacobian.h",
        "netlist_model.h",
        "diode_rule.h",
        "pwm.h",
        "shaft.h",
        *cycle,
        f"netlist_{fidelity}.h",
    )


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


def generate_system_model(
    system,
    *,
    fidelity: str = "switched",
    kind: str = "system",
    interface: str = "both",
    speed_max: float | None = None,
) -> ExportedModel:
    """Generate the model C file and variable table of one system (see module docstring).

    Parameters
    ----------
    system : System
        The system.
    fidelity : {"switched", "averaged", "cycle"}
        Model fidelity.
    kind : {"system", "damper"}
        Whole system or damper module.
    interface : {"me", "cs", "both"}
        Declared interfaces.
    speed_max : float, optional
        ``cycle``: the speed the tables cover [rad/s] (see `export`).

    Returns
    -------
    ExportedModel
        Code, instantiation token and variables.

    Notes
    -----
    The work is done by one function per section, in order: the variable table
    (`_declare_*`: parameters and inputs, states, outputs, switches), then the C file
    (`_c_*`: head, netlist tables, circuit, mechanics, Jacobians and outputs, range checks,
    metadata and token). They share the namespace ``g``: each reads what earlier ones set.
    """
    cycle = _cycle_tables(system, kind, speed_max) if fidelity == "cycle" else None
    d = _Design(system, fidelity, kind)
    circuit = d.circuit
    g = SimpleNamespace(
        branches=circuit.branches,
        circuit=circuit,
        d=d,
        fidelity=fidelity,
        interface=interface,
        kind=kind,
        mech=d.mechanics(),
        name=f"{system.name}_{kind}_{fidelity}",
        # sizes: branches, free nodes, PWM channels, diodes, motors
        nb=len(circuit.branches),
        nv=len(circuit.free_nodes),
        nch=len(d.channels),
        nd=len(d.diode_branches),
        nmot=len(d.motors),
        switched=fidelity == "switched",
        symbols=d.symbols,
        system=system,
        cycle=cycle,
    )
    _declare_parameters_and_inputs(g)
    _declare_states(g)
    _declare_symbolic_outputs(g)
    _declare_c_outputs(g)
    _declare_switches(g)
    _c_header(g)
    _c_netlist_tables(g)
    _c_circuit(g)
    _c_mechanics(g)
    _c_jacobians_and_outputs(g)
    _c_range_checks(g)
    return _c_metadata_and_token(g)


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
            p.value,
            p.lower,
            p.upper,
            tunable=p.name in d.tunable,
            lower_open=p.lower_open,
            upper_open=p.upper_open,
        )
    for i, (iname, _s, lo, hi, unit, desc, default, sampled) in enumerate(d.inputs):
        held = "; held: sampled at each PWM period start" if sampled else ""
        variables.input(i, iname, _unit(unit), desc + held, default, lo, hi)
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


def _c_header(g: SimpleNamespace) -> None:
    """C: the model file's head: includes and sizes."""
    d, e0, fidelity, kind, name, nb, nch = g.d, g.e0, g.fidelity, g.kind, g.name, g.nb, g.nch
    nd, nmot, nv, nx, nz_ind, outputs = g.nd, g.nmot, g.nv, g.nx, g.nz_ind, g.outputs
    period_states, pm0, shaft_full, shaft_x = g.period_states, g.pm0, g.shaft_full, g.shaft_x
    stick, switch_names, switched, system = g.stick, g.switch_names, g.switched, g.system
    # ---- C code ------------------------------------------------------------------------------
    parts: list[str] = []
    f_index = d.p_index["pwm.frequency"]
    pwm = system.pwm
    parts.append(
        f"""/*
 * Model {name}: generated by cosim.fmu.export from the cosim system '{_c_comment(system.name)}'
 * ({kind}, {fidelity}) -- do not edit. Contracts: model.h, circuit_core.h, netlist_*.h.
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
#define NPM {len(period_states)}
#define PM0 {pm0}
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
#define DIODE_CURRENT_UNIT {_c_double(DIODE_CURRENT_UNIT)}
#define MAX_DIODE_FLIPS {MAX_DIODE_FLIPS}
#define IS_HELD(mode) (HAS_STICK && (mode)[MODE_HELD] == 1)
#define PWM_PERIOD(p) (1.0 / (p)[{f_index}])
#define MODEL_SAMPLED {1 if switched else 0}
{"" if switched else "#define CC_WITH_MEMO 1"}
"""
    )
    g.parts, g.pwm = parts, pwm


def _c_netlist_tables(g: SimpleNamespace) -> None:
    """C: the netlist, switch, diode and motor tables."""
    branches, current_out, d, fmu_states, nb = g.branches, g.current_out, g.d, g.fmu_states, g.nb
    parts, period_states, switched, system = g.parts, g.period_states, g.switched, g.system
    torque_out = g.torque_out
    # Netlist tables: branch nodes, kinds, states and switches; switch, diode, motor maps.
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
    if g.switched:  # only a switched FMU has period states (netlist_switched.h)
        # Symbolic outputs whose integrals are the period states (their rates).
        pm_sources = [torque_out, current_out][: len(period_states)]
        parts.append(_array("int", "pm_source", [str(k) for k in pm_sources]))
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
    g.store_all = store_all
    parts.append(_array("int", "store_all_branches", [str(k) for k in store_all]))
    parts.append(f"#define N_STORE_ALL {len(store_all)}")


def _c_circuit(g: SimpleNamespace) -> None:
    """C: branch resistances and EMFs per conduction state, stored energy, powers."""
    branches, d, nch, parts, pwm, symbols = g.branches, g.d, g.nch, g.parts, g.pwm, g.symbols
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
    # Numbers only: the on-interval rule is the native core's (pwm.h, pwm_on_interval).
    parts.append(
        f"/* PWM (cosim.control.PWM.on_interval): duty rounded half-to-even to {bits} bits,\n"
        f" * {pwm.alignment}-aligned, dead time {pwm.dead_time!r} s. */\n"
        f"#define PWM_QUANTISED {0 if bits is None else 1}\n"
        f"#define PWM_STEPS {steps}\n"
        f"#define PWM_CENTRED {0 if pwm.alignment == 'edge' else 1}\n"
        f"#define PWM_DEAD_TIME {float(pwm.dead_time)!r}\n"
    )


def _c_mechanics(g: SimpleNamespace) -> None:
    """C: mechanics, ledger terms and symbolic outputs."""
    d, kind, mech, parts, sym_outputs = g.d, g.kind, g.mech, g.parts, g.sym_outputs
    symbols = g.symbols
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
    parts.append(
        _function(
            f"static void ledger_terms{sig}, double *lt)",
            ["lt[0]", "lt[1]"],
            mech["ledger"],
            symbols,
            unused,
        )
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
    g.sig, g.unused = sig, unused


def _c_jacobians_and_outputs(g: SimpleNamespace) -> None:
    """C: Jacobians of the symbolic blocks, the circuit core, outputs and their tangents."""
    branches, c_out_primal, c_out_seed = g.branches, g.c_out_primal, g.c_out_seed
    c_outputs, d, fidelity, mech, parts, sig = g.c_outputs, g.d, g.fidelity, g.mech, g.parts, g.sig
    sym_outputs, symbols, unused = g.sym_outputs, g.symbols, g.unused
    # Jacobians of the symbolic blocks over the arguments a = (X, I, Pemf, u); the
    # directional derivatives chain them with the tableau (see model_jacobian).
    args = d.X_syms + d.mstates + d.I_syms + d.Pemf_syms + [sym for _n, sym, *_r in d.inputs]
    parts.append(f"#define NYS {len(sym_outputs)}")
    parts.append('#include "netlist_jacobian.h"\n')
    parts.append(
        _jacobian_function(
            f"static void link_jacobians{sig}, SymJac *J)",
            [
                ("J->mech", mech.get("rhs", [])),
                ("J->ledger", mech["ledger"]),
                ("J->stored", mech["stored"]),
                ("J->sym", [e for _n, e, _u, _d in sym_outputs]),
            ],
            args,
            symbols,
            unused,
        )
    )
    emf_rows = {0: [], 1: []}
    for b in branches:
        for state in (0, 1):
            if b.kind != "resistive":
                emf_rows[state].append(sp.Integer(0))
            else:
                e = sp.sympify(b.emf[min(state, len(b.emf) - 1)]).xreplace(d.speed_subs)
                emf_rows[state].append(e)
    parts.append(
        _jacobian_function(
            "static void circuit_jacobians(const double *p, const double *u, const double *X,"
            " SymJac *J)",
            [("J->emf_off", emf_rows[0]), ("J->emf_on", emf_rows[1]), ("J->duty", d.channels)],
            args,
            symbols,
            "(void)p; (void)u; (void)X;",
        )
    )
    parts.append('#include "circuit_core.h"\n')
    c_targets = [f"y[NYS + {i}]" for i in range(len(c_outputs))]
    c_exprs = [e for _n, e, _u, _d in c_outputs]
    c_notes = [_c_comment(n) for n, *_r in c_outputs]
    c_tangents = [
        sum((sp.diff(e, v) * sp.Symbol(f"__seed_{v}") for v in c_out_primal), sp.Integer(0))
        for e in c_exprs
    ]
    seed_names = {sp.Symbol(f"__seed_{v}"): c for v, c in c_out_seed.items()}
    parts.append(
        _OUTPUTS_C.replace(
            "@@C_OUTPUTS@@", c_assignments(c_targets, c_exprs, c_out_primal, comments=c_notes)
        ).replace(
            "@@C_OUTPUTS_D@@",
            c_assignments(
                [t.replace("y[", "ty[") for t in c_targets],
                c_tangents,
                seed_names,
                comments=c_notes,
            ),
        )
    )
    parts.append('#include "netlist_model.h"\n')
    parts.append('#include "diode_rule.h"\n')
    if g.cycle is not None:
        parts.append(_c_cycle_tables(g))
    parts.append(f'#include "netlist_{fidelity}.h"\n')


# ---- the cycle fidelity's tables -------------------------------------------------------------

#: Outputs of a cycle FMU after the common ones (name, unit, description).
_CYCLE_OUTPUTS = [
    ("cycle.table_error", "1", "estimated interpolation error of the cycle tables (relative)"),
    (
        "cycle.speed_ripple",
        "rad/s",
        "peak-to-peak speed ripple over a PWM period that the frozen circuit leaves out"
        " (torque ripple over the shaft inertia)",
    ),
    (
        "cycle.out_of_table",
        "1",
        "1 where the shaft speed lies beyond the exported tables (read at their edge:"
        " the result is not to be trusted), else 0",
    ),
]


def _cycle_tables(system, kind: str, speed_max: float | None) -> SimpleNamespace:
    """The system's cycle tables of both shaft directions covering ``speed_max``."""
    from cosim.engines.cycle import cycle_model

    if kind != "system":
        raise ParameterError(
            f"kind = {kind!r} with fidelity = 'cycle' is not supported yet; accepted: 'system'"
        )
    model = cycle_model(system)
    if model.caps:
        raise ParameterError(
            f"{system.name}: fidelity = 'cycle' FMUs of systems with capacitor states are not"
            " supported yet (their tables have a voltage axis); accepted: no capacitors"
        )
    if speed_max is None:
        speed_max = _cycle_reach(system)
    if not (math.isfinite(speed_max) and speed_max > 0.0):
        raise ParameterError(f"speed_max = {speed_max!r} is out of range; accepted: (0, inf) rad/s")
    tables = {sign: model.table(sign, sign * float(speed_max)) for sign in (-1, 1)}
    return SimpleNamespace(
        model=model,
        tables=tables,
        staircase={sign: model.command_staircase(sign) for sign in (-1, 1)},
        speed_max=float(speed_max),
    )


def _cycle_reach(system) -> float:
    """The largest shaft speed of in-process cycle runs at u = 0 and u = 1 [rad/s]."""
    from cosim.compiled import compile_system
    from cosim.simulation import simulate

    cs = compile_system(system)
    shaft = cs.state_names[cs.shaft_index]
    top = 0.0
    for u in (0.0, 1.0):
        res = simulate(system, u=u, t_span=(0.0, 0.5), fidelity="cycle")
        top = max(top, float(np.max(np.abs(res[shaft]))))
    return top


def _cycle_rows(g: SimpleNamespace) -> np.ndarray:
    """The table columns netlist_cycle.h reads, as rows over the model's columns."""
    d, model = g.d, g.cycle.model
    L = model.layout
    m = max(s.stop for s in L.values())
    cc = model.cs.circuit
    if [b.name for b in cc.circuit.branches] != [b.name for b in g.branches]:
        raise ParameterError(f"{g.system.name}: the FMU's branches are not the model's")
    names = list(model.cs.state_names)
    store_all = g.store_all
    roles = [d.storage_branches, d.loss_branches, d.source_branches, d.motor_emf]
    flat = [k for r in roles for k in r]
    if len(flat) != len(set(flat)):
        raise ParameterError(f"{g.system.name}: a branch in two ledger roles")
    rows = []

    def row(cols, weights=None):
        r = np.zeros(m)
        for c, w in zip(cols, weights or [1.0] * len(cols), strict=True):
            r[c] += w
        rows.append(r)

    for j in range(d.nxc):
        row([L["X"].start + names.index(d.cstate_names[j])])
    p0 = L["p"].start
    for ks in (d.storage_branches, d.loss_branches, d.source_branches):
        row([p0 + k for k in ks])
    for k in d.motor_emf:
        row([p0 + k])
    z0 = L["z"].start
    node = {n: i for i, n in enumerate(cc.node_names)}
    cols, weights = [], []
    for k in store_all:
        b = g.branches[k]
        for n, w in ((b.pos, 1.0), (b.neg, -1.0)):
            if n in node:
                cols.append(z0 + node[n])
                weights.append(w)
    row(cols, weights)
    row([L["ripple"].start])
    return np.array(rows)


def _c_cycle_tables(g: SimpleNamespace) -> str:
    """C: the patch tables of both directions, the table error and the shaft inertia."""
    from cosim.engines.cycle_table import patch_table
    from cosim.mechanism import shaft_equation

    d, cyc = g.d, g.cycle
    rows = _cycle_rows(g)
    out = [
        '#include "cycle_table.h"',
        f"#define NCYCLE_Y {len(_CYCLE_OUTPUTS)}",
        f"#define CYCLE_SPEED_ARG {g.shaft_full}",
        "#define CYCLE_U_ARG (A_U + NIN - 1)",
    ]
    entries, tops = [], []
    for sign in (-1, 1):
        pt = patch_table(cyc.tables[sign], rows, cyc.staircase[sign])
        tag = "m" if sign < 0 else "p"
        out.append(_array("double", f"cycle_speed_{tag}", [_c_double(v) for v in pt.speed]))
        out.append(_array("double", f"cycle_ubreak_{tag}", [_c_double(v) for v in pt.u_breaks]))
        out.append(_array("double", f"cycle_t0_{tag}", [_c_double(v) for v in pt.t0]))
        out.append(_array("double", f"cycle_dt_{tag}", [_c_double(v) for v in pt.dt]))
        out.append(_array("int", f"cycle_piece_{tag}", [str(int(v)) for v in pt.piece]))
        out.append(_array("double", f"cycle_coef_{tag}", [_c_double(v) for v in pt.coef.ravel()]))
        entries.append(
            f"{{{len(pt.speed)}, cycle_speed_{tag}, {len(pt.piece)}, cycle_ubreak_{tag},"
            f" cycle_t0_{tag}, cycle_dt_{tag}, cycle_piece_{tag}, {rows.shape[0]},"
            f" cycle_coef_{tag}}}"
        )
        tops.append(_c_double(float(np.max(np.abs(pt.speed)))))
    out.append(f"static const CyclePatches cycle_tables[2] = {{{', '.join(entries)}}};")
    out.append(f"static const double cycle_speed_top[2] = {{{', '.join(tops)}}};")
    error = max(tab.error for tab in cyc.tables.values())
    out.append(f"static const double cycle_table_error = {_c_double(float(error))};")
    _accel, inertia = shaft_equation(g.system.mechanism, d.motors, d.I_syms, d.omega, d.dirn)
    out.append(
        _function(
            "static double cycle_inertia_(const double *p, const double *u, const double *X,"
            " double *J)",
            ["J[0]"],
            [inertia],
            g.symbols,
            "(void)p; (void)u; (void)X;",
        ).replace("static double", "static void", 1)
    )
    out.append(
        "static double cycle_inertia(const double *p, const double *u, const double *X)\n"
        "{\n    double J;\n    cycle_inertia_(p, u, X, &J);\n    return J;\n}\n"
    )
    return "\n".join(out) + "\n"


def _declare_cycle_outputs(g: SimpleNamespace, variables, first: int) -> list[tuple]:
    """The cycle FMU's outputs after the common ones, with their dependencies."""
    table = variables.variables
    state_vr = {v.index: v.value_reference for v in table if v.role == "state"}
    input_vr = {v.index: v.value_reference for v in table if v.role == "input"}
    shaft = state_vr[[j for *_r, j in g.fmu_states].index(g.d.nxc + g.d.mstates.index(g.d.omega))]
    command = input_vr[len(g.d.inputs) - 1]
    deps = [(), (shaft, command), (shaft,)]
    outs = []
    for k, (name, unit, desc) in enumerate(_CYCLE_OUTPUTS):
        info = variables.output(first + k, name, unit, desc)
        pos = table.index(info)
        table[pos] = replace(info, dependencies=tuple(sorted(deps[k])))
        outs.append((name, unit, desc))
    return outs


def _c_range_checks(g: SimpleNamespace) -> None:
    """C: range checks of parameters and inputs."""
    d = g.d
    ranges = []
    for v in g.table:
        if v.role == "parameter":
            p = d.params[v.index]
            bounds = (p.lower, p.upper, p.lower_open, p.upper_open, _unit(p.unit))
        elif v.role == "input":
            _n, _s, lo, hi, unit, *_rest = d.inputs[v.index]
            bounds = (lo, hi, False, False, _unit(unit))
        else:
            continue
        ranges.append((v.value_reference, v.name, *bounds))
    g.parts.append(c_check_parameter(ranges))


def _c_metadata_and_token(g: SimpleNamespace) -> ExportedModel:
    """C: model.h's metadata tables; the instantiation token; the exported model."""
    d, e0, fidelity, interface, kind = g.d, g.e0, g.fidelity, g.interface, g.kind
    ledger_states, mech, name, nx, nz_ind = g.ledger_states, g.mech, g.name, g.nx, g.nz_ind
    outputs, parts, period_means, switch_modes = g.outputs, g.parts, g.period_means, g.switch_modes
    switch_names, switch_start, switched = g.switch_names, g.switch_start, g.switched
    system, table, transitions = g.system, g.table, g.transitions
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
            exact=switched and _mechanics_affine(d, mech),
            energy_states=range(e0, e0 + len(ledger_states)),
            period_means=period_means,
        )
    )
    code = "\n".join(parts)
    headers = _netlist_headers(fidelity)
    # The token covers the included algorithm too: a changed header is another model.
    hashed = code + "".join(runtime_file(h).read_text(encoding="utf-8") for h in headers)
    digest = hashlib.sha256(hashed.encode("utf-8")).digest()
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
        description=f"{system.description} ({kind}, {fidelity} fidelity; exported by cosim)"
        + (_STROBE_NOTE if switched else ""),
        code=code,
        token=token,
        variables=table,
        n_indicators=nz_ind,
        default_experiment=experiment,
        outputs=[o[0] for o in outputs],
        headers=headers,
    )


def _mechanics_affine(d: _Design, mech: dict) -> bool:
    """Whether the mechanics are affine in their states and the motor currents (then every
    configuration is affine: the FMU's Co-Simulation step propagates it exactly)."""
    if d.kind != "system":
        return True  # the damper module: the shaft speed is an input
    states = set(d.mstates)
    return not any(sp.sympify(e).free_symbols & states for e in (*mech["jx"], *mech["ji"]))


def _exact_tables(exact: bool, nx: int, energy_states) -> list[str]:
    """model.h's exact-propagation tables; the sampling rule is the in-process engine's."""
    flags = ["1" if i in set(energy_states) else "0" for i in range(nx)]
    fractions = [_c_double(float(f)) for f in SAMPLE_FRACTIONS]
    return [
        f"const int model_exact = {1 if exact else 0};",
        f"const int model_energy_states[{max(nx, 1)}] = {{{', '.join(flags) or '0'}}};",
        f"const int model_n_exact_fractions = {len(fractions)};",
        f"const double model_exact_fractions[{len(fractions)}] = {{{', '.join(fractions)}}};",
        f"const double model_exact_max_condition = {_c_double(MAX_CONDITION)};",
    ]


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
    exact=False,
    energy_states=(),
    period_means=(),
) -> str:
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
            *_exact_tables(exact, nx, energy_states),
            f"const int model_n_period_means = {len(period_means)};",
            c_array("int", "model_period_mean_state", [str(a) for a, _b in period_means], "0"),
            c_array("int", "model_period_mean_output", [str(b) for _a, b in period_means], "0"),
            *c_variable_table(table),
            *c_switch_tables(
                ["1.0"] * nx,
                ["1.0"] * nz,
                sampled,
                switch_names,
                switch_modes,
                switch_start,
                indicator_names,
            ),
            "",
        ]
    )


# ---- fixed C parts ------------------------------------------------------------------------------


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

/* Tangent of fill_outputs along the argument seed s (FMU state seed sx), with the branch
 * voltage tangents dv and the ledger power tangents. */
static void outputs_tangent(const SymJac *J, const double *s, const double *sx, const double *dv,
                            double dP_rege, double dP_loss, double dP_in, double *ty)
{
    const double dE_st = jac_dot(J->stored, 0, s);
    double dV_store = 0.0;
    int k;

    for (k = 0; k < NYS; k++) {
        ty[k] = jac_dot(J->sym, k, s);
    }
    for (k = 0; k < N_STORE_ALL; k++) {
        dV_store += dv[store_all_branches[k]];
    }
    (void)sx; (void)dE_st; (void)dV_store; (void)dP_rege; (void)dP_loss; (void)dP_in;
@@C_OUTPUTS_D@@
}
"""
