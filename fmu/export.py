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
    The L -> 0 duty-cycle average of `cosim.engines.averaged`: the generated circuit is the
    L -> 0 one (every inductor a short), so per gate pattern of a PWM period its tableau
    gives the settled solution; the diodes are made consistent by the engine's search
    (`AveragedModel.settle`) and the results weighted by the pattern fractions, at every
    derivative evaluation.

Directional derivatives
-----------------------
Exact forward tangents, no finite differences: within a configuration the circuit's
solution is ``z = M^-1 b(X, u)`` with the tableau ``M`` fixed, so ``dz = M^-1 db`` with
``db`` from the sympy Jacobian of the branch EMFs; the mechanics, ledger terms and
outputs chain the sympy Jacobians of their definitions. The averaged fidelity carries the
tangents through the L -> 0 circuit (its shorted inductors' currents are tableau
unknowns, so the same ``dz = M^-1 db``) and the pattern fractions (the duty's tangent; zero where the duty is quantised, and at a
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

import os
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace

from cosim.errors import ParameterError

from .build import runtime_file
from .c_text import (
    ModelMetadata,
    c_metadata,
    with_token,
)
from .cycle_export import _cycle_tables
from .declare import (
    _declare_c_outputs,
    _declare_parameters_and_inputs,
    _declare_states,
    _declare_switches,
    _declare_symbolic_outputs,
)
from .design import Design, _mechanics_affine
from .generate import GeneratedModel
from .netlist_c import (
    _c_circuit,
    _c_header,
    _c_jacobians_and_outputs,
    _c_mechanics,
    _c_netlist_tables,
    _c_range_checks,
    _netlist_headers,
)
from .spec import DefaultExperiment
from .variable_table import VariableInfo

__all__ = ["export", "ExportedModel", "generate_system_model", "FIDELITIES", "KINDS"]


FIDELITIES = ("switched", "averaged", "cycle")


KINDS = ("system", "damper")


_INTERFACES = ("me", "cs", "both")


_FMI = {"2": "2.0", "2.0": "2.0", "3": "3.0", "3.0": "3.0"}


#: Switched FMUs: the sampling pitfall, in the model description.
_STROBE_NOTE = (
    ". Default communication step: one PWM period (DefaultExperiment stepSize). A step"
    " equal to the PWM period samples an instantaneous output (torque, current, P_rege) at"
    " the same phase of every period; the *_avg outputs are means over the last completed"
    " PWM period."
)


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
        The FMU written: ``path``, or ``<folder>/<model>.fmu`` for a folder.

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
    fidelity, kind, interface, speed_max
        As `export`'s (its ``interface`` is what the model declares).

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
    d = Design(system, fidelity, kind)
    circuit = d.circuit
    g = SimpleNamespace(d=d, system=system, cycle=cycle, fidelity=fidelity, kind=kind)
    g.interface, g.switched, g.symbols = interface, fidelity == "switched", d.symbols
    g.circuit, g.branches, g.mech = circuit, circuit.branches, d.mechanics()
    g.name = f"{system.name}_{kind}_{fidelity}"
    # sizes: branches, free nodes, PWM channels, diodes, motors
    g.nb, g.nv, g.nch = len(circuit.branches), len(circuit.free_nodes), len(d.channels)
    g.nd, g.nmot = len(d.diode_branches), len(d.motors)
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


def _c_metadata_and_token(g: SimpleNamespace) -> ExportedModel:
    """C: model.h's metadata tables; the instantiation token; the exported model."""
    d, e0, fidelity, interface, kind = g.d, g.e0, g.fidelity, g.interface, g.kind
    ledger_states, mech, name, nx, nz_ind = g.ledger_states, g.mech, g.name, g.nx, g.nz_ind
    outputs, parts, period_means, switch_modes = g.outputs, g.parts, g.period_means, g.switch_modes
    switch_names, switch_start, switched = g.switch_names, g.switch_start, g.switched
    system, table, transitions = g.system, g.table, g.transitions
    # Metadata tables of model.h.
    parts.append(
        c_metadata(
            ModelMetadata(
                name=name,
                interface=interface,
                variables=table,
                n_states=nx,
                n_outputs=len(outputs),
                n_inputs=len(d.inputs),
                n_params=len(d.params),
                sampled=[bool(s) for *_r, s in d.inputs],
                switch_names=switch_names,
                switch_modes=switch_modes,
                switch_start=switch_start,
                indicator_names=[f"indicator.{sw}.{a}_to_{b}" for sw, a, b in transitions],
                workspace="CC_WORK_DOUBLES",
                stiff=switched,
                exact=switched and _mechanics_affine(d, mech),
                energy_states=range(e0, e0 + len(ledger_states)),
                period_means=period_means,
            )
        )
    )
    headers = _netlist_headers(fidelity)
    # The token covers the included algorithm too: a changed header is another model.
    code, token = with_token(
        "\n".join(parts), "".join(runtime_file(h).read_text(encoding="utf-8") for h in headers)
    )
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
