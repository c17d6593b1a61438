"""`make bench`: engine throughput, printed with ratios measured in this one run.

Throughput is PWM periods simulated per wall-clock second. The baseline is the averaged
engine on the same scenario, measured in the same run (machines are noisy).
"""

from __future__ import annotations

import time

from cosim.models import paper

from cosim.simulate import simulate


def measure(system, *, fidelity, periods, **kw):
    t_end = periods * system.pwm.period
    t0 = time.perf_counter()
    r = simulate(system, t_span=(0.0, t_end), fidelity=fidelity, **kw)
    wall = time.perf_counter() - t0
    return periods / wall, wall, r


def main() -> None:
    rows = []
    rig = paper.test_rig().with_parameters({"pwm.frequency": 20e3})
    mac = paper.maccepa_vd(f_pwm=20e3)
    cases = [
        ("test_rig 20 kHz u=0.3", rig, {"u": 0.3, "initial_state": {"shaft.speed": 18.0}}),
        ("maccepa_vd 20 kHz u=0.6", mac, {"u": 0.6, "inputs": {"u1": 0.785, "u2": 0.5}}),
    ]
    for name, system, kw in cases:
        sw_rate, sw_wall, r = measure(system, fidelity="switched", periods=200, **kw)
        av_rate, av_wall, _ = measure(system, fidelity="averaged", periods=200, **kw)
        rows.append((name, sw_rate, av_rate, r.stats.get("events", 0) / 200))
    print(
        f"{'scenario':28s} {'switched [periods/s]':>22s} {'averaged [periods/s]':>22s} "
        f"{'averaged/switched':>18s} {'events/period':>14s}"
    )
    for name, sw, av, ev in rows:
        print(f"{name:28s} {sw:22.1f} {av:22.1f} {av / sw:18.1f} {ev:14.2f}")
    print("target (issue 3): test rig >= 10000 periods/s switched")


if __name__ == "__main__":
    main()
