"""Ctrl-C inside a command, in-process: one line, status 130, no half-written output."""

from __future__ import annotations

import pytest

from cosim import cli, timeseries
from cosim.output import atomic_path


def _stop_while_writing(result, plan, out, system):
    """Write one whole file and half of another, then Ctrl-C."""
    out.mkdir(parents=True, exist_ok=True)
    with atomic_path(out / "whole.csv") as tmp:
        tmp.write_text("t\n0\n")
    with atomic_path(out / "half.csv") as tmp:
        tmp.write_text("t\n")
        raise KeyboardInterrupt


@pytest.fixture
def stopping(monkeypatch):
    monkeypatch.setattr(timeseries, "write_export", _stop_while_writing)


def _main(capsys, *argv):
    status = cli.main(list(argv))
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    return status, err


def test_a_folder_this_run_made_is_removed(stopping, tmp_path, capsys):
    out = tmp_path / "new"
    status, err = _main(capsys, "simulate", "test_rig", "--t-end", "0.01", "--out", str(out))
    assert status == 130 and len(err) == 1
    assert err[0].startswith("interrupted: cosim simulate") and "removed" in err[0]
    assert not out.exists()


def test_an_existing_folder_keeps_whole_files_and_loses_partial_ones(stopping, tmp_path, capsys):
    (tmp_path / "before.txt").write_text("mine")
    status, err = _main(capsys, "simulate", "test_rig", "--t-end", "0.01", "--out", str(tmp_path))
    assert status == 130 and len(err) == 1 and "kept in" in err[0]
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["before.txt", "whole.csv"]  # half.csv never appeared, no partial
