"""The native C core: one home for the piecewise-affine numerics in C.

The headers of this folder (package data) are included by the in-process kernel
(`cosim.engines.kernel`) and copied into every exported FMU's ``sources/`` by
`cosim.fmu.build` (an FMU rebuilds from its sources with libc and libm only).
`cosim.engines.kernel.layout` describes the structures Python shares with the kernel.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["NATIVE_DIR"]

#: The folder of the native headers.
NATIVE_DIR = Path(__file__).resolve().parent
