"""The one diode-consistency search (`cosim.engines.events.search_diodes`).

Every Python path calls it: the cached-row form of the switched engine
(`switched_forms._DiodeCheck`) and `events.consistent_diodes` (solve_ivp path, averaged engine,
periodic steady state) must find the same consistent pattern from the same start, and
both stop after the same number of flips.
"""

from __future__ import annotations

import numpy as np
import pytest

from cosim.engines import events
from cosim.engines.switched_forms import _DiodeCheck
from cosim.errors import ChatteringError


@pytest.mark.parametrize("nd", [0, 1, 5, 60])
def test_a_search_that_never_settles_stops_after_the_flip_limit(nd):
    flips = []

    def never(bits):
        flips.append(bits)
        return np.ones(max(nd, 1)), None

    if nd == 0:  # nothing to flip: the pattern is consistent as it is
        assert events.search_diodes(never, 0, 0, "s", 0.0) == (0, None)
        return
    with pytest.raises(ChatteringError) as info:
        events.search_diodes(never, 0, nd, "s", 1.5)
    assert len(flips) == events.diode_flip_limit(nd) + 1  # evaluations: flips + 1
    assert events.diode_flip_limit(nd) == min(4 * nd + 8, events.MAX_DIODE_FLIPS)
    assert "\n" not in str(info.value) and "t = 1.5 s" in str(info.value)


def test_the_most_violated_diode_flips_first():
    # Diode j is violated by j + 1 while off; each flip turns one on.
    def viol(bits):
        v = np.array([-1.0 if (bits >> j) & 1 else j + 1.0 for j in range(3)])
        return v, bits

    order = []

    def recording(bits):
        order.append(bits)
        return viol(bits)

    assert events.search_diodes(recording, 0, 3, "s", 0.0)[0] == 0b111
    assert order == [0b000, 0b100, 0b110, 0b111]


def test_both_forms_find_the_same_pattern(compiled_system):
    cs = compiled_system("test_rig")
    check = _DiodeCheck(cs)
    rng = np.random.default_rng(3)
    nd = cs.diode_count
    gate_names = cs.gate_names
    agreed = 0
    for _ in range(40):
        X = cs.x0.astype(float).copy()
        X[: cs.ns] = rng.normal(0.0, 2.0, cs.ns)  # currents [A], capacitor voltages [V]
        gates = {g: bool(rng.integers(2)) for g in gate_names}
        start = tuple(bool(b) for b in rng.integers(0, 2, nd))
        gl = np.array([gates[g] for g in gate_names])
        gbits = sum(1 << i for i, on in enumerate(gl) if on)
        dbits = sum(1 << j for j, on in enumerate(start) if on)
        try:
            d_ref, cfg_ref = events.consistent_diodes(cs, X, gates, start)
        except ChatteringError:
            with pytest.raises(ChatteringError):
                check(X, gbits, gl, dbits, 0.0)
            continue
        bits, (cfg, d_on, _, _) = check(X, gbits, gl, dbits, 0.0)
        assert tuple(bool(b) for b in d_on) == d_ref
        assert cfg.key == cfg_ref.key
        assert np.all(events.diode_margins(cs, cfg.G @ X + cfg.h, cfg, d_ref) >= 0.0)
        agreed += 1
    assert agreed >= 20
