"""``fly --resume DIR`` of a ``--mode mission`` flight: one vehicle found flying (or holding in) its uploaded mission.

With ``--mode mission`` the vehicles do not need the controller (docs/flying.md, "Missions"): with NAV_DLL_ACT = 0
they fly the uploaded mission on and land; with a datalink-loss action (NAV_DLL_ACT = 1, Hold) or an operator's
hold they stop where they are. A resumed controller (:class:`mecflight.resume.ResumedFlight`, one
:func:`resume_mission_vehicle` per vehicle) connects as ``fly`` does, puts the timeline where the vehicles' clocks
say, reads the vehicle's limits (the same speed items as the first controller uploaded follow from them),
downloads the vehicle's mission and refuses one that is not this plan's, then by what it finds:

* armed in AUTO.MISSION/AUTO past its run-up loiter → flies on; followed until it is down;
* armed in its run-up loiter (the controller died between fixing slot 0 and the start) or in a hold mode →
  MAV_CMD_MISSION_START from the waypoint the timeline is at (the speed item before it), so the mission goes on
  at the *current* timeline point, as offboard does; before slot 0's run-up time it waits for it, as ``fly``;
* armed and landing or returning → followed until it is down;
* on the ground → reported; with ``--relaunch`` armed, started from item 0 (take-off, the run-up loiter), then
  from the timeline's waypoint.

The report's ``mission.uavs[i].started_s`` of a resumed segment is this controller's start (or take-over).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from planner.errors import InputError

from mecflight.bridge.common import Autopilot, LandedState
from mecflight.bridge.mission_client import MISSION_TYPES, same_items, wire_items
from mecflight.bridge.mission_mode import MissionRun, follow_mission, vehicle_limits, wait_at_runup
from mecflight.export import DO_CHANGE_SPEED, NAV_WAYPOINT, FlightMission, flight_missions

if TYPE_CHECKING:
    from mecflight.bridge.flight import VehicleRun
    from mecflight.resume import ResumedFlight

__all__ = ["LEAD_S", "resume_item", "resume_mission_vehicle"]

LEAD_S = 1.0  # mission s: the waypoint taken back to is the first the timeline reaches at least this far ahead
IN_MISSION = frozenset({"AUTO.MISSION", "AUTO"})
OWN_END = frozenset({"AUTO.LAND", "AUTO.RTL", "LAND", "RTL"})


def resume_item(fm: FlightMission, mission_s: float, slot_s: float) -> int:
    """The item (index into the uploaded list) to start from at ``mission_s`` (s from slot 0): the speed item
    before the first waypoint of the path whose planned time is ``LEAD_S`` or more ahead (the last one when the
    timeline is past it); the run-up's start item before slot 0."""
    items = fm.mission.mission
    if mission_s + LEAD_S <= 0.0:
        return fm.start_index
    waypoints = [i for i in range(fm.boundary_index[0], len(items)) if items[i].command == NAV_WAYPOINT]
    waypoints = waypoints[:len(fm.path_m)]
    leg_s = slot_s / max(fm.legs_per_slot, 1)
    j = min(max(math.ceil((mission_s + LEAD_S) / leg_s - 1e-9), 0), len(waypoints) - 1)
    i = waypoints[j]
    return i - 1 if items[i - 1].command == DO_CHANGE_SPEED else i


async def resume_mission_vehicle(flight: "ResumedFlight", run: "VehicleRun") -> None:
    """The module docstring's sequence for one vehicle (errors and cancellation handled as ``fly`` does)."""
    b, clock, timeouts = run.backend, flight.clock, flight.config.timeouts
    try:
        home = await flight.connect_resumed(run)
        sp = await flight._home_gate.arrive(run.index, run.frame)
        slot0 = flight.result.t0_s + sp.mission_start_s
        ardupilot = run.info.autopilot is Autopilot.ARDUPILOT
        accel, jerk = await vehicle_limits(b, ardupilot, timeouts.command_s)
        fm = flight.missions[run.index]
        if accel is not None or jerk is not None:  # the limits the first controller's speed items allowed for
            fm = flight_missions(flight.plan, flight.config.zones, accel_m_s2=accel, jerk_m_s3=jerk)[run.index]
        mr = run.mission = MissionRun(fm, offset=1 if ardupilot else 0)
        mine = wire_items(fm.mission.mission, home if ardupilot else None)
        run.step = "verify"
        differs = same_items(mine, await b.mission_client.download(MISSION_TYPES["mission"]))
        if differs is not None:
            raise InputError("--resume", getattr(b, "url", run.name), f"the vehicle's mission is not this plan's "
                             f"({differs}); nothing was sent")
        for name in MISSION_TYPES:
            mr.items[name] = len(mine) if name == "mission" else len(getattr(fm.mission, name))
            mr.upload[name] = "on the vehicle, verified" if name == "mission" else "on the vehicle"
        found = flight._find(run)
        current = b.progress.current
        found["mission_item"] = current
        airborne = found["armed"] and found["landed_state"] != LandedState.ON_GROUND
        flight._event(run, "found", f"{'armed' if found['armed'] else 'disarmed'}, {found['mode']}, mission item "
                      f"{current}, at mission t = {found['mission_s']:.1f} s")
        last = mr.seq(len(fm.mission.mission) - 1)
        if airborne:
            run.armed_once = True
        if airborne and (found["mode"] in OWN_END or
                         (found["mode"] in IN_MISSION and current is not None and current > mr.seq(fm.loiter_index))):
            found["action"] = "flying its mission" if found["mode"] in IN_MISSION else "landing by itself"
            flight._event(run, "following", f"{found['mode']}: {found['action']}")
            mr.start_s = clock.now()
        elif not airborne and clock.now() > slot0 + flight.plan.scenario.time.horizon_s:
            run.landed = True
            found["action"] = "landed, mission over"
            flight._event(run, "landed", "the mission ended while no controller followed it")
            return
        else:
            if not airborne:
                found["action"] = "on the ground"
                if not flight.resume.relaunch:
                    flight.not_relaunched(run)
                    return
                run.armed_once = True
                await b.arm(timeouts.arm_s)
                await b.start_mission(mr.seq(0), last, timeouts.offboard_s)
                await wait_at_runup(flight, run, mr)
                found["action"] = "relaunched"
                flight._event(run, "relaunched", "take-off and run-up flown; the mission goes on at the timeline")
            else:
                found["action"] = "taken back" if found["mode"] not in IN_MISSION else "started"
            run.step = "mission"
            k = resume_item(fm, clock.now() - slot0, sp.slot_s)
            if k == fm.start_index:  # slot 0 is still ahead: its run-up, at its time, as the first controller would
                mr.runup_s = fm.runup_s
                await clock.sleep_until(slot0 - fm.runup_s)
                k = resume_item(fm, clock.now() - slot0, sp.slot_s)
            if current is not None and found["mode"] not in IN_MISSION and mr.seq(k) < current:
                k = current - mr.offset  # a hold ahead of the timeline: go on from where it stopped
            mr.start_s = clock.now()
            await b.start_mission(mr.seq(k), last, timeouts.command_s * 2)
            flight._event(run, "resumed", f"the mission goes on from item {mr.seq(k)} at mission t = "
                          f"{clock.now() - slot0:.1f} s")
        await follow_mission(flight, run, mr, slot0)
        run.landed = True
        flight._event(run, "landed")
    except BaseException as exc:
        await flight.land_on_abort(run, exc)
        raise
