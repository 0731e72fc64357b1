"""report.json's ``mission`` block (``fly --mode mission``): what was uploaded, and the flown timing against the plan.

Waypoints at the slot boundaries fix where the vehicle passes, not when, so the block measures *when*:

``lateness_s[n]``  for slot boundary n of a UAV, the time the vehicle passed boundary n's waypoint minus the
    plan's time for it (slot 0 of the mission clock + n · slot), mission seconds, positive = late. *Passed* is
    when the flown track (LOCAL_POSITION_NED through the vehicle's measured home, time_boot_ms mapped onto the
    mission clock as for ``tracking_rms_m``) crosses the line through the waypoint along the bisector of its
    corner — the vehicle's own MISSION_ITEM_REACHED rule for a waypoint it flies through; null where the track
    never crossed (the flight ended first) or crossed during a telemetry gap over 1 s (a link outage).
``lateness_p95_s`` / ``lateness_max_s``  of |lateness| over the UAV's boundaries (and, at the top, the fleet's);
``reached_lateness_p95_s``  the same from the arrival times of the vehicle's MISSION_ITEM_REACHED messages
    (link latency included; a cross-check from the vehicle's side);
``items`` / ``upload``  items per list (mission, fence, rally) and how each upload ended (``accepted`` or
    ``unconfirmed`` — every item sent, the ACK lost — then ``verified``: the download matched);
``left_mission``  the mode the vehicle switched to when it left the mission other than to land or return.

``comparison``: the realised objective (ρ with the plan's weights, as ``realized.objective``) against the
plan's and, with ``fly --compare REPORT.json``, against an offboard flight of the same plan
(``offboard_objective``, ``objective_vs_offboard`` = mission / offboard − 1).

:func:`mission_record` builds it; :class:`MissionReport` round-trips through JSON like the other blocks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, Mapping

import numpy as np

from mecflight.bridge.common import PositionVelocityNed, columns
from mecflight.tracking import boot_to_clock, json_number as _num

__all__ = ["MissionComparison", "MissionReport", "MissionUav", "check_comparable", "mission_record", "passing_times"]


@dataclass(frozen=True)
class MissionUav:
    uav: int
    items: Mapping[str, int]
    upload: Mapping[str, str]
    runup_s: float | None
    started_s: float | None  # MISSION_START at the start item, mission seconds from slot 0
    lateness_s: tuple[float | None, ...]
    lateness_p95_s: float | None
    lateness_max_s: float | None
    reached_lateness_p95_s: float | None
    left_mission: str | None

    def to_json(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["items"], d["upload"], d["lateness_s"] = dict(self.items), dict(self.upload), list(self.lateness_s)
        return d

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> "MissionUav":
        values = {f.name: d[f.name] for f in fields(cls)}
        values["lateness_s"] = tuple(d["lateness_s"])
        return cls(**values)


@dataclass(frozen=True)
class MissionComparison:
    planned_objective: float | None
    objective: float | None
    offboard_objective: float | None = None
    objective_vs_offboard: float | None = None  # mission / offboard − 1
    offboard_report: str | None = None

    def to_json(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> "MissionComparison":
        return cls(**{f.name: d[f.name] for f in fields(cls)})


@dataclass(frozen=True)
class MissionReport:
    mode: str
    uavs: tuple[MissionUav, ...]
    lateness_p95_s: float | None
    lateness_max_s: float | None
    comparison: MissionComparison | None

    def to_json(self) -> dict[str, Any]:
        return {"mode": self.mode, "uavs": [u.to_json() for u in self.uavs], "lateness_p95_s": self.lateness_p95_s,
                "lateness_max_s": self.lateness_max_s,
                "comparison": None if self.comparison is None else self.comparison.to_json()}

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> "MissionReport":
        return cls(d["mode"], tuple(MissionUav.from_json(u) for u in d["uavs"]), d["lateness_p95_s"],
                   d["lateness_max_s"], None if d["comparison"] is None else MissionComparison.from_json(d["comparison"]))


def _unit(v: np.ndarray) -> np.ndarray:
    r = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.where(r > 1e-9, v / np.where(r > 1e-9, r, 1.0), 0.0)


def passing_times(t_s: np.ndarray, xy_m: np.ndarray, waypoints_m: np.ndarray, before_m: np.ndarray,
                  after_m: np.ndarray, max_gap_s: float = 1.0) -> np.ndarray:
    """(K,) when a track ``xy_m`` (n, 2) at sorted times ``t_s`` (n,) first crosses, in order, the bisector line of
    each waypoint's corner (waypoint k entered from ``before_m[k]``, left towards ``after_m[k]``); NaN if never,
    or when the crossing falls between samples more than ``max_gap_s`` apart (a link outage: not measured)."""
    normal = _unit(_unit(waypoints_m - before_m) + _unit(after_m - waypoints_m))
    out = np.full(len(waypoints_m), np.nan)
    i0 = 0
    for k in range(len(waypoints_m)):
        f = (xy_m[i0:] - waypoints_m[k]) @ normal[k]
        hit = np.nonzero((f[1:] >= 0.0) & (f[:-1] < 0.0))[0]
        if len(hit) == 0:
            break
        i = i0 + int(hit[0])
        fa, fb = f[i - i0], f[i - i0 + 1]
        if t_s[i + 1] - t_s[i] <= max_gap_s:
            out[k] = t_s[i] + (t_s[i + 1] - t_s[i]) * (-fa / (fb - fa))
        i0 = i
    return out


def _p95(x: np.ndarray) -> float | None:
    x = np.abs(x[np.isfinite(x)])
    return _num(float(np.percentile(x, 95)), 4) if len(x) else None


def _max(x: np.ndarray) -> float | None:
    x = np.abs(x[np.isfinite(x)])
    return _num(float(x.max()), 4) if len(x) else None


def _uav(run, result) -> tuple[MissionUav, np.ndarray]:
    mr = run.mission
    fm = mr.mission
    plan, sp, t0 = result.plan, result.setpoints, result.t0_s
    n_slot = plan.scenario.time.n_slots
    late = np.full(n_slot, np.nan)
    reached_late = np.full(n_slot, np.nan)
    zero = None if (t0 is None or sp is None) else t0 + sp.mission_start_s
    local = columns(run.telemetry.local, PositionVelocityNed)
    if zero is not None and run.frame is not None and len(local.t_s) >= 2 and mr.start_s is not None:
        fit = boot_to_clock(local)
        t = fit[0] * local.boot_s + fit[1]
        order = np.argsort(t, kind="stable")
        t, ned = t[order], local.ned_m[order]
        keep = t >= mr.start_s - 0.5
        xy = run.frame.to_area(ned[keep])[:, :2]
        path = np.asarray(fm.path_m, dtype=float)  # the corners are the path's, boundaries every legs_per_slot
        before = np.vstack([np.asarray(fm.runup_m, dtype=float)[None, :], path[:-1]])
        after = np.vstack([path[1:], 2 * path[-1:] - path[-2:-1]]) if len(path) > 1 else path + np.array([[1.0, 0.0]])
        sub = fm.legs_per_slot
        if len(xy) >= 2:
            late = passing_times(t[keep], xy, path[::sub], before[::sub], after[::sub]) \
                - (zero + np.arange(n_slot) * sp.slot_s)
        seq_to_slot = {mr.seq(i): n for n, i in enumerate(fm.boundary_index)}
        for t_r, seq in run.backend.progress.reached:
            n = seq_to_slot.get(seq)
            if n is not None and t_r >= mr.start_s and math.isnan(reached_late[n]):
                reached_late[n] = t_r - (zero + n * sp.slot_s)
    started = None if (mr.start_s is None or zero is None) else _num(mr.start_s - zero, 3)
    return MissionUav(uav=run.index, items=dict(mr.items), upload=dict(mr.upload), runup_s=_num(mr.runup_s, 3),
                      started_s=started, lateness_s=tuple(_num(x, 4) for x in late), lateness_p95_s=_p95(late),
                      lateness_max_s=_max(late), reached_lateness_p95_s=_p95(reached_late),
                      left_mission=mr.left_mission), late


def mission_record(result, realized_objective: float | None, offboard: Any | None = None,
                   offboard_path: str | None = None) -> dict[str, MissionReport]:
    """``{"mission": MissionReport}`` for ``dataclasses.replace`` of the report; ``offboard`` a
    :class:`~mecflight.report.FlightReport` of an offboard flight of the same plan, or None."""
    rows: list[MissionUav] = []
    all_late: list[np.ndarray] = []
    for run in result.vehicles:
        if run.mission is None:
            continue
        row, late = _uav(run, result)
        rows.append(row)
        all_late.append(late)
    late = np.concatenate(all_late) if all_late else np.zeros(0)
    planned = result.plan.metrics.objective
    comparison = MissionComparison(planned_objective=_num(planned, 9), objective=_num(realized_objective, 9))
    if offboard is not None:
        off = offboard.realized.objective if offboard.realized is not None else None
        vs = None if off in (None, 0) or realized_objective is None else _num(realized_objective / off - 1.0, 6)
        comparison = MissionComparison(comparison.planned_objective, comparison.objective, _num(off, 9), vs,
                                       offboard_path)
    return {"mission": MissionReport(mode="mission", uavs=tuple(rows), lateness_p95_s=_p95(late),
                                     lateness_max_s=_max(late), comparison=comparison)}


def check_comparable(offboard: Any, plan, path: str) -> None:
    """InputError unless ``offboard`` is a finished offboard flight of ``plan`` (same method, seed and metrics)."""
    from planner.errors import InputError

    if offboard.mission is not None:
        raise InputError("compare", path, "is a mission flight's report; give an offboard flight's")
    if offboard.method != plan.method or offboard.seed != plan.instance.seed or \
            not _same(offboard.planned.get("objective"), plan.metrics.objective):
        raise InputError("compare", path, f"flew another plan ({offboard.method}, seed {offboard.seed}, planned "
                         f"objective {offboard.planned.get('objective')}); give a flight of this plan")
    if offboard.realized is None or offboard.realized.objective is None:
        raise InputError("compare", path, "has no realised objective (no tasks dispatched or no flown energy)")


def _same(a: float | None, b: float) -> bool:
    return a is not None and math.isclose(float(a), float(b), rel_tol=1e-9, abs_tol=1e-12)
