"""The ``cosim`` command line: one module per command in `cosim.commands`.

Every command takes ``--json`` and then prints one JSON object. Bad input prints one line
``error: ...`` naming the parameter, its value and the accepted range, and exits with
status 2. Ctrl-C prints one line ``interrupted: ...`` (what is kept, how to resume),
removes what the run half-made, and exits with status 130.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import pkgutil
import signal
import sys
import threading
from functools import partial

import cosim
import cosim.commands
from cosim.commands.common import (
    INTERRUPTED,
    HelpFormatter,
    Interrupted,
    OutputGuard,
    finite,
)
from cosim.errors import CosimError

__all__ = ["main", "build_parser"]


def build_parser() -> argparse.ArgumentParser:
    """The ``cosim`` parser with every command of `cosim.commands` registered.

    A command module has ``register(subparsers)``, which adds its parser and sets ``func``
    (returning the JSON object) on it; every parser shows defaults in ``--help``.
    """
    p = argparse.ArgumentParser(
        prog="cosim", description=__doc__.splitlines()[0], formatter_class=HelpFormatter
    )
    p.add_argument("--version", action="version", version=f"cosim {cosim.__version__}")
    sub = p.add_subparsers(
        dest="command",
        required=True,
        parser_class=partial(argparse.ArgumentParser, formatter_class=HelpFormatter),
    )
    for info in sorted(pkgutil.iter_modules(cosim.commands.__path__), key=lambda m: m.name):
        module = importlib.import_module(f"cosim.commands.{info.name}")
        if hasattr(module, "register"):
            module.register(sub)
    return p


class CtrlC(KeyboardInterrupt):
    """Ctrl-C as `main` raises it: every ``except KeyboardInterrupt`` catches it.

    Its type is not exactly KeyboardInterrupt on purpose: CPython ends the process by
    SIGINT (status -2, not `INTERRUPTED`) once a plain KeyboardInterrupt has passed
    through ``exec`` of a string (sympy's ``lambdify`` runs one), even if it was caught.
    """


def _raise_ctrl_c(signum: int, frame: object) -> None:
    raise CtrlC


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``cosim`` console script."""
    ours = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGINT, _raise_ctrl_c) if ours else None
    try:
        return _main(argv)
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)


def _main(argv: list[str] | None) -> int:
    try:
        parser = build_parser()
    except KeyboardInterrupt:
        print("interrupted: cosim stopped while starting; nothing was written", file=sys.stderr)
        return INTERRUPTED
    args = parser.parse_args(argv)
    guard = OutputGuard(args)
    try:
        return _run(args)
    except (KeyboardInterrupt, Interrupted) as exc:
        kept = exc if isinstance(exc, Interrupted) else None
        print(guard.interrupted(kept), file=sys.stderr)
        return INTERRUPTED


def _run(args) -> int:
    """Run the parsed command; its exit status (errors as one line)."""
    try:
        out = args.func(args)
        if getattr(args, "json", False):
            print(json.dumps(finite(out)))
        sys.stdout.flush()
        # A command may mark its result as not to be trusted (a fit that did not converge).
        status = int(getattr(args, "exit_status", 0))
    except (CosimError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        # The reader left (``cosim models | head``): stop quietly, as other tools do.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    return status


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
