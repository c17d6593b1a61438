"""One name per meaning: ``p_load_over_speed2`` (mean load power over squared mean speed)
in the sweep, ``p_rege_norm`` only for the paper's multimeter formula; printed errors say
how they are defined."""

import json

from cosim.cli import main


def test_sweep_names_its_normalised_power_by_its_definition(tmp_path, capsys):
    argv = ["sweep", "test_rig", "--f-pwm", "20000", "--u", "0.5", "--workers", "1"]
    argv += ["--no-figures", "--no-progress", "--out", str(tmp_path / "s")]
    assert main([*argv, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    row = out["rows"][0]
    assert not [k for k in row if "p_rege_norm" in k or k == "err_p_rege"]
    assert {"err_p_load_over_speed2", "p_load_over_speed2_switched"} <= set(row)
    assert "mean(P_load)/mean(ω)²" in out["error_definitions"]["err_p_load_over_speed2"]
    assert "(averaged − switched)/|switched|" in out["error_definitions"]["err_damping"]
    assert main(argv) == 0  # resumed from the store: the text says what each error is
    text = capsys.readouterr().out
    assert "err_p_load_over_speed2 = (averaged − switched)/|switched|" in text


def test_compare_says_how_its_errors_are_defined(capsys):
    assert main(["compare", "test_rig", "--t-end", "0.005"]) == 0
    assert "(averaged − switched)/|switched|" in capsys.readouterr().out
    assert main(["compare", "test_rig", "--t-end", "0.005", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert "(averaged − switched)/|switched|" in out["error_definition"]
