"""Report-ready figures: panels in a grid, every design point labelled, no hidden curves."""

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pandas as pd
from matplotlib.image import imread

from cosim.studies.design import DesignStudy
from cosim.studies.pwm_study import LOSS_KINDS, RESULT_UNITS, plot_study
from cosim.studies.rig_figure import draw


def _study(n_u: int) -> pd.DataFrame:
    rows = []
    for k, u in enumerate(np.linspace(0.0, 1.0, n_u)):
        for f in (490.2, 5000.0, 20000.0):
            row = {name: 0.01 * (k + 1) for name in RESULT_UNITS}
            row.update({"f_pwm": f, "u": u, "f_pwm_L_over_R": f * 6e-5})
            row.update({f"loss_{kind}_switched": 0.1 * (1 + k) for kind in LOSS_KINDS})
            rows.append(row)
    return pd.DataFrame(rows)


def test_eleven_loss_panels_make_a_grid_not_a_row(tmp_path):
    plot_study(_study(11), tmp_path)
    h, w = imread(tmp_path / "losses_vs_f_pwm.png").shape[:2]
    assert w / h < 2.5, (w, h)  # was 4832 x 385 (12.6)
    assert w <= 2000


def test_every_design_point_is_labelled_with_its_gear_ratio_and_load():
    rows = [
        {
            "motor": "rig",
            "gear_ratio": n,
            "load_resistance": r,
            "f_pwm": f,
            "d_min": 0.0,
            "d_max": 1e-4 * n,
            "eta_req": 0.3 + 0.001 * r,  # equal at every f_pwm: points coincide
            "converged": 1.0,
        }
        for n in (10, 20)
        for r in (10, 25)
        for f in (490.2, 20000.0)
    ]
    fig = DesignStudy(frame=pd.DataFrame(rows), gate_logic="paper", d_req=None).figure()
    labels = [t.get_text() for t in fig.axes[0].texts]
    assert len(labels) == len(rows)
    for n in (10, 20):
        for r in (10, 25):
            assert labels.count(f"n={n}, {r} Ω") == 2
    # Coinciding points of different f_pwm differ in size, so neither hides the other.
    sizes = {tuple(c.get_sizes()) for c in fig.axes[0].collections}
    assert len(sizes) == 2


def test_rig_runs_with_equal_values_are_drawn_distinguishably():
    points = [
        {"u": u, "damping": u, "p_rege_norm": u, "p_load_over_speed2": u, "converged": True}
        for u in (0.0, 0.5, 1.0)
    ]
    runs = [
        {"f_pwm": f, "fidelity": fid, "points": points}
        for fid in ("switched", "averaged")
        for f in (490.2, 20e3)
    ]
    fig = draw({"system": "rig", "runs": runs})
    lines = [ln for ln in fig.axes[0].get_lines() if not ln.get_label().startswith("_")]
    styles = {
        (ln.get_linestyle(), ln.get_linewidth(), ln.get_marker(), ln.get_markersize())
        for ln in lines
    }
    assert len(styles) == len(lines) == 4
