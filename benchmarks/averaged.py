"""Averaged engine and rig experiment timings, each printed beside its target.

- averaged against switched on the same run (test rig, 1 s at 20 kHz, u = 0.3), both
  timed in this process after a warm-up, best of ``repeat``: target >= 50x;
- the whole command ``cosim rig --f-pwm 490.2 20000 --json`` in a fresh process
  (import, compilation, 22 periodic steady states per fidelity pair): target <= 3 s,
  beside ``python -c "import cosim"`` timed the same way, so the share of start-up is
  visible on a busy machine.

Run alone: ``python benchmarks/averaged.py``; `averaged_vs_switched` and
`rig_wall_time` return their figures for ``benchmarks/run.py``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TARGET_AVERAGED_SPEEDUP = 50.0  # averaged vs switched on the same 1 s rig run
TARGET_RIG_WALL = 3.0  # s, whole `cosim rig --f-pwm 490.2 20000`


def averaged_vs_switched(*, t_end: float = 1.0, repeat: int = 3) -> dict[str, float]:
    """Wall times [s] of both fidelities on the test rig at 20 kHz, u = 0.3, and their ratio."""
    from cosim.models import paper

    from cosim.simulation import simulate

    rig = paper.test_rig(f_pwm=20e3)
    kw = {"u": 0.3, "t_span": (0.0, t_end)}
    for fid in ("switched", "averaged"):  # warm-up: compile, kernels, caches
        simulate(rig, fidelity=fid, u=0.3, t_span=(0.0, 1e-3))
    best = {}
    for fid in ("switched", "averaged"):
        walls = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            r = simulate(rig, fidelity=fid, **kw)
            walls.append(time.perf_counter() - t0)
        best[fid] = min(walls)
        best[f"{fid}_E_rege"] = r.ledger.E_rege
    best["speedup"] = best["switched"] / best["averaged"]
    return best


def _wall(cmd: list[str], cwd: Path) -> tuple[float, subprocess.CompletedProcess]:
    t0 = time.perf_counter()
    p = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, check=False)
    return time.perf_counter() - t0, p


def rig_wall_time(*, repeat: int = 2) -> dict[str, float]:
    """Wall time [s] of the whole ``cosim rig --f-pwm 490.2 20000 --json`` (best of ``repeat``)."""
    exe = [sys.executable, "-m", "cosim.cli"]
    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        cwd = Path(tmp)
        walls, imports = [], []
        for _ in range(repeat):
            imports.append(_wall([sys.executable, "-c", "import cosim"], cwd)[0])
            wall, p = _wall([*exe, "rig", "--f-pwm", "490.2", "20000", "--json"], cwd)
            if p.returncode not in (0, 1):
                raise RuntimeError(f"cosim rig failed: {p.stderr.strip()}")
            walls.append(wall)
            points = [q for r in json.loads(p.stdout)["runs"] for q in r["points"]]
        out["rig"] = min(walls)
        out["import"] = min(imports)
        out["points"] = float(len(points))
        out["not_converged"] = float(sum(not q["converged"] for q in points))
    return out


def report(av: dict[str, float], rig: dict[str, float]) -> list[str]:
    """The printed lines, each figure beside its target."""
    return [
        f"averaged vs switched, test rig 1 s at 20 kHz, u = 0.3: switched {av['switched']:.3f} s, "
        f"averaged {av['averaged']:.4f} s, {av['speedup']:.0f}x "
        f"(target >= {TARGET_AVERAGED_SPEEDUP:.0f}x)",
        f"cosim rig --f-pwm 490.2 20000 --json (whole command, {rig['points']:.0f} points, "
        f"{rig['not_converged']:.0f} not converged): {rig['rig']:.2f} s (target <= "
        f"{TARGET_RIG_WALL:.0f} s; 'import cosim' alone takes {rig['import']:.2f} s here)",
    ]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="runs per timing (best kept)")
    args = parser.parse_args(argv)
    av = averaged_vs_switched(repeat=args.repeat)
    rig = rig_wall_time(repeat=max(1, args.repeat - 1))
    print("\n".join(report(av, rig)))


if __name__ == "__main__":
    main()
