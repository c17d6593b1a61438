"""Arguments several commands share mean the same in each (declared once in common.py)."""

import argparse

import pytest

from cosim.cli import build_parser
from cosim.commands.common import SeveralValues, add_command, arg, shared


def _commands() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return action.choices


def _actions(option: str) -> dict[str, argparse.Action]:
    out = {}
    for name, sub in _commands().items():
        for action in sub._actions:
            if option in action.option_strings:
                out[name] = action
    return out


@pytest.mark.parametrize("option", ["--gate-logic", "--no-progress"])
def test_a_shared_option_is_the_same_in_every_command(option):
    actions = _actions(option)
    assert len(actions) >= 2, actions
    seen = {(a.dest, a.default, tuple(a.choices or ()), a.help, a.nargs) for a in actions.values()}
    assert len(seen) == 1, seen


def test_param_values_are_name_value_pairs_wherever_they_are_single_values():
    # sweep's --param takes axes (NAME=VALUES); every other command one value a name.
    actions = {k: a for k, a in _actions("--param").items() if k != "sweep"}
    assert {a.metavar for a in actions.values()} == {"NAME=VALUE[unit]"}
    assert {a.default for a in actions.values()} == {None}
    assert all(isinstance(a, SeveralValues) and a.kind == "pairs" for a in actions.values())


def test_add_command_adds_arguments_in_order_and_the_run_function():
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="command")

    def run(args):
        return {"n": args.n}

    add_command(sub, "probe", run, [arg("--n", type=int, default=3), "json"], help="probe")
    args = parser.parse_args(["probe", "--json"])
    assert args.func is run and args.func(args) == {"n": 3} and args.json is True
    flags = [a.option_strings for a in sub.choices["probe"]._actions]
    assert flags == [["-h", "--help"], ["--n"], ["--json"]]


def test_shared_refuses_a_group_of_several_arguments():
    with pytest.raises(ValueError, match="replay"):
        shared("replay", help="x")


def test_shared_help_none_removes_the_help():
    flags, options = shared("json", help=None)
    assert flags == ("--json",) and "help" not in options
