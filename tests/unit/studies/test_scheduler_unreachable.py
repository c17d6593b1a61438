"""A sweep whose Dask scheduler cannot be reached fails in one line and leaves nothing."""

from __future__ import annotations

import pytest

from cosim import cli
from cosim.studies import sweep_engine

pytest.importorskip("distributed")


def test_unreachable_scheduler_is_one_line_exit_2_and_no_folder(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(sweep_engine, "CONNECT_TIMEOUT", 1.0)
    out = tmp_path / "sweep"
    argv = ["sweep", "test_rig", "--f-pwm", "490.2", "--u", "0.2", "--no-progress"]
    status = cli.main([*argv, "--scheduler", "tcp://127.0.0.1:1", "--out", str(out)])
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert status == 2
    assert len(lines) == 1 and lines[0].startswith("error: scheduler tcp://127.0.0.1:1"), err
    assert "within 1 s" in lines[0]
    assert not out.exists()
