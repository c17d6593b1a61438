"""Write the example data set ``maccepa_reaching/`` (synthetic, deterministic).

Three 0.6 s reaching moves of the MACCEPA-VD with the damper open (u = 0, u2 = 0.5),
simulated by cosim's own `cosim.experiments.synthesize` with a known truth (a heavier
link and a servo offset than the paper's model), the joint angle recorded at 250 Hz with
5 mrad Gaussian noise, seed 7. ``cosim replay`` and ``cosim calibrate`` run on it (see the
README); calibrating ``link.inertia,link.servo_offset`` should find `TRUTH`.

Run from the repository root: ``python models/examples/data/make_maccepa_reaching.py``
(an optional argument names another output folder).
"""

from __future__ import annotations

import sys
from pathlib import Path

from cosim.experiments import synthesize

#: The parameters the recordings were made with [kg·m², rad].
TRUTH = {"link.inertia": 0.002, "link.servo_offset": 0.08}
#: Noise standard deviation of each recorded signal [rad].
NOISE = {"link.q": 0.005}


def make(folder: str | Path) -> Path:
    """Write the data set into ``folder`` (one sub-folder per experiment)."""
    return synthesize(
        folder,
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


if __name__ == "__main__":
    here = Path(__file__).resolve().parent
    print(make(sys.argv[1] if len(sys.argv) > 1 else here / "maccepa_reaching"))
