"""examples/nofly.toml flown: offboard and as a mission the zoned plan keeps out and lands; and the zones of its
[[no_fly]] tables, uploaded as the fence `fly --mode mission` uploads, trigger the configured fence action on the
built-in SITL when a vehicle is sent into one."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pymap3d
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from planner.keepout import point_clearance_m
from planner.scenario import load_scenario
from sitl import Fleet, Mode

from mecflight.bridge.mission_client import WireItem, wire_items
from mecflight.export import flight_missions
from mecflight.flying import fly
from mecflight.planning import plan as plan_mission
from mecflight.setpoints import generate_setpoints, keepout_shortfall
from mecflight.vehicles import vehicle_configs
from tests.support.mission_gcs import upload, wire_rows

pytestmark = [pytest.mark.integration, pytest.mark.timeout(300)]

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "nofly.toml"
MISSION, FENCE, RALLY = 0, 1, 2


@pytest.fixture(scope="module")
def plan():
    return plan_mission(load_scenario(EXAMPLE), "jtoratc", 0)


def _flown_xy(run_dir: Path, uav: dict) -> np.ndarray:
    """(k, 2) the vehicle's LOCAL_POSITION_NED track from its tlog, in the area frame (home + east, north)."""
    log = mavutil.mavlink_connection(str(run_dir / uav["tlog"]))
    pts = []
    while (msg := log.recv_match(type="LOCAL_POSITION_NED")) is not None:
        pts.append((msg.y, msg.x))
    return np.asarray(uav["home_area_m"][:2], dtype=float) + np.asarray(pts, dtype=float)


def test_the_zoned_plan_flies_offboard_clear_of_the_zones_and_lands(plan, tmp_path):
    zones = plan.scenario.no_fly
    assert keepout_shortfall(generate_setpoints(plan), zones) is None  # no setpoint enters a zone's margin
    report = fly(plan, speedup="max", out_dir=tmp_path / "off")
    assert report.ok, report.data["error"]
    for u in report.data["uavs"]:
        assert u["landed"] and not u["lost"], u["events"]
        track = _flown_xy(tmp_path / "off", u)
        assert len(track) > 1000
        for z in zones:  # the plan keeps 26 m; the flight tracks it within ~2 m
            assert point_clearance_m(z, track).min() > z.margin_m - 5.0


def test_the_zoned_plan_flies_as_a_mission_inside_the_fence_of_its_zones(plan, tmp_path):
    report = fly(plan, speedup="max", out_dir=tmp_path / "mis", mode="mission")
    assert report.ok, report.data["error"]
    for u, m in zip(report.data["uavs"], report.data["mission"]["uavs"]):
        assert m["items"]["fence"] == 4 + 4 + 1  # the area, the strip, the circle
        events = [e["event"] for e in u["events"]]
        assert u["landed"] and any("slot boundary: 49 passed" in e for e in events), events
        assert not any("eofence" in e for e in events), events
        for z in plan.scenario.no_fly:  # braking past the last boundary included: the run-out stops short of them
            assert point_clearance_m(z, _flown_xy(tmp_path / "mis", u)).min() > z.margin_m - 5.0


def _into(zone) -> tuple[float, float]:
    """A point deep inside the zone (area frame): a circle's centre, a polygon's vertex mean."""
    return tuple(zone.center_m) if zone.center_m is not None else tuple(np.mean(zone.polygon_m, axis=0))


def _latlon_e7(config, xy_area, home_area) -> tuple[int, int]:
    east, north = np.asarray(xy_area, dtype=float) - np.asarray(home_area, dtype=float)
    lat, lon, _ = pymap3d.ned2geodetic(north, east, 0.0, config.home_lat_deg, config.home_lon_deg, config.home_alt_m)
    return int(round(lat * 1e7)), int(round(lon * 1e7))


def _fence_param(action: int, ardupilot: bool) -> tuple[bytes, float]:
    """The fence-action parameter and PARAM_SET's float for the response ``action`` (GF_ACTION's numbering):
    PX4's GF_ACTION sends the int's bytes; ArduPilot's FENCE_ACTION, in its own numbering, the value."""
    if ardupilot:
        return b"FENCE_ACTION", float({3: 1, 5: 2, 2: 4}[action])  # RTL or Land, Always Land, Brake or Land
    return b"GF_ACTION", float(np.frombuffer(np.int32(action).tobytes(), np.float32)[0])


@pytest.mark.parametrize("personality,action,mode,zone", [
    ("px4", 2, Mode.HOLD, 0), ("px4", 3, Mode.RTL, 1), ("px4", 5, Mode.LAND, 0), ("ardupilot", 3, Mode.RTL, 0),
    ("ardupilot", 5, Mode.LAND, 1),
])
async def test_a_vehicle_sent_into_a_scenario_zone_triggers_the_fence_action(plan, port_offset, mav_client,
                                                                             personality, action, mode, zone):
    """UAV 1's fence as `fly --mode mission` uploads it (the area and the scenario's [[no_fly]] zones) and a
    mission, injected here, straight from its start into zone ``zone``: the breach sets GF_ACTION's mode."""
    ardupilot = personality == "ardupilot"
    fm = flight_missions(plan)[0].mission
    start = np.asarray(plan.scenario.uav.start_pos_m[0], dtype=float)
    client = await mav_client(14550 + port_offset)
    config = vehicle_configs(plan.scenario, personality)[0]
    async with Fleet([config], speedup=10, port_offset=port_offset) as fleet:
        v = fleet.vehicles[0]
        await client.recv("HEARTBEAT", timeout=10)
        assert (await upload(client, wire_rows(wire_items(fm.fence)), FENCE)).type == mavlink.MAV_MISSION_ACCEPTED
        assert (await upload(client, wire_rows(wire_items(fm.rally)), RALLY)).type == mavlink.MAV_MISSION_ACCEPTED
        assert v.fence.exclusion_circles and v.fence.exclusion_polygons  # the scenario's zones, resolved
        target = _into(plan.scenario.no_fly[zone])
        rel = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
        wire = [WireItem(rel, mavlink.MAV_CMD_NAV_TAKEOFF, (0.0, 0.0, 0.0, 0.0), 0, 0, 30.0),
                WireItem(rel, mavlink.MAV_CMD_NAV_WAYPOINT, (0.0, 2.0, 0.0, 0.0), *_latlon_e7(config, target, start), 30.0)]
        if ardupilot:  # home first, as ArduPilot numbers its missions
            home = wire_items(fm.mission[:1], home=fm.home)[0]
            wire = [home, *wire]
        assert (await upload(client, wire_rows(wire), MISSION)).type == mavlink.MAV_MISSION_ACCEPTED
        mark = client.mark()
        name, value = _fence_param(action, ardupilot)
        client.send(client.mav.param_set_encode(1, 1, name, value, mavlink.MAV_PARAM_TYPE_INT32))
        await client.recv("PARAM_VALUE", since=mark, pred=lambda m: m.param_id == name.decode())
        assert v.inputs.params.geofence_action == action
        # where the vehicle is and the mode it is in at the physics step that detects the breach: the STATUSTEXT
        # can arrive many steps later on a loaded machine (the fleet catches up in bursts), with the vehicle braking
        # on into the zone, or landed and disarmed
        at_breach: list = []
        step = fleet.step

        def step_and_watch() -> None:
            step()
            if not at_breach and v.fence_breached:
                at_breach.append((v.state.pos_ned_m, v.state.mode))

        fleet.step = step_and_watch
        client.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        client.command_long(mavlink.MAV_CMD_MISSION_START, 0, 0)
        text = await client.recv("STATUSTEXT", since=mark, timeout=60, pred=lambda m: "Geofence" in m.text)
        (n, e, _d), mode_at_breach = at_breach[0]
        assert text.text == f"Geofence breached: {mode.value}" and mode_at_breach is mode
        z = plan.scenario.no_fly[zone]
        assert -3.0 < float(point_clearance_m(z, start + np.array([e, n]))[0]) < 0.5  # at the zone's edge
        if mode is Mode.HOLD:  # it stops there, a braking distance in at most, and stays
            await client.until(lambda: np.hypot(*v.state.vel_ned_m_s[:2]) < 0.3, timeout=30)
            n, e, _d = v.state.pos_ned_m
            assert float(point_clearance_m(z, start + np.array([e, n]))[0]) > -40.0 and v.state.mode is Mode.HOLD
        else:  # RTL: back to the nearest rally point (its start) and down; LAND: down where it is
            await client.until(lambda: v.state.landed and not v.state.armed, timeout=120)
            n, e, _d = v.state.pos_ned_m
            where = start + np.array([e, n])
            if mode is Mode.RTL:
                assert np.hypot(*(where - start)) < 3.0
            else:
                assert -40.0 < float(point_clearance_m(z, where)[0]) < 0.5
        assert v.drops.internal_error == 0
