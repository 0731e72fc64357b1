"""A plan as ground-station missions: QGroundControl ``.plan`` files and ``QGC WPL 110`` text files.

Per UAV the mission is: take-off at the start point to the plan's altitude,
``DO_CHANGE_SPEED`` to the first slot's mean speed, one ``NAV_WAYPOINT`` per
slot boundary (a new ``DO_CHANGE_SPEED`` before a slot whose mean speed
differs from the last one set by more than ``speed_step_m_s``), then
``NAV_LAND`` at the last boundary or ``NAV_RETURN_TO_LAUNCH`` (the scenario's
``flight.end_action``). Waypoints fix *where* the vehicle passes, not *when*;
the speed items bring the timing close to the plan's slots.

The geofence is the area rectangle as an inclusion polygon and every
no-fly zone of the scenario (:func:`scenario_zones`, the zone itself) and
every extra :class:`ExclusionZone` (grown by its margin) as an exclusion
polygon or circle; the rally points are the start points at the plan's altitude.

Coordinates: area frame → WGS-84 through :func:`mecflight.frames.geodetic_from_area`
at the scenario's origin. Altitudes are relative to home (``MAV_FRAME_GLOBAL_RELATIVE_ALT``):
the plan's altitude is height above the origin's tangent plane, which
differs from height above a start point by less than the Earth's curvature
over the area (≈ 1 m for the default area; docs/design.md §7).

Formats (docs/flying.md, "Missions"):

* ``qgc-plan`` — ``uavN.plan``: JSON with ``fileType "Plan"``, ``version 1``,
  ``mission`` (``SimpleItem`` s), ``geoFence`` (polygons, circles) and
  ``rallyPoints``, as QGroundControl documents its plan file;
* ``wpl`` — ``uavN.waypoints`` (the mission, home as item 0 as Mission
  Planner and MAVProxy expect), ``uavN.fence.waypoints`` and
  ``uavN.rally.waypoints`` (the same text format with fence/rally items, as
  MAVProxy's ``fence load`` / ``rally load`` read it).
"""

from __future__ import annotations

import enum
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from planner.errors import InputError
from planner.plan import Plan

from .frames import Geodetic, geodetic_from_area

__all__ = ["ExclusionZone", "ExportResult", "FlightMission", "MissionFormat", "MissionItem", "UavMission",
           "export_mission", "flight_missions", "scenario_zones", "uav_missions"]

# MAV_CMD / MAV_FRAME numbers used here
NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_RTL, NAV_LAND, NAV_TAKEOFF, DO_CHANGE_SPEED = 16, 17, 20, 21, 22, 178
FENCE_POLYGON_INCLUSION, FENCE_POLYGON_EXCLUSION, FENCE_CIRCLE_EXCLUSION, RALLY_POINT = 5001, 5002, 5004, 5100
FRAME_GLOBAL, FRAME_MISSION, FRAME_GLOBAL_RELATIVE_ALT = 0, 2, 3
_FIRMWARE = {"px4": 12, "ardupilot": 3}  # MAV_AUTOPILOT, as the .plan's firmwareType
_MAV_TYPE_QUADROTOR = 2


class MissionFormat(str, enum.Enum):
    QGC_PLAN = "qgc-plan"
    WPL = "wpl"


@dataclass(frozen=True)
class ExclusionZone:
    """A no-fly zone in the area frame: a circle (``center_m``, ``radius_m``) or a convex ``polygon_m``.

    ``margin_m`` grows it outward for the fence (a circle's radius; a polygon's edges, mitred).
    """

    center_m: tuple[float, float] | None = None
    radius_m: float = 0.0
    polygon_m: tuple[tuple[float, float], ...] = ()
    margin_m: float = 0.0

    def grown_polygon_m(self) -> np.ndarray:
        """(k, 2) the polygon with every edge moved out by margin_m (vertices counter-clockwise)."""
        p = np.asarray(self.polygon_m, dtype=float)
        x, y = p[:, 0], p[:, 1]
        if 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) < 0:
            p = p[::-1]
        if self.margin_m <= 0:
            return p
        edge = np.roll(p, -1, axis=0) - p  # edge k: p[k] -> p[k+1]
        normal = np.column_stack([edge[:, 1], -edge[:, 0]]) / np.linalg.norm(edge, axis=1)[:, None]  # outward (CCW)
        prev = np.roll(normal, 1, axis=0)  # the edge ending at vertex k
        bisector = normal + prev
        # moving both adjacent edges out by m puts the vertex m / cos(θ/2) out along the bisector
        scale = self.margin_m / np.maximum(np.sum(bisector * normal, axis=1), 1e-9)
        return p + bisector * scale[:, None]


@dataclass(frozen=True)
class MissionItem:
    """One item as MISSION_ITEM_INT carries it; lat/lon in degrees (0 when not positional)."""

    command: int
    frame: int
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    lat_deg: float = 0.0
    lon_deg: float = 0.0
    alt_m: float = 0.0

    @property
    def params(self) -> tuple[float, float, float, float, float, float, float]:
        return (self.param1, self.param2, self.param3, self.param4, self.lat_deg, self.lon_deg, self.alt_m)


@dataclass(frozen=True)
class UavMission:
    """UAV ``uav`` (1-based, its MAVLink system id in the SITL): its home and its three item lists."""

    uav: int
    home: Geodetic
    mission: tuple[MissionItem, ...]
    fence: tuple[MissionItem, ...]
    rally: tuple[MissionItem, ...]
    inclusion_polygons: tuple[tuple[tuple[float, float], ...], ...]  # (lat, lon) vertices
    exclusion_polygons: tuple[tuple[tuple[float, float], ...], ...]
    exclusion_circles: tuple[tuple[float, float, float], ...]  # (lat, lon, radius m)
    cruise_speed_m_s: float


@dataclass(frozen=True)
class ExportResult:
    format: MissionFormat
    files: tuple[Path, ...]
    missions: tuple[UavMission, ...]


def _latlon(origin: Geodetic, xy_m) -> tuple[np.ndarray, np.ndarray]:
    xy = np.asarray(xy_m, dtype=float).reshape(-1, 2)
    lat, lon, _alt = geodetic_from_area(origin, np.column_stack([xy, np.zeros(len(xy))]))
    return np.atleast_1d(lat), np.atleast_1d(lon)


def _inside(points_m: np.ndarray, poly_m: np.ndarray) -> np.ndarray:
    """(k,) which of points (k, 2) lie inside the convex CCW polygon (v, 2)."""
    edge = np.roll(poly_m, -1, axis=0) - poly_m
    rel = points_m[:, None, :] - poly_m[None, :, :]
    cross = edge[None, :, 0] * rel[..., 1] - edge[None, :, 1] * rel[..., 0]
    return np.all(cross > 0, axis=1)


def _check_zones(zones: Sequence[ExclusionZone], starts_m: np.ndarray) -> None:
    """Well-formed zones, none (with its margin) over a start point: that fence would ground the UAV."""
    for k, z in enumerate(zones):
        where = f"no_fly[{k}]"
        if (z.center_m is None) == (not z.polygon_m):
            raise InputError("zones", where, "give either center_m and radius_m or polygon_m")
        if z.center_m is not None and not (math.isfinite(z.radius_m) and z.radius_m > 0):
            raise InputError("zones", where, f"radius_m must be > 0, got {z.radius_m!r}")
        if z.polygon_m and len(z.polygon_m) < 3:
            raise InputError("zones", where, "polygon_m needs at least 3 vertices")
        if not (math.isfinite(z.margin_m) and z.margin_m >= 0):
            raise InputError("zones", where, f"margin_m must be >= 0, got {z.margin_m!r}")
        if z.center_m is not None:
            inside = np.hypot(*(starts_m - np.asarray(z.center_m, dtype=float)).T) < z.radius_m + z.margin_m
        else:
            inside = _inside(starts_m, z.grown_polygon_m())
        if inside.any():
            m = int(np.argmax(inside))
            raise InputError("zones", where, f"covers UAV {m + 1}'s start point {tuple(starts_m[m].tolist())} "
                             "(with its margin): the fence would exclude the take-off")


def scenario_zones(scenario) -> tuple[ExclusionZone, ...]:
    """The scenario's ``[[no_fly]]`` zones as fence exclusions: the zone itself, not grown by its margin_m. The
    plan keeps the margin (planner.keepout), so the margin is the flight's room for tracking errors before the
    autopilot's fence action; a fence at the margin would be grazed by every plan whose zone binds."""
    return tuple(ExclusionZone(center_m=z.center_m, radius_m=z.radius_m or 0.0, polygon_m=z.polygon_m)
                 for z in scenario.no_fly)


def uav_missions(plan: Plan, zones: Sequence[ExclusionZone] = (), *, accept_radius_m: float = 2.0,
                 speed_step_m_s: float = 0.5) -> tuple[UavMission, ...]:
    """Every UAV's mission, fence and rally items for ``plan`` (see the module docstring)."""
    sc = plan.scenario
    origin = Geodetic.from_origin(sc.origin)
    uav = sc.uav
    pos = np.asarray(plan.decisions.pos_m, dtype=float)  # (n_uav, n_slot, 2)
    n_uav, n_slot, _ = pos.shape
    slot_s = sc.time.slot_s
    alt = float(uav.altitude_m)
    starts = np.asarray(uav.start_pos_m, dtype=float).reshape(n_uav, 2)
    zones = (*scenario_zones(sc), *zones)
    _check_zones(zones, starts)

    area = np.array([[0.0, 0.0], [sc.area.size_x_m, 0.0], [sc.area.size_x_m, sc.area.size_y_m], [0.0, sc.area.size_y_m]])
    lat, lon = _latlon(origin, area)
    inclusion = (tuple(zip(lat.tolist(), lon.tolist())),)
    excl_polys, excl_circles = [], []
    for z in zones:
        if z.center_m is not None:
            clat, clon = _latlon(origin, z.center_m)
            excl_circles.append((float(clat[0]), float(clon[0]), float(z.radius_m + z.margin_m)))
        else:
            plat, plon = _latlon(origin, z.grown_polygon_m())
            excl_polys.append(tuple(zip(plat.tolist(), plon.tolist())))
    fence = [MissionItem(FENCE_POLYGON_INCLUSION, FRAME_GLOBAL, float(len(p)), lat_deg=a, lon_deg=b)
             for p in inclusion for a, b in p]
    fence += [MissionItem(FENCE_POLYGON_EXCLUSION, FRAME_GLOBAL, float(len(p)), lat_deg=a, lon_deg=b)
              for p in excl_polys for a, b in p]
    fence += [MissionItem(FENCE_CIRCLE_EXCLUSION, FRAME_GLOBAL, r, lat_deg=a, lon_deg=b) for a, b, r in excl_circles]
    slat, slon = _latlon(origin, starts)
    rally = tuple(MissionItem(RALLY_POINT, FRAME_GLOBAL_RELATIVE_ALT, lat_deg=float(a), lon_deg=float(b), alt_m=alt)
                  for a, b in zip(slat, slon))
    _hl, _ho, home_alt = geodetic_from_area(origin, np.column_stack([starts, np.zeros(n_uav)]))
    home_alt = np.atleast_1d(home_alt)

    seg_speed = np.linalg.norm(np.diff(pos, axis=1), axis=2) / slot_s  # (n_uav, n_slot - 1)
    v_min = 1.0
    seg_speed = np.clip(seg_speed, v_min, uav.speed_max_m_s)
    out = []
    for m in range(n_uav):
        wlat, wlon = _latlon(origin, pos[m])
        items = [MissionItem(NAV_TAKEOFF, FRAME_GLOBAL_RELATIVE_ALT, lat_deg=float(slat[m]), lon_deg=float(slon[m]),
                             alt_m=alt)]
        # to the first boundary at the first slot's speed; the plan starts its clock there
        speeds = np.concatenate([seg_speed[m, :1], seg_speed[m]])
        last = math.nan
        for n in range(n_slot):
            v = float(np.round(speeds[n], 2))
            if not abs(v - last) <= speed_step_m_s:
                items.append(MissionItem(DO_CHANGE_SPEED, FRAME_MISSION, 1.0, v, -1.0))
                last = v
            items.append(MissionItem(NAV_WAYPOINT, FRAME_GLOBAL_RELATIVE_ALT, 0.0, accept_radius_m,
                                     lat_deg=float(wlat[n]), lon_deg=float(wlon[n]), alt_m=alt))
        if sc.flight.end_action == "rtl":
            items.append(MissionItem(NAV_RTL, FRAME_MISSION))
        else:
            items.append(MissionItem(NAV_LAND, FRAME_GLOBAL_RELATIVE_ALT, lat_deg=float(wlat[-1]),
                                     lon_deg=float(wlon[-1]), alt_m=0.0))
        out.append(UavMission(m + 1, Geodetic(float(slat[m]), float(slon[m]), float(home_alt[m])), tuple(items),
                              tuple(fence), rally, inclusion, tuple(excl_polys), tuple(excl_circles),
                              float(np.max(seg_speed[m]))))
    return tuple(out)


# ---------------------------------------------------------------- the missions `fly --mode mission` uploads

# How the speed items allow for the autopilot (docs/flying.md, "Missions"): a speed change is a velocity step through
# the vehicle's velocity loop (time constant SPEED_RESPONSE_S) at most at the scenario's acceleration, so a slot
# entered at the old speed covers less (more) than speed × slot; each slot's item is raised (lowered) to make it up.
SPEED_RESPONSE_S = 0.25
RUNUP_CRUISE_S = 2.0  # the run-up is at the first slot's speed this long before slot boundary 0
TRANSIT_SPEED_M_S = 15.0  # take-off point → run-up point (PX4's MPC_XY_CRUISE default)
BRAKE_ACCEL_FRACTION = 0.5  # autopilots brake for a stop point at about this share of their acceleration limit
FLY_ACCEPT_RADIUS_M = 2.0
LEG_S = 1.0  # at most this long a leg between the path's waypoints (the slot split evenly)


@dataclass(frozen=True)
class FlightMission:
    """What ``fly --mode mission`` uploads for one UAV, and where the plan's slot boundaries are in it.

    ``mission.mission`` is: take-off at the start point to the plan's altitude, the transit speed,
    ``NAV_LOITER_UNLIM`` at the run-up point (``loiter_index``: the vehicle waits there for the common start),
    then from ``start_index`` the run-up speed and one (``DO_CHANGE_SPEED``, ``NAV_WAYPOINT``) pair per
    waypoint of ``path_m`` — every slot boundary (``boundary_index[n]``) and ``legs_per_slot`` − 1 points on the
    plan's trajectory between (each speed item from :func:`slot_speeds`) — a run-out point past the last
    boundary where the vehicle brakes (when it fits in the area), then land there or RTL. Indices are into the
    item list (a vehicle that keeps home as item 0 shifts them by one). ``runup_s``: predicted time from the
    start at ``start_index`` to passing boundary 0, at rest on the run-up point before it.
    """

    mission: UavMission
    loiter_index: int
    start_index: int
    boundary_index: tuple[int, ...]
    runup_s: float
    speeds_m_s: tuple[float, ...]  # the item in force over leg j → j+1 of path_m
    runup_m: tuple[float, float] = (0.0, 0.0)  # the run-up point in the area frame
    accel_m_s2: float = 5.0  # the acceleration and jerk the speed items and runup_s allow for
    jerk_m_s3: float = 20.0
    path_m: tuple[tuple[float, float], ...] = ()  # every waypoint of the path in the area frame (boundaries included)
    legs_per_slot: int = 1


def speed_deficit_m(dv_m_s: float, accel_m_s2: float, direction: Sequence[float] = (1.0, 0.0),
                    response_s: float = SPEED_RESPONSE_S, jerk_m_s3: float | None = None) -> float:
    """Distance (m) lost against flying the new speed from the change on, for a speed change ``dv_m_s`` (negative:
    gained) along the unit ``direction``: per axis a first-order loop with time constant ``response_s`` whose
    acceleration saturates at ``accel_m_s2`` (per-axis limits, as the vehicle model and ruckig's setpoints have
    them: a diagonal run accelerates faster); with ``jerk_m_s3`` a saturated step also waits for the acceleration
    to build up (about a / 2j longer)."""
    out = 0.0
    for u in direction:
        d = dv_m_s * u
        m = abs(d)
        if m <= accel_m_s2 * response_s:
            lost = d * response_s
        else:
            ramp = accel_m_s2 / (2.0 * jerk_m_s3) if jerk_m_s3 else 0.0
            lost = math.copysign(m * m / (2.0 * accel_m_s2) + 0.5 * accel_m_s2 * response_s ** 2 + m * ramp, d)
        out += lost * u
    return out


def slot_speeds(chord_m: np.ndarray, slot_s: float, v_in_m_s: float, accel_m_s2: float,
                v_max_m_s: float, directions: np.ndarray | None = None, jerk_m_s3: float | None = None) -> np.ndarray:
    """(L,) speed items: leg n, entered at the previous item's speed, covers its chord ``chord_m[n]`` in ``slot_s``
    (``directions`` (L, 2): each leg's unit direction, for the per-axis acceleration limits)."""
    out = np.empty(len(chord_m))
    vp = v_in_m_s
    for n, length in enumerate(np.asarray(chord_m, dtype=float)):
        u = (1.0, 0.0) if directions is None else tuple(directions[n])

        def covered(v: float) -> float:  # increasing in v while a speed change fits in a leg
            return v * slot_s - speed_deficit_m(v - vp, accel_m_s2, u, jerk_m_s3=jerk_m_s3)
        reach = 0.9 * accel_m_s2 * slot_s  # a larger change does not finish within the leg: covered() turns back
        lo, hi = max(0.1, vp - reach), min(v_max_m_s, vp + reach)
        if covered(hi) <= length:
            v = hi
        elif covered(lo) >= length:
            v = lo
        else:
            for _ in range(50):
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if covered(mid) < length else (lo, mid)
            v = 0.5 * (lo + hi)
        out[n] = v
        vp = v
    return out


def _room_m(p: np.ndarray, u: np.ndarray, want_m: float, size: tuple[float, float], margin_m: float = 1.0) -> float:
    """How far (≤ want_m) from p along unit u stays inside the area rectangle, margin_m in from its edges."""
    room = want_m
    for k in range(2):
        if u[k] > 1e-12:
            room = min(room, (size[k] - margin_m - p[k]) / u[k])
        elif u[k] < -1e-12:
            room = min(room, (p[k] - margin_m) / -u[k])
    return max(room, 0.0)


def flight_missions(plan: Plan, zones: Sequence[ExclusionZone] = (), *, accept_radius_m: float = FLY_ACCEPT_RADIUS_M,
                    accel_m_s2: float | None = None, jerk_m_s3: float | None = None,
                    leg_s: float = LEG_S) -> tuple[FlightMission, ...]:
    """Every UAV's :class:`FlightMission` for ``plan`` (fence and rally as :func:`uav_missions` makes them).

    Between slot boundaries the path has waypoints every slot / ceil(slot / ``leg_s``) on the plan's own
    trajectory (the setpoints offboard flies): a straight leg per slot cuts the plan's curve short, flies it
    slower, and arrives early. ``accel_m_s2``: the autopilot's horizontal acceleration limit the speed items
    allow for (None: the scenario's; vehicles usually have more than the plan may use, and the bridge reads
    theirs); ``jerk_m_s3`` likewise (None: the scenario's)."""
    from mecflight.setpoints import generate_setpoints

    sc = plan.scenario
    origin = Geodetic.from_origin(sc.origin)
    uav = sc.uav
    pos = np.asarray(plan.decisions.pos_m, dtype=float)
    n_slot = pos.shape[1]
    slot_s, alt = sc.time.slot_s, float(uav.altitude_m)
    accel = float(uav.accel_max_m_s2 if accel_m_s2 is None else accel_m_s2)
    jerk = float(uav.jerk_max_m_s3 if jerk_m_s3 is None else jerk_m_s3)
    size = (float(sc.area.size_x_m), float(sc.area.size_y_m))
    v_max = float(uav.speed_max_m_s)
    sub = max(1, math.ceil(slot_s / leg_s - 1e-9)) if n_slot > 1 else 1
    dt = slot_s / sub
    sp = generate_setpoints(plan) if sub > 1 else None
    out = []
    all_zones = (*scenario_zones(sc), *zones)
    for m, base in enumerate(uav_missions(plan, zones)):
        if sp is None:
            path = pos[m]
        else:
            t = sp.mission_start_s + np.arange((n_slot - 1) * sub + 1) * dt
            path = np.column_stack([np.interp(t, sp.t_s, sp.pos_m[m][:, k]) for k in (0, 1)])
            path[::sub] = pos[m]  # the setpoints pass the plan's boundaries; keep them exact
        legs = np.diff(path, axis=0)
        chord = np.linalg.norm(legs, axis=1)
        v_run = float(np.clip(chord[0] / dt if len(chord) else 1.0, 1.0, v_max))
        speeds = slot_speeds(chord, dt, v_run, accel, v_max, legs / np.maximum(chord, 1e-9)[:, None], jerk)
        u0 = _direction(path[1] - path[0] if len(path) > 1 else np.array([1.0, 0.0]))
        d_run = _room_m(path[0], -u0, v_run ** 2 / (2 * accel) + RUNUP_CRUISE_S * v_run, size)
        runup = path[0] - u0 * d_run
        runup_s = (d_run + speed_deficit_m(v_run, accel, u0, jerk_m_s3=jerk)) / v_run
        rlat, rlon = _latlon(origin, runup)
        wlat, wlon = _latlon(origin, path)
        items = [base.mission[0], MissionItem(DO_CHANGE_SPEED, FRAME_MISSION, 1.0, TRANSIT_SPEED_M_S, -1.0),
                 MissionItem(NAV_LOITER_UNLIM, FRAME_GLOBAL_RELATIVE_ALT, lat_deg=float(rlat[0]),
                             lon_deg=float(rlon[0]), alt_m=alt)]
        loiter_index, start_index = 2, 3
        boundary = []
        for j in range(len(path)):
            v = v_run if j == 0 else float(speeds[j - 1])
            items.append(MissionItem(DO_CHANGE_SPEED, FRAME_MISSION, 1.0, round(v, 3), -1.0))
            if j % sub == 0:
                boundary.append(len(items))
            items.append(MissionItem(NAV_WAYPOINT, FRAME_GLOBAL_RELATIVE_ALT, 0.0, accept_radius_m,
                                     lat_deg=float(wlat[j]), lon_deg=float(wlon[j]), alt_m=alt))
        v_last = float(speeds[-1]) if len(speeds) else v_run
        brake = BRAKE_ACCEL_FRACTION * accel
        u1 = _direction(path[-1] - path[-2] if len(path) > 1 else u0)
        want = v_last ** 2 / (2 * brake) + brake + 5.0
        end = path[-1]
        # a run-out only where it fits: past the edge is a fence breach; short of a no-fly zone's margin, where the
        # vehicle would brake into it (the fence is the zone, the margin its room for this)
        run_m = _short_of_zones_m((*sc.no_fly, *zones), path[-1], u1, want)  # the zones with their margins
        if _room_m(path[-1], u1, want, size) >= want and run_m > 0:
            end = path[-1] + u1 * run_m
        elat, elon = _latlon(origin, end)
        if sc.flight.end_action == "rtl":
            if end is not path[-1]:
                items.append(MissionItem(NAV_WAYPOINT, FRAME_GLOBAL_RELATIVE_ALT, 0.0, accept_radius_m,
                                         lat_deg=float(elat[0]), lon_deg=float(elon[0]), alt_m=alt))
            items.append(MissionItem(NAV_RTL, FRAME_MISSION))
        else:
            items.append(MissionItem(NAV_LAND, FRAME_GLOBAL_RELATIVE_ALT, lat_deg=float(elat[0]),
                                     lon_deg=float(elon[0]), alt_m=0.0))
        _keep_out(all_zones, np.vstack([runup, path, end]), base.uav)
        mission = UavMission(base.uav, base.home, tuple(items), base.fence, base.rally, base.inclusion_polygons,
                             base.exclusion_polygons, base.exclusion_circles, base.cruise_speed_m_s)
        out.append(FlightMission(mission, loiter_index, start_index, tuple(boundary), float(runup_s),
                                 tuple(float(v) for v in speeds), (float(runup[0]), float(runup[1])), accel, jerk,
                                 tuple((float(x), float(y)) for x, y in path), sub))
    return tuple(out)


def _keep_out(zones: Sequence[ExclusionZone], path_m: np.ndarray, uav: int) -> None:
    """InputError if a leg of the mission's path (run-up, slot waypoints, run-out; (k, 2)) enters a fence
    exclusion: every straight leg, not only its waypoints (the vehicle flies legs between them)."""
    from planner.keepout import segment_clearance_m

    for k, z in enumerate(zones):
        clear = segment_clearance_m(z, path_m[:-1], path_m[1:]) - z.margin_m
        if clear.min() < 0:
            leg = int(np.argmin(clear))
            raise InputError("mission", f"UAV {uav} leg {leg}", f"enters exclusion zone #{k + 1} of the fence by "
                             f"{-clear[leg]:.1f} m; nothing uploaded")


def _short_of_zones_m(zones: Sequence, p_m: np.ndarray, u: np.ndarray, want_m: float) -> float:
    """How far (≤ want_m, 1 m steps) the ray p_m + t·u stays a metre outside every zone's margin."""
    from planner.keepout import point_clearance_m

    t = np.arange(0.0, want_m + 1.0, 1.0)
    ray = p_m[None, :] + t[:, None] * u[None, :]
    ok = np.ones(len(t), dtype=bool)
    for z in zones:
        ok &= point_clearance_m(z, ray) >= z.margin_m + 1.0
    first_bad = int(np.argmin(ok)) if not ok.all() else len(t)
    return float(min(want_m, t[first_bad - 1])) if first_bad > 0 else 0.0


def _direction(v: np.ndarray) -> np.ndarray:
    r = float(np.linalg.norm(v))
    return np.asarray(v, dtype=float) / r if r > 1e-9 else np.array([1.0, 0.0])


# ---------------------------------------------------------------- writers


def _simple_item(k: int, it: MissionItem) -> dict:
    positional = it.frame != FRAME_MISSION
    d = {"type": "SimpleItem", "autoContinue": True, "command": it.command, "doJumpId": k, "frame": it.frame,
         "params": list(it.params)}
    if positional:
        d.update({"AMSLAltAboveTerrain": None, "Altitude": it.alt_m, "AltitudeMode": 1})
    return d


def plan_json(m: UavMission, personality: str = "px4") -> dict:
    """The QGroundControl plan document for one UAV."""
    return {
        "fileType": "Plan",
        "version": 1,
        "groundStation": "mecflight",
        "mission": {
            "version": 2,
            "firmwareType": _FIRMWARE[personality],
            "vehicleType": _MAV_TYPE_QUADROTOR,
            "cruiseSpeed": m.cruise_speed_m_s,
            "hoverSpeed": 5,
            "globalPlanAltitudeMode": 1,
            "plannedHomePosition": [m.home.lat_deg, m.home.lon_deg, m.home.alt_m],
            "items": [_simple_item(k + 1, it) for k, it in enumerate(m.mission)],
        },
        "geoFence": {
            "version": 2,
            "polygons": [{"inclusion": True, "polygon": [list(v) for v in p], "version": 1}
                         for p in m.inclusion_polygons]
                        + [{"inclusion": False, "polygon": [list(v) for v in p], "version": 1}
                           for p in m.exclusion_polygons],
            "circles": [{"circle": {"center": [a, b], "radius": r}, "inclusion": False, "version": 1}
                        for a, b, r in m.exclusion_circles],
        },
        "rallyPoints": {"version": 2, "points": [[it.lat_deg, it.lon_deg, it.alt_m] for it in m.rally]},
    }


def _wpl_row(seq: int, current: int, it: MissionItem) -> str:
    fields = [str(seq), str(current), str(it.frame), str(it.command)]
    fields += [f"{p:.8f}" for p in it.params[:4]]
    fields += [f"{it.lat_deg:.8f}", f"{it.lon_deg:.8f}", f"{it.alt_m:.6f}", "1"]
    return "\t".join(fields)


def wpl_text(items: Sequence[MissionItem], home: Geodetic | None = None) -> str:
    """``QGC WPL 110`` text; with ``home``, item 0 is home (absolute altitude) and the items follow."""
    rows = ["QGC WPL 110"]
    offset = 0
    if home is not None:
        rows.append(_wpl_row(0, 1, MissionItem(NAV_WAYPOINT, FRAME_GLOBAL, lat_deg=home.lat_deg,
                                               lon_deg=home.lon_deg, alt_m=home.alt_m)))
        offset = 1
    rows += [_wpl_row(k + offset, int(home is None and k == 0), it) for k, it in enumerate(items)]
    return "\n".join(rows) + "\n"


def export_mission(plan: Plan, out_dir: str | Path, format: str | MissionFormat = MissionFormat.QGC_PLAN,
                   zones: Sequence[ExclusionZone] = (), personality: str = "px4") -> ExportResult:
    """Write every UAV's mission for ``plan`` into ``out_dir`` (created); nothing is written on bad input."""
    try:
        fmt = MissionFormat(format)
    except ValueError:
        raise InputError("format", "", f"must be one of {', '.join(f.value for f in MissionFormat)}, "
                         f"got {format!r}") from None
    if personality not in _FIRMWARE:
        raise InputError("personality", "", f"must be px4 or ardupilot, got {personality!r}")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError("out_dir", "", f"{out} exists and is not a directory")
    missions = uav_missions(plan, zones)
    contents: dict[Path, str] = {}
    for m in missions:
        stem = out / f"uav{m.uav}"
        if fmt is MissionFormat.QGC_PLAN:
            contents[stem.with_suffix(".plan")] = json.dumps(plan_json(m, personality), indent=2) + "\n"
        else:
            contents[stem.with_suffix(".waypoints")] = wpl_text(m.mission, m.home)
            contents[out / f"uav{m.uav}.fence.waypoints"] = wpl_text(m.fence)
            contents[out / f"uav{m.uav}.rally.waypoints"] = wpl_text(m.rally)
    try:
        out.mkdir(parents=True, exist_ok=True)
        for path, text in contents.items():
            path.write_text(text, encoding="utf-8")
    except OSError as exc:
        raise InputError("out_dir", "", f"cannot write {out}: {exc.strerror or exc}") from None
    return ExportResult(fmt, tuple(contents), missions)
