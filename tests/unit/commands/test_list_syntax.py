"""One list syntax for every flag that takes several values, in every command.

``--f-pwm 490.2,20000``, ``--f-pwm 490.2 20000`` and ``--f-pwm 490.2 --f-pwm 20000`` mean
the same wherever a flag takes several values (`cosim.commands.common.several`); axis
forms such as ``100:100000:log:7`` stay.
"""

from __future__ import annotations

import argparse

import pytest

from cosim.cli import build_parser, main
from cosim.commands.common import SeveralValues, names, numbers


def _commands() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return action.choices


def _minimal_argv(sub: argparse.ArgumentParser, skip: str = "") -> list[str]:
    """Positionals and required options (but ``skip``) with a placeholder: enough for the
    parser."""
    argv: list[str] = []
    for a in sub._actions:
        if not a.option_strings and a.nargs not in ("?", "*") and a.dest != "help":
            argv.append("x")
        elif a.option_strings and a.required and skip not in a.option_strings:
            argv += [a.option_strings[0], str((a.choices or ["x"])[0])]
    return argv


def _several_valued() -> list[tuple[str, argparse.Action]]:
    return [
        (name, a)
        for name, sub in _commands().items()
        for a in sub._actions
        if a.option_strings and (a.nargs in ("+", "*") or isinstance(a, argparse._AppendAction))
    ]


def test_every_flag_of_several_values_in_every_command_follows_the_one_rule():
    found = _several_valued()
    assert len({name for name, _ in found}) >= 10, found  # every command with such a flag
    for name, a in found:
        assert isinstance(a, SeveralValues), f"cosim {name} {a.option_strings[0]}"
        assert "comma- or space-separated" in a.help or "space-separated" in a.help


@pytest.mark.parametrize(
    ("command", "flag"), [(n, a.option_strings[0]) for n, a in _several_valued()]
)
def test_commas_spaces_and_repetition_give_the_same_values(command, flag):
    sub = _commands()[command]
    action = next(a for a in sub._actions if flag in a.option_strings)
    base = _minimal_argv(sub, flag)
    if action.kind == "pairs":
        a, b = "x.y=1", "z.w=2"
        forms = [[flag, a, b], [flag, a, flag, b]]
        read = lambda ns: getattr(ns, action.dest)  # noqa: E731
        expected = [a, b]
    else:
        a, b = ("12", "13") if action.kind == "numbers" else ("p.q", "r.s")
        forms = [[flag, f"{a},{b}"], [flag, a, b], [flag, a, flag, b], [flag, f"{a},", b]]
        read = (
            (lambda ns: numbers(getattr(ns, action.dest), flag))
            if action.kind == "numbers"
            else (lambda ns: names(getattr(ns, action.dest), flag))
        )
        expected = [12.0, 13.0] if action.kind == "numbers" else ["p.q", "r.s"]
    for form in forms:
        ns = sub.parse_args([*base, *form])
        assert read(ns) == expected, (command, form)


def test_a_given_list_replaces_the_default_instead_of_adding_to_it():
    ns = _commands()["sweep"].parse_args(["test_rig", "--f-pwm", "490.2", "20000"])
    assert numbers(ns.f_pwm, "--f-pwm") == [490.2, 20000.0]
    ns = _commands()["sweep"].parse_args(["test_rig"])
    assert len(numbers(ns.f_pwm, "--f-pwm")) == 13  # the default axis, 100:100000:log:13


def test_axis_forms_stay_and_mix_with_lists():
    assert numbers(["100:1000:log:3", "20000"], "--f-pwm") == pytest.approx(
        [100, 316.227766, 1000, 2e4]
    )


@pytest.mark.parametrize(
    "argv",
    [
        ["compare", "test_rig", "--f-pwm", "490.2", "20000", "--f-pwm", "-1"],
        ["optimize", "pendulum_ideal_via", "--scheme", "hybrid", "--replay", "--f-pwm", "490.2,0"],
        ["gate-logics", "--f-pwm", "490.2", "2e7"],
    ],
)
def test_a_bad_value_in_any_form_is_one_line_before_computing(argv, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --f-pwm") and err.count("\n") == 1, err
