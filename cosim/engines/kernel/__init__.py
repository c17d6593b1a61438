"""The compiled inner loop of the exact propagator (``exact_kernel.c``), through ctypes.

The C file, after the structure declarations that `cosim.engines.kernel.layout` writes
(the same description gives the ctypes classes `Ctx`, `Modal`, `Check` here) and with the
headers of the native core (`cosim.native`), is compiled with the system's C compiler on
first use into the `cosim.codegen` cache, named by the hash of the compiler, flags, source and headers,
so an edited kernel is rebuilt and no build step is needed at install time. Without a
compiler, `load` returns ``None`` and the engine keeps the NumPy path of
`cosim.engines.propagator` (same results, slower).
"""

from __future__ import annotations

import ctypes as C
import os
from pathlib import Path

from cosim.native import NATIVE_DIR

from . import layout

__all__ = [
    "load",
    "Ctx",
    "Modal",
    "Check",
    "HASH_SIZE",
    "CODES",
    "OUT_GRID",
    "OUT_TIMES",
    "OUT_ENDS",
]

SOURCE = Path(__file__).with_name("exact_kernel.c")


HASH_SIZE = layout.CONSTANTS["HASH_SIZE"]
#: Output sample modes (``Ctx.out_mode`` bits): a regular grid, given instants, segment ends.
OUT_GRID, OUT_TIMES, OUT_ENDS = 1, 2, 4
CODES = {
    0: "done",
    1: "need check",
    2: "need modal",
    3: "buffer full",
    4: "chatter",
    5: "inconsistent",
    6: "too big",
    7: "relinearize",
    8: "diverged",
}

_p = C.POINTER
_d, _i = C.c_double, C.c_int

# The structures and their C declarations come from one description (layout.py).
_STRUCTS = layout.ctypes_structures()
Modal = _STRUCTS["Modal"]  # pointers as addresses: set from ``ndarray.ctypes.data``
Check = _STRUCTS["Check"]
Ctx = _STRUCTS["Ctx"]


#: Compiler flags (part of the cache key). -fcx-limited-range: complex products without
#: the C99 NaN/infinity recovery, which costs a branch in every inner loop (the kernel
#: never multiplies infinities; a non-finite state is reported as diverged).
CFLAGS = ("-O3", "-fno-math-errno", "-fcx-limited-range")

_LIB: C.CDLL | None | bool = False  # False: not tried yet


def _cache_dir() -> Path:
    """The per-user cache of compiled artefacts (`cosim.codegen.cache_dir`)."""
    from cosim.codegen import cache_dir

    return cache_dir()


def load() -> C.CDLL | None:
    """The compiled kernel, building it on first use; ``None`` without a C compiler (or
    if the build fails)."""
    global _LIB
    if _LIB is not False:
        return _LIB  # type: ignore[return-value]
    _LIB = None
    if os.environ.get("COSIM_NO_KERNEL"):
        return None
    from cosim.codegen import BuildError, build_shared_library

    try:
        source = layout.c_header() + '#line 1 "exact_kernel.c"\n' + SOURCE.read_text()
        target = build_shared_library(source, "exact_kernel", flags=CFLAGS, include=(NATIVE_DIR,))
    except (BuildError, OSError):
        return None
    if target is None:
        return None
    lib = C.CDLL(str(target))
    lib.run.argtypes = [_p(Ctx)]
    lib.run.restype = _i
    lib.add_check.argtypes = [_p(Ctx), _i, _i, _p(Check)]
    lib.add_check.restype = _i
    lib.add_modal.argtypes = [_p(Ctx), _i, _i, _i, _p(Modal)]
    lib.add_modal.restype = _i
    lib.clear_modals.argtypes = [_p(Ctx)]
    lib.modal_size.argtypes = [_i, _i, _i, _i]
    lib.modal_size.restype = C.c_long
    vp = C.c_void_p
    lib.build_modal.argtypes = [_i, vp, _i, vp, _i, vp, vp, _i, vp, _d, vp, _p(Modal)]
    lib.build_modal.restype = _i
    _LIB = lib
    return lib
