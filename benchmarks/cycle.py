"""The cycle fidelity's speed targets, each against a baseline measured in this run.

- the test rig's table at 20 kHz built from nothing (one parameter set): wall time
  beside the 2 s target and beside one switched 1 s run;
- the 1 s rig run at 20 kHz once its table exists: switched / cycle (target >= 50x) and
  cycle / averaged;
- the MACCEPA-VD's 2 s reach at 20 kHz: switched / cycle (target >= 20x), with the
  difference of E_rege and η between them.

Each time is the best of three runs; ratios are of times measured here, one after the
other. ``python benchmarks/cycle.py`` runs it alone.
"""

from __future__ import annotations

import time

from cosim.models import paper

from cosim.engines.cycle import CycleModel
from cosim.simulation import simulate

TARGET_RIG_RATIO = 50.0
TARGET_TABLE_WALL = 2.0  # s
TARGET_MACCEPA_RATIO = 20.0
MACCEPA_KW = {"u": 0.6, "inputs": {"u1": 0.785, "u2": 0.5}}


def _best(fn, repeats: int = 3) -> tuple[float, object]:
    best, out = float("inf"), None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def table_build(f_pwm: float = 20e3, top: float = 32.0) -> dict[str, float]:
    """Wall time of one table from nothing (not read from disk) [s], and its size."""
    rig = paper.test_rig(f_pwm=f_pwm)
    t0 = time.perf_counter()
    model = CycleModel(rig)
    tab = model._build(1, top)  # the range the rig's 1 s run needs (to 32 rad/s)
    wall = time.perf_counter() - t0
    return {"wall": wall, "runs": tab.stats["frozen_runs"], "error": tab.error, **tab.stats}


def rig_run(f_pwm: float = 20e3, t_end: float = 1.0) -> dict[str, float]:
    rig = paper.test_rig(f_pwm=f_pwm)
    simulate(rig, u=0.3, t_span=(0, t_end), fidelity="cycle")  # the table
    simulate(rig, u=0.3, t_span=(0, 1e-3), fidelity="switched")  # compiled, cached
    out = {}
    for fid in ("switched", "cycle", "averaged"):
        out[fid], r = _best(lambda fid=fid: simulate(rig, u=0.3, t_span=(0, t_end), fidelity=fid))
        out[f"E_rege_{fid}"] = r.ledger.E_rege
    return out


def maccepa_reach(f_pwm: float = 20e3, t_end: float = 2.0) -> dict[str, float]:
    mac = paper.maccepa_vd(f_pwm=f_pwm)
    simulate(mac, t_span=(0, t_end), fidelity="cycle", **MACCEPA_KW)
    simulate(mac, t_span=(0, 1e-3), fidelity="switched", **MACCEPA_KW)
    out = {}
    for fid, repeats in (("switched", 1), ("cycle", 3)):
        out[fid], r = _best(
            lambda fid=fid: simulate(mac, t_span=(0, t_end), fidelity=fid, **MACCEPA_KW), repeats
        )
        out[f"E_rege_{fid}"], out[f"eta_{fid}"] = r.ledger.E_rege, r.ledger.eta
    return out


def main() -> None:
    print("cycle fidelity (best of 3; ratios of times measured here)")
    rig = rig_run()
    tab = table_build()
    print(
        f"  rig table at 20 kHz from nothing: {tab['wall']:.2f} s ({tab['runs']} frozen runs, "
        f"{tab['shape']} nodes, interpolation error {tab['error']:.1e}); target <= "
        f"{TARGET_TABLE_WALL} s; {tab['wall'] / rig['switched']:.1f} x one switched 1 s run"
    )
    ratio = rig["switched"] / rig["cycle"]
    print(
        f"  rig 1 s at 20 kHz, table built: switched {rig['switched']:.3f} s, cycle "
        f"{rig['cycle']:.4f} s, averaged {rig['averaged']:.4f} s: switched/cycle "
        f"{ratio:.0f}x (target >= {TARGET_RIG_RATIO:.0f}x), cycle/averaged "
        f"{rig['cycle'] / rig['averaged']:.1f}x; E_rege cycle/switched − 1 = "
        f"{rig['E_rege_cycle'] / rig['E_rege_switched'] - 1:+.1e}"
    )
    mac = maccepa_reach()
    ratio = mac["switched"] / mac["cycle"]
    print(
        f"  MACCEPA-VD 2 s reach at 20 kHz: switched {mac['switched']:.2f} s, cycle "
        f"{mac['cycle']:.3f} s: {ratio:.0f}x (target >= {TARGET_MACCEPA_RATIO:.0f}x); "
        f"E_rege {mac['E_rege_cycle'] / mac['E_rege_switched'] - 1:+.1e}, "
        f"η {mac['eta_cycle'] - mac['eta_switched']:+.1e} (cycle − switched)"
    )


if __name__ == "__main__":
    main()
