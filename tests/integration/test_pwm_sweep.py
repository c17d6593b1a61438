"""PWM-frequency sweeps end to end: processes, Dask, interrupt and resume, datasets, CLI.

Physics checked on the stored results: the averaged model is the L → 0 limit, so at
f_pwm·L/R ≪ 1 its error is first order in f_pwm·L/R (tripling f_pwm triples it), and it
is exact when no gate switches (u = 0.5 on the rig: every gate held). Switched spans are
a few PWM periods (1 settling period at these frequencies plus 2 averaged).
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from cosim.models import paper

from cosim.cli import main
from cosim.studies.pwm_study import RESULT_UNITS, plot_study, sweep
from cosim.studies.sweep_store import StoreMismatchError, load_sweep

pytestmark = pytest.mark.slow  # left out by `make check`

F_LOW = [100.0, 316.227766]  # f_pwm·L/R = 0.0065 and 0.020: the first-order regime
U = [0.2, 0.5]


@pytest.fixture(scope="module")
def processes_sweep(tmp_path_factory):
    store = tmp_path_factory.mktemp("sweep") / "store"
    result = sweep(paper.test_rig(), store=store, f_pwm=F_LOW, u=U, workers=2, progress=False)
    return result


def test_sweep_with_processes_has_the_physics(processes_sweep):
    result = processes_sweep
    assert result.computed == 4 and not result.errors
    ds = result.to_xarray()
    assert dict(ds.sizes) == {"f_pwm": 2, "u": 2}
    err = ds["err_damping"]
    # No switching at u = 0.5: the L -> 0 limit is exact in the periodic steady state.
    assert abs(float(err.sel(u=0.5, f_pwm=F_LOW[0]))) < 1e-3
    # Switching at u = 0.2: the error is first order in f_pwm·L/R.
    e1, e2 = (float(err.sel(u=0.2, f_pwm=f)) for f in F_LOW)
    ratio_f = F_LOW[1] / F_LOW[0]
    assert e1 > 0 and e2 / e1 == pytest.approx(ratio_f, rel=0.1)
    x = ds["f_pwm_L_over_R"].sel(u=0.2)
    tau = paper.test_rig().parameters["damper.inductance"].value / 21.2
    assert np.allclose(x, np.asarray(F_LOW) * tau)
    # Losses are dissipations; the load takes a fraction of the generated power.
    for kind in ("winding", "channel", "diode", "avalanche"):
        assert float(ds[f"loss_{kind}_switched"].min()) >= 0
    frac = ds["regen_fraction_switched"]
    assert float(frac.min()) > 0 and float(frac.max()) < 1
    # The switched runs close their energy balance and end periodic.
    assert float(np.abs(ds["ledger_residual_switched"]).max()) < 1e-6
    assert float(ds["pss_change"].max()) < 1e-2


def test_dataset_opens_in_pandas_and_xarray_with_units(processes_sweep):
    result = processes_sweep
    frame = result.to_pandas()
    assert len(frame) == 4 and set(frame["status"]) == {"ok"}
    # The store opens without cosim: a folder of Parquet files.
    raw = pd.read_parquet(result.store / "points")
    assert len(raw) == 4 and {"f_pwm", "u", "err_damping", "err_p_load_over_speed2"} <= set(
        raw.columns
    )
    ds = load_sweep(result.store).to_xarray()
    assert ds["f_pwm"].attrs["units"] == "Hz"
    for name, unit in RESULT_UNITS.items():
        assert ds[name].attrs["units"] == unit
    assert float(ds["wall_time"].min()) > 0


def test_figures_are_written(processes_sweep, tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figs = plot_study(processes_sweep.to_xarray(), tmp_path)
    files = figs.pop("files")
    assert set(files) == {
        "errors_vs_f_pwm",
        "errors_vs_f_L_over_R",
        "losses_vs_f_pwm",
        "regen_fraction_vs_f_pwm",
        "wall_time_vs_f_pwm",
    }
    assert all(Path(p).stat().st_size > 1000 for p in files.values())
    for fig in figs.values():
        plt.close(fig)


def test_resume_computes_only_new_points_and_refuses_other_settings(processes_sweep):
    store = processes_sweep.store
    rig = paper.test_rig()
    again = sweep(rig, store=store, f_pwm=F_LOW, u=U, workers=1, progress=False)
    assert again.computed == 0 and again.skipped == 4
    with pytest.raises(StoreMismatchError, match="other settings"):
        sweep(rig, store=store, f_pwm=F_LOW, u=U, average_periods=3, progress=False)
    with pytest.raises(StoreMismatchError, match="other settings"):
        sweep(rig.with_parameters({"load.resistance": 30.0}), store=store, f_pwm=F_LOW, u=U)


@pytest.mark.dask
def test_same_sweep_on_a_dask_local_cluster(processes_sweep, tmp_path):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        host="127.0.0.1",
        dashboard_address=None,
        processes=True,
    ) as cluster:
        result = sweep(
            paper.test_rig(),
            store=tmp_path / "store",
            f_pwm=F_LOW[:1],
            u=U,
            scheduler=cluster.scheduler_address,
            progress=False,
        )
    assert result.computed == 2 and not result.errors
    a = result.to_xarray()
    b = processes_sweep.to_xarray().sel(f_pwm=F_LOW[:1])
    for name in ("damping_switched", "damping_averaged", "err_damping", "p_rege_switched"):
        assert np.allclose(a[name], b[name], rtol=1e-9, atol=0), name


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-c", "import sys; from cosim.cli import main; sys.exit(main())", *args]


def test_cli_sweep_is_interruptible_and_resumes(tmp_path):
    out = tmp_path / "run"
    # Enough points that the sweep cannot finish between the first stored point and the
    # interrupt, even on a loaded machine.
    n_points = 2 * 7
    args = ["sweep", "test_rig", "--f-pwm", "100,200", "--u", "0.2:0.8:0.1", "--workers", "1"]
    args += ["--out", str(out), "--no-progress", "--no-figures"]
    points = out / "store" / "points"
    proc = subprocess.Popen(_cli(*args), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline and proc.poll() is None:
        if points.is_dir() and any(p.suffix == ".parquet" for p in points.iterdir()):
            break
        time.sleep(0.05)
    assert proc.poll() is None, proc.communicate()
    os.kill(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130
    assert b"interrupted" in err and b"Traceback" not in err
    stored = len(list(points.glob("*.parquet")))
    assert 1 <= stored < n_points
    done = subprocess.run(_cli(*args, "--json"), capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert summary["skipped"] == stored and summary["computed"] == n_points - stored
    assert summary["points"] == n_points and len(summary["rows"]) == n_points
    assert Path(summary["files"]["table"]).exists()


def test_cli_sweep_json_and_bad_input(processes_sweep, tmp_path, capsys):
    out = processes_sweep.store.parent
    code = main(
        ["sweep", "test_rig", "--f-pwm", "100,316.227766", "--u", "0.2,0.5", "--out", str(out)]
        + ["--workers", "1", "--json", "--no-progress"]
    )
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["skipped"] == 4 and summary["computed"] == 0
    assert summary["units"]["damping_switched"] == "N·m·s/rad"
    assert {"errors_vs_f_pwm", "table"} <= set(summary["files"])
    row = summary["rows"][0]
    assert math.isfinite(row["err_damping"]) and row["f_pwm"] == 100.0
    for bad, word in (
        (["--u", "0:2:0.5"], "u"),
        (["--f-pwm", "-5"], "f_pwm"),
        (["--param", "load.resistance=-1,2"], "resistance"),
        (["--param", "nonsense.value=1,2"], "nonsense"),
    ):
        code = main(["sweep", "test_rig", "--out", str(tmp_path / "bad"), *bad])
        err = capsys.readouterr().err
        assert code == 2, bad
        assert err.startswith("error: ") and word in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize(
    ("kwargs", "word"),
    [
        ({"u": [1.5]}, "u = 1.5"),
        ({"f_pwm": [0.0]}, "f_pwm = 0 is out of range"),
        ({"f_pwm": "100:10:log:3"}, "f_pwm"),
        ({"params": {"damper.inductanse": [1e-3, 2e-3]}}, "damper.inductanse"),
        ({"params": {"load.resistance": [-1.0, 2.0]}}, "resistance"),
        ({"params": {"pwm.frequency": [1e3, 2e3]}}, "f_pwm"),
        ({"average_periods": 1}, "average_periods"),
    ],
)
def test_bad_study_input_is_refused_before_any_run(kwargs, word, tmp_path):
    from cosim.errors import ParameterError

    with pytest.raises(ParameterError, match=word.replace(".", r"\.")) as exc:
        sweep(paper.test_rig(), store=tmp_path / "store", progress=False, **kwargs)
    assert len(str(exc.value).splitlines()) == 1
    assert not (tmp_path / "store").exists()


@pytest.mark.parametrize("u", [0.2, 0.8])
def test_settling_rule_reaches_the_periodic_state(u):
    """A point's few periods (5 L/R of settling, 2 averaged) against a run of 60 periods
    from another start (zero currents): the same cycle-average damping and mean load power
    over squared mean speed."""
    from cosim.simulation import simulate
    from cosim.studies.pwm_study import evaluate_point

    f = 20e3
    point = evaluate_point(paper.test_rig(), f_pwm=f, u=u)
    assert point["pss_change"] < 1e-3
    rig = paper.test_rig(f_pwm=f)
    av = simulate(rig, u=u, t_span=(0.0, 0.6), fidelity="averaged")
    start = {"shaft.speed": float(av["shaft.speed"][-1])}
    long = simulate(rig, u=u, t_span=(0.0, 60 / f), fidelity="switched", initial_state=start)
    c = long.cycle
    w = np.mean(c["shaft.speed"][-10:])
    assert point["damping_switched"] == pytest.approx(
        -np.mean(c["damper.torque"][-10:]) / w, rel=2e-3
    )
    assert point["p_load_over_speed2_switched"] == pytest.approx(
        np.mean(c["p_rege"][-10:]) / w**2, rel=2e-3
    )
