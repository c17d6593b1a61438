"""Fixtures of the integration tests: synthetic recorded experiments."""

from __future__ import annotations

import functools
import importlib.util
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
NOTEBOOKS = ROOT / "notebooks"
DATA = ROOT / "models" / "examples" / "data"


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


@functools.cache
def example_script():
    """The script that writes the shipped example data set, loaded as a module."""
    path = DATA / "make_maccepa_reaching.py"
    spec = importlib.util.spec_from_file_location("make_maccepa_reaching", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


#: The truth and noise of the synthetic MACCEPA-VD data set (the example's: a heavier
#: link than the paper's, and a servo offset the paper's structure does not have).
TRUTH = example_script().TRUTH
NOISE = example_script().NOISE


@pytest.fixture(scope="session")
def synthetic_dataset(tmp_path_factory):
    """The example data set, written afresh: three short reaching experiments of the
    MACCEPA-VD (damper open), 250 Hz joint angle with 5 mrad noise; the truth is `TRUTH`."""
    return example_script().make(tmp_path_factory.mktemp("synthetic") / "maccepa")
