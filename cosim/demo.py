"""The main job (`make demo`): the test rig's damping and regeneration against u.

Averaged model over u = 0, 0.1, ..., 1 (the paper's experiment), and the switched circuit
at the Arduino's 490.2 Hz and at 20 kHz for a few commands, started from the averaged
steady speed; a figure, a CSV table and a text summary of where the averaged model is off
by more than 5 %.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from cosim.models import paper
from cosim.simulate import simulate

__all__ = ["run_demo"]


def run_demo(out: Path, *, quick: bool = False) -> dict[str, Any]:
    """Run the demo and write its report into ``out``; returns the summary."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    us = np.round(np.linspace(0.0, 1.0, 6 if quick else 11), 10)
    rig = paper.test_rig()
    rows = []
    for u in us:
        r = simulate(rig, u=float(u), t_span=(0.0, 0.3), fidelity="averaged")
        ss = r.steady_state()
        w = ss["speed"]
        rows.append(
            {
                "u": float(u),
                "fidelity": "averaged",
                "f_pwm": rig.pwm.frequency,
                "speed": w,
                "damping": ss["damping"],
                "p_rege": ss["p_rege"],
                "p_rege_norm": ss["p_rege"] / w**2,
                "residual": r.ledger.residual,
            }
        )
    switched_u = [0.2, 0.8] if quick else [0.2, 0.5, 0.8]
    spans = {paper.ARDUINO_PWM_HZ: 20 / paper.ARDUINO_PWM_HZ, 20e3: (60 if quick else 200) / 20e3}
    for f, span in spans.items():
        sys_f = rig.with_parameters({"pwm.frequency": f})
        for u in switched_u:
            w0 = next(rw["speed"] for rw in rows if abs(rw["u"] - u) < 1e-9) if u in us else 18.0
            r = simulate(
                sys_f,
                u=u,
                t_span=(0.0, span),
                fidelity="switched",
                initial_state={"shaft.speed": w0},
            )
            ss = r.steady_state(fraction=0.5)
            w = ss["speed"]
            rows.append(
                {
                    "u": u,
                    "fidelity": "switched",
                    "f_pwm": f,
                    "speed": w,
                    "damping": ss["damping"],
                    "p_rege": ss["p_rege"],
                    "p_rege_norm": ss["p_rege"] / w**2,
                    "residual": r.ledger.residual,
                    "wall_time": r.stats["wall_time"],
                }
            )
    import pandas as pd

    df = pd.DataFrame(rows)
    csv = out / "test_rig_damping.csv"
    df.to_csv(csv, index=False)
    av = df[df.fidelity == "averaged"]
    fig, (a1, a2) = plt.subplots(2, 1, sharex=True, figsize=(6, 6))
    a1.plot(av.u, av.damping, "k-o", label="averaged (L → 0)")
    a2.plot(av.u, av.p_rege_norm, "k-o", label="averaged (L → 0)")
    for f, mk in zip(spans, ("s", "^"), strict=True):
        sw = df[(df.fidelity == "switched") & (df.f_pwm == f)]
        a1.plot(sw.u, sw.damping, mk, label=f"switched {f:g} Hz")
        a2.plot(sw.u, sw.p_rege_norm, mk, label=f"switched {f:g} Hz")
    a1.set_ylabel("d [N·m·s/rad]")
    a2.set_ylabel("P_rege / ω² [W·s²/rad²]")
    a2.set_xlabel("u [1]")
    a1.legend(fontsize=8)
    fig.tight_layout()
    png = out / "test_rig_damping.png"
    fig.savefig(png, dpi=120)
    plt.close(fig)
    lines = ["Test rig (paper §Experiment): averaged model vs switched circuit"]
    for _, rw in df[df.fidelity == "switched"].iterrows():
        ref = av.iloc[(av.u - rw.u).abs().argmin()]
        if abs(ref.u - rw.u) > 1e-9:
            continue
        err_d = (ref.damping - rw.damping) / rw.damping if rw.damping else float("nan")
        err_p = (ref.p_rege - rw.p_rege) / rw.p_rege if rw.p_rege else float("nan")
        flag = "OFF BY > 5 %" if max(abs(err_d), abs(err_p)) > 0.05 else "within 5 %"
        lines.append(
            f"  f_pwm = {rw.f_pwm:8.1f} Hz, u = {rw.u:.1f}: averaged d error {100 * err_d:+7.1f} %, "
            f"P_rege error {100 * err_p:+7.1f} %  [{flag}]"
        )
    text = "\n".join(lines)
    (out / "summary.txt").write_text(text + "\n")
    report = {"report": str(out), "table": str(csv), "figure": str(png), "text": text, "rows": rows}
    (out / "summary.json").write_text(json.dumps(report, indent=1, default=float))
    return report
