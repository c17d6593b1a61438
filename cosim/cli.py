"""The ``cosim`` command line: one module per command in `cosim.commands`.

Every command takes ``--json`` and then prints one JSON object. Bad input prints one line
``error: ...`` naming the parameter, its value and the accepted range, and exits with
status 2.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import pkgutil
import sys
from functools import partial

import cosim.commands
from cosim.commands.common import HelpFormatter, finite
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


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``cosim`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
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
