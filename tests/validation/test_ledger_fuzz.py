"""The ledger closes on random parameter sets, or the run is refused in one line.

A seeded draw of test rig parameters over wide ranges (some outside their accepted
range; inductances, inertias and resistances at or near zero; PWM from 1 Hz; shafts
from rest), both fidelities: every run either raises the project's `ParameterError`
(one line, naming the parameter) or closes its energy ledger to 1e-6 of the energy
moved.
"""

from __future__ import annotations

import numpy as np
import pytest
from cosim.models import paper

import cosim
from cosim.errors import ParameterError

DRAWS = 40
LEDGER_TOL = 1e-6


#: Parameters drawn at or near their floor (zero: refused where the range is open), each
#: with the values a draw picks among besides its wide range.
FLOORS = {
    "damper.inductance": [0.0, 1e-15, 1e-12, 1e-9, 1e-7],
    "driver.inductance": [0.0, 1e-15, 1e-12, 1e-9],
    "damper.rotor_inertia": [0.0, 1e-15, 1e-12],
    "driver.rotor_inertia": [0.0, 1e-15, 1e-12],
    "damper.resistance": [0.0, 1e-9, 1e-6],
    "load.resistance": [0.0, 1e-9, 1e-6],
    "S3.on_resistance": [0.0, 1e-9],
}


def _draw(rng: np.random.Generator) -> tuple[dict, float, float, float]:
    """(overrides, u, initial shaft speed [rad/s], span [s]); a few values are invalid,
    some at or near zero (`FLOORS`), the PWM frequency from 1 Hz."""

    def log(lo: float, hi: float) -> float:
        return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))

    f = log(1.0, 2e5) if rng.uniform() < 0.8 else float(rng.choice([1.0, 1.75, 3.0]))
    over = {
        "pwm.frequency": f,
        "load.resistance": log(0.1, 1e3),
        "damper.inductance": log(1e-5, 3e-2),
        "damper.resistance": log(0.5, 100.0),
        "damper.gear_ratio": log(2.0, 100.0),
        "supply.voltage": rng.uniform(0.0, 24.0),
    }
    for name in rng.choice(list(FLOORS), size=int(rng.integers(0, 3)), replace=False):
        over[str(name)] = float(rng.choice(FLOORS[str(name)]))
    if rng.uniform() < 0.1:  # a shaft with (almost) no inertia at all
        j = float(rng.choice([0.0, 1e-21, 1e-18, 1e-15]))
        over["driver.rotor_inertia"] = over["damper.rotor_inertia"] = j
    if rng.uniform() < 0.15:  # an invalid value: refused before any work
        name = str(rng.choice(list(over)))
        over[name] = float(rng.choice([-1.0, 0.0, np.nan])) if name != "supply.voltage" else np.nan
    u = float(rng.choice([rng.uniform(0.0, 1.0), rng.uniform(0.0, 0.01), rng.uniform(-0.2, 1.2)]))
    speed = float(rng.choice([0.0, rng.uniform(0.0, 30.0)]))
    span = min(max(3.0 / f, 2e-3), 0.06)  # at least three periods, or 60 ms
    return over, u, speed, span


def _moved(ledger) -> float:
    """Energy moved through the ledger [J]: half the sum of every entry's magnitude."""
    parts = [ledger.inputs, ledger.stored, ledger.dissipated, ledger.delivered]
    return 0.5 * sum(abs(v) for d in parts for v in d.values())


@pytest.mark.parametrize("fidelity", ["switched", "averaged"])
def test_random_rigs_close_their_ledger_or_are_refused_in_one_line(fidelity):
    rng = np.random.default_rng(20260517)
    failures = []
    refused = 0
    for k in range(DRAWS):
        over, u, speed, span = _draw(rng)
        try:
            system = paper.test_rig().with_parameters(over)
            r = cosim.simulate(
                system,
                u=u,
                t_span=(0.0, span),
                fidelity=fidelity,
                initial_state={"shaft.speed": speed},
            )
        except ParameterError as exc:
            assert "\n" not in str(exc) and str(exc), (k, over, u)
            refused += 1
            continue
        moved = _moved(r.ledger)
        if not abs(r.ledger.residual) <= LEDGER_TOL * moved:
            failures.append((k, over, u, speed, r.ledger.residual / moved))
    assert not failures, failures
    assert refused < DRAWS // 2, "most draws must run: a test that refuses all tests nothing"
