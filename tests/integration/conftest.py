"""Fixtures of the integration tests: synthetic recorded experiments."""

from __future__ import annotations

import pytest

from cosim.experiments import synthesize

#: The truth of the synthetic MACCEPA-VD data set: a heavier link than the paper's, and
#: a servo offset the paper's structure does not have.
TRUTH = {"link.inertia": 0.002, "link.servo_offset": 0.08}
NOISE = {"link.q": 0.005}


@pytest.fixture(scope="session")
def synthetic_dataset(tmp_path_factory):
    """Three short reaching experiments of the MACCEPA-VD (damper open), 250 Hz joint
    angle with 5 mrad noise; the truth is `TRUTH`."""
    return synthesize(
        tmp_path_factory.mktemp("synthetic") / "maccepa",
        "maccepa_vd",
        n_experiments=3,
        duration=0.6,
        seed=7,
        parameters=TRUTH,
        noise=NOISE,
        inputs={"u2": 0.5},
        u=0.0,
        hold=(0.2, 0.4),
        rest_states=["link.q", "link.theta1"],
    )
