"""The cycle tables' patch form (`patch_table`) is the interpolant `SpeedSlice` reads.

A synthetic table (no circuit runs): values from a function with a kink in the command
and isolated nodes at 0, 0.5 and 1 whose values differ from their neighbours' limits.
The patches must reproduce `SpeedSlice` at the effective command everywhere: inside
cells, at and next to isolated nodes, outside the speed range (clamped), through an
identity map and through a staircase of rounded commands.
"""

from __future__ import annotations

import numpy as np
import pytest

from cosim.engines.cycle_table import Axis, CycleTable, SpeedSlice, patch_table


def _table() -> CycleTable:
    speed = Axis(np.array([1e-9, 0.5, 1.5, 2.0, 4.0, 7.0, 8.0]))
    u = np.array([0.0, 1e-7, 0.1, 0.25, 0.4, 0.5 - 1e-7, 0.5, 0.5 + 1e-7, 0.7, 0.9, 1 - 1e-7, 1.0])
    command = Axis(u, kinks=frozenset({0.4}), isolated=frozenset({0.0, 0.5, 1.0}))
    w, c = np.meshgrid(speed.nodes, u, indexing="ij")
    values = np.stack([np.sin(w) * np.abs(c - 0.4) + w * c, np.exp(-w) + c**3], axis=-1)
    values[:, [0, 6, 11], :] += 3.0  # isolated nodes: values of their own
    return CycleTable([speed, command], values, {"X": slice(0, 2)}, tolerance=1e-3)


@pytest.mark.parametrize("rounded", [False, True])
def test_patches_equal_the_speed_slices(rounded: bool) -> None:
    table = _table()
    rows = np.array([[1.0, 0.0], [0.5, -2.0]])
    rng = np.random.default_rng(7)
    if rounded:
        # Commands rounded to 1/20 read the command at the step's middle (or an isolated one).
        breaks = np.arange(21) / 20 - 0.025
        breaks[0] = 0.0
        values = np.clip(np.arange(21) / 20, 0.0, 1.0)
        staircase = (breaks, values)
    else:
        staircase = None
    pt = patch_table(table, rows, staircase)
    us = np.concatenate([rng.uniform(0, 1, 60), [0.0, 1.0, 0.5, 0.5 + 1e-13, 0.5 + 5e-8, 0.4]])
    for u in us:
        if rounded:
            u_eff = float(values[np.searchsorted(breaks, u, side="right") - 1])
        else:
            u_eff = float(u)
        ref = SpeedSlice(table, u_eff)
        for w in np.concatenate([rng.uniform(-1.0, 9.0, 12), [0.0, 8.0, 1e-9]]):
            want = rows @ ref.at(float(w))
            got = pt(float(w), float(u))
            assert np.allclose(got, want, rtol=1e-11, atol=1e-11), (u, w, got, want)
