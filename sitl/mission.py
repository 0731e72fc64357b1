"""Stored plans (mission, geofence, rally points) and the pure mission follower.

A vehicle keeps one :class:`Plans`: three tuples of :class:`Item` (MAVLink
mission items as uploaded, lat/lon in degE7), replaced only as a whole when
an upload completes (:mod:`sitl.services` runs the transfer protocol).

Flying (AUTO.MISSION on PX4, AUTO on ArduPilot) is ``follow``, a pure step in
the style of :func:`sitl.model.step`: it looks at the vehicle state and the
current item and returns the state with the item's target in ``hold_ned_m``
(the model flies MISSION like a hold at that target, at ``speed_limit_m_s``),
the next :class:`Run` and the events (item reached, current item changed) the
vehicle announces. Items are resolved to local NED about home once, when the
run starts (:func:`start`), so a step does no geodesy.

Waypoints are flown *through*, as PX4 and ArduPilot do: a NAV_WAYPOINT without
hold time followed (DO items aside) by another positional item is a corner of
the path, not a stop. The follower then steers by pure pursuit: toward the
point :data:`LOOKAHEAD_S` × speed ahead of the vehicle's projection on its leg,
continued round the corner onto the next leg, at the DO_CHANGE_SPEED speed
(the hold target is put far along that direction, so the model's speed cap
is the commanded speed — a velocity command in the hold interface). Such a
waypoint is reached inside its acceptance radius or on crossing the bisector
of its corner, whichever is first, so the reached time is the passing time
and a corner too tight for the radius does not circle back. A waypoint with a
hold time, the last positional item and LAND/LOITER are flown to and stopped
at (the shaper brakes in time).

Supported mission items: NAV_WAYPOINT (param1 hold s, param2 acceptance
radius m), NAV_LOITER_UNLIM, NAV_LOITER_TIME (param1 s), NAV_TAKEOFF (param7
altitude), NAV_LAND (at lat/lon, or here when 0/0), NAV_RETURN_TO_LAUNCH,
DO_CHANGE_SPEED (param2 m/s; -1 keeps the speed). ArduPilot's item 0 is home
and is not flown. Fence items (polygon vertices, circles, return point) and
rally points are stored and served back. The fence is resolved to local
NED once per upload (:func:`resolve_fence`); :func:`breached` tests a
position against it and :func:`on_breach` is the GF_ACTION response (Hold,
Return, Land, terminate, or a warning only), both pure. Rally points
(:func:`resolve_rally`) go into the model's inputs: RTL returns to the
nearest of them and home.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, replace
from typing import Optional

import pymap3d

from . import model
from .state import Mode, Vec3, VehicleState

__all__ = ["Cmd", "Fence", "Item", "MissionType", "Plans", "Run", "breached", "check_item", "check_plan", "follow",
           "on_breach", "resolve_fence", "resolve_rally", "start", "DEFAULT_ACCEPT_RADIUS_M", "MAX_ITEMS",
           "NO_FENCE"]

MAX_ITEMS = 1000  # per plan type; a larger MISSION_COUNT is answered MAV_MISSION_NO_SPACE
DEFAULT_ACCEPT_RADIUS_M = 2.0  # PX4 NAV_ACC_RAD, ArduPilot WPNAV_RADIUS (200 cm)
ALT_ACCEPT_M = 0.8  # PX4 NAV_MC_ALT_RAD
LOOKAHEAD_S = 0.7  # pure pursuit: aim this many seconds (at the commanded speed) ahead along the path
LOOKAHEAD_MIN_M = 5.0


class MissionType(enum.IntEnum):
    MISSION = 0
    FENCE = 1
    RALLY = 2
    ALL = 255


class Cmd(enum.IntEnum):
    """The MAV_CMD numbers the SITL stores or flies."""

    NAV_WAYPOINT = 16
    NAV_LOITER_UNLIM = 17
    NAV_LOITER_TIME = 19
    NAV_RETURN_TO_LAUNCH = 20
    NAV_LAND = 21
    NAV_TAKEOFF = 22
    DO_CHANGE_SPEED = 178
    FENCE_RETURN_POINT = 5000
    FENCE_POLYGON_INCLUSION = 5001
    FENCE_POLYGON_EXCLUSION = 5002
    FENCE_CIRCLE_INCLUSION = 5003
    FENCE_CIRCLE_EXCLUSION = 5004
    RALLY_POINT = 5100


# MAV_MISSION_RESULT codes
ACCEPTED, ERROR, UNSUPPORTED_FRAME, UNSUPPORTED, NO_SPACE, INVALID = 0, 1, 2, 3, 4, 5
INVALID_PARAM1, INVALID_PARAM2, INVALID_PARAM5_X, INVALID_PARAM6_Y, INVALID_PARAM7 = 6, 7, 10, 11, 12
INVALID_SEQUENCE, DENIED, CANCELLED = 13, 14, 15

_FRAME_MISSION = 2
_FRAMES_ABS = (0, 5)  # MAV_FRAME_GLOBAL(_INT): altitude AMSL
_FRAMES_REL = (3, 6)  # MAV_FRAME_GLOBAL_RELATIVE_ALT(_INT): altitude above home
_GLOBAL = _FRAMES_ABS + _FRAMES_REL
_NAV_POSITIONAL = (Cmd.NAV_WAYPOINT, Cmd.NAV_LOITER_UNLIM, Cmd.NAV_LOITER_TIME, Cmd.NAV_TAKEOFF, Cmd.NAV_LAND)
_ALLOWED = {
    MissionType.MISSION: frozenset({*_NAV_POSITIONAL, Cmd.NAV_RETURN_TO_LAUNCH, Cmd.DO_CHANGE_SPEED}),
    MissionType.FENCE: frozenset({Cmd.FENCE_RETURN_POINT, Cmd.FENCE_POLYGON_INCLUSION, Cmd.FENCE_POLYGON_EXCLUSION,
                                  Cmd.FENCE_CIRCLE_INCLUSION, Cmd.FENCE_CIRCLE_EXCLUSION}),
    MissionType.RALLY: frozenset({Cmd.RALLY_POINT}),
}
_POLYGONS = (Cmd.FENCE_POLYGON_INCLUSION, Cmd.FENCE_POLYGON_EXCLUSION)


@dataclass(frozen=True, slots=True)
class Item:
    """One mission item as MISSION_ITEM_INT carries it (x/y: degE7 in global frames)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int = 0

    @property
    def lat_deg(self) -> float:
        return self.x * 1e-7

    @property
    def lon_deg(self) -> float:
        return self.y * 1e-7


@dataclass(frozen=True, slots=True)
class Plans:
    """What a vehicle has stored, per plan type; ``current`` is the mission item to fly next."""

    mission: tuple[Item, ...] = ()
    fence: tuple[Item, ...] = ()
    rally: tuple[Item, ...] = ()
    current: int = 0
    finished: bool = False  # the last mission item was reached (MISSION_STATE_COMPLETE until restarted)

    def of(self, mission_type: int) -> tuple[Item, ...]:
        return (self.mission, self.fence, self.rally)[mission_type]

    def with_items(self, mission_type: int, items: tuple[Item, ...], first: int = 0) -> "Plans":
        if mission_type == MissionType.MISSION:
            return replace(self, mission=items, current=first if items else 0, finished=False)
        return replace(self, **{("fence" if mission_type == MissionType.FENCE else "rally"): items})


def check_item(item: Item, mission_type: int) -> int:
    """MAV_MISSION_RESULT for one uploaded item: ACCEPTED or why the SITL cannot store or fly it."""
    allowed = _ALLOWED.get(mission_type)
    if allowed is None:
        return UNSUPPORTED
    if item.command not in allowed:
        return UNSUPPORTED
    params = (item.param1, item.param2, item.param3, item.param4, item.z)
    if any(math.isinf(p) for p in params) or math.isnan(item.z):
        return INVALID
    positional = item.command not in (Cmd.NAV_RETURN_TO_LAUNCH, Cmd.DO_CHANGE_SPEED)
    if not positional:
        return ACCEPTED if item.frame in (_FRAME_MISSION, *_GLOBAL) else UNSUPPORTED_FRAME
    if item.frame not in _GLOBAL:
        return UNSUPPORTED_FRAME
    if not -900_000_000 <= item.x <= 900_000_000:
        return INVALID_PARAM5_X
    if not -1_800_000_000 <= item.y <= 1_800_000_000:
        return INVALID_PARAM6_Y
    if not -1000.0 <= item.z <= 10_000.0:
        return INVALID_PARAM7
    cmd = item.command
    if cmd in _POLYGONS and not (3 <= item.param1 <= MAX_ITEMS and item.param1 == int(item.param1)):
        return INVALID_PARAM1
    if cmd in (Cmd.FENCE_CIRCLE_INCLUSION, Cmd.FENCE_CIRCLE_EXCLUSION) and not 0.0 < item.param1 < 1e6:
        return INVALID_PARAM1
    if cmd in (Cmd.NAV_WAYPOINT, Cmd.NAV_LOITER_TIME) and not 0.0 <= (item.param1 if math.isfinite(item.param1)
                                                                      else 0.0) <= 86_400.0:
        return INVALID_PARAM1
    if cmd == Cmd.NAV_WAYPOINT and math.isfinite(item.param2) and item.param2 < 0.0:
        return INVALID_PARAM2
    return ACCEPTED


def check_plan(items: tuple[Item, ...], mission_type: int) -> int:
    """MAV_MISSION_RESULT for a complete upload: fence polygons must come as whole vertex groups."""
    if mission_type != MissionType.FENCE:
        return ACCEPTED
    k = 0
    while k < len(items):
        item = items[k]
        if item.command in _POLYGONS:
            n = int(item.param1)
            group = items[k:k + n]
            if len(group) < n or any(g.command != item.command or int(g.param1) != n for g in group):
                return INVALID
            k += n
        else:
            k += 1
    return ACCEPTED


# ---------------------------------------------------------------- flying


@dataclass(frozen=True, slots=True)
class Run:
    """A mission being flown: the resolved targets (local NED about home; None: no position) and progress."""

    targets: tuple[Optional[Vec3], ...]
    current: int
    entered: bool = False  # the current item's target is set
    arrived_s: Optional[float] = None  # when the current item's position was reached (hold timers)
    done: bool = False
    leg_from: Optional[tuple[float, float]] = None  # (north, east) the current leg starts at (None: where entered)


def _resolve(item: Item, home: tuple[float, float, float]) -> Optional[Vec3]:
    if item.command not in _NAV_POSITIONAL or item.frame not in _GLOBAL:
        return None
    lat0, lon0, alt0 = home
    has_ll = item.x != 0 or item.y != 0
    n, e = 0.0, 0.0
    if has_ll:
        n, e, _d = pymap3d.geodetic2ned(item.lat_deg, item.lon_deg, alt0, lat0, lon0, alt0)
    alt_rel = item.z if item.frame in _FRAMES_REL else item.z - alt0
    return (float(n) if has_ll else math.nan, float(e) if has_ll else math.nan, -float(alt_rel))


def start(items: tuple[Item, ...], home: tuple[float, float, float], first: int) -> Run:
    """A run of ``items`` from item ``first``; ``home`` is (lat deg, lon deg, alt m AMSL)."""
    return Run(tuple(_resolve(it, home) for it in items), max(0, min(first, len(items))))


Event = tuple[str, int]  # ("reached" | "current", seq)


def follow(state: VehicleState, run: Run, items: tuple[Item, ...], inputs: model.StepInputs
           ) -> tuple[VehicleState, Run, tuple[Event, ...]]:
    """One step of AUTO.MISSION/AUTO before :func:`sitl.model.step`. Pure.

    Sets the current item's target (``hold_ned_m``) and speed, advances past
    reached items (several DO items in one step), and leaves MISSION for RTL,
    LAND, or (the last item done) Hold.
    """
    events: list[Event] = []
    for _ in range(len(items) + 1):
        if state.mode is not Mode.MISSION or not state.armed:
            break
        if run.current >= len(items):
            if not run.done:
                state, _ = model.set_mode(state, inputs, Mode.HOLD)
                run = replace(run, done=True)
            break
        item = items[run.current]
        state, run, finished = _fly_item(state, run, item, items, inputs)
        if not finished:
            break
        events.append(("reached", item.seq))
        if state.mode is not Mode.MISSION:
            break
        target = run.targets[run.current]
        leg_from = run.leg_from
        if item.command == Cmd.NAV_WAYPOINT and target is not None and not math.isnan(target[0]):
            leg_from = (target[0], target[1])  # the next leg starts at the waypoint, not where it was passed
        elif item.command != Cmd.DO_CHANGE_SPEED:
            leg_from = None
        run = replace(run, current=run.current + 1, entered=False, arrived_s=None, leg_from=leg_from)
        if run.current < len(items):
            events.append(("current", items[run.current].seq))
    return state, run, tuple(events)


def _fly_item(state: VehicleState, run: Run, item: Item, items: tuple[Item, ...], inputs: model.StepInputs
              ) -> tuple[VehicleState, Run, bool]:
    cmd = item.command
    if cmd == Cmd.DO_CHANGE_SPEED:
        speed = item.param2
        if math.isfinite(speed) and speed > 0.0:
            state = replace(state, speed_limit_m_s=min(speed, inputs.params.xy_vel_max_m_s))
        return state, run, True
    if cmd == Cmd.NAV_RETURN_TO_LAUNCH:
        state, _ = model.set_mode(state, inputs, Mode.RTL)
        return state, run, True
    target = run.targets[run.current]
    if target is None:
        return state, run, True
    n, e, d = state.pos_ned_m
    if not run.entered:
        tn, te = (n, e) if math.isnan(target[0]) or cmd == Cmd.NAV_TAKEOFF else (target[0], target[1])
        td = d if cmd == Cmd.NAV_LAND else min(target[2], 0.0)
        state = replace(state, hold_ned_m=(tn, te, td))
        run = replace(run, entered=True, leg_from=run.leg_from if run.leg_from is not None else (n, e))
    after = _next_corner(run, items)
    if after is not None:
        return _fly_through(state, run, item, target, after, inputs)
    hn, he, hd = state.hold_ned_m
    radius = DEFAULT_ACCEPT_RADIUS_M
    if cmd == Cmd.NAV_WAYPOINT and math.isfinite(item.param2) and item.param2 > 0.0:
        radius = item.param2
    if cmd == Cmd.NAV_TAKEOFF:
        close = abs(d - hd) < ALT_ACCEPT_M
    else:
        close = math.hypot(hn - n, he - e) < radius and abs(hd - d) < ALT_ACCEPT_M
    if not close:
        return state, run, False
    if cmd == Cmd.NAV_LAND:
        state, _ = model.set_mode(state, inputs, Mode.LAND)
        return state, run, True
    if cmd == Cmd.NAV_LOITER_UNLIM:
        return state, run, False
    hold_s = item.param1 if cmd in (Cmd.NAV_WAYPOINT, Cmd.NAV_LOITER_TIME) and math.isfinite(item.param1) else 0.0
    if hold_s > 0.0:
        if run.arrived_s is None:
            run = replace(run, arrived_s=state.t_s)
        if state.t_s - run.arrived_s < hold_s:
            return state, run, False
    return state, run, True


def _next_corner(run: Run, items: tuple[Item, ...]) -> Optional[tuple[float, float]]:
    """(north, east) of the next positional item when the current one is a waypoint to fly through, else None."""
    item = items[run.current]
    if item.command != Cmd.NAV_WAYPOINT or (math.isfinite(item.param1) and item.param1 > 0.0):
        return None
    target = run.targets[run.current]
    if target is None or math.isnan(target[0]):
        return None
    for k in range(run.current + 1, len(items)):
        cmd = items[k].command
        if cmd == Cmd.DO_CHANGE_SPEED:
            continue
        nxt = run.targets[k]
        if cmd in (Cmd.NAV_WAYPOINT, Cmd.NAV_LOITER_UNLIM, Cmd.NAV_LOITER_TIME, Cmd.NAV_LAND) and nxt is not None \
                and not math.isnan(nxt[0]):
            radius = item.param2 if math.isfinite(item.param2) and item.param2 > 0.0 else DEFAULT_ACCEPT_RADIUS_M
            if math.hypot(nxt[0] - target[0], nxt[1] - target[1]) <= max(radius, 1.0):
                return None  # the next item is here (a landing at the last waypoint): stop at it
            return nxt[0], nxt[1]
        return None
    return None


def _unit(x: float, y: float) -> tuple[float, float, float]:
    r = math.hypot(x, y)
    return (x / r, y / r, r) if r > 1e-9 else (0.0, 0.0, 0.0)


def _fly_through(state: VehicleState, run: Run, item: Item, target: Vec3, after: tuple[float, float],
                 inputs: model.StepInputs) -> tuple[VehicleState, Run, bool]:
    """Pure pursuit along the leg into ``target`` and on round the corner towards ``after`` (see the module doc)."""
    p = inputs.params
    n, e, d = state.pos_ned_m
    (an, ae), (bn, be) = run.leg_from, (target[0], target[1])
    t1n, t1e, leg = _unit(bn - an, be - ae)
    if leg == 0.0:
        t1n, t1e, _ = _unit(bn - n, be - e)
    t2n, t2e, leg2 = _unit(after[0] - bn, after[1] - be)
    radius = item.param2 if math.isfinite(item.param2) and item.param2 > 0.0 else DEFAULT_ACCEPT_RADIUS_M
    bis_n, bis_e, _ = _unit(t1n + t2n, t1e + t2e)
    if math.hypot(bn - n, be - e) < radius or (n - bn) * bis_n + (e - be) * bis_e >= 0.0:
        return state, run, True
    speed = min(p.xy_cruise_m_s if state.speed_limit_m_s is None else state.speed_limit_m_s, p.xy_vel_max_m_s)
    look = max(LOOKAHEAD_MIN_M, LOOKAHEAD_S * speed)
    s = (n - an) * t1n + (e - ae) * t1e  # progress along the leg
    rest = leg - s
    if look <= rest:
        ln, le = an + t1n * (s + look), ae + t1e * (s + look)
    else:
        k = min(look - rest, leg2)
        ln, le = bn + t2n * k, be + t2e * k
    un, ue, _ = _unit(ln - n, le - e)
    # far enough that the model's square-root shaper asks for more than the cap: the cap is the speed
    a_corr = max(model.CORR_ACCEL_FRACTION * p.acc_max_m_s2, 1e-3)
    far = speed * speed / (2.0 * a_corr) + a_corr / (model.KP_POS * model.KP_POS) + look
    state = replace(state, hold_ned_m=(n + un * far, e + ue * far, min(target[2], 0.0)))
    return state, run, False


# ---------------------------------------------------------------- geofence


@dataclass(frozen=True, slots=True)
class Fence:
    """The stored fence in local NED about home: polygons as (north, east) vertices, circles (n, e, r)."""

    inclusion_polygons: tuple[tuple[tuple[float, float], ...], ...] = ()
    exclusion_polygons: tuple[tuple[tuple[float, float], ...], ...] = ()
    inclusion_circles: tuple[tuple[float, float, float], ...] = ()
    exclusion_circles: tuple[tuple[float, float, float], ...] = ()

    @property
    def empty(self) -> bool:
        return not (self.inclusion_polygons or self.exclusion_polygons or self.inclusion_circles
                    or self.exclusion_circles)


NO_FENCE = Fence()
"""A vehicle's fence before any is uploaded (``Fence().empty``; asking costs a property call, checking this an
identity test)."""


def resolve_rally(items: tuple[Item, ...], home: tuple[float, float, float]) -> tuple[tuple[float, float], ...]:
    """Rally points as (north, east) about ``home``: RTL goes to the nearest of them and home."""
    lat0, lon0, alt0 = home
    out = []
    for it in items:
        n, e, _d = pymap3d.geodetic2ned(it.lat_deg, it.lon_deg, alt0, lat0, lon0, alt0)
        out.append((float(n), float(e)))
    return tuple(out)


def resolve_fence(items: tuple[Item, ...], home: tuple[float, float, float]) -> Fence:
    """The fence items (already checked by :func:`check_plan`) as NED geometry about ``home``."""
    lat0, lon0, alt0 = home

    def ne(it: Item) -> tuple[float, float]:
        n, e, _d = pymap3d.geodetic2ned(it.lat_deg, it.lon_deg, alt0, lat0, lon0, alt0)
        return float(n), float(e)

    polys: dict[int, list] = {Cmd.FENCE_POLYGON_INCLUSION: [], Cmd.FENCE_POLYGON_EXCLUSION: []}
    circles: dict[int, list] = {Cmd.FENCE_CIRCLE_INCLUSION: [], Cmd.FENCE_CIRCLE_EXCLUSION: []}
    k = 0
    while k < len(items):
        it = items[k]
        if it.command in _POLYGONS:
            n = int(it.param1)
            polys[it.command].append(tuple(ne(v) for v in items[k:k + n]))
            k += n
            continue
        if it.command in circles:
            circles[it.command].append((*ne(it), float(it.param1)))
        k += 1
    return Fence(tuple(polys[Cmd.FENCE_POLYGON_INCLUSION]), tuple(polys[Cmd.FENCE_POLYGON_EXCLUSION]),
                 tuple(circles[Cmd.FENCE_CIRCLE_INCLUSION]), tuple(circles[Cmd.FENCE_CIRCLE_EXCLUSION]))


def _inside_polygon(n: float, e: float, poly: tuple[tuple[float, float], ...]) -> bool:
    inside = False
    j = len(poly) - 1
    for i in range(len(poly)):
        (ni, ei), (nj, ej) = poly[i], poly[j]
        if (ei > e) != (ej > e) and n < (nj - ni) * (e - ei) / (ej - ei) + ni:
            inside = not inside
        j = i
    return inside


def breached(fence: Fence, pos_ned_m: Vec3) -> bool:
    """Outside every inclusion area (when there is one), or inside an exclusion area."""
    n, e = pos_ned_m[0], pos_ned_m[1]
    if any(math.hypot(n - cn, e - ce) < r for cn, ce, r in fence.exclusion_circles):
        return True
    if any(_inside_polygon(n, e, p) for p in fence.exclusion_polygons):
        return True
    if fence.inclusion_polygons or fence.inclusion_circles:
        inside = (any(_inside_polygon(n, e, p) for p in fence.inclusion_polygons)
                  or any(math.hypot(n - cn, e - ce) <= r for cn, ce, r in fence.inclusion_circles))
        return not inside
    return False


_BREACH_MODE = {2: Mode.HOLD, 3: Mode.RTL, 5: Mode.LAND}  # GF_ACTION → mode (0 none, 1 warning, 4 terminate)


def on_breach(state: VehicleState, inputs: model.StepInputs) -> tuple[VehicleState, str]:
    """The GF_ACTION response to a new breach (pure): the new state and what was done, for STATUSTEXT."""
    action = inputs.params.geofence_action
    if action == 4:
        new, _ = model.disarm(state, force=True)
        return new, "terminate"
    mode = _BREACH_MODE.get(action)
    if mode is None:
        return state, "warning only" if action == 1 else "no action"
    new, outcome = model.set_mode(state, inputs, mode)
    return new, mode.value if outcome.ok else f"{mode.value} refused"
