"""Read a saved rerun recording back, for tests: entity path -> rows per timeline.

A thin layer over ``rerun.chunk.RrdReader``; the product writes recordings,
only the tests read them (tests/integration/test_viz_sinks.py, test_fly_mission.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mecflight.viz import TIMELINE

__all__ = ["RrdEntity", "read_rrd"]


@dataclass(eq=False)
class RrdEntity:
    """One entity of a saved recording.

    static: component -> instances of its last static row (e.g. ``"LineStrips3D:strips"``).
    times: timeline -> (n_rows,) times sorted ascending (seconds for mission_time, ints for iteration).
    rows: timeline -> component -> per-row instance lists, in the order of ``times``.
    """

    path: str
    static: dict[str, list]
    times: dict[str, np.ndarray]
    rows: dict[str, dict[str, list]]

    def n_rows(self, timeline: str = TIMELINE) -> int:
        return int(self.times[timeline].size) if timeline in self.times else 0


def read_rrd(path: str | Path) -> dict[str, RrdEntity]:
    """Read a ``.rrd`` file with ``rerun.chunk.RrdReader``: entity path (no leading ``/``) -> data."""
    import pyarrow as pa
    import pyarrow.compute as pc
    from rerun.chunk import RrdReader

    pending: dict[str, dict[str, list]] = {}  # path -> timeline -> [(times, {component: values})]
    out: dict[str, RrdEntity] = {}
    for chunk in RrdReader(str(path)).stream():
        key = chunk.entity_path.lstrip("/")
        entity = out.setdefault(key, RrdEntity(key, {}, {}, {}))
        batch = chunk.to_record_batch()
        names = [n for n in batch.schema.names if n != "rerun.controls.RowId"]
        timelines = [n for n in names if n in chunk.timeline_names]
        components = [n for n in names if n not in timelines]
        if chunk.is_static:
            for c in components:
                values = batch.column(c).to_pylist()
                if values:
                    entity.static[c] = values[-1]
            continue
        for tl in timelines:
            col = batch.column(tl)
            if pa.types.is_duration(col.type):
                times = pc.cast(col, pa.int64()).to_numpy(zero_copy_only=False) / 1e9
            else:
                times = pc.cast(col, pa.int64()).to_numpy(zero_copy_only=False)
            pending.setdefault(key, {}).setdefault(tl, []).append(
                (times, {c: batch.column(c).to_pylist() for c in components}))
    for key, by_timeline in pending.items():
        entity = out[key]
        for tl, parts in by_timeline.items():
            times = np.concatenate([p[0] for p in parts])
            comps = sorted({c for _, cols in parts for c in cols})
            merged = {c: [v for t, cols in parts for v in cols.get(c, [None] * len(t))] for c in comps}
            order = np.argsort(times, kind="stable")
            entity.times[tl] = times[order]
            entity.rows[tl] = {c: [vals[i] for i in order] for c, vals in merged.items()}
    return out
