"""``fly --mode mission``: each vehicle flies the plan as an uploaded MAVLink mission, started on the mission clock.

One vehicle's sequence (:func:`fly_mission_vehicle`; :class:`~mecflight.bridge.flight.Flight` runs one per
vehicle, with the same rendezvous idea as offboard):

1. heartbeat → stream rates → clock check → home (as offboard); *all homes in*: the fleet's setpoints are made
   as for offboard — the plan's timeline the flight is measured against — and each vehicle's
   :class:`~mecflight.export.FlightMission` is at hand;
2. upload the mission, the geofence and the rally points (the mission protocol,
   :mod:`mecflight.bridge.mission_client`), each verified by download;
3. arm → MAV_CMD_MISSION_START from item 0: the vehicle takes off, flies to its run-up point and loiters
   there (``NAV_LOITER_UNLIM``);
4. *all at their run-up points*: slot boundary 0 is fixed on the mission clock for everyone,
   ``T0 = now + START_MARGIN_S + max(runup_s)``, and with it the timeline (the dispatcher starts);
5. at ``T0 − runup_s`` (its own run-up time) each vehicle gets MAV_CMD_MISSION_START from its start item: from
   here on it flies by itself — speed items, one waypoint per slot boundary, land (or RTL);
6. follow: MISSION_CURRENT / MISSION_ITEM_REACHED are recorded (``MissionProgress``), link outages are recorded
   but change nothing (the vehicle does not need the bridge), until the vehicle is down. A vehicle that leaves
   the mission for anything but its own landing or return (a fence breach hold, an operator) is given the end
   action.

Killing the bridge after step 5 leaves the vehicles to finish and land; before it they loiter at the run-up
point (docs/flying.md, "Missions").
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Sequence

import numpy as np

from planner.errors import InputError
from sitl import mission as sitl_mission

from mecflight.bridge.common import Autopilot, FlightError, LandedState, mode_name
from mecflight.bridge.follow import LinkGap
from mecflight.bridge.mission_client import MISSION_TYPES, UploadStatus, wire_items
from mecflight.export import FlightMission, flight_missions

if TYPE_CHECKING:
    from mecflight.bridge.flight import Flight, VehicleRun

__all__ = ["MissionRun", "START_MARGIN_S", "check_missions", "fix_slot0", "fly_mission_vehicle", "follow_mission",
           "vehicle_limits", "wait_at_runup"]

START_MARGIN_S = 1.0  # mission s between the last vehicle at its run-up point and the first MISSION_START
RUNUP_REACHED_M = 3.0  # at the run-up point: this close, and slower than RUNUP_STILL_M_S
RUNUP_STILL_M_S = 0.5


@dataclass
class MissionRun:
    """One vehicle's mission: what was uploaded, when it was started, what it said (mission-clock seconds)."""

    mission: FlightMission
    offset: int = 0  # 1 when the vehicle keeps home as item 0 (ArduPilot)
    items: dict[str, int] = field(default_factory=dict)  # list name → items uploaded
    upload: dict[str, str] = field(default_factory=dict)  # list name → UploadStatus value, "verified" appended
    start_s: float | None = None  # MAV_CMD_MISSION_START at the start item was accepted
    runup_s: float | None = None  # predicted from where it waited: start → slot boundary 0
    left_mission: str | None = None  # the mode it switched to, when not its own landing/return

    def seq(self, index: int) -> int:
        """The vehicle's seq of item ``index`` of the uploaded list."""
        return index + self.offset


async def fly_mission_vehicle(flight: "Flight", run: "VehicleRun") -> None:
    """Steps 1–6 of the module docstring for one vehicle (errors and cancellation handled as offboard)."""
    b, clock, timeouts = run.backend, flight.clock, flight.config.timeouts
    event = flight._event
    try:
        home = await flight.connect_vehicle(run)
        await flight._home_gate.arrive(run.index, run.frame)
        ardupilot = run.info.autopilot is Autopilot.ARDUPILOT
        accel, jerk = await vehicle_limits(b, ardupilot, timeouts.command_s)
        if accel is not None or jerk is not None:  # the speed items and the run-up allow for this vehicle's limits
            fm = flight_missions(flight.plan, flight.config.zones, accel_m_s2=accel, jerk_m_s3=jerk)[run.index]
            flight.missions = (*flight.missions[:run.index], fm, *flight.missions[run.index + 1:])
        fm = flight.missions[run.index]
        mr = run.mission = MissionRun(fm, offset=1 if ardupilot else 0)
        run.step = "upload"
        lists = {MISSION_TYPES["mission"]: wire_items(fm.mission.mission, home if ardupilot else None),
                 MISSION_TYPES["fence"]: wire_items(fm.mission.fence),
                 MISSION_TYPES["rally"]: wire_items(fm.mission.rally)}
        status = await b.upload_verified(lists)
        for name, kind in MISSION_TYPES.items():
            mr.items[name] = len(lists[kind])
            mr.upload[name] = f"{status[kind].value}, verified"
        unconfirmed = [n for n, k in MISSION_TYPES.items() if status[k] is UploadStatus.UNCONFIRMED]
        event(run, "uploaded", f"{mr.items['mission']} mission items, {mr.items['fence']} fence items, "
              f"{mr.items['rally']} rally points; verified by download"
              + (f" ({', '.join(unconfirmed)}: ACK lost, the download matched)" if unconfirmed else ""))
        run.step = "arm"
        run.armed_once = True
        await b.arm(timeouts.arm_s)
        event(run, "armed")
        run.step = "takeoff"
        last = mr.seq(len(fm.mission.mission) - 1)
        await b.start_mission(mr.seq(0), last, timeouts.offboard_s)
        event(run, "takeoff", "mission started from item 0: take-off, then the run-up point")
        await wait_at_runup(flight, run, mr)
        event(run, "run-up", f"loitering at the run-up point, {fm.runup_s:.1f} s before slot 0")
        # The run-up is predicted while waiting (a model run: CPU time that must not delay anyone's start), then
        # corrected for how far the loiter has crept since, at the run-up speed.
        runup_s, d_then = _runup_from_here(run, fm, flight.plan)
        slot0 = await flight._start_gate.arrive(run.index)
        run.step = "mission"
        mr.runup_s = runup_s + (_distance_to_start(run, fm) - d_then) / _runup_speed(fm)
        await clock.sleep_until(slot0 - mr.runup_s)
        mr.start_s = clock.now()  # the command goes out now; its ACK and the mode in HEARTBEAT come after
        await b.start_mission(mr.seq(fm.start_index), last, timeouts.command_s * 2)
        event(run, "mission", f"started from item {mr.seq(fm.start_index)}; slot 0 at t = "
              f"{slot0 - flight.result.t0_s:.1f} s")
        await follow_mission(flight, run, mr, slot0)
        run.landed = True
        event(run, "landed")
    except BaseException as exc:
        await flight.land_on_abort(run, exc)
        raise


_RESULT_TEXT = {sitl_mission.UNSUPPORTED: "unsupported command", sitl_mission.UNSUPPORTED_FRAME: "unsupported frame",
                sitl_mission.INVALID: "not a finite value", sitl_mission.INVALID_PARAM1: "bad param1",
                sitl_mission.INVALID_PARAM2: "bad param2", sitl_mission.INVALID_PARAM5_X: "latitude out of range",
                sitl_mission.INVALID_PARAM6_Y: "longitude out of range",
                sitl_mission.INVALID_PARAM7: "altitude out of range"}


def check_missions(missions) -> None:
    """InputError naming the first item a vehicle cannot store or fly (the built-in SITL's rules, which are
    PX4's and ArduPilot's for these items), before anything is uploaded anywhere."""
    for fm in missions:
        for name, kind in MISSION_TYPES.items():
            rows = wire_items(getattr(fm.mission, name))
            items = tuple(sitl_mission.Item(k, r.frame, r.command, 0, 1, *r.params, r.x, r.y, r.z, kind)
                          for k, r in enumerate(rows))
            for it in items:
                result = sitl_mission.check_item(it, kind)
                if result != sitl_mission.ACCEPTED:
                    raise InputError("mission", f"UAV {fm.mission.uav} {name} item {it.seq}",
                                     f"command {it.command} cannot be flown: "
                                     f"{_RESULT_TEXT.get(result, f'MAV_MISSION_RESULT {result}')}; nothing uploaded")
            if sitl_mission.check_plan(items, kind) != sitl_mission.ACCEPTED:
                raise InputError("mission", f"UAV {fm.mission.uav} {name}", "polygon vertices do not come as whole "
                                 "groups; nothing uploaded")


def fix_slot0(flight: "Flight") -> float:
    """All at their run-up points: slot boundary 0 on the mission clock, and the timeline with it."""
    result = flight.result
    slot0 = flight.clock.now() + START_MARGIN_S + max(m.runup_s for m in flight.missions)  # the model's: within it
    result.t0_s = slot0 - result.setpoints.mission_start_s
    flight.observer.on_timeline(result.t0_s, result.setpoints, result.vehicles)
    return slot0


async def vehicle_limits(backend, ardupilot: bool, timeout_s: float) -> tuple[float | None, float | None]:
    """The autopilot's horizontal acceleration and jerk limits: PX4 MPC_ACC_HOR_MAX / MPC_JERK_MAX, ArduPilot
    WPNAV_ACCEL (cm/s²; its jerk has no single parameter), the built-in SITL's PX4 names as a fallback."""
    accel = await backend.read_param("WPNAV_ACCEL" if ardupilot else "MPC_ACC_HOR_MAX", timeout_s)
    if ardupilot and accel is not None:
        accel /= 100.0
    elif ardupilot:
        accel = await backend.read_param("MPC_ACC_HOR_MAX", timeout_s)
    jerk = await backend.read_param("MPC_JERK_MAX", timeout_s)

    def ok(x: float | None) -> float | None:
        return x if x is not None and math.isfinite(x) and x > 0 else None
    return ok(accel), ok(jerk)


RUNUP_MODEL_STEP_S = 0.02  # the built-in SITL's physics step


def predict_runup_s(distance_m: float, direction: Sequence[float], after: Sequence[float], speed_m_s: float,
                    accel_m_s2: float, jerk_m_s3: float, v_max_m_s: float) -> float:
    """Seconds from a MISSION_START at rest to passing a waypoint ``distance_m`` away along the unit area-frame
    ``direction`` at ``speed_m_s``, the next leg along ``after``: the run-up flown by the vehicle model
    (:mod:`sitl.model`, :func:`sitl.mission.follow`) with the vehicle's limits. The model's limits are per axis,
    so the time depends on the direction; a real autopilot's differs by its own controller, a constant the
    report's lateness shows."""
    from sitl import model
    from sitl.state import FlightParams, Mode, StepInputs, VehicleState

    inputs = StepInputs(params=FlightParams(xy_vel_max_m_s=v_max_m_s, acc_max_m_s2=accel_m_s2,
                                            jerk_max_m_s3=jerk_m_s3))
    alt = 50.0
    wp = (direction[1] * distance_m, direction[0] * distance_m, -alt)  # area (east, north) → NED (north, east)
    nxt = (wp[0] + after[1] * 100.0, wp[1] + after[0] * 100.0, -alt)
    Item = sitl_mission.Item
    # a tiny acceptance radius: "reached" is then the crossing of the corner's bisector, which the lateness
    # measures (the vehicle's own radius accepts the waypoint a little before it)
    items = (Item(0, 2, sitl_mission.Cmd.DO_CHANGE_SPEED, 0, 1, 1.0, speed_m_s, -1.0, 0.0, 0, 0, 0.0),
             Item(1, 6, sitl_mission.Cmd.NAV_WAYPOINT, 0, 1, 0.0, 1e-3, 0.0, 0.0, 1, 1, alt),
             Item(2, 6, sitl_mission.Cmd.NAV_WAYPOINT, 0, 1, 0.0, 1e-3, 0.0, 0.0, 1, 1, alt))
    run = sitl_mission.Run((None, wp, nxt), 0)
    state = VehicleState(armed=True, landed=False, mode=Mode.MISSION, pos_ned_m=(0.0, 0.0, -alt),
                         hold_ned_m=(0.0, 0.0, -alt))
    limit_s = 3.0 * distance_m / max(speed_m_s, 0.1) + 30.0
    while state.t_s < limit_s:
        state, run, events = sitl_mission.follow(state, run, items, inputs)
        if ("reached", 1) in events:  # crossed during the last step: its midpoint
            return state.t_s - 0.5 * RUNUP_MODEL_STEP_S
        state = model.step(state, inputs, RUNUP_MODEL_STEP_S)
    return limit_s


def _distance_to_start(run: "VehicleRun", fm: FlightMission) -> float:
    """Metres from where the vehicle is to slot boundary 0's waypoint."""
    here_m = run.frame.to_area(run.telemetry.local[-1].ned_m)[:2] if run.telemetry.local \
        else np.asarray(fm.runup_m, dtype=float)
    return float(np.linalg.norm(np.asarray(fm.path_m[0], dtype=float) - here_m))


def _runup_from_here(run: "VehicleRun", fm: FlightMission, plan) -> tuple[float, float]:
    """(run-up time, distance) from where the vehicle waits (a loiter settles within metres of its point)."""
    tel = run.telemetry
    path = np.asarray(fm.path_m, dtype=float)
    here_m = run.frame.to_area(tel.local[-1].ned_m)[:2] if tel.local \
        else np.asarray(fm.runup_m, dtype=float)
    d = float(np.linalg.norm(path[0] - here_m))
    u = (path[0] - here_m) / max(d, 1e-9)
    after = (path[1] - path[0]) / max(float(np.linalg.norm(path[1] - path[0])), 1e-9) if len(path) > 1 else u
    return predict_runup_s(d, u, after, _runup_speed(fm), fm.accel_m_s2, fm.jerk_m_s3,
                           float(plan.scenario.uav.speed_max_m_s) * 1.5), d


def _runup_speed(fm: FlightMission) -> float:
    return fm.mission.mission[fm.start_index].param2  # the DO_CHANGE_SPEED the run-up is flown at


def _local_xy(run: "VehicleRun", area_xy: np.ndarray) -> np.ndarray:
    return run.frame.to_local_ned(np.array([area_xy[0], area_xy[1], 0.0]))[:2]


async def wait_at_runup(flight: "Flight", run: "VehicleRun", mr: MissionRun) -> None:
    """Until the vehicle loiters at its run-up point (bounded: climb, transit at 5 m/s, a minute)."""
    fm, tel = mr.mission, run.telemetry
    target = _local_xy(run, np.asarray(fm.runup_m))
    alt = flight.plan.scenario.uav.altitude_m
    here = tel.local[-1].ned_m[:2] if tel.local else np.zeros(2)
    timeout = flight.plan.scenario.flight.takeoff_timeout_s + alt / 2.0 + float(np.linalg.norm(target - here)) / 5.0

    def there() -> bool:
        if not tel.local or run.backend.progress.current != mr.seq(fm.loiter_index):
            return False
        row = tel.local[-1]
        return (math.hypot(row.north_m - target[0], row.east_m - target[1]) < RUNUP_REACHED_M
                and math.hypot(row.north_m_s, row.east_m_s) < RUNUP_STILL_M_S)

    await run.backend._wait_state(there, timeout, "run-up", "the run-up point (loitering)")


async def follow_mission(flight: "Flight", run: "VehicleRun", mr: MissionRun, slot0: float) -> None:
    """Watch the vehicle fly until it is down: record link outages and progress; end a vehicle that left."""
    clock, b, timeouts, tel = flight.clock, run.backend, flight.config.timeouts, run.telemetry
    plan = flight.plan
    deadline = slot0 + plan.scenario.time.horizon_s + flight._land_timeout(run) + 60.0
    gap: LinkGap | None = None
    reported = 0
    autopilot = run.info.autopilot if run.info else None
    own_end = {"AUTO.LAND", "AUTO.RTL", "LAND", "RTL", "AUTO.MISSION", "AUTO"}
    while True:
        now = clock.now()
        if (tel.landed_state is LandedState.ON_GROUND or not tel.armed) and tel.heartbeats and now > mr.start_s + 1.0:
            return
        if now > deadline:
            raise FlightError(run.name, "mission", f"still airborne {deadline - slot0:.0f} s after slot 0 "
                              f"(mode {mode_name(autopilot, tel.custom_mode)}, item {b.progress.current})")
        silent_s = now - tel.last_heartbeat_t
        if gap is None and silent_s > timeouts.link_loss_s:
            gap = LinkGap(start_s=tel.last_message_t, detected_s=now)
            run.link_gaps.append(gap)
            flight._event(run, "link down", f"no HEARTBEAT for {silent_s:.1f} s; the vehicle flies its mission on",
                          set_step=False)
        elif gap is not None and silent_s < 1.0:
            gap.end_s = tel.silences[-1][1] if tel.silences else now
            gap.heartbeat_gap_s = silent_s
            gap.mode_on_return = mode_name(autopilot, tel.custom_mode)
            flight._event(run, "link up", f"after {gap.duration_s or 0.0:.1f} s, {gap.mode_on_return}", set_step=False)
            gap = None
        for t, seq in b.progress.reached[reported:]:
            k = _slot_of(mr, seq)
            if k in (0, len(mr.mission.boundary_index) - 1):
                flight._event(run, "slot boundary", f"{k} passed at t = {t - flight.result.t0_s:.1f} s", set_step=False)
        reported = len(b.progress.reached)
        mode = mode_name(autopilot, tel.custom_mode)
        if gap is None and mr.left_mission is None and mode not in own_end and tel.armed and tel.heartbeats \
                and now - tel.last_heartbeat_t < 1.5:
            mr.left_mission = mode
            flight._event(run, "left mission", f"autopilot switched to {mode}; commanding {flight.config.end_action}")
            await b.end(flight.config.end_action, timeouts.command_s * 2)
        await clock.sleep(0.2)


def _slot_of(mr: MissionRun, seq: int) -> int | None:
    try:
        return mr.mission.boundary_index.index(seq - mr.offset)
    except ValueError:
        return None
