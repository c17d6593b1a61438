"""The compiled inner loop of the exact propagator (``exact_kernel.c``), through ctypes.

The C file, with the FMU runtime's ``linalg.h`` (its eigen-decomposition, included from
``cosim.fmu``'s ``runtime/``), is compiled with the system's C compiler on first use into
the `cosim.codegen` cache, named by the hash of the compiler, flags, source and headers,
so an edited kernel is rebuilt and no build step is needed at install time. Without a
compiler, `load` returns ``None`` and the engine keeps the NumPy path of
`cosim.engines.propagator` (same results, slower).
"""

from __future__ import annotations

import ctypes as C
import os
from pathlib import Path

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


def _runtime_dir() -> Path:
    """The FMU runtime's C folder (``cosim.fmu``'s ``runtime/``): the kernel includes its
    ``linalg.h`` (one eigen-decomposition for both)."""
    import importlib.util

    spec = importlib.util.find_spec("cosim.fmu")
    return Path(next(iter(spec.submodule_search_locations))) / "runtime"


HASH_SIZE = 4096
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
_d, _i, _cd = C.c_double, C.c_int, C.c_double  # complex arrays are passed as double*


class Modal(C.Structure):
    """Mirror of ``Modal`` in the C file (pointers as addresses: set from ``ndarray.ctypes.data``)."""

    _fields_ = [
        ("m", _i),
        ("nr", _i),
        ("ni", _i),
        ("nh", _i),
        ("ng", _i),
        ("has_held", _i),
        ("r", C.c_void_p),
        ("integ", C.c_void_p),
        ("held", C.c_void_p),
        ("lam", C.c_void_p),
        ("V", C.c_void_p),
        ("Vinv", C.c_void_p),
        ("gV", C.c_void_p),
        ("T", C.c_void_p),
        ("inv_lam", C.c_void_p),
        ("inv_pair", C.c_void_p),
        ("m_integ", C.c_void_p),
        ("zr", C.c_void_p),
        ("g_held", C.c_void_p),
        ("lam_zero", C.c_void_p),
        ("pair_zero", C.c_void_p),
        ("gY", C.c_void_p),
        ("Q2", C.c_void_p),
        ("used", C.c_long),
    ]


class Check(C.Structure):
    """Mirror of ``Check`` in the C file."""

    _fields_ = [("C", _p(_d)), ("c0", _p(_d)), ("d_on", _p(_i)), ("index", _i)]


class Ctx(C.Structure):
    """Mirror of ``Ctx`` in the C file."""

    _fields_ = [
        ("n", _i),
        ("nd", _i),
        ("ne", _i),
        ("nz", _i),
        ("ngb", _i),
        ("sidx", _i),
        ("nf", _i),
        ("T", _d),
        ("t0", _d),
        ("t1", _d),
        ("pile_window", _d),
        ("i_hyst", _d),
        ("i_unit", _d),
        ("pile_limit", _i),
        ("gate_of_branch", _p(_i)),
        ("on_p", _p(_d)),
        ("off_p", _p(_d)),
        ("on_m", _p(_d)),
        ("off_m", _p(_d)),
        ("fractions", _p(_d)),
        ("t", _d),
        ("k_period", C.c_long),
        ("in_period", _i),
        ("icut", _i),
        ("ncuts", _i),
        ("cuts", _d * 80),
        ("X", _p(_d)),
        ("E", _p(_d)),
        ("E_start", _p(_d)),
        ("iX_sum", _p(_d)),
        ("iz_sum", _p(_d)),
        ("dbits", _i),
        ("direction", _i),
        ("gate_dir", _i),
        ("pile_t", _d),
        ("pile_n", _i),
        ("flips", _i),
        ("check_keys", C.c_uint64 * HASH_SIZE),
        ("checks", C.c_void_p * HASH_SIZE),
        ("modal_keys", C.c_uint64 * HASH_SIZE),
        ("modals", C.c_void_p * HASH_SIZE),
        ("req_gbits", _i),
        ("req_dbits", _i),
        ("req_dir", _i),
        ("rows_n", C.c_long),
        ("rows_cap", C.c_long),
        ("rows_t", _p(_d)),
        ("rows_X", _p(_d)),
        ("rows_cfg", _p(_i)),
        ("ev_n", C.c_long),
        ("ev_cap", C.c_long),
        ("ev_t", _p(_d)),
        ("ev_code", _p(_i)),
        ("cyc_n", C.c_long),
        ("cyc_cap", C.c_long),
        ("cyc_t", _p(_d)),
        ("cyc_X", _p(_d)),
        ("cyc_z", _p(_d)),
        ("cyc_E", _p(_d)),
        ("segments", C.c_long),
        ("about", _p(_d)),
        ("drift_scale", _p(_d)),
        ("drift_tol", _d),
        ("n_drift", _i),
        ("drift_index", _p(_i)),
        ("t_lin", _d),
        ("h_min", _d),
        ("t_check", _d),
        ("h_check", _d),
        ("out_mode", _i),
        ("out_t0", _d),
        ("out_dt", _d),
        ("out_t", _p(_d)),
        ("out_n", C.c_long),
        ("out_j", C.c_long),
        ("last_row_t", _d),
        ("last_cfg", _i),
        ("rows_need", C.c_long),
        ("psi_series", _p(_d)),
        ("psi_order", _i),
        ("series_limit", _d),
    ]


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
    without the FMU runtime's ``linalg.h``, or if the build fails)."""
    global _LIB
    if _LIB is not False:
        return _LIB  # type: ignore[return-value]
    _LIB = None
    if os.environ.get("COSIM_NO_KERNEL"):
        return None
    from cosim.codegen import BuildError, build_shared_library

    try:
        include = _runtime_dir()
        target = build_shared_library(
            SOURCE.read_bytes(), "exact_kernel", flags=CFLAGS, include=(include,)
        )
    except (BuildError, OSError, AttributeError, TypeError, StopIteration):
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
