"""docs/model-files.md: its complete example loads and runs, and it names every key the
loader accepts (asked of the loader itself, so the page cannot fall behind)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from cosim.models.file_circuit import ELEMENTS, RATING_FIELDS
from cosim.models.files import loads

from cosim.errors import ModelFileError
from cosim.simulation import simulate

ROOT = Path(__file__).resolve().parents[2]
DOC = (ROOT / "docs" / "model-files.md").read_text(encoding="utf-8")
COMPLETE = [b for b in re.findall(r"^```toml\n(.*?)^```", DOC, flags=re.S | re.M)]
RIG = (ROOT / "models" / "examples" / "test_rig.toml").read_text(encoding="utf-8")


def test_the_complete_example_loads_in_si_and_its_ledger_closes():
    assert len(COMPLETE) == 1 and COMPLETE[0].startswith("format = 1")
    system = loads(COMPLETE[0], source="flywheel.toml")
    p = system.parameters
    # Written in g·m², mH, mN·m/A and kΩ: each converted to SI.
    assert p["wheel.J"].value == pytest.approx(2e-3, rel=1e-12)
    assert p["damper.inductance"].value == pytest.approx(1.37e-3, rel=1e-12)
    assert p["damper.torque_constant"].value == pytest.approx(0.0212, rel=1e-12)
    assert p["load.resistance"].value == pytest.approx(25.0, rel=1e-12)
    res = simulate(system, t_span=(0.0, 0.5), fidelity="averaged")
    led, w = res.ledger, res["wheel.speed"]
    # The flywheel brakes: its kinetic energy J (w0² − w1²) / 2 [J] goes to the load and
    # the losses, and the ledger says so.
    released = 0.5 * 2e-3 * (w[0] ** 2 - w[-1] ** 2)
    assert w[0] == 20.0 and w[-1] < 20.0 and led.E_rege > 0
    assert -led.stored["wheel.kinetic"] == pytest.approx(released, rel=1e-9)
    assert abs(led.residual) < 1e-9 * released


def _accepted(old: str, new: str) -> set[str]:
    """The keys the loader accepts where ``old`` is, from its own error message."""
    assert old in RIG, old
    with pytest.raises(ModelFileError) as info:
        loads(RIG.replace(old, new, 1), source="probe.toml")
    msg = str(info.value)
    assert "unknown key 'zz_probe'" in msg, msg
    return {k.strip() for k in msg.split("accepted: ", 1)[1].split(",")}


PROBES = {
    "top level": ("format = 1", "format = 1\nzz_probe = 1"),
    "system": ('name = "test_rig"', 'name = "test_rig"\nzz_probe = 1'),
    "parameter": ("R_l = { value = 25.0,", "R_l = { zz_probe = 1, value = 25.0,"),
    "circuit": ('ground = ["0", "Y"]', 'ground = ["0", "Y"]\nzz_probe = 1'),
    "mechanism": ('[mechanism]\nname = "shaft"', '[mechanism]\nname = "shaft"\nzz_probe = 1'),
    "pwm": ("[pwm]\n", "[pwm]\nzz_probe = 1\n"),
    "control": ("[control]\n", "[control]\nzz_probe = 1\n"),
    "damper": ("[damper]\n", "[damper]\nzz_probe = 1\n"),
}


@pytest.mark.parametrize("where", PROBES)
def test_every_key_of_every_section_is_named_in_the_page(where):
    for key in _accepted(*PROBES[where]):
        assert f"`{key}`" in DOC, (where, key)


def test_every_element_type_its_fields_and_every_rating_are_named_in_the_page():
    for kind, (_cls, nodes, numeric, texts) in ELEMENTS.items():
        row = next((line for line in DOC.splitlines() if line.startswith(f"| `{kind}` |")), "")
        assert row, kind
        for field in (*numeric, *texts):
            assert f"`{field}`" in row, (kind, field)
        for node in nodes:
            assert node in row, (kind, node)
    assert "| `HybridBridge` |" in DOC
    for field in RATING_FIELDS:
        assert f"| `{field}` |" in DOC, field


def test_the_python_loading_example_runs_from_the_repository_root(monkeypatch):
    (code,) = re.findall(r"^```python\n(.*?)^```", DOC, flags=re.S | re.M)
    monkeypatch.chdir(ROOT)
    scope: dict = {}
    exec(compile(code, "docs/model-files.md", "exec"), scope)  # the page's own example
    assert scope["system"].parameters["load.resistance"].value == pytest.approx(50.0)
