"""Design curves: the damping range follows the gear ratio's square, outputs are written,
and points that do not converge are marked, never presented as valid."""

from __future__ import annotations

import dataclasses

import pandas as pd
import pytest

import cosim.studies.design as design_mod

pytestmark = pytest.mark.slow  # left out by `make check`


def test_design_grid_scales_with_gear_ratio_and_writes_its_files(tmp_path):
    study = design_mod.design(
        gear_ratio=[10.0, 20.0],
        load_resistance=[25.0],
        f_pwm=[490.2],
        store=tmp_path / "store",
        workers=1,
    )
    f = study.frame.sort_values("gear_ratio")
    assert (f.converged == 1.0).all()
    # At u = 1 the damper is shorted by S1+S2: d = (n k)^2 / R_loop, so d ∝ n².
    assert f.d_max.iloc[1] / f.d_max.iloc[0] == pytest.approx(4.0, rel=1e-3)
    assert (f.d_min < 1e-3 * f.d_max).all()  # u = 0: the bridge is open
    assert ((f.eta_req > 0) & (f.eta_req < 1)).all()
    files = study.write(tmp_path / "out")
    csv = pd.read_csv(files["csv"])
    assert len(csv) == 2 and csv.valid.all()
    assert (tmp_path / "out" / "design.png").stat().st_size > 0


def test_points_that_do_not_converge_are_marked(tmp_path, monkeypatch):
    real = design_mod.periodic_steady_state

    def flaky(system, **kw):
        pss = real(system, **kw)
        if system.pwm.frequency > 1000 and kw.get("fidelity") == "switched":
            return dataclasses.replace(pss, converged=False)
        return pss

    monkeypatch.setattr(design_mod, "periodic_steady_state", flaky)
    study = design_mod.design(
        gear_ratio=[20.0],
        load_resistance=[25.0],
        f_pwm=[490.2, 5000.0],
        store=tmp_path / "store",
        workers=1,
    )
    f = study.frame.set_index("f_pwm")
    assert f.loc[490.2, "converged"] == 1.0 and f.loc[5000.0, "converged"] == 0.0
    rec = study.recommendations()["rig"]
    assert rec["converged_points"] == 1
    assert 5000.0 not in rec["trusted_f_pwm"]
    csv = pd.read_csv(study.write(tmp_path / "out")["csv"]).set_index("f_pwm [Hz]")
    assert not csv.loc[5000.0, "valid"]
