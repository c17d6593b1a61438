"""The shipped example data set is what its script writes, and calibration on it finds
the truth it was made with (``cosim replay`` / ``calibrate`` in the README run on it)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cosim.cli import main
from cosim.experiments import load

from .conftest import DATA, example_script

pytestmark = pytest.mark.slow  # simulations of the MACCEPA-VD: seconds


def test_the_shipped_data_set_is_what_its_script_writes(tmp_path):
    shipped, fresh = load(DATA / "maccepa_reaching"), load(example_script().make(tmp_path / "d"))
    assert [e.name for e in shipped.experiments] == [e.name for e in fresh.experiments]
    for a, b in zip(shipped.experiments, fresh.experiments, strict=True):
        assert a.initial_state == pytest.approx(b.initial_state, abs=1e-9)
        for n in a.inputs:
            assert np.allclose(a.inputs[n], b.inputs[n], atol=1e-9), (a.name, n)
        for n, m in a.measured.items():
            assert np.allclose(m.y, b.measured[n].y, atol=1e-9), (a.name, n)


def test_calibrate_on_the_example_finds_the_truth_it_was_made_with(tmp_path, capsys):
    truth = example_script().TRUTH
    argv = ["calibrate", str(DATA / "maccepa_reaching"), "--fit", *truth, "--holdout", "0.34"]
    assert main([*argv, "--model-file", str(tmp_path / "fitted.toml"), "--json"]) == 0
    fitted = json.loads(capsys.readouterr().out)["fitted"]
    for name, value in truth.items():
        assert abs(fitted[name]["value"] - value) <= fitted[name]["ci95"], (name, fitted[name])
