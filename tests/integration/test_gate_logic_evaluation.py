"""The gate-logic evaluation tables: the damper's braking power covers the load and
the losses it reports, and the figures are written."""

from __future__ import annotations

from cosim.studies.gate_logics import _rig_figure, rig_by_gate_logic


def test_rig_rows_balance_the_braking_power(tmp_path):
    rows = rig_by_gate_logic(["paper", "freewheel"], [20e3], [0.2, 0.7])
    assert len(rows) == 4 and all(r["converged"] for r in rows)
    for r in rows:
        # d ω² is the power the back-EMF delivers: load, avalanche and diode losses are
        # parts of it (with the winding and channel losses not listed).
        braking = r["damping"] * r["speed"] ** 2
        assert r["p_load"] + r["p_avalanche"] + r["p_body_diode"] <= braking * (1 + 1e-6)
    by = {(r["gate_logic"], r["u"]): r for r in rows}
    assert by[("freewheel", 0.2)]["p_avalanche"] < 1e-3 * by[("paper", 0.2)]["p_avalanche"]
    _rig_figure(rows, tmp_path / "rig.png")
    assert (tmp_path / "rig.png").stat().st_size > 0
