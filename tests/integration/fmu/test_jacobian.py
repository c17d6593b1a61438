"""Directional derivatives of exported FMUs (fmi2GetDirectionalDerivative).

Every block -- states and inputs to state derivatives and outputs -- is checked against
central differences of the FMU's own derivatives and outputs, and the switched circuit
and mechanics block against the Python engine's configuration matrices, which come from
an independent assembly (cosim.circuit's modified nodal analysis and cosim.compiled).
"""

from __future__ import annotations

from ctypes import c_double
from pathlib import Path

import cosim.models.paper as paper
import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Model

F_PWM = 20e3


RIG = {"name": "test_rig", "f_pwm": F_PWM}
# label -> (the FMU's build as `fmu_builds.system` arguments, start values): states away
# from commutations.
CASES = {
    "rig_switched": (RIG, {"shaft.speed": 18.0, "u": 0.3}),
    "rig_switched_damper": ({**RIG, "kind": "damper"}, {"shaft_speed": 18.0, "u": 0.3}),
    "rig_averaged": ({**RIG, "fidelity": "averaged"}, {"shaft.speed": 18.0, "u": 0.3}),
    # The cycle tables' patches: their partials along the speed (the command's staircase
    # is locally constant).
    "rig_cycle": ({**RIG, "fidelity": "cycle"}, {"shaft.speed": 18.0, "u": 0.3}),
    # Unquantised centre-aligned PWM: the duty's tangent moves the pattern boundaries.
    "rig_averaged_damper": (
        {**RIG, "fidelity": "averaged", "kind": "damper", "resolution_bits": None},
        {"shaft_speed": 18.0, "u": 0.3},
    ),
    "pendulum_averaged": (
        {"name": "pendulum_ideal_via", "fidelity": "averaged"},
        {"link.q_dot": 2.0, "u": 0.6, "u1": 1.0, "u2": 0.5},
    ),
    "maccepa_switched": (
        {"name": "maccepa_vd"},
        {"link.q_dot": 0.5, "u": 0.4, "u1": 0.7, "u2": 0.5},
    ),
    "maccepa_averaged": (
        {"name": "maccepa_vd", "fidelity": "averaged"},
        {"link.q_dot": 0.5, "link.theta1_dot": 0.2, "u": 0.4, "u1": 0.7, "u2": 0.5},
    ),
}


@pytest.fixture(scope="module")
def fmus(fmu_builds) -> dict[str, Path]:
    return dict(zip(CASES, fmu_builds.many(build for build, _ in CASES.values()), strict=True))


class Probe:
    """An FMI 2.0 ME instance in continuous-time mode, with its states, inputs and outputs."""

    def __init__(self, path: Path, start: dict[str, float], folder: Path) -> None:
        md = read_model_description(path)
        self.md = md
        self.model = FMU2Model(
            guid=md.guid,
            unzipDirectory=str(extract(path, folder)),
            modelIdentifier=md.modelExchange.modelIdentifier,
            instanceName="probe",
        )
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.derivs = [v for v in md.modelVariables if v.derivative is not None]
        self.nx = len(self.derivs)
        self.state_refs = [d.derivative.valueReference for d in self.derivs]
        self.der_refs = [d.valueReference for d in self.derivs]
        self.inputs = [v for v in md.modelVariables if v.causality == "input"]
        self.input_refs = [v.valueReference for v in self.inputs]
        self.output_refs = [v.valueReference for v in md.modelVariables if v.causality == "output"]
        m = self.model
        m.instantiate()
        m.setReal([self.vr[k] for k in start], list(start.values()))
        m.setupExperiment(startTime=0.0)
        m.enterInitializationMode()
        m.exitInitializationMode()
        m.newDiscreteStates()
        m.enterContinuousTimeMode()

    def x(self) -> np.ndarray:
        buf = (c_double * self.nx)()
        self.model.fmi2GetContinuousStates(self.model.component, buf, self.nx)
        return np.array(buf[:])

    def set_x(self, x: np.ndarray) -> None:
        self.model.fmi2SetContinuousStates(self.model.component, (c_double * self.nx)(*x), self.nx)

    def f_and_y(self) -> np.ndarray:
        buf = (c_double * self.nx)()
        self.model.fmi2GetDerivatives(self.model.component, buf, self.nx)
        return np.concatenate([buf[:], self.model.getReal(self.output_refs)])

    def jacobian(self) -> np.ndarray:
        """[df/dx df/du; dy/dx dy/du] from the FMU's directional derivatives."""
        unknowns = self.der_refs + self.output_refs
        knowns = self.state_refs + self.input_refs
        return np.array(
            [self.model.getDirectionalDerivative(unknowns, [k], [1.0]) for k in knowns]
        ).T

    def central_differences(self) -> np.ndarray:
        x0 = self.x()
        u0 = np.array(self.model.getReal(self.input_refs))
        cols = []
        for c in range(self.nx + len(self.input_refs)):
            values = []
            if c < self.nx:
                h = 1e-6 * (1.0 + abs(x0[c]))
            else:
                h = 1e-6 * (1.0 + abs(u0[c - self.nx]))
            for sign in (1.0, -1.0):
                if c < self.nx:
                    x = x0.copy()
                    x[c] += sign * h
                    self.set_x(x)
                else:
                    self.model.setReal([self.input_refs[c - self.nx]], [u0[c - self.nx] + sign * h])
                values.append(self.f_and_y())
            self.set_x(x0)
            self.model.setReal(self.input_refs, list(u0))
            cols.append((values[0] - values[1]) / (2 * h))
        return np.array(cols).T

    def close(self) -> None:
        self.model.terminate()
        self.model.freeInstance()


@pytest.mark.parametrize("label", list(CASES))
def test_directional_derivatives_match_central_differences(fmus, tmp_path, label) -> None:
    """All four blocks, to the accuracy of central differences (relative 1e-7)."""
    probe = Probe(fmus[label], CASES[label][1], tmp_path / label)
    try:
        analytic = probe.jacobian()
        numeric = probe.central_differences()
    finally:
        probe.close()
    assert np.all(np.isfinite(analytic))
    # Rows mix units; scale each by its largest entry (derivatives and outputs alike).
    # The absolute floor is the rounding noise of the differences (about 1e-12 here).
    scale = np.abs(numeric).max(axis=1, keepdims=True)
    err = np.abs(analytic - numeric) / (1e-7 * scale + 1e-9)
    worst = np.unravel_index(np.argmax(err), err.shape)
    assert err.max() <= 1.0, (label, worst, analytic[worst], numeric[worst])
    # Not all zero: the derivatives do depend on the states, the outputs on the inputs.
    assert np.count_nonzero(np.abs(analytic) > 1e-12) > probe.nx


def test_held_inputs_have_zero_partial_derivatives(fmus, tmp_path) -> None:
    """A switched FMU samples u at PWM period starts: between samples it does not act."""
    probe = Probe(fmus["rig_switched_damper"], CASES["rig_switched_damper"][1], tmp_path / "held")
    try:
        jac = probe.jacobian()
        u_col = probe.nx + [v.name for v in probe.inputs].index("u")
        w_col = probe.nx + [v.name for v in probe.inputs].index("shaft_speed")
    finally:
        probe.close()
    assert np.all(jac[:, u_col] == 0.0)
    # The shaft speed is continuous: it drives the back-EMF and the friction torque.
    assert np.count_nonzero(jac[:, w_col]) >= 2


@pytest.mark.parametrize("label", ["rig_switched", "maccepa_switched"])
def test_switched_jacobian_equals_the_engine_configuration_matrix(
    fmus, compiled_system, tmp_path, label
) -> None:
    """df/dx over circuit and mechanical states equals cosim.compiled's A of the same
    configuration (the FMU solves its tableau at run time; the engine assembles it by MNA
    and linearises the mechanism symbolically)."""
    build, start = CASES[label]
    options = {"f_pwm": build["f_pwm"]} if "f_pwm" in build else {}
    cs = compiled_system(build["name"], **options)
    system = cs.system
    probe = Probe(fmus[label], start, tmp_path / f"a_{label}")
    try:
        x0 = probe.x()
        jac = probe.jacobian()
        vr_names = {v.valueReference: v.name for v in probe.md.modelVariables}
        modes = {
            vr_names[r][len("mode.") :]: int(v)
            for r, v in zip(
                [r for r, n in vr_names.items() if n.startswith("mode.")],
                probe.model.getInteger([r for r, n in vr_names.items() if n.startswith("mode.")]),
                strict=True,
            )
        }
        inputs = {v.name: probe.model.getReal([v.valueReference])[0] for v in probe.inputs}
    finally:
        probe.close()
    n = cs.n
    direction = 1.0 if modes["direction"] == 1 else -1.0
    # The FMU's configuration: its diode modes, and its gates from the channels it reports.
    cc = cs.circuit
    diodes = tuple(bool(modes[cc.circuit.branches[k].name]) for k in cc.diode_index)
    channel_on = [modes[c] for c in sorted(k for k in modes if k.startswith("pwm"))]
    gate_states = _gates_from_channels(system, inputs["u"], direction, channel_on)
    cfg = cc.configuration(cs.key(gate_states, diodes))
    u = cs.input_vector({k: v for k, v in inputs.items() if k != "u"})
    A, _b = cs.linearized_matrices(cfg, u, direction, x0[:n])
    assert np.allclose(jac[:n, :n], A, rtol=1e-9, atol=1e-9 * np.abs(A).max())


def _gates_from_channels(system, u: float, direction: float, channel_on: list[int]):
    """Gate states of the bridge from the FMU's channel modes (the control map's duties
    name the channels in the order the FMU numbers them)."""
    from cosim.fmu.design import Design

    design = Design(system, "switched", "system")
    row = design.gate_map[1 if direction > 0 else -1]
    gates = {}
    for g, ch in zip(design.gates, row, strict=True):
        gates[g] = ch == -2 or (ch >= 0 and bool(channel_on[ch]))
    return gates


@pytest.mark.parametrize("label", list(CASES))
def test_declared_dependencies_cover_the_jacobian(fmus, tmp_path, label) -> None:
    """ModelStructure lists, per derivative and output, the states and inputs it depends on:
    every nonzero of the exact Jacobian is declared, and the list is sparse where the
    physics is (an angle's derivative is its speed alone)."""
    probe = Probe(fmus[label], CASES[label][1], tmp_path / f"deps_{label}")
    try:
        jac = probe.jacobian()
    finally:
        probe.close()
    md = probe.md
    declared = {
        u.variable.valueReference: {k.valueReference for k in u.dependencies}
        for u in md.derivatives + md.outputs
    }
    unknowns = probe.der_refs + probe.output_refs
    knowns = probe.state_refs + probe.input_refs
    for r, uvr in enumerate(unknowns):
        for c, kvr in enumerate(knowns):
            if jac[r, c] != 0.0:
                assert kvr in declared[uvr], (label, uvr, kvr, jac[r, c])
    assert sum(map(len, declared.values())) < 0.5 * len(unknowns) * len(knowns)
    names = {v.valueReference: v.name for v in md.modelVariables}
    by_name = {names[u]: {names[k] for k in ks} for u, ks in declared.items()}
    if CASES[label][0].get("kind", "system") == "system":
        angle, speed = (
            ("shaft.angle", "shaft.speed") if "rig" in label else ("link.q", "link.q_dot")
        )
        assert by_name[f"der({angle})"] == {speed}
        assert by_name["q"] == {angle}


def test_damping_coefficient_from_the_directional_derivatives(fmu_builds, tmp_path) -> None:
    """The paper's closed form through the Jacobian of the averaged damper module: with
    u_r = 1 - alpha the hybrid map gives d(u) = d3 u, d3 = n^2 k^2 / R_m, so the torque
    -d3 u w has d(torque)/d(w) = -d3 u and d(torque)/du = -d3 w (the duty's tangent moving
    the PWM pattern boundaries). Not at u = u_r, the map's kink, where a duty is exactly 0
    or 1 and the derivative is the saturated side's."""
    system = paper.pendulum_ideal_via()
    d3 = system.value("damper.gear_ratio") ** 2 * system.value("damper.torque_constant") ** 2
    d3 /= system.value("damper.resistance")
    path = fmu_builds.system("pendulum_ideal_via", kind="damper", fidelity="averaged")
    w = 10.0
    for u in (0.2, 0.7, 0.9):
        probe = Probe(path, {"shaft_speed": w, "u": u}, tmp_path / f"d{u}")
        try:
            vr = probe.vr
            dw, du = (
                probe.model.getDirectionalDerivative([vr["torque"]], [vr[k]], [1.0])[0]
                for k in ("shaft_speed", "u")
            )
        finally:
            probe.close()
        assert dw == pytest.approx(-d3 * u, rel=5e-3), u
        assert du == pytest.approx(-d3 * w, rel=5e-3), u


# Shaft modes of the rig: start speed -> expected `mode.shaft` (0 moving, 1 held) and
# `mode.direction` (1 forward, 0 reverse; a shaft at rest keeps forward).
SHAFT_MODES = {"forward": (18.0, 0, 1), "reverse": (-18.0, 0, 0), "held": (0.0, 1, 1)}


@pytest.mark.parametrize("shaft", list(SHAFT_MODES))
@pytest.mark.parametrize("label", ["rig_switched", "rig_averaged"])
def test_directional_derivatives_exact_in_every_shaft_mode(fmus, tmp_path, label, shaft) -> None:
    """Moving either way or held by friction, the Jacobian equals central differences.

    Held, the speed's own derivative is pinned at 0, but the currents still depend on the
    speed through the motors' emf: d der(driver.i)/d shaft.speed = -n k / L there too.
    """
    speed, held, direction = SHAFT_MODES[shaft]
    start = {"shaft.speed": speed, "u": 0.3}
    if label == "rig_averaged" and shaft == "held":
        # Without inductance the driver's torque is there at once and breaks the shaft
        # away: hold it with the supply off.
        start["supply.voltage"] = 0.0
    probe = Probe(fmus[label], start, tmp_path / f"{label}_{shaft}")
    try:
        modes = probe.model.getInteger([probe.vr["mode.shaft"], probe.vr["mode.direction"]])
        names = ("gear_ratio", "torque_constant", "inductance")
        n, k, L = probe.model.getReal([probe.vr[f"driver.{q}"] for q in names])
        analytic = probe.jacobian()
        numeric = probe.central_differences()
    finally:
        probe.close()
    assert modes == [held, direction]
    scale = np.abs(numeric).max(axis=1, keepdims=True)
    err = np.abs(analytic - numeric) / (1e-7 * scale + 1e-9)
    worst = np.unravel_index(np.argmax(err), err.shape)
    assert err.max() <= 1.0, (label, shaft, worst, analytic[worst], numeric[worst])
    # The emf coupling by itself, against its closed form -n k / L of the driver motor
    # (the averaged model has no inductor currents: L -> 0).
    col = [d.derivative.name for d in probe.derivs].index("shaft.speed")
    if label == "rig_switched":
        row = [d.name for d in probe.derivs].index("der(driver.i)")
        assert analytic[row, col] == pytest.approx(-n * k / L, rel=1e-9)
    # The speed column is not empty in any mode: held, the speed still drives the emf.
    assert np.count_nonzero(analytic[:, col]) >= 2
