"""FMUs of the test rig with a MOSFET conduction limit (switched and averaged): they load,
their ledgers close, and the Co-Simulation step (exact between events) gives the
in-process engine's energies."""

from __future__ import annotations

import cosim.models.paper as paper
import numpy as np
import pytest
from cosim.fmu import export
from cosim.models.dampers import limit_conduction
from fmpy import simulate_fmu
from fmpy.validation import validate_fmu

from cosim.simulation import simulate

pytestmark = pytest.mark.slow

I_SAT = 0.04  # [A]
SPAN = 2e-3  # [s]: 40 PWM periods at 20 kHz
START = {"shaft.speed": 18.0, "u": 0.3}


@pytest.mark.parametrize(("fidelity", "fmi"), [("switched", "2"), ("averaged", "3")])
def test_limited_rig_fmu_closes_its_ledger_and_matches_the_engine(tmp_path, fidelity, fmi):
    rig = limit_conduction(paper.test_rig(f_pwm=20e3), I_SAT)
    path = export(rig, tmp_path / "limited_rig.fmu", fidelity=fidelity, fmi=fmi)
    assert validate_fmu(str(path)) == []
    ref = simulate(
        rig,
        u=START["u"],
        t_span=(0.0, SPAN),
        fidelity=fidelity,
        initial_state={"shaft.speed": 18.0},
    )
    # The limit binds: S1 holds the armature current at I_sat (plus at most E / R_s),
    # for the D_r share of the period on average.
    d_r, _ = rig.damper.control.duties(START["u"])
    peak = np.max(np.abs(ref["damper.i"]))
    assert peak == pytest.approx(I_SAT if fidelity == "switched" else d_r * I_SAT, rel=0.05)
    out = ["E_rege", "E_in", "ledger.residual"]
    # CS propagates exactly between events; ME is integrated by fmpy's solver.
    for kind, rel in (("CoSimulation", 1e-9), ("ModelExchange", 1e-4)):
        r = simulate_fmu(
            str(path),
            fmi_type=kind,
            stop_time=SPAN,
            relative_tolerance=1e-9,
            start_values=START,
            output=out,
        )
        assert abs(r["ledger.residual"][-1]) < rel * r["E_in"][-1], kind
        assert r["E_rege"][-1] == pytest.approx(ref.ledger.E_rege, rel=rel), kind
