"""Replays that depart from their plan are flagged, with the deviation, in rows and summary."""

import pytest
from cosim.models import paper

from cosim.optimal.cases import optimize
from cosim.optimal.replay import replay_case
from cosim.optimal.report import summary_text

QUICK = {"tolerance": 1e-6, "max_iterations": 80}


@pytest.fixture(scope="module")
def pendulum():
    return paper.pendulum_ideal_via()


def test_dynamic_plan_replay_departs_and_says_by_how_much(pendulum):
    case = optimize(pendulum, scheme="dynamic", **QUICK)
    (row,) = replay_case(case, frequencies=())  # the averaged circuit replay only
    # The plan (ideal switches) regenerates nothing; the circuit replay does, and the
    # joint leaves the plan: both are far outside what a faithful replay shows.
    assert row["plan_E_rege"] == pytest.approx(0.0, abs=1e-9)
    assert row["E_rege"] > 0.1 * row["plan_E"]
    assert row["replay_departs"] is True
    assert row["max_q_deviation"] > row["q_deviation_limit"]
    assert "rad" in row["departure"] and "η" in row["departure"]
    cols = ["system", "scheme", "replay_departs", "residual", "wall_time"]
    text = summary_text([], [], [row], cols, True, [])
    assert "**yes**" in text and "depart from their plan** (" in text
    assert row["departure"] in text


def test_faithful_replay_is_not_flagged(pendulum):
    case = optimize(pendulum, scheme="regenerative", **QUICK)
    (row,) = replay_case(case, frequencies=())
    assert row["replay_departs"] is False and row["departure"] == ""
    assert row["max_q_deviation"] < row["q_deviation_limit"]
