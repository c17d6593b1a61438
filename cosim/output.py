"""Writing output files whole or not at all: `atomic_path`.

A command stopped by Ctrl-C (or failing) while it writes must not leave a half-written
file under the final name: each output is written to a temporary name beside it and
renamed when complete (a rename within one folder is atomic on POSIX).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path

__all__ = ["PARTIAL_MARK", "atomic_path", "save_cache"]

#: Marks the temporary name of an output being written.
PARTIAL_MARK = ".cosim-partial"


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """A temporary path beside ``path``, renamed to it once the block ends without error.

    The temporary name keeps the suffix (matplotlib and pandas choose the format from it).
    On any exception, Ctrl-C included, it is removed: ``path`` is either the complete new
    file, or what it was before.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.stem}{PARTIAL_MARK}-{os.getpid()}{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()


def save_cache(path: str | os.PathLike, obj: object) -> None:
    """Pickle ``obj`` to the cache file ``path``, whole or not at all; a cache that
    cannot be written is only slower, so any failure is ignored."""
    import pickle
    import tempfile

    target = Path(path)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=target.parent, delete=False) as f:
            pickle.dump(obj, f)
        os.replace(f.name, target)  # concurrent writers never leave half a file
    except Exception:  # noqa: S110 - see the docstring
        pass
