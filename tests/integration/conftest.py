"""Fixtures of the integration tests: synthetic recorded experiments."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest

from cosim.experiments import synthesize

NOTEBOOKS = Path(__file__).resolve().parents[2] / "notebooks"


@dataclass
class NotebookRun:
    """What an executed notebook printed and drew."""

    text: str  # every stream output, concatenated
    images: int  # number of PNG outputs


@pytest.fixture
def run_notebook(tmp_path):
    """Execute ``notebooks/<name>`` top to bottom in a scratch folder (kernel "python3").

    nbclient raises on the first cell that fails, so a returned run had no error.
    """
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    pytest.importorskip("ipykernel")

    def run(name: str, timeout: int = 600) -> NotebookRun:
        nb = nbformat.read(NOTEBOOKS / name, as_version=4)
        client = nbclient.NotebookClient(
            nb,
            timeout=timeout,
            kernel_name="python3",
            resources={"metadata": {"path": str(tmp_path)}},
        )
        client.execute()
        outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
        text = "".join(o.get("text", "") for o in outputs if o.get("output_type") == "stream")
        images = sum("image/png" in o.get("data", {}) for o in outputs)
        return NotebookRun(text, images)

    return run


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
