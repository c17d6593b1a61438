"""The rig figure drawn in a child process: the same pixels as in-process, the child ended on abort."""

import matplotlib.image as mpimg
import numpy as np

from cosim.studies.rig_figure import FigureWriter, draw


def _data() -> dict:
    us = [0.0, 0.5, 1.0]
    runs = []
    for fid, scale in (("switched", 1.0), ("averaged", 1.05)):
        pts = [
            {
                "u": u,
                "damping": scale * 2e-3 * u,
                "p_rege_norm": scale * 1e-3 * u * (1 - u),
                "p_load_over_speed2": scale * 1.2e-3 * u * (1 - u),
                "converged": not (fid == "switched" and u == 1.0),
            }
            for u in us
        ]
        runs.append({"f_pwm": 490.2, "fidelity": fid, "points": pts})
    return {"system": "test_rig", "runs": runs}


def test_child_draws_the_same_figure_as_this_process(tmp_path):
    here, child = tmp_path / "here.png", tmp_path / "child.png"
    draw(_data(), here)
    with FigureWriter() as figures:
        figures.write(_data(), child)
    a, b = mpimg.imread(here), mpimg.imread(child)
    assert a.shape == b.shape and np.array_equal(a, b)


def test_leaving_without_write_ends_the_child():
    with FigureWriter() as figures:
        child = figures._proc
    assert child is not None and child.returncode == 0
