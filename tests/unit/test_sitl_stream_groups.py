"""StreamTable.due_by_row is due() grouped by row: the same streams, in the same order, rescheduled the same."""

from __future__ import annotations

import itertools

import numpy as np

from sitl.streams import STREAMABLE, StreamTable


def _table(seed: int) -> StreamTable:
    rng = np.random.default_rng(seed)
    table = StreamTable(7)
    for row, col in itertools.product(range(7), range(len(STREAMABLE))):
        if rng.random() < 0.6:
            table.set(row, col, float(rng.choice([0.02, 0.05, 1 / 30, 0.2, 1.0])), float(rng.uniform(0.0, 0.1)))
    return table


def test_due_by_row_groups_due_by_row_in_order():
    plain, grouped = _table(3), _table(3)
    seen_groups = 0
    for k in range(1, 200):
        t = 0.02 * k
        rows, columns = plain.due(t)
        want = [(row, [c for _r, c in run]) for row, run in itertools.groupby(zip(rows, columns), lambda rc: rc[0])]
        got = grouped.due_by_row(t)
        assert got == want
        seen_groups += len(got)
        assert np.array_equal(plain.next_s, grouped.next_s)
    assert seen_groups > 200  # several rows were due at most steps
    assert StreamTable(0).due_by_row(1.0) == []
