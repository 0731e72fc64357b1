"""Whole lines the flight recording draws on the mission timeline: the flown trail and the replans.

Split from :mod:`mecflight.viz.recorder` (whose :class:`~mecflight.viz.recorder.Recorder` calls these with its
open stream). Entities (docs/design.md §10):

* ``world/uav/<m>/flown_trail/<k>``: the flown trail, one segment of ``TRAIL_SEGMENT_POINTS`` points each;
* ``world/uav/<m>/replanned``: the plan in effect after each replan (the UAV's colour), from its effect time;
* ``world/uav/<m>/superseded``: the path that replan replaced, greyed, from the same time;
* ``events/replans``: one text line per replan (version, trigger, predicted ρ of the remaining horizon);
* ``metrics/replan/rho_before``, ``metrics/replan/rho_after``: those two ρ as scalars at the effect time.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mecflight.viz.style import TIMELINE, TRAIL_SEGMENT_POINTS, uav_color

__all__ = ["SUPERSEDED_COLOR", "extend_trail", "log_replan"]

SUPERSEDED_COLOR = (120, 120, 120)


def extend_trail(rr: Any, rec: Any, trails: dict, uav_id: int | str, t: np.ndarray, pos: np.ndarray) -> None:
    """Grow the flown trail: one row per flush on the current segment entity ``flown_trail/<k>``; a new
    segment (starting at the last point) every TRAIL_SEGMENT_POINTS points. ``trails``: uav → (k, parts),
    updated; t (K,), pos (K, 3)."""
    k, parts = trails.get(uav_id, (-1, []))
    start = 0
    while start < len(t):
        have = sum(len(p) for p in parts)
        if k < 0 or have >= TRAIL_SEGMENT_POINTS:
            parts = [parts[-1][-1:]] if parts else []
            have = len(parts)
            k += 1
            rec.log(f"world/uav/{uav_id}/flown_trail/{k}", rr.LineStrips3D.from_fields(
                colors=[uav_color(uav_id)], radii=rr.Radius.ui_points(2.0)), static=True)
        take = min(len(t) - start, TRAIL_SEGMENT_POINTS - have)
        parts.append(pos[start:start + take])
        start += take
        rec.send_columns(f"world/uav/{uav_id}/flown_trail/{k}",
                         [rr.TimeColumn(TIMELINE, duration=t[start - 1:start])],
                         rr.LineStrips3D.columns(strips=[np.concatenate(parts)]))
    trails[uav_id] = (k, parts)


def log_replan(rr: Any, rec: Any, effect_s: float, version: int, trigger: str, old_pos_m: np.ndarray,
               new_pos_m: np.ndarray, first_slot: int, altitude_m: float, rho_before: float = float("nan"),
               rho_after: float = float("nan"), changed: tuple[int, ...] | None = None) -> None:
    """One accepted replan at mission time ``effect_s``: old_pos_m, new_pos_m (n_uav, n_slot, 2) the plans
    before and after (area frame); the paths drawn are the slots from ``first_slot`` on of the UAVs in
    ``changed`` (None: every UAV whose path moved)."""
    old, new = np.asarray(old_pos_m, dtype=float), np.asarray(new_pos_m, dtype=float)
    if old.shape != new.shape or old.ndim != 3 or old.shape[2] != 2:
        raise ValueError(f"log_replan: old and new positions (n_uav, n_slot, 2), got {old.shape} and {new.shape}")
    if changed is None:
        changed = tuple(m for m in range(new.shape[0]) if not np.array_equal(old[m, first_slot:], new[m, first_slot:]))
    time = [rr.TimeColumn(TIMELINE, duration=np.array([effect_s], dtype=float))]
    z = np.full((new.shape[1] - first_slot, 1), float(altitude_m))
    for m in changed:
        for path, pos, color in ((f"world/uav/{m}/replanned", new, uav_color(m)),
                                 (f"world/uav/{m}/superseded", old, SUPERSEDED_COLOR)):
            strip = np.hstack([pos[m, first_slot:], z])
            width = -1.0 if path.endswith("superseded") else -2.0  # negative: UI points
            rec.send_columns(path, time, rr.LineStrips3D.columns(strips=[strip], colors=[color],
                                                                 radii=np.full(1, width, dtype=np.float32)))
    rec.send_columns("events/replans", time, rr.TextLog.columns(
        text=[f"replan v{version} ({trigger}) from slot {first_slot}: predicted ρ {rho_before:.4f} → "
              f"{rho_after:.4f}, UAVs {', '.join(map(str, changed)) or 'none'}"], level=["INFO"]))
    for name, value in (("rho_before", rho_before), ("rho_after", rho_after)):
        rec.send_columns(f"metrics/replan/{name}", time, rr.Scalars.columns(scalars=np.array([value], dtype=float)))
