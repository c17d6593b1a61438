"""Command arguments: PWM frequency range, help with defaults and units, model-file names."""

import argparse
import inspect
import json
from pathlib import Path

import pytest
from cosim.models import paper

from cosim.cli import build_parser, main
from cosim.commands.common import HelpFormatter
from cosim.control import PWM
from cosim.errors import ParameterError
from cosim.simulation import simulate

RIG = str(Path(__file__).resolve().parents[3] / "models" / "examples" / "test_rig.toml")


def _one_error_line(argv, capsys) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1, err
    return err


# -- PWM frequencies beyond the device models -----------------------------------------------
@pytest.mark.parametrize(
    "argv",
    [
        ["simulate", "test_rig", "--f-pwm", "1e12"],
        ["compare", "test_rig", "--f-pwm", "490.2,1e12"],
        ["sweep", "test_rig", "--f-pwm", "1e3,1e12", "--u", "0.5"],
        ["simulate", "test_rig", "--param", "pwm.frequency=2e6"],
    ],
)
def test_pwm_frequency_above_the_device_models_is_refused(argv, capsys, tmp_path):
    if argv[0] == "sweep":
        argv = [*argv, "--out", str(tmp_path / "s")]
    err = _one_error_line(argv, capsys)
    assert "f-pwm" in err or "f_pwm" in err or "pwm.frequency" in err
    assert "1e+06" in err  # the accepted upper limit is named


def test_python_refuses_the_same_frequencies():
    with pytest.raises(ParameterError, match="pwm.frequency"):
        PWM(frequency=1e12)
    with pytest.raises(ParameterError, match="pwm.frequency"):
        paper.test_rig().with_parameters({"pwm.frequency": 2e6})
    assert paper.test_rig().with_pwm(frequency=1e6).pwm.frequency == 1e6


# -- help that teaches ------------------------------------------------------------------------
def _subparsers(parser):
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return action.choices


@pytest.mark.parametrize(
    "command",
    [
        "simulate",
        "compare",
        "sweep",
        "spice",
        "models",
        "demo",
        "optimize",
        "reproduce",
        "export-fmu",
    ],
)
def test_help_shows_defaults_and_units(command):
    sub = _subparsers(build_parser())[command]
    sub.format_help()  # formats without error
    shown = HelpFormatter(prog="cosim")._get_help_string
    for action in sub._actions:
        if not action.option_strings or action.nargs == 0:
            continue
        helptext = action.help or ""
        assert helptext, f"{command} {action.option_strings[0]} has no help"
        if action.default is not None:
            assert "default" in shown(action), f"{command} {action.option_strings[0]}"
        if action.type is float:
            assert "[" in helptext, f"{command} {action.option_strings[0]}: no unit"


def test_cli_and_python_simulate_default_to_the_same_fidelity():
    sub = _subparsers(build_parser())["simulate"]
    cli_default = next(a.default for a in sub._actions if a.dest == "fidelity")
    assert cli_default == inspect.signature(simulate).parameters["fidelity"].default


# -- own models: the names a model file declares ---------------------------------------------
def test_param_takes_a_name_the_model_file_declares(capsys):
    argv = ["simulate", RIG, "--fidelity", "averaged", "--u", "0.5", "--t-end", "0.8", "--json"]
    assert main([*argv, "--param", "R_l=50"]) == 0
    by_file = json.loads(capsys.readouterr().out)["steady_state"]
    # The same change through the built system's full name: an independent path.
    assert main([*argv[:1], "test_rig", *argv[2:], "--param", "load.resistance=50"]) == 0
    by_name = json.loads(capsys.readouterr().out)["steady_state"]
    assert main(argv) == 0
    default = json.loads(capsys.readouterr().out)["steady_state"]
    assert by_file["damping"] == pytest.approx(by_name["damping"], rel=1e-9)
    assert by_file["damping"] != pytest.approx(default["damping"], rel=1e-3)


def test_param_names_the_declared_parameters_when_unknown(capsys):
    err = _one_error_line(["simulate", RIG, "--param", "R_x=5"], capsys)
    assert "R_x" in err and "R_l" in err and "cosim models" in err


def test_param_of_a_model_file_is_checked_against_its_range(capsys):
    err = _one_error_line(["simulate", RIG, "--param", "R_l=-5"], capsys)
    assert "R_l" in err and "[0, inf]" in err


def test_models_lists_a_files_parameters(capsys):
    assert main(["models", RIG, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    r_l = out["declared"]["R_l"]
    assert r_l["value"] == 25.0 and r_l["unit"] == "Ω" and r_l["range"] == "[0, inf]"
    assert "paper" in r_l["source"]
    assert out["declared"]["tau_c"]["value"] == pytest.approx(0.0212 * 8.81e-3)
    assert main(["models", RIG]) == 0
    text = capsys.readouterr().out
    assert "R_l = 25 Ω" in text and "range [0, inf]" in text


def test_optimize_offers_exactly_the_cases_the_optimiser_knows():
    # The command keeps its own tuple so that `cosim` starts without importing the
    # optimiser (SciPy, SymPy: about 1 s); it must list the cases `optimize` accepts.
    from cosim.commands.optimize import SCHEMES as offered
    from cosim.optimal.cases import SCHEMES as known

    assert offered == known


def test_optimize_offers_exactly_the_fidelities_the_optimiser_plans_on():
    from cosim.commands.optimize import FIDELITIES as offered
    from cosim.optimal.cases import FIDELITIES as known

    assert offered == known


@pytest.mark.parametrize(
    "extra",
    [
        ["--f-pwm", "490.2", "--f-pwm", "20000"],  # a cycle plan is at one frequency
        ["--sensitivity"],  # IPOPT needs the symbolic damper
    ],
)
def test_optimize_cycle_refuses_before_computing(capsys, extra):
    code = main(
        ["optimize", "pendulum_ideal_via", "--scheme", "hybrid", "--fidelity", "cycle"] + extra
    )
    assert code == 2
    assert "--fidelity" in capsys.readouterr().err
