"""The paper-evaluation notebook and the `optimize` / `reproduce` commands, as a user runs them."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # left out by `make check`

ROOT = Path(__file__).resolve().parents[2]


def test_notebook_executes(run_notebook):
    text = run_notebook("paper_evaluation.ipynb", timeout=300).text
    # One energy-balance line per damping case: the plan's work equals the kinetic
    # energy left plus what the damper and friction took, and eta stays below its bound.
    lines = re.findall(
        r"(\w+): eta = +([\d.]+) % <= ([\d.]+) %, energy balance residual (\S+) J", text
    )
    assert {name for name, *_ in lines} == {
        "dynamic",
        "regenerative",
        "hybrid",
        "fixed",
        "critical",
    }
    for name, eta, bound, residual in lines:
        assert abs(float(residual)) < 1e-6, name
        assert float(eta) <= float(bound) + 0.05, name
        if name == "dynamic":
            assert float(eta) == 0.0  # dynamic braking sends nothing to the load


def _cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "cosim.cli", *args], capture_output=True, text=True, cwd=ROOT
    )


def test_optimize_json_is_one_object_with_the_documented_keys():
    p = _cli("optimize", "pendulum_ideal_via", "--scheme", "hybrid", "--json")
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    assert {
        "system",
        "scheme",
        "converged",
        "iterations",
        "cost",
        "energy",
        "overshoot",
        "time_to_target",
        "final_error",
    } <= set(out)
    assert out["system"] == "pendulum_ideal_via" and out["scheme"] == "hybrid"
    assert out["converged"] is True
    assert set(out["energy"]) == {"E", "E_rege", "E_net", "eta"}
    e = out["energy"]
    assert 0 < e["E_rege"] < e["E"]  # the load gets part of the damper's work, never more
    assert 0 < e["eta"] <= out["eta_bound"]


@pytest.mark.parametrize(
    "args, words",
    [
        (["optimize", "test_rig", "--scheme", "hybrid"], ["test_rig", "pendulum_ideal_via"]),
        (
            ["optimize", "pendulum_ideal_via", "--scheme", "dynamic", "--map", "smooth"],
            ["map", "hybrid"],
        ),
        (
            ["optimize", "pendulum_ideal_via", "--scheme", "fixed", "--variant", "strong"],
            ["--variant", "maccepa_vd"],
        ),
        (
            ["optimize", "pendulum_ideal_via", "--scheme", "fixed", "--max-iterations", "0"],
            ["--max-iterations", "0", ">= 1"],
        ),
        (["reproduce", "--replay-t-end", "-1"], ["--replay-t-end", "-1", "> 0"]),
    ],
)
def test_bad_input_is_one_line_and_status_2(args, words):
    p = _cli(*args)
    assert p.returncode == 2
    line = p.stderr.strip()
    assert line.startswith("error: ") and "\n" not in line
    assert all(w in line for w in words), line


def test_reproduce_quick_writes_figures_tables_and_summary(tmp_path):
    p = _cli("reproduce", "--quick", "--out", str(tmp_path), "--json")
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    for name in (
        "pendulum_ideal_via.png",
        "cases.csv",
        "summary.md",
        "trajectories_pendulum_ideal_via.csv",
    ):
        assert (tmp_path / name).stat().st_size > 0
    assert len(out["cases"]) == 5 and all(r["converged"] for r in out["cases"])
    text = (tmp_path / "summary.md").read_text()
    assert "27.4 %" in text and "hybrid" in text
