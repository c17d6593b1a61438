"""A `Run` gives both fidelities the same start, whatever state is named."""

from pathlib import Path

import numpy as np
import pytest
from cosim.models.files import load

import cosim
from cosim.errors import ParameterError

SUPERCAP = Path(__file__).parents[3] / "models" / "examples" / "test_rig_supercap.toml"


@pytest.mark.parametrize("fidelity", ["switched", "averaged"])
def test_named_capacitor_voltage_is_the_start_of_either_fidelity(fidelity):
    system = load(SUPERCAP)
    r = cosim.simulate(
        system,
        u=0.3,
        t_span=(0.0, 2e-3),
        fidelity=fidelity,
        initial_state={"store.v": 5.0, "shaft.speed": 3.0},
    )
    assert r["store.v"][0] == 5.0
    assert r["shaft.speed"][0] == 3.0
    # The store discharges into the bridge only slowly: both runs stay near the start.
    assert abs(r["store.v"][-1] - 5.0) < 0.05


def test_both_fidelities_agree_over_the_first_cycles_from_a_charged_store():
    system = load(SUPERCAP)
    kw = dict(u=0.3, t_span=(0.0, 2e-3), initial_state={"store.v": 5.0})
    sw = cosim.simulate(system, fidelity="switched", **kw)
    av = cosim.simulate(system, fidelity="averaged", **kw)
    # A store that started at 0 V in one of them would differ by volts, not millivolts.
    assert np.isclose(sw["store.v"][-1], av["store.v"][-1], atol=5e-3)


def test_unknown_state_is_refused_by_name():
    with pytest.raises(ParameterError, match="store.voltage"):
        cosim.simulate(
            load(SUPERCAP), u=0.3, t_span=(0, 1e-3), initial_state={"store.voltage": 1.0}
        )
