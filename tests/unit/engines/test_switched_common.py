"""PWM periods and cut points of the switched engine's Python paths."""

from __future__ import annotations

import numpy as np
import pytest
from cosim.models import paper

from cosim.engines.run import make_run
from cosim.engines.switched_common import period_cuts, periods
from cosim.inputs import make_schedule


def _run(t_span):
    rig = paper.test_rig(f_pwm=20e3)
    return make_run(rig, make_schedule(rig, t_span, u=0.3), t_span)


@pytest.mark.parametrize("t0", [0.0, 0.37])
def test_periods_start_at_whole_multiples_and_tile_the_span(t0):
    T = 1 / 20e3
    k = 1000
    run = _run((t0, t0 + k * T + 0.4 * T))
    spans = list(periods(run))
    assert len(spans) == k + 1
    starts = np.array([a for a, _ in spans])
    # No drift from summing periods: the k-th start is t0 + k T as computed directly.
    assert np.array_equal(starts, t0 + np.arange(k + 1) * T)
    assert all(b == c for (_, b), (c, _) in zip(spans[:-1], spans[1:], strict=True))
    assert spans[-1][1] == run.t_span[1]


def test_a_remainder_within_rounding_of_the_end_is_not_a_period():
    T = 1 / 20e3
    run = _run((0.0, 10 * T * (1 + 1e-13)))
    spans = list(periods(run))
    assert len(spans) == 10 and spans[-1][1] == run.t_span[1]


def test_cut_pieces_cover_the_period_between_the_gate_edges():
    rig = paper.test_rig(f_pwm=20e3)
    T = rig.pwm.period
    duties = rig.damper.gate_duties(0.3, 1)
    cuts, ivs = rig.pwm.edges(duties, 2 * T)
    p_end = 2.5 * T  # a run that ends inside the period
    pieces = period_cuts(cuts, p_end)
    assert pieces[0][0] == 2 * T and pieces[-1][1] == p_end
    assert all(b > a for a, b in pieces)
    assert all(b == c for (_, b), (c, _) in zip(pieces[:-1], pieces[1:], strict=True))
    # Every edge inside the period is a cut, and no gate changes inside a piece.
    edges = {t for iv in ivs.values() for t in iv if 2 * T < t < p_end}
    assert edges and edges <= {a for a, _ in pieces}
    for a, b in pieces:
        for on, off in ivs.values():
            assert not (a < on < b) and not (a < off < b)


def test_kernel_event_codes_decode_as_the_event_book_books_them():
    from cosim.engines.events import EventBook
    from cosim.engines.switched_common import kernel_events

    names = ["S1_Q2.body_diode", "S3.avalanche"]
    rng = np.random.default_rng(5)
    codes = rng.integers(-3, 2 * len(names), size=500)
    times = np.arange(len(codes)) * 1e-3  # far apart: no pile
    book = EventBook("test", 1e-6)
    for t, code in zip(times, codes.tolist(), strict=True):
        if code >= 0:  # the kernel's convention: odd codes were conducting
            book.record(t, f"{names[code // 2]}:{'off' if code % 2 else 'on'}")
        else:
            book.record(t, "direction" if code == -1 else "breakaway")
    want = book.log()
    got = kernel_events(times, codes.astype(np.int32), names)
    assert got.kinds == want.kinds
    assert list(got.counts.items()) == list(want.counts.items())
    assert np.array_equal(got.times, want.times)
    empty = kernel_events(np.zeros(0), np.zeros(0, dtype=np.int32), names)
    assert empty.kinds == [] and empty.counts == {}
