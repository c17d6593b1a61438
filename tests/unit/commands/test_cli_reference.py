"""The command line's reference: complete ``--help`` texts, docs/cli.md naming every
command, its example lines valid, ``cosim --version``, ``cosim models NAME``, and
``simulate --init`` / ``--u-file``."""

from __future__ import annotations

import argparse
import json
import re
import shlex
from pathlib import Path

import pytest

import cosim
from cosim.cli import build_parser, main

ROOT = Path(__file__).resolve().parents[3]
CLI_DOC = (ROOT / "docs" / "cli.md").read_text(encoding="utf-8")


def _commands() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return action.choices


@pytest.mark.parametrize("command", sorted(_commands()))
def test_every_option_of_every_command_has_a_help_text_and_the_page_names_it(command):
    for a in _commands()[command]._actions:
        assert a.help, (command, a.option_strings or a.dest)
    assert re.search(rf"^\| `{re.escape(command)}[ `]", CLI_DOC, flags=re.M), command


@pytest.mark.parametrize(
    "line", [ln for ln in CLI_DOC.splitlines() if ln.startswith("cosim ")], ids=str
)
def test_every_command_line_of_the_page_parses(line):
    build_parser().parse_args(shlex.split(line)[1:])


def test_version_prints_the_package_version(capsys):
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0
    assert capsys.readouterr().out.strip() == f"cosim {cosim.__version__}"


def test_models_takes_a_built_in_name_as_simulate_does(capsys):
    from cosim.models import get_system

    from cosim.commands.models import describe

    assert main(["models", "maccepa_vd", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["system"] == "maccepa_vd"
    assert (
        out["parameters"]
        == json.loads(json.dumps(describe(get_system("maccepa_vd"))))["parameters"]
    )
    assert main(["models", "no_such_system"]) == 2
    assert "no_such_system" in capsys.readouterr().err


def test_compare_init_errors_blame_init(capsys):
    assert main(["compare", "test_rig", "--init", "shaft.speed=abc"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --init shaft.speed") and "--param" not in err


def _steady(capsys, *argv):
    assert main(["simulate", "test_rig", "--fidelity", "averaged", "--json", *argv]) == 0
    return json.loads(capsys.readouterr().out)["steady_state"]


def test_simulate_init_sets_the_initial_state_in_any_unit(capsys):
    # Over 1 ms the shaft barely moves: the speed is the initial one, 150 rpm = 5π rad/s.
    ss = _steady(capsys, "--t-end", "1e-3", "--init", "shaft.speed=150rpm")
    assert ss["speed"] == pytest.approx(150 * 2 * 3.141592653589793 / 60, rel=2e-3)
    si = _steady(capsys, "--t-end", "1e-3", "--init", f"shaft.speed={5 * 3.141592653589793!r}")
    assert si["speed"] == pytest.approx(ss["speed"], rel=1e-12)
    assert main(["simulate", "test_rig", "--init", "shaft.speed=3V"]) == 2
    assert "expected rad/s" in capsys.readouterr().err


def test_simulate_u_file_holds_each_command_from_its_row_on(tmp_path, capsys):
    # A constant profile is the constant command (a held schedule instead of a constant:
    # equal to rounding).
    flat = tmp_path / "flat.csv"
    flat.write_text("t,u\n0,0.3\n0.1,0.3\n")
    got = _steady(capsys, "--u-file", str(flat), "--t-end", "0.4")
    want = _steady(capsys, "--u", "0.3", "--t-end", "0.4")
    for k in ("speed", "damper_current", "damping", "p_rege"):
        assert got[k] == pytest.approx(want[k], rel=1e-9), k
    # A step from 0.8 to 0.2 ends where a run at 0.2 settles: damping is a function of u.
    step = tmp_path / "step.csv"
    step.write_text("t,u\n0,0.8\n0.3,0.2\n")
    stepped = _steady(capsys, "--u-file", str(step), "--t-end", "1.2")
    steady = _steady(capsys, "--u", "0.2", "--t-end", "1.2")
    assert stepped["settled"] and stepped["damping"] == pytest.approx(steady["damping"], rel=1e-6)
    # Bad files: one line naming the file.
    bad = tmp_path / "bad.csv"
    bad.write_text("t,v\n0,1\n")
    assert main(["simulate", "test_rig", "--u-file", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: --u-file {bad}: columns t, v") and err.count("\n") == 1


def test_models_takes_a_fitted_model_file_as_simulate_does(tmp_path, capsys):
    fitted = tmp_path / "fitted.toml"
    fitted.write_text('system = "maccepa_vd"\n\n[parameters]\n"link.inertia" = 0.0021\n')
    assert main(["models", str(fitted), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["system"] == "maccepa_vd"
    assert out["parameters"]["link.inertia"]["value"] == 0.0021
