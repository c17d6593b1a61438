"""`cosim reproduce` keeps finished cases, so an interrupted run resumes where it stopped."""

import csv
from types import SimpleNamespace

import pytest

import cosim.optimal.reproduce as rep
import cosim.studies.rig


class _Interrupt(KeyboardInterrupt):
    pass


@pytest.fixture
def counted(monkeypatch):
    """Count optimisations; the rig experiment (not under test here) is a stub."""
    calls = []
    real = rep.optimize

    def optimize(*a, **kw):
        calls.append(kw.get("scheme"))
        return real(*a, **kw)

    monkeypatch.setattr(rep, "optimize", optimize)
    stub = SimpleNamespace(write=lambda out: {}, summary=lambda *a: "stub")
    monkeypatch.setattr(cosim.studies.rig, "rig_experiment", lambda **kw: stub)
    return calls


def _rows(path):
    with path.open() as fh:
        return list(csv.DictReader(fh))


def test_an_interrupted_run_resumes_from_its_finished_cases(tmp_path, counted):
    seen = []

    def stop_after_two(line):
        seen.append(line)
        if len(seen) == 2:
            raise _Interrupt  # as Ctrl-C during the third case would

    with pytest.raises(_Interrupt):
        rep.reproduce(tmp_path, quick=True, progress=stop_after_two)
    assert len(counted) == 2 and not (tmp_path / "cases.csv").exists()
    counted.clear()
    out = rep.reproduce(tmp_path, quick=True)
    assert out["resumed"] == 2 and len(counted) == len(rep.SCHEMES) - 2
    first = _rows(tmp_path / "cases.csv")
    counted.clear()
    again = rep.reproduce(tmp_path, quick=True)
    assert again["resumed"] == len(rep.SCHEMES) and counted == []
    assert _rows(tmp_path / "cases.csv") == first  # same table from the cache alone
    assert (tmp_path / "pendulum_ideal_via.png").stat().st_size > 0
    counted.clear()
    rep.reproduce(tmp_path, quick=True, cache=False)
    assert len(counted) == len(rep.SCHEMES)  # --fresh recomputes everything
