"""The MOSFET conduction limit as a parameter: model-file and Python routes build the same
system, bad values get one line, and the limit is fittable by name like any parameter."""

from __future__ import annotations

from pathlib import Path

import cosim.models.paper as paper
import pytest
from cosim.models.components import BidirectionalSwitch, Mosfet
from cosim.models.dampers import IRF520, limit_conduction
from cosim.models.files import loads

from cosim.cli import main
from cosim.errors import ModelFileError, ParameterError
from cosim.ledger import loss_kind
from cosim.simulation import simulate

RIG = Path(__file__).resolve().parents[2] / "models" / "examples" / "test_rig.toml"
WEAK = (
    "\n[ratings.WEAK]\non_resistance = 0.27\nbreakdown_voltage = 100.0\n"
    "body_diode_voltage = 0.7\nbody_diode_resistance = 0.09\nsaturation_current = {}\n"
)


def _limited_file(i_sat: str) -> str:
    text = RIG.read_text(encoding="utf-8")
    assert 's12 = "IRF520"' in text
    return text.replace('s12 = "IRF520"', 's12 = "WEAK"') + WEAK.format(i_sat)


def test_model_file_limit_is_the_python_limit():
    f = loads(_limited_file("0.03"), source="weak.toml")
    p = limit_conduction(paper.test_rig(), 0.03)
    assert [b.name for b in f.circuit.branches] == [b.name for b in p.circuit.branches]
    assert f.value("S1.saturation_current") == p.value("S1.saturation_current") == 0.03
    kw = dict(u=0.3, t_span=(0.0, 0.2), fidelity="averaged")
    fa, pa = simulate(f, **kw), simulate(p, **kw)
    assert fa.ledger.E_rege == pytest.approx(pa.ledger.E_rege, rel=1e-9)
    # ...and it is an ordinary parameter: overriding it moves the result.
    fb = simulate(f.with_parameters({"S1.saturation_current": 0.06}), **kw)
    assert fb.ledger.E_rege > 1.5 * fa.ledger.E_rege


def test_the_pair_shares_one_limit_and_the_ledger_books_it_as_a_channel_loss():
    pair = BidirectionalSwitch("S", "a", "b", "g", IRF520.with_limit(0.1))
    names = [p.name for p in pair.parameters()]
    assert names.count("S.saturation_current") == 1 and "S_Q1.saturation_current" not in names
    limiter = [b for b in pair.branches() if b.role == "limiter"]
    assert len(limiter) == 6  # per MOSFET: a Norton branch, a diode and an offset EMF
    assert {loss_kind(b) for b in limiter} == {"channel"}
    # Without a limit the MOSFET's branches are unchanged: three, drain to source.
    bare = Mosfet("Q", "d", "s", "g", IRF520)
    assert [(b.name, b.pos, b.neg) for b in bare.branches()][0] == ("Q.channel", "d", "s")
    assert len(bare.branches()) == 3


@pytest.mark.parametrize(
    "make, needle",
    [
        (
            lambda: Mosfet("Q", "d", "s", "g", IRF520.with_limit(-0.1)),
            "Q.saturation_current = -0.1",
        ),
        (
            lambda: Mosfet("Q", "d", "s", "g", IRF520.with_limit(0.1, 0.1)),
            "Q.saturation_resistance = 0.1",
        ),
        (
            lambda: Mosfet("Q", "d", "s", "g", IRF520.with_limit(0.1, 1e7)),
            "accepted: (0.27, 1e+06]",
        ),
        (
            lambda: Mosfet("Q", "d", "s", "g", IRF520, saturation_resistance=1e3),
            "needs a saturation_current",
        ),
        (lambda: limit_conduction(paper.test_rig(), 0.1, switches=("S9",)), "'S9' is not a MOSFET"),
        (lambda: limit_conduction(paper.test_rig(), 0.0), "S1.saturation_current = 0"),
        (
            lambda: limit_conduction(paper.test_rig(), 0.1).with_parameters(
                {"S2.saturation_current": float("nan")}
            ),
            "S2.saturation_current = nan",
        ),
    ],
)
def test_bad_limit_gets_one_line(make, needle):
    with pytest.raises(ParameterError) as info:
        make()
    msg = str(info.value)
    assert needle in msg and "\n" not in msg


def test_bad_limit_in_a_model_file_exits_2_before_running(tmp_path, capsys):
    with pytest.raises(ModelFileError, match="ratings.WEAK.saturation_current: -1"):
        loads(_limited_file("-1"), source="weak.toml")
    bad = tmp_path / "weak.toml"
    bad.write_text(_limited_file("-1"), encoding="utf-8")
    out = tmp_path / "out"
    assert main(["simulate", str(bad), "--t-end", "0.01", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "saturation_current" in err
    assert not out.exists()
