"""One module per CLI command beyond ``models``/``simulate``/``demo``.

Each module defines ``register(subparsers)``, which adds its parser and sets
``func(args) -> dict`` (the object printed by ``--json``). Heavy imports stay inside
``func`` so that ``cosim --help`` is fast.
"""
