"""Fixtures shared by the FMU tests (the gcc skip is the ``requires_gcc`` marker that
``tests/conftest.py`` puts on every test of this folder).

Every FMU is built once per test run by `fmu_builds`, whichever module (and whichever
xdist worker) asks for it first; the in-process reference runs of the test rig are
cached per process by `rig_switched_run`.
"""

from __future__ import annotations

import fcntl
import hashlib
import os
import threading
from collections.abc import Iterable
from concurrent.futures import ThreadPoolExecutor
from functools import cache
from pathlib import Path

import cosim.models.paper as paper
import numpy as np
import pytest
from cosim.fmu import SwitchedModelSpec, build_fmu, export
from fmpy import extract, read_model_description
from fmpy.simulation import instantiate_fmu

from cosim.simulation import simulate

#: A system build: (name in `cosim.models.paper.SYSTEMS`, f_pwm [Hz] or None for the
#: factory's default, PWM overrides as sorted items, fidelity, FMI version, kind).
SystemKey = tuple[str, float | None, tuple, str, str, str]


class FmuBuilds:
    """FMUs built on first request and kept for the whole run, keyed by what they are
    built from.

    The FMUs live in one folder that the xdist workers of a run share: a file lock per
    FMU lets the first worker build it and the others wait for it and reuse it. Within
    a process it is thread-safe, so that `many` can run two compilers at a time.

    Parameters
    ----------
    shared : Path
        The folder of the built FMUs.
    local : Path
        This process's folder, where FMUs are extracted.
    """

    def __init__(self, shared: Path, local: Path) -> None:
        self.shared = shared
        self.local = local
        self.built: dict[tuple, Path] = {}
        self._lock = threading.Lock()
        self._key_locks: dict[tuple, threading.Lock] = {}

    def _get(self, key: tuple, make) -> Path:
        with self._lock:
            if key in self.built:
                return self.built[key]
            lock = self._key_locks.setdefault(key, threading.Lock())
        with lock:  # a second request for the same key waits for the first build
            if key not in self.built:
                path = self._build_once(key, make)
                with self._lock:
                    self.built[key] = path
        return self.built[key]

    def _build_once(self, key: tuple, make) -> Path:
        """The FMU of ``key`` in the shared folder, built by ``make(path)`` unless another
        process built it before."""
        digest = hashlib.sha256(repr(key).encode()).hexdigest()[:16]
        path = self.shared / f"{key[0]}_{digest}.fmu"
        with open(self.shared / f"{path.stem}.lock", "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
            if not path.exists():
                # Built aside and renamed: a failed build leaves no half-written FMU.
                partial = self.shared / f"{path.stem}.partial.fmu"
                make(partial)
                os.replace(partial, path)
        return path

    @staticmethod
    def key(
        name: str,
        *,
        fidelity: str = "switched",
        fmi: str = "2",
        kind: str = "system",
        f_pwm: float | None = None,
        **pwm: object,
    ) -> SystemKey:
        """The key of one system build (arguments as `system`)."""
        return (name, f_pwm, tuple(sorted(pwm.items())), fidelity, str(fmi)[0], kind)

    def system(self, name: str, **options: object) -> Path:
        """The FMU of a paper system (`cosim.fmu.export`).

        Parameters
        ----------
        name : str
            A system of `cosim.models.paper.SYSTEMS`.
        **options
            ``fidelity``, ``fmi``, ``kind`` as `cosim.fmu.export`; ``f_pwm`` [Hz] for
            the system factory; any other keyword is a PWM setting (`System.with_pwm`).
        """
        key = self.key(name, **options)
        return self._get(key, lambda path: self._export(key, path))

    @staticmethod
    def _export(key: SystemKey, path: Path) -> Path:
        name, f_pwm, pwm, fidelity, fmi, kind = key
        factory = paper.SYSTEMS[name]
        system = factory() if f_pwm is None else factory(f_pwm=f_pwm)
        if pwm:
            system = system.with_pwm(**dict(pwm))
        return export(system, path, fidelity=fidelity, fmi=fmi, kind=kind)

    def many(self, requests: Iterable[dict]) -> list[Path]:
        """`system` for each dict of arguments, two builds at a time (gcc runs outside
        the GIL)."""
        with ThreadPoolExecutor(max_workers=2) as pool:
            return list(pool.map(lambda r: self.system(**r), requests))

    def unzipped(self, path: Path) -> Path:
        """The FMU ``path`` extracted in this process's folder (once)."""
        folder = self.local / f"{path.stem}_unzipped"
        if not folder.is_dir():
            extract(path, folder)
        return folder

    def spec(
        self, spec: SwitchedModelSpec, fmi_version: str = "2.0", interface: str = "both"
    ) -> Path:
        """The FMU of a hand-made switched model (`cosim.fmu.build_fmu`)."""
        key = (spec.name, repr(spec), fmi_version, interface)
        return self._get(
            key,
            lambda path: build_fmu(spec, path, fmi_version=fmi_version, interface=interface),
        )


@pytest.fixture(scope="session")
def fmu_builds(tmp_path_factory: pytest.TempPathFactory) -> FmuBuilds:
    """The run's FMUs: ``fmu_builds.system("test_rig", f_pwm=20e3, fmi="3")``,
    ``fmu_builds.spec(spec, "3.0")``."""
    base = tmp_path_factory.getbasetemp()
    # Under xdist every worker has its own base folder; their parent is the run's.
    shared = (base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base) / "fmus"
    shared.mkdir(exist_ok=True)
    return FmuBuilds(shared, tmp_path_factory.mktemp("unzipped"))


@pytest.fixture(scope="session")
def rig_switched_run():
    """``rig_switched_run(span, f_pwm, u=0.3, speed=18.0)``: the in-process switched test
    rig at PWM frequency ``f_pwm`` [Hz] and command ``u`` from shaft speed ``speed``
    [rad/s] over (0, span) [s], computed once per set of arguments."""

    @cache
    def run(span: float, f_pwm: float, u: float = 0.3, speed: float = 18.0):
        return simulate(
            paper.test_rig(f_pwm=f_pwm),
            u=u,
            t_span=(0.0, span),
            fidelity="switched",
            initial_state={"shaft.speed": speed},
        )

    return run


def _cycle_means(result: np.ndarray, name: str, period: float, n: int) -> np.ndarray:
    """Per-PWM-period means of a finely sampled output [its unit] (trapezoid) over the
    first ``n`` periods of length ``period`` [s]."""
    t = result["time"]
    out = []
    for k in range(n):
        sel = (t >= k * period - 1e-12) & (t <= (k + 1) * period + 1e-12)
        out.append(np.trapezoid(result[name][sel], t[sel]) / period)
    return np.array(out)


@pytest.fixture(scope="session")
def cycle_means():
    """``cycle_means(result, name, period, n)``: per-period means of an fmpy result."""
    return _cycle_means


@pytest.fixture(scope="module")
def build_dir(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory):
    """A folder for what one test module extracts or builds for itself."""
    return tmp_path_factory.mktemp(request.module.__name__.rsplit(".", 1)[-1])


#: fmpy's logger proxy keeps the last logger in a C global: the callbacks of every
#: instance stay alive for later instances of this process that log through it.
_CALLBACKS: list = []


class Session:
    """One FMU instance (FMI 2.0 or 3.0, ME or CS) driven by hand through fmpy, with its
    log; a context manager that frees the instance.

    Parameters
    ----------
    path : Path
        The FMU.
    folder : Path
        Where the FMU is extracted.
    kind : {"CoSimulation", "ModelExchange"}
        The interface to instantiate.
    **flags
        Further arguments of `fmpy.simulation.instantiate_fmu` (FMI 3.0 Event Mode:
        ``event_mode_used``, ``early_return_allowed``).
    """

    def __init__(self, path: Path, folder: Path, kind: str = "CoSimulation", **flags) -> None:
        self.md = read_model_description(path)
        self.v3 = self.md.fmiVersion.startswith("3")
        self.kind = kind
        self.log: list[str] = []
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.fmu = instantiate_fmu(
            str(folder), self.md, fmi_type=kind, logger=self._logger, **flags
        )
        _CALLBACKS.append(getattr(self.fmu, "callbacks", None))
        self.time = 0.0

    def __enter__(self) -> Session:
        return self

    def __exit__(self, *exc: object) -> None:
        self.free()

    def _logger(self, *args: object) -> None:
        message = args[-1]
        self.log.append(message.decode() if isinstance(message, bytes) else str(message))

    def set(self, **values: float) -> None:
        refs = [self.vr[n] for n in values]
        if self.v3:
            self.fmu.setFloat64(refs, list(values.values()))
        else:
            self.fmu.setReal(refs, list(values.values()))

    def get(self, *names: str) -> list[float]:
        refs = [self.vr[n] for n in names]
        return list(self.fmu.getFloat64(refs) if self.v3 else self.fmu.getReal(refs))

    def initialize(self, tolerance: float | None = None) -> None:
        if self.v3:
            self.fmu.enterInitializationMode(tolerance=tolerance, startTime=0.0)
        else:
            self.fmu.setupExperiment(tolerance=tolerance, startTime=0.0)
            self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()
        self.time = 0.0

    def step(self, h: float) -> None:
        """One Co-Simulation step of ``h`` [s] from the session's time."""
        self.fmu.doStep(currentCommunicationPoint=self.time, communicationStepSize=h)
        self.time += h

    def free(self) -> None:
        self.fmu.freeInstance()

    def logged(self, text: str) -> bool:
        return any(text in m for m in self.log)


@pytest.fixture(scope="session")
def fmu_session(fmu_builds: FmuBuilds):
    """``fmu_session(path, kind="CoSimulation", **flags)``: a `Session` on an FMU of
    `fmu_builds`."""

    def open_session(path: Path, kind: str = "CoSimulation", **flags) -> Session:
        return Session(path, fmu_builds.unzipped(path), kind, **flags)

    return open_session


def _libcosim_run(
    path: Path, step: float, span: float, start: dict[str, float], names: list[str]
) -> dict[str, float]:
    """Last values of ``names`` after libcosim (libcosimpy) steps the FMI 2.0 CS FMU
    ``path`` at ``step`` [s] up to ``span`` [s] from the ``start`` values."""
    execution_module = pytest.importorskip("libcosimpy.CosimExecution")
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    vr = {v.name: v.valueReference for v in read_model_description(path).modelVariables}
    ns = 1_000_000_000
    execution = execution_module.CosimExecution.from_step_size(step_size=round(step * ns))
    slave = execution.add_local_slave(CosimLocalSlave(fmu_path=str(path), instance_name="fmu"))
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    for name, value in start.items():
        assert execution.real_initial_value(slave, vr[name], value)
    assert execution.simulate_until(target_time=round(span * ns))
    values = observer.last_real_values(slave, [vr[n] for n in names])
    return dict(zip(names, values, strict=True))


def _ecos_run(
    path: Path, step: float, span: float, start: dict[str, float], names: list[str]
) -> dict[str, float]:
    """As `_libcosim_run`, with ecos (ecospy) stepping the FMI 3.0 CS FMU ``path``."""
    try:
        from ecospy import EcosSimulation, EcosSimulationStructure
    except (ImportError, OSError) as exc:  # libtbb12 missing
        pytest.skip(f"ecospy unavailable: {exc}")
    structure = EcosSimulationStructure()
    structure.add_model("fmu", str(path))
    structure.add_parameter_set("start", {f"fmu::{n}": v for n, v in start.items()})
    with EcosSimulation(structure=structure, step_size=step) as sim:
        sim.init(parameter_set="start")
        # ecos accumulates its time by addition and stops one step early if the sum
        # overshoots the target by rounding: aim half a step beyond.
        sim.step_until(span + 0.5 * step)
        assert sim.get_time() == pytest.approx(span, abs=1e-12)
        return {n: sim.get_real(f"fmu::{n}") for n in names}


@pytest.fixture(scope="session")
def libcosim_run():
    """``libcosim_run(path, step, span, start, names)``: last values after libcosim steps
    an FMI 2.0 CS FMU (skipped without libcosimpy)."""
    return _libcosim_run


@pytest.fixture(scope="session")
def ecos_run():
    """``ecos_run(path, step, span, start, names)``: last values after ecos steps an
    FMI 3.0 CS FMU (skipped without ecospy)."""
    return _ecos_run
