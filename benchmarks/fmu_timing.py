"""`make bench`, FMU part: fmpy simulating the exported test rig, against the in-process engines.

The switched test rig at 20 kHz, u = 0.3, from 18 rad/s (the scenario of ``run.py``'s rig
case) is exported with `cosim.fmu.export` (FMI 2.0 ME+CS, FMI 3.0 ME+CS) and simulated
for 1 s by ``fmpy.simulate_fmu``: as Co-Simulation (the FMU's own integrator between
communication points) and as Model Exchange (fmpy's CVODE, which stops at every PWM edge).
The baseline is the in-process switched engine on the same scenario, measured in the same
run after a warm-up that compiles the system. The averaged and cycle FMUs (FMI 2.0 CS and
ME) are timed against the in-process averaged and cycle engines the same way (the cycle
FMU's tables are the in-process run's: the same system, built once, before timing).

Export (sympy code generation and gcc) is timed on its own and not counted in the
simulation time; FMUs are unpacked before timing, so a wall time is fmpy's loading,
instantiation and simulation. Agreement with the in-process run is shown by the mean
regenerated power over the run, ``E_rege(t_end) / t_end`` [W] (a cycle average over every
period, exact from the integrated energy rather than from samples of a switching signal),
and by the shaft speed at the end of the run.

Run alone::

    .venv/bin/python benchmarks/fmu_timing.py [--t-end S] [--f-pwm HZ] [--rtol TOL]
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
import zipfile
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from cosim.fmu import export
from cosim.models import paper
from fmpy import extract, read_model_description, simulate_fmu

from cosim.simulation import simulate

U = 0.3  # duty command [1], as run.py's rig case
SPEED0 = 18.0  # initial shaft speed [rad/s], as run.py's rig case
OUTPUT_INTERVAL = 1e-3  # fmpy output (and CS communication) interval [s]
# Rows of fmpy's result at PWM edges would only measure its recorder: sample the grid only.
RECORD_EVENTS = False

# Exported FMUs: label -> (fidelity, FMI version); all with both interfaces.
EXPORTS = {
    "switched FMI 2.0": ("switched", "2"),
    "switched FMI 3.0": ("switched", "3"),
    "averaged FMI 2.0": ("averaged", "2"),
    "cycle FMI 2.0": ("cycle", "2"),
}
# Timed runs: (FMU label, fmpy interface); each against the in-process engine of its fidelity.
RUNS = [
    ("switched FMI 2.0", "CoSimulation"),
    ("switched FMI 3.0", "CoSimulation"),
    ("switched FMI 2.0", "ModelExchange"),
    ("averaged FMI 2.0", "CoSimulation"),
    ("averaged FMI 2.0", "ModelExchange"),
    ("cycle FMI 2.0", "CoSimulation"),
    ("cycle FMI 2.0", "ModelExchange"),
]
AVERAGED_REPEATS = 3  # averaged runs take well under a second: best of three
# The switched CS runs and their in-process reference take about a second: best of three
# rounds, each timing all of them in turn (a shared machine's load spikes would otherwise
# decide the ratio); switched ME (fmpy's CVODE, a minute or more) runs once.
SWITCHED_CS_REPEATS = 3
TARGET_SWITCHED_CS = 0.5  # [s], switched CS over 1 s of the rig in fmpy
TARGET_CYCLE_ME = 0.1  # [s], cycle ME over 1 s of the rig in fmpy (issue 19)


@dataclass
class Built:
    """One exported FMU: where it is and what it cost."""

    label: str
    fidelity: str
    path: Path
    folder: Path  # unpacked, so that timing leaves out the unzip
    export_wall: float  # [s], code generation and gcc
    file_bytes: int  # the .fmu [B]
    binary_bytes: int  # the unpacked shared library (linux64 / x86_64-linux) [B]
    tolerance: float | None  # DefaultExperiment tolerance [1]


@dataclass
class Timed:
    """One fmpy run and its comparison with the in-process run of the same fidelity."""

    label: str
    interface: str
    tolerance: float | None
    wall: float  # [s]
    reference_wall: float  # [s], in-process engine, same scenario
    p_rege: float  # E_rege(t_end) / t_end [W]
    reference_p_rege: float  # [W]
    speed: float  # shaft speed at t_end [rad/s]
    reference_speed: float  # [rad/s]

    @property
    def ratio(self) -> float:
        """FMU wall time over in-process wall time [1]."""
        return self.wall / self.reference_wall

    @property
    def p_rege_error(self) -> float:
        """Relative difference of the mean regenerated power [1]."""
        return (self.p_rege - self.reference_p_rege) / abs(self.reference_p_rege)

    @property
    def speed_error(self) -> float:
        """Relative difference of the shaft speed at t_end [1]."""
        return (self.speed - self.reference_speed) / abs(self.reference_speed)


def build(system, folder: Path, labels) -> dict[str, Built]:
    """Export the FMUs of `EXPORTS` named in ``labels`` (two gcc builds at a time) and
    unpack them."""

    def one(label: str) -> Built:
        fidelity, version = EXPORTS[label]
        name = label.replace(" ", "_").replace(".", "")
        t0 = time.perf_counter()
        path = export(system, folder / f"{name}.fmu", fidelity=fidelity, fmi=version)
        wall = time.perf_counter() - t0
        with zipfile.ZipFile(path) as zf:
            binary = sum(
                info.file_size
                for info in zf.infolist()
                if info.filename.startswith("binaries/") and info.filename.endswith(".so")
            )
        experiment = read_model_description(path).defaultExperiment
        return Built(
            label=label,
            fidelity=fidelity,
            path=path,
            folder=Path(extract(path, folder / name)),
            export_wall=wall,
            file_bytes=path.stat().st_size,
            binary_bytes=binary,
            tolerance=float(experiment.tolerance) if experiment and experiment.tolerance else None,
        )

    # gcc runs outside the GIL.
    with ThreadPoolExecutor(max_workers=2) as pool:
        return {b.label: b for b in pool.map(one, labels)}


def in_process(system, fidelity: str, t_end: float, repeats: int = 1):
    """Best wall time [s] of the in-process engine over `t_end` [s], and its result."""
    kw = {"u": U, "fidelity": fidelity, "initial_state": {"shaft.speed": SPEED0}}
    simulate(system, t_span=(0.0, 20 * system.pwm.period), **kw)  # warm-up: compile, caches
    best, result = np.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = simulate(system, t_span=(0.0, t_end), **kw)
        best = min(best, time.perf_counter() - t0)
    return best, result


def run_fmu(built: Built, interface: str, t_end: float, rtol: float | None, repeats: int = 1):
    """Best wall time [s] of ``fmpy.simulate_fmu`` over `t_end` [s], and its result."""
    best, result = np.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = simulate_fmu(
            str(built.folder),
            fmi_type=interface,
            stop_time=t_end,
            output_interval=OUTPUT_INTERVAL,
            relative_tolerance=rtol,  # None: the FMU's DefaultExperiment tolerance
            start_values={"shaft.speed": SPEED0, "u": U},
            output=["q_dot", "E_rege"],
            record_events=RECORD_EVENTS,
        )
        best = min(best, time.perf_counter() - t0)
    return best, result


def interleaved(system, builds: dict[str, Built], t_end: float, rtol: float | None):
    """The in-process switched engine and every switched CS FMU, timed in turn for
    `SWITCHED_CS_REPEATS` rounds, so that a change of the machine's load meets all of
    them alike: (best wall time [s], result) of the engine, and of each FMU by label."""
    labels = [label for label, kind in RUNS if is_switched_cs(label, kind)]
    reference = (np.inf, None)
    fmus = {label: (np.inf, None) for label in labels}
    for _ in range(SWITCHED_CS_REPEATS):
        wall, result = in_process(system, "switched", t_end)
        reference = min(reference, (wall, result), key=lambda timed: timed[0])
        for label in labels:
            wall, result = run_fmu(builds[label], "CoSimulation", t_end, rtol)
            fmus[label] = min(fmus[label], (wall, result), key=lambda timed: timed[0])
    return reference, fmus


def is_switched_cs(label: str, interface: str) -> bool:
    """Whether a timed run is a switched FMU in Co-Simulation (the target's runs)."""
    return EXPORTS[label][0] == "switched" and interface == "CoSimulation"


def measure(
    t_end: float = 1.0,
    f_pwm: float = 20e3,
    rtol: float | None = None,
    fidelities: tuple[str, ...] = ("switched", "averaged", "cycle"),
) -> dict:
    """Export, time and compare; returns the figures (also printed by `report`).

    Parameters
    ----------
    t_end : float
        Simulated span of every timed run [s].
    f_pwm : float
        PWM frequency of the test rig [Hz].
    rtol : float, optional
        Relative tolerance handed to fmpy (CVODE in ME, the FMU's integrator in CS);
        default: each FMU's DefaultExperiment tolerance.
    fidelities : tuple of str
        The FMUs' fidelities to time (each against its in-process engine).

    Returns
    -------
    dict
        ``builds`` (list of `Built`), ``runs`` (list of `Timed`), ``reference`` (fidelity ->
        in-process wall time [s]) and ``wall`` (the whole measurement [s]).
    """
    start = time.perf_counter()
    system = paper.test_rig(f_pwm=f_pwm)
    folder = Path(tempfile.mkdtemp(prefix="cosim_fmu_bench_"))
    try:
        builds = build(system, folder, [k for k, v in EXPORTS.items() if v[0] in fidelities])
        references, cs_runs = {}, {}
        if "switched" in fidelities:
            references["switched"], cs_runs = interleaved(system, builds, t_end, rtol)
        for fidelity in ("averaged", "cycle"):
            if fidelity in fidelities:
                references[fidelity] = in_process(system, fidelity, t_end, repeats=AVERAGED_REPEATS)
        runs = []
        for label, interface in RUNS:
            if label not in builds:
                continue
            b = builds[label]
            ref_wall, ref = references[b.fidelity]
            if is_switched_cs(label, interface):
                wall, r = cs_runs[label]
            else:
                repeats = AVERAGED_REPEATS if b.fidelity != "switched" else 1
                wall, r = run_fmu(b, interface, t_end, rtol, repeats=repeats)
            runs.append(
                Timed(
                    label=label,
                    interface=interface,
                    tolerance=rtol if rtol is not None else b.tolerance,
                    wall=wall,
                    reference_wall=ref_wall,
                    p_rege=float(r["E_rege"][-1]) / t_end,
                    reference_p_rege=ref.ledger.E_rege / t_end,
                    speed=float(r["q_dot"][-1]),
                    reference_speed=float(ref["shaft.speed"][-1]),
                )
            )
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    return {
        "t_end": t_end,
        "f_pwm": f_pwm,
        "builds": list(builds.values()),
        "runs": runs,
        "reference": {fidelity: wall for fidelity, (wall, _) in references.items()},
        "wall": time.perf_counter() - start,
    }


def report(figures: dict) -> None:
    """Print the figures of `measure`."""
    t_end, f_pwm = figures["t_end"], figures["f_pwm"]
    print(f"\nFMUs of the test rig at {f_pwm / 1e3:g} kHz (cosim.fmu.export, ME+CS each)")
    print(f"{'FMU':18s} {'file':>8s} {'binary':>8s} {'export':>8s}")
    print(f"{'':18s} {'[kB]':>8s} {'[kB]':>8s} {'[s]':>8s}")
    for b in figures["builds"]:
        print(
            f"{b.label:18s} {b.file_bytes / 1e3:8.1f} {b.binary_bytes / 1e3:8.1f} "
            f"{b.export_wall:8.1f}"
        )
    print("  binary: the unpacked shared library; export: sympy + gcc, two at a time,")
    print("  not counted in the wall times below")
    print(
        f"\nfmpy {t_end:g} s of the rig, u = {U}, from {SPEED0:g} rad/s, output every "
        f"{OUTPUT_INTERVAL * 1e3:g} ms; in-process = same scenario, same run"
    )
    print(
        f"{'FMU':18s} {'fmpy':>6s} {'rtol':>6s} {'wall':>7s} {'in-proc':>7s} {'ratio':>6s} "
        f"{'P_rege FMU':>11s} {'in-proc':>11s} {'rel.diff':>9s} {'ω(t_end)':>9s}"
    )
    print(
        f"{'':18s} {'':6s} {'':6s} {'[s]':>7s} {'[s]':>7s} {'':6s} {'[W]':>11s} {'[W]':>11s} {'':9s} {'rel.diff':>9s}"
    )
    for r in figures["runs"]:
        kind = "CS" if r.interface == "CoSimulation" else "ME"
        rtol = f"{r.tolerance:.0e}" if r.tolerance is not None else "-"
        print(
            f"{r.label:18s} {kind:>6s} {rtol:>6s} {r.wall:7.2f} {r.reference_wall:7.2f} "
            f"{r.ratio:6.2f} {r.p_rege:11.6f} {r.reference_p_rege:11.6f} "
            f"{r.p_rege_error:9.1e} {r.speed_error:9.1e}"
        )
    print(
        "  ratio: FMU / in-process wall time; P_rege: E_rege(t_end)/t_end, the regenerated\n"
        "  power averaged over every PWM period; ω(t_end): shaft speed at the end;\n"
        "  ME: fmpy's CVODE, stopping at every PWM edge; switched CS: exact propagation\n"
        "  between events (no tolerance); target for switched CS over 1 s: wall <= "
        f"{TARGET_SWITCHED_CS:g} s,\n"
        "  P_rege rel.diff <= 1e-9; switched CS and in-process: best of "
        f"{SWITCHED_CS_REPEATS} rounds that time each in turn"
    )
    for r in figures["runs"]:
        if is_switched_cs(r.label, r.interface) and t_end == 1.0:
            met = r.wall <= TARGET_SWITCHED_CS and abs(r.p_rege_error) <= 1e-9
            print(
                f"  {r.label} CS: {r.wall:.2f} s ({r.ratio:.2f}x in-process), P_rege "
                f"rel.diff {r.p_rege_error:.1e}: target {'met' if met else 'NOT met'}"
            )
    for r in figures["runs"]:
        if r.label.startswith("cycle") and r.interface == "ModelExchange" and t_end == 1.0:
            met = r.wall <= TARGET_CYCLE_ME
            print(
                f"  {r.label} ME: {r.wall:.3f} s ({r.ratio:.2f}x the in-process cycle run), "
                f"P_rege rel.diff {r.p_rege_error:.1e}: target wall <= {TARGET_CYCLE_ME:g} s "
                f"{'met' if met else 'NOT met'}"
            )
    print(f"FMU benchmark wall time (exports included): {figures['wall']:.0f} s")


def main(argv: list[str] | None = None) -> dict | None:
    """Command line: measure and print; None (with a note) when gcc is missing."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--t-end", type=float, default=1.0, help="simulated span [s]")
    parser.add_argument("--f-pwm", type=float, default=20e3, help="PWM frequency [Hz]")
    parser.add_argument(
        "--rtol", type=float, default=None, help="fmpy tolerance (default: the FMU's own)"
    )
    parser.add_argument(
        "--fidelities",
        default="switched,averaged,cycle",
        help="comma-separated FMU fidelities to time (switched ME takes minutes)",
    )
    args = parser.parse_args(argv)
    fidelities = tuple(f.strip() for f in args.fidelities.split(","))
    if not set(fidelities) <= {"switched", "averaged", "cycle"}:
        parser.error(f"--fidelities = {args.fidelities}; accepted: switched, averaged, cycle")
    if not (args.t_end > 0 and np.isfinite(args.t_end)):
        parser.error(f"--t-end = {args.t_end} must be positive and finite [s]")
    if not (args.f_pwm > 0 and np.isfinite(args.f_pwm)):
        parser.error(f"--f-pwm = {args.f_pwm} must be positive and finite [Hz]")
    if args.rtol is not None and not (0 < args.rtol < 1):
        parser.error(f"--rtol = {args.rtol} must be in (0, 1)")
    if shutil.which("gcc") is None:
        print("FMU timing skipped: gcc is needed to build the FMUs", file=sys.stderr)
        return None
    figures = measure(t_end=args.t_end, f_pwm=args.f_pwm, rtol=args.rtol, fidelities=fidelities)
    report(figures)
    return figures


if __name__ == "__main__":
    main()
