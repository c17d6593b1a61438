"""The command line as a user runs it."""

import json
import subprocess
import sys


def run(*args):
    p = subprocess.run([sys.executable, "-m", "cosim.cli", *args], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout)


def test_models_lists_every_parameter_with_unit_and_source():
    out = run("models", "--json")["systems"]
    assert set(out) == {"test_rig", "pendulum_ideal_via", "maccepa_vd"}
    for info in out.values():
        for p in info["parameters"].values():
            assert p["unit"] and "value" in p
    assert out["test_rig"]["parameters"]["damper.resistance"]["value"] == 21.2


def test_simulate_averaged_json_shape(tmp_path):
    out = run(
        "simulate",
        "test_rig",
        "--fidelity",
        "averaged",
        "--u",
        "0.3",
        "--t-end",
        "0.5",
        "--json",
        "--out",
        str(tmp_path),
    )
    assert out["system"] == "test_rig" and out["fidelity"] == "averaged"
    ss, e = out["steady_state"], out["energy"]
    assert {"speed", "damper_current", "damping", "p_rege"} <= set(ss)
    assert {"E", "E_rege", "E_net", "eta", "residual"} <= set(e)
    assert abs(e["residual"]) <= 1e-6 * e["E"]
    assert "wall_time" in out["stats"]
    assert (tmp_path / "test_rig_averaged.csv").exists()
    assert (tmp_path / "test_rig_averaged.mat").exists()
