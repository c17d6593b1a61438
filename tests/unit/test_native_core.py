"""The native C core (cosim/native): each header stands alone, its numbers are the Python
engines', its PWM rule is cosim.control.PWM's, and no driver defines its functions again."""

from __future__ import annotations

import ctypes as C
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

from cosim.codegen import build_shared_library, c_compiler
from cosim.control import PWM
from cosim.engines import propagator
from cosim.engines.events import MAX_DIODE_FLIPS
from cosim.native import NATIVE_DIR

ROOT = Path(__file__).resolve().parents[2]
HEADERS = sorted(NATIVE_DIR.glob("*.h"))
#: The drivers: C that includes the native core and must not repeat it.
DRIVERS = [
    ROOT / "cosim/engines/kernel/exact_kernel.c",
    *sorted((ROOT / "fmu/runtime").glob("*.[ch]")),
]
needs_cc = pytest.mark.skipif(c_compiler() is None, reason="no C compiler")


@needs_cc
@pytest.mark.parametrize("header", HEADERS, ids=lambda p: p.name)
def test_each_header_compiles_alone_as_c99(header: Path, tmp_path: Path) -> None:
    src = tmp_path / "one.c"
    src.write_text(f'#define MAX_DIODE_FLIPS {MAX_DIODE_FLIPS}\n#include "{header.name}"\n')
    cmd = [c_compiler(), "-std=c99", "-Wall", "-Werror", "-fsyntax-only", f"-I{NATIVE_DIR}"]
    proc = subprocess.run([*cmd, str(src)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


def _define(name: str) -> float:
    text = (NATIVE_DIR / "segment.h").read_text()
    return float(re.search(rf"#define {name} (\S+)", text).group(1))


def test_psi_series_numbers_are_the_propagators() -> None:
    assert _define("PA_PSI_ORDER") == len(propagator.PSI_SERIES)
    assert _define("PA_SERIES_LIMIT") == propagator.SERIES_LIMIT


def test_no_driver_defines_a_native_function_again() -> None:
    defined = set()
    for header in HEADERS:
        defined |= set(
            re.findall(r"^static (?:inline )?[\w ]+?\*?(\w+)\(", header.read_text(), re.M)
        )
    assert {"pa_cexpm1", "pa_refine", "pa_advance", "pa_first_event", "pwm_gate"} <= defined
    # the generic names the drivers used for their own copies, and every native name
    names = defined | {"cexpm1", "refine", "guard_at", "guard_rate", "phi1_minus_h", "em1"}
    for driver in DRIVERS:
        # definitions start in the first column (calls are indented)
        own = set(re.findall(r"^[a-z][\w ]*?[ *](\w+)\([^;]*$", driver.read_text(), re.M))
        assert not own & names, (driver.name, own & names)


_PWM_C = r"""
#include "pwm.h"
void on_interval(double duty, double period, double steps, int centred, double dead,
                 double *out)
{
    pwm_on_interval(duty, period, steps, centred, dead, out, out + 1);
}
"""


@needs_cc
def test_pwm_on_interval_is_the_python_rule() -> None:
    lib = C.CDLL(str(build_shared_library(_PWM_C, "pwm_check", include=(NATIVE_DIR,))))
    f = lib.on_interval
    f.argtypes = [C.c_double, C.c_double, C.c_double, C.c_int, C.c_double, C.c_void_p]
    out = np.zeros(2)
    rng = np.random.default_rng(7)
    duties = np.concatenate([[0.0, 1.0, -0.1, 1.2, 0.5], rng.uniform(0, 1, 40)])
    for bits in (None, 3, 10):
        for alignment in ("edge", "center"):
            for dead in (0.0, 2e-6, 4e-5):
                pwm = PWM(2e4, resolution_bits=bits, alignment=alignment, dead_time=dead)
                steps = 0.0 if bits is None else float(2**bits - 1)
                for d in duties:
                    f(d, pwm.period, steps, alignment == "center", dead, out.ctypes.data)
                    assert tuple(out) == pytest.approx(pwm.on_interval(float(d)), abs=1e-18)
