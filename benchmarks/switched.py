"""Switched engine figures, each printed beside its target, measured in one run.

- share of a 1 s, 20 kHz test rig run spent outside the compiled loop (and in result
  assembly alone);
- the MACCEPA-VD's 2 s reach at 20 kHz (wall time);
- cost growth from 0.25 s to 2 s simulated (log-log exponent of wall time, and of the
  CPU time of the thread that runs the engine);
- the switched engine against ngspice on the test rig at 20 kHz, both over the same
  span in this run (ngspice per simulated second against the engine's);
- a sweep over f_pwm and R_l: symbolic compilations counted.

Run it alone (``python benchmarks/switched.py``) or through ``benchmarks/run.py``.
Timings are noisy on a shared machine: the ratios are what carries over.
"""

from __future__ import annotations

import argparse
import shutil
import time

import numpy as np
from cosim.models import paper

from cosim.compiled import compile_count, compile_system
from cosim.simulation import simulate

TARGET_OUTSIDE_KERNEL = 0.10  # share of a rig run outside the compiled loop
TARGET_MACCEPA_WALL = 1.5  # s, MACCEPA-VD 2 s reach at 20 kHz
TARGET_EXPONENT = (0.9, 1.1)  # cost growth 0.25 s -> 2 s simulated
TARGET_SPICE_RATIO = 60.0  # switched engine faster than ngspice on the rig at 20 kHz
TARGET_FROM_REST = 100.0  # the same from rest at u = 0.3 and 0.8 (issue 20)

RIG_KW = {"u": 0.3}
MACCEPA_KW = {"u": 0.6, "inputs": {"u1": 0.785, "u2": 0.5}}


def _timed(system, t_end: float, **kw):
    t0 = time.perf_counter()
    r = simulate(system, t_span=(0.0, t_end), fidelity="switched", **kw)
    return time.perf_counter() - t0, r


def outside_kernel(t_end: float = 1.0) -> dict[str, float]:
    """Shares of a rig run at 20 kHz outside the compiled loop and in result assembly."""
    rig = paper.test_rig(f_pwm=20e3)
    _timed(rig, 0.01, **RIG_KW)  # warm-up: compile, caches
    wall, r = _timed(rig, t_end, **RIG_KW)
    s = r.stats
    return {
        "wall": wall,
        "outside": 1.0 - s["kernel_time"] / wall,
        "assembly": s["assembly_time"] / wall,
        "rows": s["rows"],
    }


def maccepa_reach(t_end: float = 2.0) -> dict[str, float]:
    """Wall and CPU time of the MACCEPA-VD reach at 20 kHz [s], ledger residual [J], relinearisations."""
    mac = paper.maccepa_vd(f_pwm=20e3)
    _timed(mac, 1e-3, **MACCEPA_KW)
    cpu = time.process_time()
    wall, r = _timed(mac, t_end, **MACCEPA_KW)
    return {
        "wall": wall,
        "cpu": time.process_time() - cpu,  # less sensitive than wall to a busy machine
        "linearisations": r.stats.get("linearisations", 0),
        "residual": r.ledger.residual,
        "E": r.ledger.E,
        "method": r.stats["method"],
    }


def cost_growth(system, spans=(0.25, 0.5, 1.0, 2.0), repeats: int = 5, **kw) -> dict[str, object]:
    """Log-log slope of run time against simulated span (best of ``repeats`` per span).

    Both the wall time and the CPU time of the thread that runs the engine
    (``cpu_exponent``): on a shared machine the wall time of one run swings with the
    other processes' load (exponents from 0.8 to 1.4 in consecutive calls on identical
    code at a load of 5 on 2 cores); the thread's CPU time leaves out the waits and idle
    library threads, and swings less (0.76 to 0.97 in the same calls).
    """
    _timed(system, 1e-3, **kw)
    walls, cpus = [], []
    for t in spans:
        w, c = [], []
        for _ in range(repeats):
            c0 = time.thread_time()
            w.append(_timed(system, t, **kw)[0])
            c.append(time.thread_time() - c0)
        walls.append(min(w))
        cpus.append(min(c))
    slope = float(np.polyfit(np.log(spans), np.log(walls), 1)[0])
    cpu_slope = float(np.polyfit(np.log(spans), np.log(cpus), 1)[0])
    return {"spans": spans, "walls": walls, "exponent": slope, "cpu_exponent": cpu_slope}


def against_ngspice(t_end: float = 0.05, f_pwm: float = 20e3) -> dict[str, float] | None:
    """Switched engine and ngspice on the same rig run; ``None`` without ngspice.

    ngspice at a print step of a twentieth of a period and reltol 1e-3 (its cheap end);
    the mean load power over the second half of the run says how close it stays.
    """
    if shutil.which("ngspice") is None:
        return None
    from cosim.spice import simulate_spice

    rig = paper.test_rig(f_pwm=f_pwm)
    _timed(rig, 0.01, **RIG_KW)
    wall_sw, r = _timed(rig, t_end, **RIG_KW)
    t0 = time.perf_counter()
    sp = simulate_spice(rig, u=RIG_KW["u"], t_stop=t_end, t_step=1 / f_pwm / 20, reltol=1e-3)
    wall_sp = time.perf_counter() - t0
    p_sw = r.steady_state(0.5)["p_rege"]
    p_sp = sp.cycle_averages(0.5 * t_end)["load_power"]
    return {
        "t_end": t_end,
        "switched": wall_sw,
        "ngspice": wall_sp,
        "ratio": wall_sp / wall_sw,
        "p_rege_rel_diff": abs(p_sp - p_sw) / abs(p_sw),
    }


def from_rest_against_ngspice(
    t_end: float = 0.3, f_pwm: float = 20e3
) -> dict[float, dict[str, float]] | None:
    """The switched engine from rest (default output) and ngspice on the same rig run, at
    u = 0.3 and 0.8; ``None`` without ngspice. ngspice at reltol 1e-3 and a largest step
    of a fiftieth of a period (its cheapest settings within 0.1 % on cycle averages)."""
    if shutil.which("ngspice") is None:
        return None
    from cosim.spice import simulate_spice

    rig = paper.test_rig(f_pwm=f_pwm)
    _timed(rig, 0.01, u=0.3)  # warm-up: compile, caches
    out = {}
    for u in (0.3, 0.8):
        wall_sw, _ = _timed(rig, t_end, u=u)
        t0 = time.perf_counter()
        simulate_spice(rig, u=u, t_stop=t_end, t_step=1 / f_pwm / 50, reltol=1e-3)
        wall_sp = time.perf_counter() - t0
        out[u] = {"switched": wall_sw, "ngspice": wall_sp, "ratio": wall_sp / wall_sw}
    return out


def sweep_compilations() -> dict[str, float]:
    """Compilations and wall time of a 4 x 3 sweep over f_pwm and R_l (2 ms each)."""
    base = paper.test_rig()
    compile_system(base)
    before = compile_count()
    t0 = time.perf_counter()
    n = 0
    for f in (490.2, 2e3, 20e3, 1e5):
        for r_l in (10.0, 25.0, 50.0):
            s = base.with_parameters({"pwm.frequency": f, "load.resistance": r_l})
            simulate(s, u=0.4, t_span=(0.0, 2e-3))
            n += 1
    return {"points": n, "compilations": compile_count() - before, "wall": time.perf_counter() - t0}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--spice-t-end", type=float, default=0.05, help="span of the ngspice comparison [s]"
    )
    parser.add_argument("--no-spice", action="store_true", help="leave out ngspice")
    args = parser.parse_args(argv)

    ok = outside_kernel()
    print(
        f"rig 1 s at 20 kHz: {ok['wall']:.2f} s, {ok['rows']} rows; outside the compiled loop "
        f"{100 * ok['outside']:.1f} % (assembly {100 * ok['assembly']:.1f} %); "
        f"target <= {100 * TARGET_OUTSIDE_KERNEL:.0f} %"
    )
    mac = maccepa_reach()
    print(
        f"MACCEPA-VD 2 s reach at 20 kHz: {mac['wall']:.2f} s (CPU {mac['cpu']:.2f} s; "
        f"{mac['method']}, {mac['linearisations']} linearisations, residual "
        f"{mac['residual'] / mac['E']:.1e} of E); target <= {TARGET_MACCEPA_WALL} s "
        f"({mac['wall'] / TARGET_MACCEPA_WALL:.1f} x the target)"
    )
    for name, system, kw in (
        ("rig", paper.test_rig(f_pwm=20e3), RIG_KW),
        ("MACCEPA-VD", paper.maccepa_vd(f_pwm=20e3), MACCEPA_KW),
    ):
        g = cost_growth(system, **kw)
        walls = ", ".join(f"{w:.2f}" for w in g["walls"])
        lo, hi = TARGET_EXPONENT
        # The reach is a transient: most relinearisations fall in its first 0.25 s, so
        # its exponent is below 1 whatever the engine; the rig's steady run is the test.
        target = f"target {lo}..{hi}" if name == "rig" else "a transient, no target"
        print(
            f"cost growth {name} 0.25 -> 2 s: exponent {g['exponent']:.2f} (walls {walls} s), "
            f"{g['cpu_exponent']:.2f} in CPU time of the run's thread; {target}"
        )
    if not args.no_spice:
        sp = against_ngspice(args.spice_t_end)
        if sp is None:
            print("switched vs ngspice: ngspice not installed")
        else:
            print(
                f"switched vs ngspice, rig {sp['t_end']:g} s at 20 kHz: {sp['ratio']:.0f} x faster "
                f"({sp['switched']:.3f} s vs {sp['ngspice']:.2f} s; mean P_rege differs by "
                f"{100 * sp['p_rege_rel_diff']:.2f} %); target >= {TARGET_SPICE_RATIO:.0f} x"
            )
    if not args.no_spice:
        rest = from_rest_against_ngspice()
        if rest is None:
            print("switched vs ngspice from rest: ngspice not installed")
        for u, v in (rest or {}).items():
            print(
                f"switched vs ngspice from rest, rig 0.3 s at 20 kHz, u = {u}: "
                f"{v['ratio']:.0f} x faster ({v['switched']:.3f} s vs {v['ngspice']:.2f} s); "
                f"target >= {TARGET_FROM_REST:.0f} x"
            )
    sw = sweep_compilations()
    print(
        f"sweep f_pwm x R_l, {sw['points']} points: {sw['compilations']} symbolic "
        f"compilations ({sw['wall']:.2f} s); target 0"
    )


if __name__ == "__main__":
    main()
