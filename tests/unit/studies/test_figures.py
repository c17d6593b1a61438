"""Study figures with many series: distinct colours, legend outside the axes."""

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pandas as pd
import pytest
from matplotlib.colors import to_rgba

from cosim.studies.figures import series_colours
from cosim.studies.pwm_study import LOSS_KINDS, RESULT_UNITS, plot_study


def _frame(n_u: int) -> pd.DataFrame:
    f = np.geomspace(100.0, 1e5, 5)
    rows = []
    for k, u in enumerate(np.linspace(0.05, 0.95, n_u)):
        for fk in f:
            row = {name: 0.01 * (k + 1) for name in RESULT_UNITS}
            row.update({"f_pwm": fk, "u": u, "f_pwm_L_over_R": fk * 6e-5})
            row.update({f"loss_{kind}_switched": 0.1 for kind in LOSS_KINDS})
            rows.append(row)
    return pd.DataFrame(rows)


@pytest.mark.parametrize("n", [3, 10, 13, 25])
def test_series_colours_are_distinct(n):
    colours = {tuple(np.round(to_rgba(c), 3)) for c in series_colours(n)}
    assert len(colours) == n


def test_thirteen_commands_each_get_a_colour_and_the_legend_is_outside(tmp_path):
    figs = plot_study(_frame(13), tmp_path)
    fig = figs["errors_vs_f_pwm"]
    fig.canvas.draw()
    ax = fig.axes[0]
    colours = {to_rgba(line.get_color()) for line in ax.get_lines() if line.get_label()[0] != "_"}
    assert len(colours) == 13
    legend = ax.get_legend()
    renderer = fig.canvas.get_renderer()
    box, axes_box = legend.get_window_extent(renderer), ax.get_window_extent(renderer)
    assert box.x0 >= axes_box.x1  # entirely right of the axes: no data hidden
    assert (tmp_path / "errors_vs_f_pwm.png").exists()
