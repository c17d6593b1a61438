"""Assemble and compile an FMU from a `SwitchedModelSpec`.

The FMU holds ``modelDescription.xml``, the binary ``binaries/linux64/<id>.so`` (FMI 2.0)
or ``binaries/x86_64-linux/<id>.so`` (FMI 3.0) and ``sources/`` with everything needed
to rebuild that binary: the runtime (``fmu/runtime``), the generated model file, the FMI
headers of the chosen version (copied at build time from the installed fmpy package,
never vendored in this repository) and, for FMI 3.0, ``buildDescription.xml``. The
binary is compiled with ``gcc -O2 -fPIC -shared`` and depends on libc and libm only.
"""

from __future__ import annotations

import os
import platform
import shutil
import subprocess
import tempfile
import zipfile
from collections.abc import Sequence
from pathlib import Path

from cosim.codegen import c_compiler, cached_build
from cosim.native import NATIVE_DIR

from .generate import generate_model_c
from .model_description import FmiVersion, build_description_xml, model_description_xml
from .spec import Interface, SwitchedModelSpec

__all__ = [
    "FmuBuildError",
    "build_generated_fmu",
    "RUNTIME_DIR",
    "runtime_file",
    "build_fmu",
    "compile_binary",
    "fmi_headers_dir",
    "platform_folder",
]

#: The model-independent C runtime.
RUNTIME_DIR = Path(__file__).resolve().parent / "runtime"


def runtime_file(name: str) -> Path:
    """Where a C file of an FMU's ``sources/`` comes from: the native core
    (`cosim.native`, shared with the in-process kernel) if it is there, else ``runtime/``."""
    native = NATIVE_DIR / name
    return native if native.is_file() else RUNTIME_DIR / name


_RUNTIME_SOURCES = (
    "instance.c",
    "variables.c",
    "model_exchange.c",
    "cosimulation.c",
    "fmu_state.c",
    "derivatives.c",
    "solver.c",
    "timing.c",
    "exact.c",
)
_RUNTIME_HEADERS = (
    "model.h",
    "instance.h",
    "instance_internal.h",
    "solver.h",
    "exact.h",
    "linalg.h",
    "modal.h",
    "segment.h",
    "event.h",
    "pwm.h",
    "fmi_layer.h",
)
_FMI_HEADERS = {
    "2.0": ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h"),
    "3.0": ("fmi3Functions.h", "fmi3FunctionTypes.h", "fmi3PlatformTypes.h"),
}
_FMI_LAYER = {"2.0": "fmi2Functions.c", "3.0": "fmi3Functions.c"}
_MODEL_FILE = "model.c"


class FmuBuildError(RuntimeError):
    """Compiling or assembling the FMU failed (the message carries the compiler output)."""


def fmi_headers_dir(fmi_version: FmiVersion = "2.0") -> Path:
    """Folder of the installed fmpy package holding the FMI headers of ``fmi_version``.

    Raises
    ------
    FmuBuildError
        If fmpy or its headers cannot be found.
    """
    try:
        import fmpy
    except ImportError as exc:  # pragma: no cover - fmpy is a dependency
        raise FmuBuildError("fmpy is not installed: its FMI headers are needed") from exc
    package = Path(fmpy.__file__).resolve().parent
    wanted = _FMI_HEADERS[fmi_version]
    preferred = package / "c-code"
    candidates = [preferred] if preferred.is_dir() else []
    candidates += sorted({p.parent for p in package.rglob(wanted[0])})
    for folder in candidates:
        if all((folder / name).is_file() for name in wanted):
            return folder
    raise FmuBuildError(f"FMI {fmi_version} headers {wanted} not found under {package}")


def platform_folder(fmi_version: FmiVersion) -> str:
    """Name of the ``binaries/`` sub-folder for this machine.

    Raises
    ------
    FmuBuildError
        On platforms other than 64-bit Linux.
    """
    machine = platform.machine().lower()
    if not platform.system() == "Linux" or machine not in ("x86_64", "amd64", "aarch64"):
        raise FmuBuildError(
            f"building FMUs is supported on 64-bit Linux only, not {platform.system()} {machine}"
        )
    if fmi_version == "2.0":
        if machine == "aarch64":
            raise FmuBuildError("FMI 2.0 defines no binaries folder for aarch64 Linux")
        return "linux64"
    return "aarch64-linux" if machine == "aarch64" else "x86_64-linux"


def compile_binary(
    sources: Path,
    output: Path,
    *,
    cc: str | None = None,
    extra_flags: Sequence[str] = (),
    reuse_objects: bool = False,
) -> Path:
    """Compile every ``*.c`` of ``sources`` into the shared library ``output``.

    Parameters
    ----------
    sources : Path
        Folder with the C files and headers (an FMU's ``sources/``).
    output : Path
        The ``.so`` to write (parent folders are created).
    cc : str, optional
        C compiler; by default ``$CC``, else ``gcc`` (`cosim.codegen.c_compiler`).
    extra_flags : sequence of str
        Further compiler flags.
    reuse_objects : bool
        Compile file by file and reuse the object of a C file compiled before with the same
        compiler, flags, text and headers (kept in the cache of `cosim.codegen`).

    Returns
    -------
    Path
        ``output``.

    Raises
    ------
    FmuBuildError
        If the compiler is missing or fails.
    """
    sources = Path(sources)
    output = Path(output)
    files = sorted(str(p) for p in sources.glob("*.c"))
    if not files:
        raise FmuBuildError(f"no C files in {sources}")
    cc = cc or c_compiler() or "gcc"
    if shutil.which(cc) is None:
        raise FmuBuildError(f"C compiler {cc!r} not found")
    output.parent.mkdir(parents=True, exist_ok=True)
    flags = ["-std=c99", "-O2", "-fPIC", "-fvisibility=hidden", "-Wall", f"-I{sources}"]
    flags += list(extra_flags)
    if reuse_objects:
        headers = [p.read_bytes() for p in sorted(sources.glob("*.h"))]
        setting = "\0".join([cc, *flags[:-1], *extra_flags]).encode()
        objects = []
        for file in files:

            def compile_to(obj: Path, file: str = file) -> None:
                _run([cc, *flags, "-c", "-o", str(obj), file], output.name)

            key = [setting, *headers, Path(file).read_bytes()]
            objects.append(str(cached_build("fmu-object", ".o", key, compile_to)))
        _run([cc, "-shared", "-Wl,-z,defs", "-o", str(output), *objects, "-lm"], output.name)
        return output
    _run([cc, *flags, "-shared", "-Wl,-z,defs", "-o", str(output), *files, "-lm"], output.name)
    return output


def _run(command: list[str], what: str) -> None:
    result = subprocess.run(command, capture_output=True, text=True, check=False)
    if result.returncode != 0:
        raise FmuBuildError(
            f"compiling {what} failed ({' '.join(command)}):\n{result.stderr.strip()}"
        )


def build_fmu(
    model: SwitchedModelSpec,
    path: str | os.PathLike[str],
    *,
    fmi_version: FmiVersion = "2.0",
    interface: Interface = "both",
    cc: str | None = None,
) -> Path:
    """Build the FMU of ``model``.

    Parameters
    ----------
    model : SwitchedModelSpec
        The switched model.
    path : path-like
        The ``.fmu`` file to write, or an existing folder (the file is then
        ``<folder>/<model.name>.fmu``).
    fmi_version : {"2.0", "3.0"}
        FMI version.
    interface : {"me", "cs", "both"}
        Model Exchange, Co-Simulation or both (one binary).
    cc : str, optional
        C compiler; by default ``$CC``, else ``gcc`` (`cosim.codegen.c_compiler`).

    Returns
    -------
    Path
        The written FMU.

    Raises
    ------
    ValueError
        On an unknown version or interface.
    FmuBuildError
        If compiling fails.
    """
    _check_options(fmi_version, interface)
    generated = generate_model_c(model, interface=interface)
    return _assemble(
        model.name,
        model,
        generated,
        path,
        fmi_version,
        interface,
        ("spec_model.h",),
        cc,
        reuse_objects=False,
    )


def build_generated_fmu(
    model,
    path: str | os.PathLike[str],
    *,
    fmi_version: FmiVersion = "2.0",
    interface: Interface = "both",
    headers: Sequence[str] = (),
    cc: str | None = None,
) -> Path:
    """Build an FMU from an already generated model file (see `cosim.fmu.export`).

    Parameters
    ----------
    model : cosim.fmu.export.ExportedModel
        Name, C code, token, variables and description of the model.
    path, fmi_version, interface, cc
        As for `build_fmu`.
    headers : sequence of str
        Further headers of ``runtime/`` the model file includes.

    Returns
    -------
    Path
        The written FMU.
    """
    _check_options(fmi_version, interface)
    return _assemble(
        model.name,
        model.description_spec,
        model.generated,
        path,
        fmi_version,
        interface,
        headers,
        cc,
        reuse_objects=True,
    )


def _check_options(fmi_version: str, interface: str) -> None:
    if fmi_version not in ("2.0", "3.0"):
        raise ValueError(f"fmi_version = {fmi_version!r}; accepted: '2.0', '3.0'")
    if interface not in ("me", "cs", "both"):
        raise ValueError(f"interface = {interface!r}; accepted: 'me', 'cs', 'both'")


def _assemble(
    name: str,
    description_spec,
    generated,
    path: str | os.PathLike[str],
    fmi_version: FmiVersion,
    interface: Interface,
    headers: Sequence[str],
    cc: str | None,
    *,
    reuse_objects: bool,
) -> Path:
    """Write the FMU of one generated model: sources, descriptions, binary, zip."""
    target = Path(path)
    if target.is_dir():
        target = target / f"{name}.fmu"
    source_files = [_FMI_LAYER[fmi_version], *_RUNTIME_SOURCES, _MODEL_FILE]
    with tempfile.TemporaryDirectory(prefix="cosim-fmu-") as tmp:
        root = Path(tmp) / "fmu"
        sources = root / "sources"
        sources.mkdir(parents=True)
        for file in (*_RUNTIME_HEADERS, *headers, *_RUNTIME_SOURCES, _FMI_LAYER[fmi_version]):
            shutil.copy2(runtime_file(file), sources / file)
        fmi_headers = fmi_headers_dir(fmi_version)
        for file in _FMI_HEADERS[fmi_version]:
            shutil.copy2(fmi_headers / file, sources / file)
        (sources / _MODEL_FILE).write_text(generated.code, encoding="utf-8")
        if fmi_version == "3.0":
            (sources / "buildDescription.xml").write_text(
                build_description_xml(name, source_files), encoding="utf-8"
            )
        (root / "modelDescription.xml").write_text(
            model_description_xml(
                description_spec,
                generated,
                fmi_version=fmi_version,
                interface=interface,
                source_files=source_files if fmi_version == "2.0" else (),
            ),
            encoding="utf-8",
        )
        binary = root / "binaries" / platform_folder(fmi_version) / f"{name}.so"
        compile_binary(sources, binary, cc=cc, reuse_objects=reuse_objects)
        target.parent.mkdir(parents=True, exist_ok=True)
        partial = target.with_name(target.name + ".partial")
        with zipfile.ZipFile(partial, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            for file in sorted(p for p in root.rglob("*") if p.is_file()):
                zf.write(file, file.relative_to(root).as_posix())
        partial.replace(target)
    return target
