"""C code generation and building, in one place for the kernel, the optimiser and the FMU.

`c_compiler` honours ``$CC``; `build_shared_library` compiles one C source into a shared
library in a per-user cache (``$XDG_CACHE_HOME/cosim`` or ``~/.cache/cosim``), named by
the hash of the compiler, flags and source, so an edited source is rebuilt, an unchanged
one is compiled once per machine, and concurrent builders never load half a file.
`cached_build` is that cache for any artefact (the FMU builds keep their object files in
it).
"""

from __future__ import annotations

import functools
import hashlib
import os
import shutil
import subprocess
import tempfile
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path

__all__ = [
    "c_compiler",
    "cache_dir",
    "cached_build",
    "build_shared_library",
    "c_expression",
    "BuildError",
]

#: Flags of every in-process library (the FMU binaries add their own, see cosim.fmu.build).
DEFAULT_FLAGS = ("-O2", "-fPIC", "-shared")


class BuildError(RuntimeError):
    """The C compiler failed on generated or shipped source (a bug, not bad input)."""


def c_compiler() -> str | None:
    """Path of the C compiler: ``$CC`` if set, else ``gcc``, else ``cc``; None if absent."""
    return shutil.which(os.environ.get("CC", "gcc")) or shutil.which("cc")


def cache_dir() -> Path:
    """The per-user cache of compiled artefacts."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "cosim"


def build_shared_library(
    source: str | bytes,
    name: str,
    *,
    flags: Sequence[str] = (),
    include: Sequence[Path] = (),
) -> Path | None:
    """Compile ``source`` into ``<cache>/<name>-<hash>.so``, or reuse it if present.

    Parameters
    ----------
    source : str or bytes
        The whole C translation unit.
    name : str
        Stem of the library's file name.
    flags : sequence of str
        Flags beyond `DEFAULT_FLAGS`; they are part of the hash.
    include : sequence of Path
        Folders searched for headers; their ``*.h`` files are part of the hash.

    Returns
    -------
    Path or None
        The library; None without a C compiler.

    Raises
    ------
    BuildError
        If the compiler rejects the source.
    """
    cc = c_compiler()
    if cc is None:
        return None
    text = source.encode() if isinstance(source, str) else source
    headers = [h.read_bytes() for f in include for h in sorted(Path(f).glob("*.h"))]
    key = [*(part.encode() + b"\0" for part in (cc, *DEFAULT_FLAGS, *flags)), text, *headers]

    def compile_to(out: Path) -> None:
        c_file = out.with_name(f"{name}.c")
        c_file.write_bytes(text)
        cmd = [cc, *DEFAULT_FLAGS, *flags, *(f"-I{f}" for f in include), "-o", str(out)]
        proc = subprocess.run([*cmd, str(c_file), "-lm"], capture_output=True, text=True)
        if proc.returncode != 0:
            raise BuildError(f"compiling {name} failed:\n{proc.stderr.strip()}")

    return cached_build(name, ".so", key, compile_to, digits=16)


def cached_build(
    name: str,
    suffix: str,
    key: Iterable[bytes],
    build: Callable[[Path], None],
    *,
    digits: int = 24,
) -> Path:
    """The artefact ``<cache>/<name>-<hash><suffix>`` of ``key``, built once per machine.

    Parameters
    ----------
    name, suffix : str
        Stem and ending of the file name.
    key : iterable of bytes
        Everything the artefact depends on (compiler, flags, source text, headers); its
        SHA-256 names the file.
    build : callable
        ``build(path)`` writes the artefact at ``path`` (a scratch folder beside the cache:
        it may write other files there); it raises if it fails.
    digits : int
        Hex digits of the hash in the name.

    Returns
    -------
    Path
        The artefact, moved into place atomically so that concurrent builders never
        see half a file.
    """
    digest = hashlib.sha256()
    for part in key:
        digest.update(part)
    target = cache_dir() / f"{name}-{digest.hexdigest()[:digits]}{suffix}"
    if target.exists():
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=target.parent) as tmp:
        out = Path(tmp) / target.name
        build(out)
        os.replace(out, target)
    return target


@functools.cache
def _printer():
    """The one sympy -> C99 printer (sympy imported on first use: builds need none of it)."""
    import sympy as sp
    from sympy.printing.c import C99CodePrinter

    class _Printer(C99CodePrinter):
        """C99 printer that writes numeric constants instead of M_PI-style macros, so the
        text compiles the same without <math.h>'s optional macros."""

        def _print_NumberSymbol(self, expr):  # noqa: N802 - sympy API
            return self._print(sp.Float(expr.evalf(20), 20))

        _print_Exp1 = _print_NumberSymbol
        _print_Pi = _print_NumberSymbol
        _print_GoldenRatio = _print_NumberSymbol
        _print_EulerGamma = _print_NumberSymbol

    return _Printer({"math_macros": {}})


def c_expression(expr: object, symbols: Mapping[object, str] | None = None) -> str:
    """C99 text of a sympy expression: the one printer of the kernel, optimiser and FMU.

    Parameters
    ----------
    expr : sympy.Expr
        Expression.
    symbols : mapping of sympy.Symbol to str, optional
        C text for each symbol (e.g. ``{x: "x[0]"}``).

    Returns
    -------
    str
        The C expression.
    """
    import sympy as sp

    e = sp.sympify(expr)
    if symbols:
        e = e.xreplace({s: sp.Symbol(c) for s, c in symbols.items()})
    return _printer().doprint(e)
