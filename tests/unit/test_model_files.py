"""Model files: the paper's systems as data, storage variants, and files that try to run code."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
import sympy as sp
from cosim.models import get_system, load, paper
from cosim.models.expressions import FUNCTIONS, MAX_DEPTH, parse_expression
from cosim.models.files import loads

from cosim.cli import main
from cosim.errors import ModelFileError, ParameterError, UnitError
from cosim.simulation import simulate

EXAMPLES = Path(__file__).resolve().parents[2] / "models" / "examples"
RIG = EXAMPLES / "test_rig.toml"


def _same_steady_state(a, b, rel=1e-9):
    sa, sb = a.steady_state(), b.steady_state()
    assert set(sa) == set(sb)
    for k in sa:
        assert sa[k] == pytest.approx(sb[k], rel=rel, abs=1e-15), k


# -- the paper's systems, written as files ------------------------------------------------
def test_rig_file_defines_the_python_rig():
    f, p = load(RIG), paper.test_rig()
    fp, pp = f.parameters, p.parameters
    assert list(fp) == list(pp)
    for name in pp:
        assert (fp[name].value, fp[name].unit) == (pp[name].value, pp[name].unit), name
    assert [b.name for b in f.circuit.branches] == [b.name for b in p.circuit.branches]
    assert f.circuit.ground == p.circuit.ground
    assert (f.pwm, f.damper.control, f.u) == (p.pwm, p.damper.control, p.u)


def test_rig_file_round_trip_averaged_and_switched():
    f, p = load(RIG), paper.test_rig()
    kw = dict(u=0.3, t_span=(0.0, 0.2), fidelity="averaged")
    fa, pa = simulate(f, **kw), simulate(p, **kw)
    _same_steady_state(fa, pa)
    assert fa.ledger.E == pytest.approx(pa.ledger.E, rel=1e-9)
    assert fa.ledger.E_rege == pytest.approx(pa.ledger.E_rege, rel=1e-9)
    kw = dict(u=0.3, t_span=(0.0, 0.004), fidelity="switched", initial_state={"shaft.speed": 18.0})
    fs = simulate(f.with_parameters({"pwm.frequency": 20e3}), **kw)
    ps = simulate(p.with_parameters({"pwm.frequency": 20e3}), **kw)
    _same_steady_state(fs, ps)


def test_pendulum_file_states_its_equations_as_text():
    f, p = get_system(str(EXAMPLES / "pendulum_ideal_via.toml")), paper.pendulum_ideal_via()
    vals = p.values
    # The shaft equation's tau_damper factor gives the inertia m l², the rest its torque.
    inertia = sp.sympify(f.mechanism.shaft_inertia).subs(vals)
    assert float(inertia) == pytest.approx(float(sp.sympify(p.mechanism.shaft_inertia).subs(vals)))
    x = {s: 0.3 + 0.1 * k for k, s in enumerate(p.mechanism.states)}
    x.update({sp.Symbol("u1", real=True): 0.7, sp.Symbol("u2", real=True): 0.4})
    assert float(f.mechanism.shaft_torque.subs(vals).subs(x)) == pytest.approx(
        float(p.mechanism.shaft_torque.subs(vals).subs(x)), rel=1e-12
    )
    kw = dict(u=0.7, inputs={"u1": math.pi / 3, "u2": 0.5}, t_span=(0, 0.3), fidelity="averaged")
    _same_steady_state(simulate(f, **kw), simulate(p, **kw))


# -- storage instead of R_l -----------------------------------------------------------------
@pytest.mark.parametrize("name", ["test_rig_supercap", "test_rig_battery"])
def test_storage_variant_runs_and_its_ledger_closes(name):
    system = load(EXAMPLES / f"{name}.toml")
    av = simulate(system, u=0.3, t_span=(0, 0.2), fidelity="averaged")
    sw = simulate(
        system.with_parameters({"pwm.frequency": 20e3}),
        u=0.3,
        t_span=(0, 0.004),
        fidelity="switched",
        initial_state={"shaft.speed": 18.0},
    )
    for r in (av, sw):
        led = r.ledger
        assert led.E > 0 and led.E_rege > 0
        assert abs(led.residual) <= 1e-6 * led.E
        assert set(led.delivered) == {"store.cell"}


def test_supercapacitor_stores_what_flowed_into_it():
    system = load(EXAMPLES / "test_rig_supercap.toml").with_parameters({"pwm.frequency": 20e3})
    r = simulate(
        system, u=0.6, t_span=(0, 0.004), fidelity="switched", initial_state={"shaft.speed": 18.0}
    )
    C = system.value("store.capacitance")
    v_end = r["store.v"][-1]
    t, p = r.cycle_average("p_rege")
    dt = np.diff(np.append(t, r.t[-1]))
    # ∫ v i dt of the cell (integrated power) = ½ C v² (its state) and ∫ i dt = C v.
    assert np.sum(p * dt) == pytest.approx(0.5 * C * v_end**2, rel=1e-6)
    _, i = r.cycle_average("store.cell.i")
    assert np.sum(i * dt) == pytest.approx(C * v_end, rel=1e-6)
    assert v_end > 0


def test_battery_energy_is_open_circuit_voltage_times_charge():
    system = load(EXAMPLES / "test_rig_battery.toml").with_parameters({"pwm.frequency": 20e3})
    r = simulate(
        system, u=0.3, t_span=(0, 0.004), fidelity="switched", initial_state={"shaft.speed": 18.0}
    )
    t, i = r.cycle_average("store.cell.i")
    dt = np.diff(np.append(t, r.t[-1]))
    charge = np.sum(i * dt)
    assert charge > 0
    assert r.ledger.delivered["store.cell"] == pytest.approx(
        system.value("store.open_circuit_voltage") * charge, rel=1e-9
    )


def test_other_mosfets_from_a_ratings_table():
    text = RIG.read_text(encoding="utf-8").replace('s12 = "IRF520"', 's12 = "MY_FET"')
    text += (
        "\n[ratings.MY_FET]\non_resistance = 0.044\nbreakdown_voltage = 100.0\n"
        'body_diode_voltage = 0.8\nbody_diode_resistance = "0.1 / 2"\nsource = "made up"\n'
    )
    system = loads(text, source="fet.toml")
    for q in ("S1_Q1", "S1_Q2", "S2_Q1", "S2_Q2"):
        assert system.value(f"{q}.on_resistance") == 0.044
        assert system.value(f"{q}.body_diode_resistance") == 0.05
    assert system.value("S3.on_resistance") == paper.test_rig().value("S3.on_resistance")


def test_cli_simulates_a_model_file(capsys):
    code = main(
        ["simulate", str(RIG), "--fidelity", "averaged", "--u", "0.3", "--t-end", "0.1", "--json"]
    )
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    assert out["system"] == "test_rig" and out["steady_state"]["damping"] > 0
    with pytest.raises(ParameterError, match="model file"):
        get_system(str(RIG), f_pwm=20e3)


# -- the expression parser -------------------------------------------------------------------
def test_every_function_of_the_table_builds_its_sympy_function():
    x, y = sp.symbols("x y", real=True)
    for name, (fn, lo, _hi) in FUNCTIONS.items():
        args = "x, y" if lo == 2 else "x"
        want = fn(x, y) if lo == 2 else fn(x)
        assert parse_expression(f"{name}({args})", {"x": x, "y": y}, where="w") == want
    got = parse_expression("-(x + 2*y)**3 / 4 - +pi", {"x": x, "y": y}, where="w")
    assert sp.simplify(got - (-((x + 2 * y) ** 3) / 4 - sp.pi)) == 0


MALICIOUS = [
    ("__import__('os').system('touch X')", "__import__"),
    ("().__class__", "().__class__"),
    ("().__class__.__bases__[0].__subclasses__()", "__subclasses__"),
    ("a.b", "a.b"),
    ("lambda: 0", "lambda"),
    ("(lambda: 0)()", "lambda"),
    ("[x for x in y]", "[x for x in y]"),
    ("'abc'", "'abc'"),
    ("1" * 100000, "100000 characters"),
    ("(" * 200 + "1" + ")" * 200, "nested 200 deep"),
    ("-" * (MAX_DEPTH + 5) + "q", "too deep"),
    ("q[0]", "q[0]"),
    ("__builtins__", "__builtins__"),
    ("open('x')", "open"),
    ("eval('1')", "eval"),
    ("sin(x=1)", "keyword"),
    ("q if q else 0", "conditional"),
    ("9**9**9", "numeric power"),
    ("import os", "not an expression"),
    ("q; q", "not an expression"),
    ("mystery(q)", "mystery"),
    ("nobody + 1", "nobody"),
]


def _pendulum_with(equation: str) -> str:
    text = (EXAMPLES / "pendulum_ideal_via.toml").read_text(encoding="utf-8")
    old = 'q = "q_dot"'
    assert old in text
    return text.replace(old, f"q = {json.dumps(equation)}", 1)


@pytest.mark.parametrize("payload, token", MALICIOUS)
def test_malicious_expression_is_refused_with_one_line(payload, token):
    with pytest.raises(ModelFileError) as info:
        loads(_pendulum_with(payload), source="sent.toml")
    msg = str(info.value)
    assert msg.startswith("sent.toml: mechanism.equations.q: ")
    assert token in msg
    assert "\n" not in msg


def test_nothing_in_a_refused_file_is_executed(tmp_path):
    marker = tmp_path / "MARKER"
    payload = f"__import__('os').system('touch {marker}')"
    bad = tmp_path / "bad.toml"
    text = _pendulum_with(payload)
    text = text.replace("value = 0.01,", f"value = {json.dumps(payload)},", 1)
    bad.write_text(text, encoding="utf-8")
    with pytest.raises(ModelFileError, match="bad.toml"):
        load(bad)
    assert main(["simulate", str(bad), "--t-end", "0.01"]) == 2
    assert not marker.exists()
    # The payload is live: evaluated as Python it does create the marker.
    eval(payload)  # the positive control of this test
    assert marker.exists()


@pytest.mark.parametrize(
    "edit, needle",
    [
        (("format = 1", "format = 2"), "format: 2 is not supported"),
        (("u = 0.5\n", 'u = 0.5\ncolour = "red"\n'), "unknown key 'colour'"),
        (('type = "Resistor"', 'type = "Transistor"'), "'Transistor' is not accepted"),
        (('resistance = "R_l"', 'resistance = "-R_l"'), "load.resistance = -2"),
        (('q = "q_dot"\n', ""), "missing the equation of state 'q'"),
        (("+ tau_damper) / (mass", ") / (mass"), "must contain tau_damper"),
        (("+ tau_damper) / (mass", "+ tau_damper**2) / (mass"), "linear in tau_damper"),
        (('friction = "friction*q_dot**2"', 'friction = "0"'), "do not balance"),
        (('value = 1.0, unit = "kg"', 'value = -1.0, unit = "kg"'), "mass = -1"),
        (
            (
                '[damper]\nmotor = "damper"\nstorage = "load"',
                '[damper]\nmotor = "damper"\nstorage = "nowhere"',
            ),
            "damper.storage: 'nowhere'",
        ),
        (('s12 = "NEAR_IDEAL_SWITCH"', 's12 = "BUZ11"'), "'BUZ11' is not accepted"),
        (("frequency = 20e3", "frequency = 0"), "pwm.frequency = 0"),
        (("[mechanism]", "[mechanism\n"), "not valid TOML"),
        (("mass = { value", "sin = { value"), "'sin' is reserved"),
        (('name = "load"', "name = \"getattr(__import__('os'),'system')('ls')\""), "identifier"),
        (('nodes = ["X", "Y"]', 'nodes = ["X", "Y;rm"]'), "node name 'Y;rm'"),
        (('{ name = "q", unit', '{ name = "direction", unit'), "'direction' is reserved"),
    ],
)
def test_bad_model_file_gets_one_clear_line(edit, needle):
    text = (EXAMPLES / "pendulum_ideal_via.toml").read_text(encoding="utf-8")
    assert edit[0] in text
    with pytest.raises(ModelFileError) as info:
        loads(text.replace(edit[0], edit[1], 1), source="mine.toml")
    msg = str(info.value)
    assert msg.startswith("mine.toml: ") and "\n" not in msg
    assert needle in msg


# -- units are units (converted by pint), not labels ---------------------------------------
RIG_TEXT = RIG.read_text(encoding="utf-8")
L_M = 'L_m = { value = 1.37e-3, unit = "H"'
R_L = 'R_l = { value = 25.0, unit = "Ω", range = [0.0, inf]'


def _rig_with(old: str, new: str):
    assert old in RIG_TEXT
    return loads(RIG_TEXT.replace(old, new, 1), source="mine.toml")


def test_a_value_in_millihenry_is_converted_to_henry():
    rig, milli = load(RIG), _rig_with(L_M, 'L_m = { value = 1.37, unit = "mH"')
    for name, p in rig.parameters.items():
        assert milli.parameters[name].value == pytest.approx(p.value, rel=1e-12), name
        assert milli.parameters[name].unit == p.unit, name
    assert milli.parameters["damper.inductance"].value == pytest.approx(1.37e-3, rel=1e-12)


@pytest.mark.parametrize("unit", ["kΩ", "kohm", "kOhm"])
def test_kilo_ohm_on_a_resistance_is_accepted_with_its_range_in_the_same_unit(unit):
    s = _rig_with(R_L, f'R_l = {{ value = 0.025, unit = "{unit}", range = [0.0, 1]')
    assert s.parameters["load.resistance"].value == pytest.approx(25.0, rel=1e-12)
    # 25 Ω against an upper bound of 0.02 kΩ = 20 Ω: the range is in the value's unit.
    with pytest.raises(ModelFileError, match="out of range; accepted: \\[0, 20\\] Ω"):
        _rig_with(R_L, f'R_l = {{ value = 0.025, unit = "{unit}", range = [0.0, 0.02]')


@pytest.mark.parametrize(
    ("old", "new", "needle"),
    [
        (R_L, 'R_l = { value = 25.0, unit = "V", range = [0.0, inf]', "parameter R_l is in 'V'"),
        (R_L, 'R_l = { value = 25.0, unit = "mH", range = [0.0, inf]', "parameter R_l is in 'mH'"),
        (L_M, 'L_m = { value = 1.37e-3, unit = "Ω"', "parameter L_m is in 'Ω'"),
    ],
)
def test_a_unit_of_the_wrong_dimension_is_refused_naming_parameter_unit_and_dimension(
    old, new, needle
):
    with pytest.raises(UnitError) as info:
        _rig_with(old, new)
    msg = str(info.value)
    assert isinstance(info.value, ParameterError) and "\n" not in msg
    assert msg.startswith("mine.toml: circuit.elements[") and needle in msg
    expected = "Ω" if old == R_L else "H"
    assert f"wrong dimension: expected {expected} ([mass]" in msg


def test_an_unknown_unit_and_an_expression_in_a_scaled_unit_are_refused():
    with pytest.raises(UnitError, match="parameters.L_m.unit: unit 'mQ' is unknown"):
        _rig_with(L_M, 'L_m = { value = 1.37, unit = "mQ"')
    tau = 'tau_c = { value = "k_m * I_0", unit = "N·m"'
    with pytest.raises(UnitError, match="evaluated in SI; write unit = 'N·m' instead of 'mN·m'"):
        _rig_with(tau, 'tau_c = { value = "k_m * I_0", unit = "mN·m"')
    # The expression's own dimension (N·m/A times A) must be the declared one.
    with pytest.raises(UnitError, match="wrong dimension: expected A"):
        _rig_with(tau, 'tau_c = { value = "k_m * I_0", unit = "A"')


def test_a_value_without_unit_is_si_of_the_field_it_sets():
    # The documented rule (cosim.units): no unit, SI; never a dimension check it cannot do.
    s = _rig_with(L_M, "L_m = { value = 1.37e-3")
    assert s.parameters["damper.inductance"].value == 1.37e-3


def test_cosim_models_prints_si_values_beside_what_the_file_wrote(tmp_path, capsys):
    path = tmp_path / "milli.toml"
    path.write_text(RIG_TEXT.replace(L_M, 'L_m = { value = 1.37, unit = "mH"', 1), "utf-8")
    assert main(["models", str(path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    declared, built = out["declared"]["L_m"], out["parameters"]["damper.inductance"]
    assert (declared["value"], declared["unit"]) == (built["value"], built["unit"])
    assert declared["given"] == "1.37 mH"
    assert main(["models", str(path)]) == 0
    text = capsys.readouterr().out
    assert "L_m = 0.00137 H (given as 1.37 mH)" in text
    assert "damper.inductance = 0.00137 H" in text


def test_param_on_the_command_line_takes_a_unit(tmp_path, capsys):
    from cosim.commands.common import build_system, parse_params

    params = parse_params(["L_m=2mH", "load.resistance=0.03 kΩ", "damper.gear_ratio=10"])
    s = build_system(str(RIG), params)
    assert s.parameters["damper.inductance"].value == pytest.approx(2e-3, rel=1e-12)
    assert s.parameters["load.resistance"].value == pytest.approx(30.0, rel=1e-12)
    assert s.parameters["damper.gear_ratio"].value == 10.0
    for bad, needle in [
        ("damper.inductance=2V", "damper.inductance: unit 'V' has the wrong dimension: expected H"),
        ("L_m=2 V", "L_m: unit 'V' has the wrong dimension: expected H"),
        ("R_l=3 blorp", "--param R_l: unit 'blorp' is unknown"),
    ]:
        assert main(["simulate", str(RIG), "--param", bad, "--out", str(tmp_path / "o")]) == 2
        err = capsys.readouterr().err
        assert needle in err and err.count("\n") == 1, err
        assert not (tmp_path / "o").exists()
