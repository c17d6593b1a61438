"""A system that has been run (compiled, its duty map cached) can still be swept in workers."""

import cosim.models.paper as paper

import cosim


def test_sweep_with_processes_after_the_system_ran(tmp_path):
    rig = paper.test_rig()
    cosim.simulate(rig, u=0.3, t_span=(0.0, 0.005), fidelity="averaged")
    study = cosim.sweep(
        rig, f_pwm="20000", u="0.5", store=tmp_path / "s", workers=1, progress=False
    )
    frame = study.to_pandas()
    assert list(frame["status"]) == ["ok"] and not study.errors
