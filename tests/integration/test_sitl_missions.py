"""The SITL's mission protocol over loopback UDP, from a pymavlink client: upload, download, retries, flying."""

from __future__ import annotations


import numpy as np
import pymap3d
import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl import Fleet, Mode, default_configs
from tests.support.mission_gcs import upload

pytestmark = [pytest.mark.integration, pytest.mark.timeout(90)]

MISSION, FENCE, RALLY = 0, 1, 2
REL = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT


def at(config, north_m: float, east_m: float) -> tuple[int, int]:
    lat, lon, _ = pymap3d.ned2geodetic(north_m, east_m, 0.0, config.home_lat_deg, config.home_lon_deg,
                                       config.home_alt_m)
    return int(round(lat * 1e7)), int(round(lon * 1e7))


def item(seq, command, xy=(0, 0), z=0.0, p1=0.0, p2=0.0, frame=REL, kind=MISSION):
    return (seq, frame, command, 0, 1, p1, p2, 0.0, 0.0, xy[0], xy[1], z, kind)


def flight(config, ardupilot=False):
    """Takeoff, speed 12 m/s, two waypoints, land (with home as item 0 for ArduPilot)."""
    items = [item(0, 22, z=20.0), item(1, 178, p1=1.0, p2=12.0, frame=mavlink.MAV_FRAME_MISSION),
             item(2, 16, at(config, 80.0, 0.0), 20.0, p2=3.0), item(3, 16, at(config, 80.0, 60.0), 25.0),
             item(4, 21, at(config, 40.0, 40.0))]
    if ardupilot:
        home = item(0, 16, at(config, 0.0, 0.0), config.home_alt_m, frame=mavlink.MAV_FRAME_GLOBAL_INT)
        items = [home] + [(k + 1, *it[1:]) for k, it in enumerate(items)]
    return items


def f32(it):
    """An item as it comes back over the wire: its floats rounded to float32."""
    return tuple(float(np.float32(v)) if isinstance(v, float) else v for v in it)


async def download(client, kind=MISSION):
    mark = client.mark()
    client.send(client.mav.mission_request_list_encode(1, 1, kind))
    count = await client.recv("MISSION_COUNT", since=mark, pred=lambda m: m.mission_type == kind)
    got = []
    for seq in range(count.count):
        mark = client.mark()
        client.send(client.mav.mission_request_int_encode(1, 1, seq, kind))
        got.append(await client.recv("MISSION_ITEM_INT", since=mark, pred=lambda m: m.seq == seq))
    client.send(client.mav.mission_ack_encode(1, 1, 0, kind))
    return [(m.seq, m.frame, m.command, 0, m.autocontinue, m.param1, m.param2, m.param3, m.param4, m.x, m.y, m.z,
             m.mission_type) for m in got]


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
async def test_upload_download_of_mission_fence_and_rally(port_offset, mav_client, personality):
    client = await mav_client(14550 + port_offset)
    async with Fleet(default_configs(1, personality), speedup=5, port_offset=port_offset) as fleet:
        config = fleet.vehicles[0].config
        await client.recv("HEARTBEAT")
        items = flight(config, personality == "ardupilot")
        fence = [item(k, 5001, at(config, *ne), p1=4.0, frame=mavlink.MAV_FRAME_GLOBAL_INT, kind=FENCE)
                 for k, ne in enumerate([(-200, -200), (-200, 200), (200, 200), (200, -200)])]
        fence.append(item(4, 5004, at(config, 50.0, 50.0), p1=15.0, frame=mavlink.MAV_FRAME_GLOBAL_INT, kind=FENCE))
        rally = [item(0, 5100, at(config, 10.0, 10.0), 30.0, kind=RALLY)]
        for kind, plan in ((MISSION, items), (FENCE, fence), (RALLY, rally)):
            ack = await upload(client, plan, kind)
            assert ack.type == mavlink.MAV_MISSION_ACCEPTED
        for kind, plan in ((MISSION, items), (FENCE, fence), (RALLY, rally)):
            assert await download(client, kind) == [f32(it) for it in plan]
        current = await client.recv("MISSION_CURRENT", timeout=3, since=client.mark())
        assert current.total == len(items) and current.mission_state == mavlink.MISSION_STATE_NOT_STARTED
        # clearing the fence leaves the mission and the rally points
        mark = client.mark()
        client.send(client.mav.mission_clear_all_encode(1, 1, FENCE))
        assert (await client.recv("MISSION_ACK", since=mark)).type == mavlink.MAV_MISSION_ACCEPTED
        assert await download(client, FENCE) == [] and len(await download(client, MISSION)) == len(items)
        assert len(await download(client, RALLY)) == 1
        assert fleet.vehicles[0].drops.internal_error == 0


async def test_partial_and_bad_uploads_keep_the_old_mission(port_offset, mav_client):
    client = await mav_client(14550 + port_offset)
    async with Fleet(default_configs(1), speedup=5, port_offset=port_offset) as fleet:
        config = fleet.vehicles[0].config
        await client.recv("HEARTBEAT")
        old = flight(config)
        assert (await upload(client, old)).type == mavlink.MAV_MISSION_ACCEPTED
        new = flight(config)[:3]
        # the GCS goes silent after item 0: on PX4's timers (the partner's wall clock, at speed-up 5 too) item 1 is
        # re-requested every 250 ms until 5 s without an item, then the upload is cancelled (the timers to the tick:
        # tests/unit/test_sitl_upload_timers.py; here, on a wall clock, only bounds a loaded machine keeps)
        mark = client.mark()
        ack = await upload(client, new, answer=lambda seq: seq == 0)
        assert ack.type == mavlink.MAV_MISSION_OPERATION_CANCELLED
        seen = client.messages[mark:]
        requests = [(t, m) for t, m in seen if m.get_type() == "MISSION_REQUEST_INT"]
        assert requests[0][1].seq == 0 and len(requests) > 3 and all(m.seq == 1 for _t, m in requests[1:])
        acked_at = next(t for t, m in seen if m.get_type() == "MISSION_ACK")
        assert acked_at - requests[1][0] > 2.5  # not the 1.25 s of 5 re-requests: 5 s, less what a stall hides
        assert len(await download(client)) == len(old)
        # an out-of-sequence item is dropped and the expected one re-requested (by the timer)
        mark = client.mark()
        client.send(client.mav.mission_count_encode(1, 1, 2, MISSION))
        await client.recv("MISSION_REQUEST_INT", since=mark, pred=lambda m: m.seq == 0)
        mark = client.mark()
        client.send(client.mav.mission_item_int_encode(1, 1, *new[1][:12], MISSION))
        assert (await client.recv("MISSION_REQUEST_INT", since=mark)).seq == 0
        # an item the SITL cannot fly ends the upload with its reason; the old mission stays
        mark = client.mark()
        bad = (0, 6, 31000, 0, 1, 0.0, 0.0, 0.0, 0.0, 0, 0, 10.0)
        client.send(client.mav.mission_item_int_encode(1, 1, *bad, MISSION))
        assert (await client.recv("MISSION_ACK", since=mark)).type == mavlink.MAV_MISSION_UNSUPPORTED
        ack = await upload(client, [item(0, 16, (950_000_000, 0), 10.0)])
        assert ack.type == mavlink.MAV_MISSION_INVALID_PARAM5_X
        assert ack.target_system == 255
        assert len(await download(client)) == len(old)
        # a request for an item that is not there
        mark = client.mark()
        client.send(client.mav.mission_request_int_encode(1, 1, 99, MISSION))
        assert (await client.recv("MISSION_ACK", since=mark)).type == mavlink.MAV_MISSION_INVALID_SEQUENCE
        mark = client.mark()
        client.send(client.mav.mission_count_encode(1, 1, 60000, MISSION))
        assert (await client.recv("MISSION_ACK", since=mark)).type == mavlink.MAV_MISSION_NO_SPACE
        assert fleet.vehicles[0].drops.internal_error == 0


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
async def test_mission_start_flies_the_items_and_lands(port_offset, mav_client, personality):
    client = await mav_client(14550 + port_offset)
    async with Fleet(default_configs(1, personality), speedup=10, port_offset=port_offset) as fleet:
        v = fleet.vehicles[0]
        await client.recv("HEARTBEAT")
        client.command_long(mavlink.MAV_CMD_MISSION_START, 0, 0)
        assert (await client.ack(mavlink.MAV_CMD_MISSION_START)).result == mavlink.MAV_RESULT_DENIED  # no mission
        items = flight(v.config, personality == "ardupilot")
        assert (await upload(client, items)).type == mavlink.MAV_MISSION_ACCEPTED
        mark = client.mark()
        client.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        assert (await client.ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, since=mark)).result == 0
        client.command_long(mavlink.MAV_CMD_MISSION_START, 0, 0)
        assert (await client.ack(mavlink.MAV_CMD_MISSION_START, since=mark)).result == 0
        hb = await client.recv("HEARTBEAT", since=client.mark())
        assert hb.custom_mode == ((4 << 16) | (4 << 24) if personality == "px4" else 3)  # AUTO.MISSION / AUTO
        await client.until(lambda: not v.state.armed and v.state.landed and v.state.t_s > 5.0, timeout=60)
        reached = [m.seq for _t, m in client.messages[mark:] if m.get_type() == "MISSION_ITEM_REACHED"]
        first = 1 if personality == "ardupilot" else 0
        assert reached == list(range(first, len(items)))
        n, e, _d = v.state.pos_ned_m
        assert abs(n - 40.0) < 2.0 and abs(e - 40.0) < 2.0
        assert v.state.speed_limit_m_s == 12.0
        currents = [m.seq for _t, m in client.messages[mark:] if m.get_type() == "MISSION_CURRENT"]
        assert set(range(first + 1, len(items))) <= set(currents)
        assert v.drops.internal_error == 0


async def test_set_mode_to_mission_needs_a_mission(port_offset, mav_client):
    client = await mav_client(14540 + port_offset)
    async with Fleet(default_configs(1), speedup=5, port_offset=port_offset) as fleet:
        v = fleet.vehicles[0]
        await client.recv("HEARTBEAT")
        mark = client.mark()
        client.command_long(mavlink.MAV_CMD_DO_SET_MODE, 1.0, 4.0, 4.0)
        assert (await client.ack(mavlink.MAV_CMD_DO_SET_MODE, since=mark)).result == mavlink.MAV_RESULT_DENIED
        assert v.state.mode is Mode.HOLD


@pytest.mark.parametrize("personality,action,mode", [("px4", 3, Mode.RTL), ("ardupilot", 5, Mode.LAND)])
async def test_fence_breach_triggers_gf_action(port_offset, mav_client, personality, action, mode):
    """An exclusion circle across the first leg: entering it triggers GF_ACTION, or ArduPilot's FENCE_ACTION
    (2, Always Land), set over PARAM_SET."""
    client = await mav_client(14550 + port_offset)
    async with Fleet(default_configs(1, personality), speedup=10, port_offset=port_offset) as fleet:
        v = fleet.vehicles[0]
        await client.recv("HEARTBEAT")
        hole = [item(0, 5004, at(v.config, 40.0, 0.0), p1=10.0, frame=mavlink.MAV_FRAME_GLOBAL_INT, kind=FENCE)]
        assert (await upload(client, hole, FENCE)).type == mavlink.MAV_MISSION_ACCEPTED
        assert (await upload(client, flight(v.config, personality == "ardupilot"))).type == 0
        mark = client.mark()
        ardupilot = personality == "ardupilot"
        name = "FENCE_ACTION" if ardupilot else "GF_ACTION"
        client.send(client.mav.param_set_encode(1, 1, name.encode(), 2.0 if ardupilot  # FENCE_ACTION 2: Always Land
                                                else np.frombuffer(np.int32(action).tobytes(), np.float32)[0],
                                                mavlink.MAV_PARAM_TYPE_INT32))
        assert (await client.recv("PARAM_VALUE", since=mark, pred=lambda m: m.param_id == name)) is not None
        assert v.inputs.params.geofence_action == action
        client.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        client.command_long(mavlink.MAV_CMD_MISSION_START, 0, 0)
        text = await client.recv("STATUSTEXT", since=mark, timeout=30, pred=lambda m: "Geofence" in m.text)
        assert text.text == f"Geofence breached: {mode.value}"
        assert v.state.mode is mode
        await client.until(lambda: v.state.landed and not v.state.armed, timeout=60)
        assert v.state.pos_ned_m[0] < 60.0  # it never got to the waypoint 80 m north
        assert v.drops.internal_error == 0


async def test_mission_rtl_returns_to_the_nearest_rally_point(port_offset, mav_client):
    client = await mav_client(14550 + port_offset)
    async with Fleet(default_configs(1), speedup=10, port_offset=port_offset) as fleet:
        v = fleet.vehicles[0]
        await client.recv("HEARTBEAT")
        rally = [item(0, 5100, at(v.config, 100.0, 10.0), 30.0, kind=RALLY),
                 item(1, 5100, at(v.config, -300.0, 0.0), 30.0, kind=RALLY)]
        plan = [item(0, 22, z=20.0), item(1, 16, at(v.config, 80.0, 0.0), 20.0),
                item(2, 20, frame=mavlink.MAV_FRAME_MISSION)]
        assert (await upload(client, rally, RALLY)).type == mavlink.MAV_MISSION_ACCEPTED
        assert (await upload(client, plan)).type == mavlink.MAV_MISSION_ACCEPTED
        client.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        client.command_long(mavlink.MAV_CMD_MISSION_START, 0, 0)
        await client.until(lambda: v.state.mode is Mode.RTL, timeout=30)
        await client.until(lambda: v.state.landed and not v.state.armed, timeout=60)
        n, e, _d = v.state.pos_ned_m
        assert abs(n - 100.0) < 1.5 and abs(e - 10.0) < 1.5
