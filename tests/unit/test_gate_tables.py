"""Gate tables of the bridge: windows realise each table's modes, bad tables and
unsupported exports are refused."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from cosim.models.dampers import GATE_LOGICS, MODES, GateTable

from cosim.control import PWM, Window


@pytest.mark.parametrize("alignment", ["edge", "center"])
@pytest.mark.parametrize("scheme", ["hybrid", "dynamic", "regenerative"])
@pytest.mark.parametrize("name", list(GATE_LOGICS))
def test_windows_realise_the_table(name, scheme, alignment):
    table = GATE_LOGICS[name]
    pwm = PWM(1000.0, alignment=alignment)
    d_r, d_d = (1.0, 0.35) if scheme != "regenerative" else (0.6, 0.0)
    for direction in (1, -1):
        modes = table.modes(scheme, direction)
        want = {"short": d_d, "regen": d_r - d_d, "open": 1.0 - d_r}
        got: dict[str, float] = {}
        for gates, frac in pwm.pattern(table(d_r, d_d, direction, scheme)):
            on = frozenset(g for g, v in gates.items() if v)
            match = [m for m in MODES if modes[m] == on and want[m] > 0]
            assert match, f"pattern {sorted(on)} is none of the table's modes"
            got[match[0]] = got.get(match[0], 0.0) + frac
        for m, f in want.items():
            if modes[m] not in [modes[k] for k in MODES if k != m]:  # distinct gate sets
                assert got.get(m, 0.0) == pytest.approx(f, abs=1e-12)


def test_window_on_interval_with_dead_time_and_resolution():
    pwm = PWM(1000.0, resolution_bits=8, dead_time=1e-5)
    on, off = pwm.on_interval(Window(0.3, 0.7))
    assert on == pytest.approx(pwm.quantize(0.3) * 1e-3 + 1e-5)
    assert off == pytest.approx(pwm.quantize(0.7) * 1e-3)
    assert float(Window(0.3, 0.7)) == pytest.approx(0.4)
    assert pwm.on_interval(Window(0.5, 0.5)) == (0.0, 0.0)
    assert pwm.on_interval(Window(0.0, 1.0)) == (0.0, 1e-3)


def test_a_gate_on_in_two_separate_intervals_is_refused():
    with pytest.raises(ValueError, match="not one run"):
        GateTable(
            "bad", "", "", other={"short": frozenset({"S3"}), "open": frozenset({"S3"})}, dynamic={}
        )


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "cosim.cli", *args], capture_output=True, text=True, timeout=300
    )


def test_models_lists_the_gate_logics():
    r = _cli("models", "--json")
    assert r.returncode == 0
    logics = json.loads(r.stdout)["gate_logics"]
    assert set(logics) == set(GATE_LOGICS)
    assert all(v["description"] and v["damping_range"] for v in logics.values())


def test_export_of_a_windowed_gate_logic_is_refused(tmp_path):
    out = tmp_path / "rig.fmu"
    r = _cli("export-fmu", "test_rig", "--gate-logic", "freewheel", "-o", str(out))
    assert r.returncode == 2
    assert "freewheel" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not out.exists()
