"""The MACCEPA-VD rig model file builds the built-in MACCEPA-VD with the rig's structure
(`diode_s34`, conduction limit on S1/S2, the hardware values): same parameters, same
trajectory and current on a reach with the servo's dead time, slew limit and offset."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from cosim.models import get_system

from cosim.experiments import structured_system
from cosim.simulation import simulate

FILE = Path(__file__).resolve().parents[2] / "models" / "examples" / "maccepa_vd_rig.toml"


def test_the_rig_file_is_the_built_in_model_with_the_rig_structure():
    from_file = get_system(str(FILE))
    values = {
        n: from_file.value(n)
        for n in (
            "link.inertia",
            "link.friction",
            "link.servo_bandwidth",
            "link.servo_dead_time",
            "link.servo_slew_time",
            "damper.gear_ratio",
            "load.resistance",
            "pwm.frequency",
        )
    }
    values |= {"link.servo_offset": 0.03, "link.coulomb_friction": 0.002}
    built = structured_system(
        "maccepa_vd", {"gate_logic": "diode_s34", "saturation_current": 0.03}
    ).with_parameters(values)
    from_file = from_file.with_parameters(
        {"link.servo_offset": 0.03, "link.coulomb_friction": 0.002}
    )
    u1 = np.r_[np.full(10, 0.6), np.full(15, -0.7)]
    runs = [
        simulate(
            s,
            u=np.full(u1.size, 0.5),
            inputs={"u1": u1, "u2": np.full(u1.size, 0.5)},
            t_span=(0.0, 0.5),
            fidelity="averaged",
            control_rate=50.0,
            initial_state={"link.q": 0.0},
        )
        for s in (built, from_file)
    ]
    t = np.linspace(0.0, 0.5, 126)
    for sig, tol in (("link.q", 1e-6), ("load.i", 1e-7)):
        a, b = (np.interp(t, r.t, r[sig]) for r in runs)
        assert np.ptp(a) > 100 * tol  # the reach moves and regenerates
        assert np.max(np.abs(a - b)) < tol, sig
