"""The averaged FMU's derivatives are the averaged engine's right-hand side, state by state.

The FMU solves the L -> 0 circuit it was generated with (inductors shorted) and searches
its diodes at run time; the engine evaluates its compiled pattern forms
(`cosim.engines.averaged.held_slow_rhs`, diodes settled by `AveragedModel.settle`). Two
independent linear-algebra paths over the same definition: they agree to rounding at
states on both sides of the rectifier's threshold, in both directions, at every command
kink (test rig, and a rig with a supercapacitor: a capacitor state).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from cosim.fmu import export
from cosim.models import paper
from cosim.models.files import load

from cosim.compiled import compile_system
from cosim.engines.averaged import held_slow_rhs

from .test_jacobian import Probe

SUPERCAP = Path(__file__).parents[3] / "models" / "examples" / "test_rig_supercap.toml"
SYSTEMS = {
    "rig": lambda: paper.test_rig(f_pwm=20e3),
    "supercap": lambda: load(SUPERCAP),
}
SPEEDS = (-31.0, -4.0, 0.7, 6.0, 18.0, 45.0)  # [rad/s]
COMMANDS = (0.05, 0.3, 0.5, 0.8, 1.0)


@pytest.fixture(scope="module")
def fmus(fmu_builds, tmp_path_factory) -> dict[str, Path]:
    out = {"rig": fmu_builds.system("test_rig", f_pwm=20e3, fidelity="averaged", fmi="2")}
    out["supercap"] = export(
        load(SUPERCAP), tmp_path_factory.mktemp("supercap") / "supercap.fmu", fidelity="averaged"
    )
    return out


@pytest.mark.parametrize("label", list(SYSTEMS))
def test_fmu_derivatives_equal_the_engine_right_hand_side(fmus, tmp_path, label) -> None:
    cs = compile_system(SYSTEMS[label]())
    compared = 0
    for u in COMMANDS:
        for speed in SPEEDS:
            start = {"u": u, "shaft.speed": speed}
            if "store.v" in cs.state_names:
                start["store.v"] = 2.0 + 0.1 * abs(speed)  # [V]
            # A new instance per state: its start values set the direction mode.
            probe = Probe(fmus[label], start, tmp_path / label)
            try:
                names = [d.derivative.name for d in probe.derivs]
                x, f = probe.x(), probe.f_and_y()[: probe.nx]
            finally:
                probe.close()
            X = cs.x0.astype(float).copy()
            for k, n in enumerate(names):
                if n in cs.state_names:
                    X[cs.state_names.index(n)] = x[k]
            L, l0, Q, slow, _af = held_slow_rhs(cs, X, {"u": u}, 1 if speed > 0 else -1)
            y = X[slow]
            dy = L @ y + l0 + Q @ np.outer(y, y).ravel()
            for k, n in enumerate(names):
                if n in cs.state_names:
                    ref = dy[list(slow).index(cs.state_names.index(n))]
                    assert f[k] == pytest.approx(ref, rel=1e-10, abs=1e-10), (n, u, speed)
                    compared += 1
    assert compared >= 2 * len(COMMANDS) * len(SPEEDS)
