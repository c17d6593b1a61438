"""Parameters are a run-time vector: a sweep of values compiles the topology once."""

from __future__ import annotations

import numpy as np
import pytest
from cosim.models import paper

import cosim
from cosim.compiled import CompiledSystem, Topology, compile_count, compile_system


def test_a_sweep_over_f_pwm_and_load_resistance_compiles_once():
    base = paper.test_rig(f_pwm=20e3)
    compile_system(base)
    before = compile_count()
    results = []
    for f, r_l in [(490.2, 25.0), (5e3, 10.0), (20e3, 50.0), (1e5, 25.0)]:
        s = base.with_parameters({"pwm.frequency": f, "load.resistance": r_l})
        results.append(cosim.simulate(s, u=0.4, t_span=(0.0, 2e-3)))
    # A rig built again by its factory has the same topology (content, not identity).
    again = paper.test_rig(f_pwm=2e3).with_parameters({"damper.gear_ratio": 30.0})
    cosim.simulate(again, u=0.4, t_span=(0.0, 2e-3))
    assert compile_count() == before
    # The new values are used: the load power follows R_l (V²/R at a similar voltage).
    assert len({round(r.ledger.E_rege, 12) for r in results}) == len(results)


def test_values_bound_to_a_shared_topology_are_the_new_ones():
    base = paper.test_rig()
    compile_system(base)
    system = base.with_parameters(
        {"load.resistance": 7.0, "damper.gear_ratio": 35.0, "damper.rotor_inertia": 3e-6}
    )
    cs = compile_system(system)
    assert cs.topology is compile_system(base).topology
    damper = next(c for c in cs.couplings if c.name == "damper")
    assert damper.inertia == pytest.approx(35.0**2 * 3e-6, rel=1e-14)
    assert damper.emf_per_speed == pytest.approx(35.0 * system.value("damper.torque_constant"))
    cc = cs.circuit
    k = cc.branch_names.index(next(n for n in cc.branch_names if n.startswith("load")))
    assert cc.r_states[k, 0] == 7.0
    # Against a topology compiled for these values themselves.
    fresh = CompiledSystem(system, Topology(system))
    key = (True,) * len(cc.switch_index)
    ga, gb = cc.configuration(key), fresh.circuit.configuration(key)
    assert np.allclose(ga.Ae, gb.Ae, rtol=1e-13) and np.allclose(ga.G, gb.G, rtol=1e-13)


def test_a_second_process_loads_the_compiled_topology_from_the_disk_cache(tmp_path):
    import os
    import subprocess
    import sys

    script = (
        "import cosim, cosim.models.paper as paper\n"
        "from cosim.compiled import compile_count\n"
        "r = cosim.simulate(paper.test_rig(f_pwm=5e3), u=0.3, t_span=(0, 1e-3))\n"
        "print(compile_count(), repr(r.ledger.E), repr(r.ledger.E_rege))\n"
    )
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path)}
    runs = [
        subprocess.run(
            [sys.executable, "-c", script], env=env, capture_output=True, text=True, check=True
        ).stdout.split()
        for _ in range(2)
    ]
    assert runs[0][0] == "1" and runs[1][0] == "0"  # compiled once, then loaded
    assert runs[0][1:] == runs[1][1:]  # the same numbers either way
