"""C code generation and building, in one place for the kernel, the optimiser and the FMU.

`c_compiler` honours ``$CC``; `build_shared_library` compiles one C source into a shared
library in a per-user cache (``$XDG_CACHE_HOME/cosim`` or ``~/.cache/cosim``), named by
the hash of the compiler, flags and source, so an edited source is rebuilt, an unchanged
one is compiled once per machine, and concurrent builders never load half a file.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from collections.abc import Sequence
from pathlib import Path

__all__ = ["c_compiler", "cache_dir", "build_shared_library", "BuildError"]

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
    digest = hashlib.sha256()
    for part in (cc, *DEFAULT_FLAGS, *flags):
        digest.update(part.encode() + b"\0")
    digest.update(text)
    for folder in include:
        for header in sorted(Path(folder).glob("*.h")):
            digest.update(header.read_bytes())
    target = cache_dir() / f"{name}-{digest.hexdigest()[:16]}.so"
    if target.exists():
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=target.parent) as tmp:
        c_file, out = Path(tmp) / f"{name}.c", Path(tmp) / target.name
        c_file.write_bytes(text)
        cmd = [cc, *DEFAULT_FLAGS, *flags, *(f"-I{f}" for f in include), "-o", str(out)]
        proc = subprocess.run([*cmd, str(c_file), "-lm"], capture_output=True, text=True)
        if proc.returncode != 0:
            raise BuildError(f"compiling {name} failed:\n{proc.stderr.strip()}")
        os.replace(out, target)  # atomic: concurrent builders never see half a file
    return target
