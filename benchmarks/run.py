"""`make bench`: every speed target of the engine core, measured in this one run.

Throughput is PWM periods simulated per wall-clock second, after a warm-up run that
compiles the system and fills the configuration caches. Baselines measured in the same
run (machines are noisy): the general ``solve_ivp`` propagator of the switched engine,
and the averaged engine on the same scenario.

Then, each figure printed beside its target: ``switched`` (share of a run outside the
compiled loop, the MACCEPA-VD reach, cost growth, against ngspice, compilations of a
sweep), ``averaged`` (averaged against switched, the whole ``cosim rig`` command),
``cycle`` (its table from nothing, the rig and MACCEPA-VD against switched) and
``fmu_timing``: the exported test rig FMUs simulated by fmpy for 1 s (CS and ME,
switched and averaged) against the in-process engines, with the FMU sizes (about a
minute, most of it fmpy's CVODE on the switched ME FMU; ``--no-fmu`` leaves it out).
"""

from __future__ import annotations

import argparse
import time

import averaged as averaged_bench  # benchmarks/averaged.py, beside this script
import cycle as cycle_bench  # benchmarks/cycle.py, beside this script
import fmu_timing  # benchmarks/fmu_timing.py, beside this script
import switched as switched_bench  # benchmarks/switched.py, beside this script
from cosim.models import paper

from cosim.simulation import simulate

TARGET_RIG = 10_000  # periods/s, the test rig at 20 kHz


def measure(system, *, fidelity, periods, method="auto", **kw):
    """Periods per second, wall time [s] and the result of one run."""
    t_end = periods * system.pwm.period
    t0 = time.perf_counter()
    r = simulate(system, t_span=(0.0, t_end), fidelity=fidelity, method=method, **kw)
    wall = time.perf_counter() - t0
    return periods / wall, wall, r


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--no-fmu", action="store_true", help="leave out the FMU timings")
    parser.add_argument(
        "--fmu-t-end", type=float, default=1.0, help="simulated span of the FMU timings [s]"
    )
    args = parser.parse_args(argv)
    rig = paper.test_rig().with_parameters({"pwm.frequency": 20e3})
    pend = paper.pendulum_ideal_via(f_pwm=20e3)
    cases = [
        ("test_rig 20 kHz u=0.3", rig, 4000, {"u": 0.3, "initial_state": {"shaft.speed": 18.0}}),
        ("pendulum 20 kHz u=0.3", pend, 4000, {"u": 0.3, "inputs": {"u1": 1.047, "u2": 0.5}}),
        # The MACCEPA-VD's 2 s reach is timed by switched.py below.
    ]
    rows = []
    for name, system, periods, kw in cases:
        measure(system, fidelity="switched", periods=20, **kw)  # warm-up: compile, caches
        sw_rate, sw_wall, r = measure(system, fidelity="switched", periods=periods, **kw)
        base_n = min(periods, 100)
        ivp_rate, _, _ = measure(
            system, fidelity="switched", periods=base_n, method="solve_ivp", **kw
        )
        av_rate, _, _ = measure(system, fidelity="averaged", periods=periods, **kw)
        ev = r.stats.get("events", 0) / periods
        rows.append((name, r.stats["method"], sw_rate, ivp_rate, av_rate, ev, sw_wall))
    print(
        f"{'scenario':26s} {'method':10s} {'switched':>10s} {'solve_ivp':>10s} "
        f"{'speed-up':>9s} {'averaged':>10s} {'avg/sw':>7s} {'events/T':>9s}"
    )
    print(f"{'':26s} {'':10s} {'[periods/s]':>10s} {'[periods/s]':>10s}")
    for name, method, sw, ivp, av, ev, _ in rows:
        print(
            f"{name:26s} {method[:10]:10s} {sw:10.0f} {ivp:10.1f} {sw / ivp:9.1f} "
            f"{av:10.0f} {av / sw:7.1f} {ev:9.2f}"
        )
    rig_rate = rows[0][2]
    print(
        f"test rig at 20 kHz: {rig_rate:.0f} periods/s (target >= {TARGET_RIG}); 1 s at "
        f"20 kHz takes {20_000 / rig_rate:.2f} s"
    )
    print()
    switched_bench.main([])
    print()
    print(
        "\n".join(
            averaged_bench.report(
                averaged_bench.averaged_vs_switched(), averaged_bench.rig_wall_time()
            )
        )
    )
    print()
    cycle_bench.main()
    print()
    if not args.no_fmu:
        fmu_timing.main(["--t-end", str(args.fmu_t_end), "--f-pwm", "20000"])


if __name__ == "__main__":
    main()
