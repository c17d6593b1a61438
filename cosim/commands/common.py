"""Argument helpers shared by the ``cosim`` commands (one home, imported by every command).

The arguments several commands share, declared once (`shared`, added by `add_command`,
so each command module states only its own), parsing ``--param NAME=VALUE``, looking up
a system by name or model file, JSON-safe numbers, PWM frequency lists, and checking
output paths before any computation. Nothing here imports a command module.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import os
import shutil
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from cosim.errors import ParameterError
from cosim.output import PARTIAL_MARK, atomic_path
from cosim.result import finite

__all__ = [
    "HelpFormatter",
    "Argument",
    "arg",
    "several",
    "SeveralValues",
    "LIST_RULE",
    "numbers",
    "names",
    "shared",
    "add_command",
    "parse_params",
    "initial_state",
    "build_system",
    "system_from_args",
    "check_workers",
    "options_of",
    "finite",
    "parse_frequencies",
    "with_gate_logic",
    "sensitivity_tolerance",
    "check_output_dir",
    "check_output_file",
    "INTERRUPTED",
    "Interrupted",
    "OutputGuard",
    "atomic_path",
]


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """``--help`` with every option's default shown and descriptions kept as written.

    A default is appended as ``(default: X)`` unless the help already states it; options
    without a value (flags) and options whose default is None say nothing more.
    """

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if (
            "default" in text
            or default in (None, False, argparse.SUPPRESS)
            or action.option_strings == []
            and action.nargs in ("?", "*")
        ):
            return text
        return f"{text} (default: %(default)s)"


#: One command-line argument: its flags and the keywords of ``add_argument``.
Argument = tuple[tuple[str, ...], dict[str, Any]]
#: What `add_command` takes: an `Argument`, or the name of a `shared` group.
ArgumentSpec = Argument | str


def arg(*flags: str, **options: Any) -> Argument:
    """One argument of a command, in ``argparse.ArgumentParser.add_argument``'s words."""
    return flags, options


#: The one rule of every flag that takes several values, as ``--help`` states it.
LIST_RULE = "several values: comma- or space-separated, or the flag repeated"


class SeveralValues(argparse.Action):
    """The action of every flag that takes several values (`several`).

    ``--f-pwm 490.2,20000``, ``--f-pwm 490.2 20000`` and ``--f-pwm 490.2 --f-pwm 20000``
    give the same list of words; the first use replaces the default (argparse's own
    ``extend`` would add to it). `numbers` and `names` split the words at commas.
    """

    def __init__(self, option_strings, dest, *, kind: str = "numbers", **kw: Any) -> None:
        if kind not in ("numbers", "names", "pairs"):
            raise ValueError(f"kind {kind!r}; accepted: numbers, names, pairs")
        self.kind = kind
        super().__init__(option_strings, dest, nargs="+", **kw)

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        current = getattr(namespace, self.dest, None)
        if current is None or current is self.default:
            current = []
        setattr(namespace, self.dest, [*current, *values])


def several(*flags: str, kind: str = "numbers", **options: Any) -> Argument:
    """A flag that takes several values, by the one rule `LIST_RULE` (`SeveralValues`).

    Parameters
    ----------
    *flags : str
        The flag (``"--f-pwm"``).
    kind : {"numbers", "names", "pairs"}
        ``numbers``: each word a `cosim.studies.grid` axis (``490.2``, ``490.2,20000``,
        ``100:100000:log:7``), read by `numbers`; ``names``: words split at commas, read
        by `names`; ``pairs``: ``NAME=VALUE`` words, separated by spaces or the flag
        repeated, never split at commas (a value may be an axis of its own).
    **options
        As ``add_argument`` takes them (``default``, ``metavar``, ``help``); the help
        gains the rule.
    """
    rule = LIST_RULE if kind != "pairs" else "several: space-separated, or the flag repeated"
    text = options.pop("help", "")
    options["help"] = f"{text}; {rule}" if text else rule
    return flags, {"action": SeveralValues, "kind": kind, **options}


def _words(given: str | Sequence[str] | None) -> list[str]:
    # "490.2, 20000" reaches us as "490.2," and "20000": a comma at a word's end joins.
    if given is None:
        return []
    words = [given] if isinstance(given, str) else [str(w) for w in given]
    return [w.strip().strip(",") for w in words if w.strip().strip(",")]


def numbers(given: str | Sequence[str] | None, option: str) -> list[float] | None:
    """The numbers of a `several` flag: each word an axis of `cosim.studies.grid`
    (``V``, ``V1,V2``, ``START:STOP:STEP``, ``START:STOP:lin|log:N``), in order; None if
    the flag was not given and has no default."""
    if given is None:
        return None
    from cosim.studies.grid import parse_axis

    return [float(v) for word in _words(given) for v in parse_axis(option, word)]


def names(given: str | Sequence[str] | None, option: str) -> list[str]:
    """The names of a `several` flag: the words split at commas, blanks dropped."""
    out = [n.strip() for word in _words(given) for n in word.split(",") if n.strip()]
    if given is not None and not out:
        raise ParameterError(f"{option}: no name given")
    return out


@functools.cache
def _shared_groups() -> dict[str, tuple[Argument, ...]]:
    """The arguments of several commands, by name (built on first use: GATE_LOGICS)."""
    from cosim.models.dampers import GATE_LOGICS

    groups: dict[str, tuple[Argument, ...]] = {
        "system": (arg("system", help="system name (`cosim models`) or a model file (.toml)"),),
        "dataset": (arg("dataset", help="experiment folder, or a folder of experiment folders"),),
        "data-fidelity": (
            arg(
                "--fidelity",
                default="averaged",
                choices=["averaged", "switched"],
                help="engine the experiments are replayed with",
            ),
        ),
        "f-pwm": (arg("--f-pwm", type=float, default=None, help="PWM frequency [Hz]"),),
        "u": (arg("--u", type=float, help="damper command in [0, 1] [1]"),),
        "t-end": (arg("--t-end", type=float, help="end time [s]"),),
        "param": (
            several(
                "--param",
                kind="pairs",
                metavar="NAME=VALUE[unit]",
                help="set a parameter: a full name (`cosim models`) or a name the model file "
                "declares (`cosim models FILE`); a unit converts (0.5mH, 2kΩ), a bare number "
                "is SI",
            ),
        ),
        "init": (
            several(
                "--init",
                kind="pairs",
                metavar="STATE=VALUE[unit]",
                help="initial state, e.g. shaft.speed=18 or shaft.speed=170rpm (a bare number "
                "is SI)",
            ),
        ),
        "workers": (arg("--workers", type=int, default=None, help="local worker processes"),),
        "scheduler": (
            arg(
                "--scheduler",
                default=None,
                help="Dask scheduler address (not reached within 10 s: an error, nothing written)",
            ),
        ),
        "no-progress": (arg("--no-progress", action="store_true", help="no progress bar"),),
        "json": (arg("--json", action="store_true", help="print one JSON object instead of text"),),
        "gate-logic": (
            arg(
                "--gate-logic",
                default=None,
                choices=list(GATE_LOGICS),
                help="gate logic of the damper bridge (default: the system's, 'paper')",
            ),
        ),
    }
    groups["replay"] = (
        arg(
            "--replay",
            action="store_true",
            help="also replay through the averaged and switched engines",
        ),
        arg(
            "--replay-t-end",
            type=float,
            default=None,
            help="end of the switched replays [s] (default: the plan's horizon)",
        ),
        several(
            "--f-pwm",
            default=None,
            metavar="HZ",
            help="switched replay PWM frequencies [Hz] (default 490.2 and 20000)",
        ),
        *groups["gate-logic"],
        arg(
            "--sensitivity",
            action="store_true",
            help="also the η range over plans within --cost-tolerance of the optimum (CasADi/IPOPT)",
        ),
        arg(
            "--cost-tolerance",
            type=float,
            default=None,
            help="relative cost tolerance of --sensitivity [1] (default 0.001)",
        ),
    )
    return groups


def shared(name: str, **overrides: Any) -> Argument:
    """The one-argument `shared` group ``name`` with some of its keywords replaced.

    ``help=None`` removes the help text. Used where a command's default or help is its own.
    """
    (flags, options), *rest = _shared_groups()[name]
    if rest:
        raise ValueError(f"shared group {name!r} has several arguments; name it as it is")
    options = {**options, **overrides}
    return flags, {k: v for k, v in options.items() if not (k == "help" and v is None)}


def add_command(
    subparsers: Any,
    name: str,
    run: Callable[[argparse.Namespace], Any],
    arguments: Sequence[ArgumentSpec],
    **parser_options: Any,
) -> argparse.ArgumentParser:
    """Add the parser of command ``name``: its ``arguments`` in order, then ``func=run``.

    Parameters
    ----------
    subparsers
        The ``cosim`` parser's subparsers action.
    name
        The command as typed (``export-fmu``).
    run
        ``run(args) -> dict``: the command itself (its result is printed by ``--json``).
    arguments
        Each an `arg(...)` of the command's own, a `shared` one with its own default or
        help, or the name of a shared group (``"param"``, ``"json"``, ``"replay"``, ...).
    **parser_options
        ``help``, ``description``: as ``subparsers.add_parser`` takes them.
    """
    p = subparsers.add_parser(name, **parser_options)
    groups = _shared_groups()
    for spec in arguments:
        for flags, options in groups[spec] if isinstance(spec, str) else (spec,):
            p.add_argument(*flags, **options)
    p.set_defaults(func=run, command_name=name)
    return p


def system_from_args(args: argparse.Namespace, params: dict[str, float] | None = None):
    """The system of ``args.system`` with ``--param`` and ``--gate-logic`` applied.

    ``params`` [SI], when given, replaces ``--param`` (already parsed, or amended).
    """
    if params is None:
        params = parse_params(getattr(args, "param", None))
    return with_gate_logic(build_system(args.system, params), args)


def options_of(args: argparse.Namespace, *names: str) -> dict[str, Any]:
    """``{name: args.name}``: the options a command passes on under their own names."""
    return {name: getattr(args, name) for name in names}


def check_workers(args: argparse.Namespace) -> None:
    """Refuse ``--workers`` below 1 (None: the executor's default)."""
    if args.workers is not None and args.workers < 1:
        raise ParameterError(f"--workers = {args.workers}; accepted: an integer >= 1")


def parse_params(items: list[str] | None, option: str = "--param") -> dict[str, float]:
    """``["NAME=VALUE[unit]", ...]`` -> ``{NAME: value [SI]}``; one error line for a bad item.

    A value may carry a unit (``damper.inductance=0.5mH``, ``R_l=2kΩ``): it is converted
    to SI here (an `cosim.units.SIValue`, which remembers the unit) and checked against
    the parameter's dimension where the parameter is known
    (`cosim.parameters.Parameter.check`). A number without a unit is SI. ``option`` is the
    flag named in errors (``--init`` for initial states).
    """
    from cosim.units import parse_value

    out: dict[str, float] = {}
    for item in items or []:
        if "=" not in item:
            raise ParameterError(f"{option} {item!r} must be NAME=VALUE")
        name, value = (s.strip() for s in item.split("=", 1))
        try:
            out[name] = float(value)  # the common case, without importing pint
        except ValueError:
            out[name] = parse_value(value, f"{option} {name}")
    return out


def initial_state(items: list[str] | None, system) -> dict[str, float] | None:
    """``--init STATE=VALUE[unit] ...`` -> ``{state: value [SI]}`` (None if not given).

    A value with a unit is converted to the state's unit (``shaft.speed=150rpm``) and
    refused if of another dimension; errors name ``--init``.
    """
    from cosim.units import SIValue, to_unit

    init = parse_params(items, "--init")
    if any(isinstance(v, SIValue) for v in init.values()):
        from cosim.compiled import compile_system

        compiled = compile_system(system)
        units = dict(zip(compiled.state_names, compiled.state_units, strict=True))
        for name, value in init.items():
            if isinstance(value, SIValue) and name in units:
                init[name] = to_unit(value, units[name], f"--init {name}")
    return init or None


def build_system(name: str, params: dict[str, float] | None = None, **kw: Any):
    """The system ``name`` (a built-in name or a ``.toml`` model file) with ``params`` set.

    For a model file, names its ``[parameters]`` table declares (``R_l``) are set in the
    file before it is built, so every expression using them follows; other names are the
    system's full parameter names (``damper.resistance``).
    """
    from cosim.models import get_system
    from cosim.models.files import declared_parameters, is_override_file, load

    params = dict(params or {})
    # A fitted-model override file (cosim calibrate) is built by get_system.
    if str(name).endswith(".toml") and not kw and not is_override_file(name):
        declared = declared_parameters(name)
        own = {k: v for k, v in params.items() if k in declared}
        system = load(name, parameters=own) if own else load(name)
        params = {k: v for k, v in params.items() if k not in own}
        unknown = sorted(set(params) - set(system.parameters))
        if unknown:
            raise ParameterError(
                f"--param {unknown[0]}: not a parameter of {name}; it declares "
                f"{', '.join(declared)} (`cosim models {name}`), and the built system has "
                "full names such as damper.resistance (`cosim models`)"
            )
    else:
        system = get_system(name, **kw)
    return system.with_parameters(params) if params else system


def parse_frequencies(given: str | Sequence[str], option: str = "--f-pwm") -> list[float]:
    """PWM frequencies [Hz] of a `several` flag (``"490.2,20000"``, ``["490.2", "20000"]``
    or any `cosim.studies.grid` axis form), each in the range the device models support
    (`cosim.control.PWM`)."""
    from cosim.control import check_frequency

    return [check_frequency(f, option) for f in numbers(given, option) or []]


def with_gate_logic(system, args: argparse.Namespace):
    """``system`` with the gate logic of ``--gate-logic`` if one was given."""
    name = getattr(args, "gate_logic", None)
    return system.with_gate_logic(name) if name else system


def sensitivity_tolerance(args: argparse.Namespace, scheme: str | None = None) -> float | None:
    """The checked ``--cost-tolerance`` of ``--sensitivity`` (None without it)."""
    from cosim.optimal.sensitivity import DEFAULT_TOLERANCE

    if args.cost_tolerance is not None and not args.sensitivity:
        raise ParameterError("--cost-tolerance applies with --sensitivity only")
    if not args.sensitivity:
        return None
    if scheme is not None and scheme not in ("dynamic", "regenerative", "hybrid"):
        raise ParameterError(
            f"--sensitivity with --scheme {scheme}: its commands are prescribed; "
            "accepted: dynamic, regenerative, hybrid"
        )
    tol = DEFAULT_TOLERANCE if args.cost_tolerance is None else args.cost_tolerance
    if not 0.0 < tol < 1.0:
        raise ParameterError(f"--cost-tolerance = {tol!r}; accepted: 0 < tolerance < 1")
    return tol


def _nearest_existing(path: Path) -> Path:
    p = path
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def _probe_writable(folder: Path, option: str, shown: Path) -> None:
    """Create and remove a scratch folder in ``folder``: proves writes work (also as root)."""
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".cosim-probe-", dir=folder))
    except OSError as exc:
        why = exc.strerror or type(exc).__name__
        raise ParameterError(f"{option} {shown}: cannot write in {folder} ({why})") from None


def check_output_dir(path: str | os.PathLike, option: str = "--out") -> Path:
    """Check, before any computation, that ``path`` is or can become a writable folder.

    Nothing is created: the folder is made when the results are written.

    Raises
    ------
    ParameterError
        One line naming the path and why: an existing file, a parent that is a file, or a
        place that cannot be written (read-only, ``/proc``, no permission).
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ParameterError(f"{option} {p}: is an existing file; a folder is needed")
    base = _nearest_existing(p.absolute())
    if not base.is_dir():
        raise ParameterError(f"{option} {p}: cannot create the folder, {base} is a file")
    _probe_writable(base, option, p)
    return p


def check_output_file(path: str | os.PathLike, option: str = "--output") -> Path:
    """Check, before any computation, that the file ``path`` can be written (see above)."""
    p = Path(path)
    if p.is_dir():
        raise ParameterError(f"{option} {p}: is a folder; a file name is needed")
    check_output_dir(p.parent if str(p.parent) else Path("."), option)
    return p


# --------------------------------------------------------------------------------------
# Ctrl-C: one line, status 130, no half-written output (one home: `cosim.cli.main`)

#: Exit status of a command stopped by Ctrl-C (the shell's 128 + SIGINT).
INTERRUPTED = 130


class Interrupted(Exception):  # noqa: N818 - it is the event, as KeyboardInterrupt is
    """Ctrl-C, caught by a command that keeps finished work: ``str(exc)`` says what is kept.

    The message is one sentence fragment, ``"3 of 14 points are stored in sweep/store;
    run the same command again to compute the others"``; `cosim.cli.main` prints it after
    ``interrupted:`` and exits with `INTERRUPTED`, leaving the command's folder in place.
    """


class OutputGuard:
    """The output paths of one command run (``--out``, ``--output``), noted before it starts.

    On Ctrl-C, `interrupted` removes the outputs this run created (a half-made folder, a
    file) unless the command keeps finished work (`Interrupted`), removes partial files
    left in them, and returns the one line to print.
    """

    def __init__(self, args: argparse.Namespace) -> None:
        paths = [getattr(args, name, None) for name in ("out", "output")]
        self.command = getattr(args, "command_name", None) or getattr(args, "command", "")
        self.created = [Path(p) for p in paths if p and not Path(p).exists()]
        self.existing = [Path(p) for p in paths if p and Path(p).is_dir()]
        self.files = [Path(p) for p in paths if p and not Path(p).is_dir()]
        # A file's folder the run makes (export-fmu -o new/x.fmu) goes too, if left empty.
        self.parents = [f.parent for f in self.files if not f.parent.exists()]

    def _remove_created(self) -> list[str]:
        removed = []
        for p in self.created:
            if p.is_dir():
                shutil.rmtree(p, ignore_errors=True)
                removed.append(f"{p}/")
            elif p.exists():
                p.unlink()
                removed.append(str(p))
        return removed

    def _remove_partials(self, folders: list[Path]) -> None:
        for p in self.files:  # the partial copies of an output file, beside it
            for f in (
                p.with_name(p.name + ".partial"),
                *p.parent.glob(f".{p.stem}{PARTIAL_MARK}*"),
            ):
                with contextlib.suppress(OSError):
                    f.unlink()
        for folder in folders:
            if folder.is_dir():
                # Ours (atomic_path) and the FMU builder's ``NAME.fmu.partial``.
                for pattern in (f"*{PARTIAL_MARK}*", "*.fmu.partial"):
                    for f in folder.rglob(pattern):
                        with contextlib.suppress(OSError):
                            f.unlink()

    def interrupted(self, kept: Interrupted | None) -> str:
        """Clean up after Ctrl-C; the line ``interrupted: ...`` that says what is left."""
        self._remove_partials(self.existing + self.created)
        head = f"interrupted: cosim {self.command}"
        if kept is not None:
            return f"{head}: {kept}"
        removed = self._remove_created()
        for folder in self.parents:
            with contextlib.suppress(OSError):
                folder.rmdir()  # only when empty: never anything but what this run made
        gone = f"the half-made {', '.join(removed)} removed" if removed else "no output written"
        if self.existing:
            gone += f"; files complete before the stop are kept in {self.existing[0]}"
        return f"{head} stopped before it finished ({gone}); run the same command again to redo it"
