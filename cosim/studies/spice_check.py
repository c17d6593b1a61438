"""The ngspice cross-check: the switched engine and ngspice on the same netlist and state.

Both simulators start from the same state (a shaft speed, every inductor current at
zero). The cycle averages over the whole PWM periods of the second half of the run, and
the motor-current waveforms there, are compared; `cosim spice` is its command.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from cosim.ledger import account

__all__ = ["compare_with_spice"]


def _storage_branch(system) -> str | None:
    """The storage element's branch at its first terminal (the one ngspice's load current
    is read from), or None."""
    storage = system.damper.storage
    branches = [b for b in system.circuit.branches if b.element == storage]
    if not branches:
        return None
    element = system.circuit.element_map[storage]
    pos = getattr(element, "nodes", (branches[0].pos,))[0]
    return next((b for b in branches if b.pos == pos), branches[0]).name


def _unit(label: str) -> str:
    """Unit of a compared cycle average, from its name."""
    if label == "speed":
        return "rad/s"
    return "W" if label.endswith("power") else "A"


def compare_with_spice(
    system,
    *,
    u: float,
    t_end: float,
    initial_speed: float,
) -> tuple[dict[str, Any], Any, Any]:
    """Run the switched engine and ngspice from the same state and compare them.

    Parameters
    ----------
    system : System
        The system (its PWM frequency is used).
    u : float
        Damper command [1].
    t_end : float
        Simulated time [s]; the comparison window is the whole PWM periods of its second
        half.
    initial_speed : float
        Shaft speed at t = 0 [rad/s]; inductor currents start at zero in both.

    Returns
    -------
    (dict, Result, SpiceResult)
        The comparison (``"averages"``: per quantity the switched and ngspice values and
        the relative difference; ``"waveforms"``: RMS and largest difference of every
        motor current at the switched engine's sample times, relative to the current's
        peak), and both runs.
    """
    from cosim.simulation import simulate
    from cosim.spice import simulate_spice

    spice = simulate_spice(system, u=u, t_stop=t_end, initial_speed=initial_speed)
    ref = spice.cycle_averages(t_end / 2)
    t0, t1 = ref["t0"], ref["t1"]
    # Zero inductor currents are both engines' default initial values.
    sw0 = {str(system.mechanism.shaft_speed): initial_speed}
    sw = simulate(system, u=u, t_span=(0.0, t_end), fidelity="switched", initial_state=sw0)

    def mine(name: str) -> float:
        return sw.mean(name, t0, t1)  # the whole PWM periods of the ngspice window

    pairs: dict[str, tuple[str, float]] = {"speed": (sw.extra["speed"], ref["speed"])}
    for m in system.motors:
        pairs[f"{m.name}.current"] = (f"{m.name}.i", ref[f"{m.name}.current"])
    storage = _storage_branch(system)
    if storage is not None:
        pairs["load_current"] = (f"{storage}.i", ref["load_current"])
        pairs["load_power"] = ("p_rege", ref["load_power"])
    averages: dict[str, dict[str, float]] = {}
    for label, (ours, theirs) in pairs.items():
        value = mine(ours)
        rel = (value - theirs) / abs(theirs) if theirs != 0 else math.nan
        averages[label] = {
            "switched": value,
            "ngspice": theirs,
            "relative": rel,
            "unit": _unit(label),
        }
    sources = [b.name for b in system.circuit.branches if account(b) == "input"]
    if sources:
        value = -sum(mine(f"{b}.p") for b in sources)
        theirs = ref["supply_power"]
        rel = (value - theirs) / abs(theirs) if theirs != 0 else math.nan
        averages["supply_power"] = {
            "switched": value,
            "ngspice": theirs,
            "relative": rel,
            "unit": "W",
        }

    waveforms: dict[str, dict[str, float]] = {}
    keep = sw.t >= t0
    in_spice = spice.time >= t0
    for m in system.motors:
        theirs_w = spice.currents[m.name]
        peak = float(np.max(np.abs(theirs_w[in_spice])))
        diff = sw[f"{m.name}.i"][keep] - np.interp(sw.t[keep], spice.time, theirs_w)
        waveforms[f"{m.name}.current"] = {
            "rms_relative": float(np.sqrt(np.mean(diff**2))) / peak if peak else math.nan,
            "max_relative": float(np.max(np.abs(diff))) / peak if peak else math.nan,
            "samples": int(keep.sum()),
        }
    out = {
        "window": [t0, t1],
        "periods": round((t1 - t0) / system.pwm.period),
        "averages": averages,
        "waveforms": waveforms,
        "wall_time": {"switched": sw.stats.get("wall_time", math.nan), "ngspice": spice.runtime},
    }
    return out, sw, spice
