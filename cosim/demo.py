"""The main job (`make demo`): the paper's rig experiment and the averaged-vs-switched report.

1. The test rig's damping d(u) and normalised regeneration P_rege(u)/ω² for
   u = 0, 0.1, ..., 1 at periodic steady state (shooting on the PWM period), switched at
   the Arduino's 490.2 Hz and at 20 kHz, with the averaged (L → 0) prediction beside
   each, and the cycle model (the switched circuit's exact cycle averages): `cosim.studies.rig`.
2. A comparison of the three fidelities on identical inputs (a step of the command from the
   averaged steady state at u = 0.2 to u = 0.8) at the same two frequencies:
   `cosim.studies.comparison`.
3. A short text of where the averaged model is off by more than 5 %.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from cosim.commands.common import finite as _finite
from cosim.engines.pss import periodic_steady_state
from cosim.models import paper
from cosim.studies.comparison import compare
from cosim.studies.rig import DEFAULT_US, rig_experiment

__all__ = ["run_demo", "THRESHOLD"]

#: Relative error above which the summary flags the averaged model [1].
THRESHOLD = 0.05


def run_demo(out: Path, *, quick: bool = False) -> dict[str, Any]:
    """Run the demo and write its report into ``out``; returns the summary.

    Parameters
    ----------
    out : Path
        Report folder (created).
    quick : bool
        Fewer commands and a shorter comparison (for tests).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    freqs = (paper.ARDUINO_PWM_HZ, 20e3)
    us = (0.2, 0.5, 0.8) if quick else DEFAULT_US
    # 1. The paper's experiment.
    rig = rig_experiment(f_pwm=freqs, us=us)
    rig_files = rig.write(out)
    # 2. Averaged against switched: a command step from the averaged steady state.
    system = paper.test_rig()
    start = periodic_steady_state(
        system, u=0.2, fidelity="averaged", initial_state=_no_load(system)
    )
    t_end = 0.01 if quick else 0.05
    comps = compare(
        system, f_pwm=list(freqs), u=0.8, t_span=(0.0, t_end), initial_state=start.state
    )
    cmp_files = {}
    for c in comps:
        stem = f"compare_{c.system}_{c.f_pwm:g}Hz"
        c.plot(out / f"{stem}.png")
        c.table().to_csv(out / f"{stem}.csv")
        cmp_files[f"{c.f_pwm:g}"] = str(out / f"{stem}.png")
    compare_json = {"system": system.name, "comparisons": [c.to_dict() for c in comps]}
    (out / "compare.json").write_text(json.dumps(_finite(compare_json), indent=1))
    # 3. The text summary.
    lines = [rig.summary(THRESHOLD), ""]
    lines.append(
        f"{system.name}: command step u = 0.2 -> 0.8 from the averaged steady state, "
        f"{t_end:g} s, quantities off by more than {100 * THRESHOLD:g} % "
        "((averaged − switched)/|switched|):"
    )
    for c in comps:
        off = c.over_threshold(THRESHOLD)
        items = ", ".join(f"{k} {100 * e:+.1f} %" for k, e in off.items()) or "none"
        lines.append(f"  f_pwm = {c.f_pwm:8.1f} Hz: {items}")
        for n, tr in c.trajectory.items():
            lines.append(
                f"    {n}: RMS error {tr['rms_error']:.3g} {tr['unit']} "
                f"({100 * tr['relative_rms_error']:.2f} % of its RMS), max "
                f"{tr['max_error']:.3g} {tr['unit']} (averaged − switched)"
            )
        lines.append(_cycle_line(c))
    text = "\n".join(lines)
    (out / "summary.txt").write_text(text + "\n")
    rows = [
        {k: (v.item() if hasattr(v, "item") else v) for k, v in row.items()}
        for row in rig.to_pandas().to_dict(orient="records")
    ]
    report = {
        "report": str(out),
        "table": rig_files["csv"],
        "figure": rig_files["figure"],
        "rig": rig.to_dict(),
        "rig_errors": rig.errors(),
        "compare": cmp_files,
        "text": text,
        "rows": rows,
    }
    report = _finite(report)
    (out / "summary.json").write_text(json.dumps(report, indent=1))
    return report


def _cycle_line(c) -> str:
    """The cycle model's errors in the same quantities, and whether it trusts itself."""
    if c.cycle is None:
        return ""
    # Waveform quantities (ripple, peaks) are not the slow models' to give.
    errs = {
        k: e
        for k, e in c.relative_errors("cycle").items()
        if not k.startswith(("current_ripple", "peak_")) and e == e
    }
    worst = max(errs, key=lambda k: abs(errs[k]))
    st = c.cycle.stats
    mark = "trusted" if st["trusted"] else "NOT TRUSTED (estimate above 1 %)"
    speed = c.trajectory[c.switched.extra["speed"]]["cycle"]["relative_rms_error"]
    return (
        f"    cycle model (cycle − switched)/|switched|: E_rege "
        f"{100 * errs['E_rege']:+.2f} %, eta {100 * errs['eta']:+.2f} %, damping "
        f"{100 * errs['damping']:+.2f} %, largest {worst} {100 * errs[worst]:+.2f} %; speed "
        f"RMS error {100 * speed:.2f} %; own estimate {100 * st['error_estimate']:.2g} % "
        f"[{mark}]"
    )


def _no_load(system) -> dict[str, float]:
    """The driver's no-load speed ``V_bb / (n k)`` [rad/s] as a starting guess."""
    from cosim.compiled import compile_system

    cs = compile_system(system)
    driver = next(c for c in cs.couplings if c.name != system.damper.motor)
    return {cs.state_names[cs.shaft_index]: system.value("supply.voltage") / driver.emf_per_speed}
