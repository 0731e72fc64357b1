"""The SITL's MAVLink surface, driven with pymavlink over loopback UDP."""

from __future__ import annotations

import asyncio
import math
import statistics
from dataclasses import replace

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl import Fleet, Mode, default_configs

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]

ACCEPTED, TEMP_REJECTED, DENIED, UNSUPPORTED = 0, 1, 2, 3
NAN, INF = math.nan, math.inf


def px4_mode(custom_mode: int) -> tuple[int, int]:
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


async def _take_off_on(clock, v) -> None:
    """Step a ManualClock until the vehicle's take-off ends in HOLD, in at most a minute of sim time."""
    while v.state.mode is not Mode.HOLD:
        assert clock.now() < 60.0, v.state
        await clock.advance(0.1)


async def wait_state(vehicle, pred, timeout: float = 20.0):
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout
    while not pred(vehicle.state):
        if loop.time() > deadline:
            raise TimeoutError(f"vehicle state not reached: {vehicle.state}")
        await asyncio.sleep(0.005)


async def test_ports_sysids_and_heartbeats(port_offset, mav_client):
    api0 = await mav_client(14540 + port_offset)
    api1 = await mav_client(14541 + port_offset)
    gcs = await mav_client(14550 + port_offset)
    async with Fleet(default_configs(2), speedup=5, port_offset=port_offset):
        hb0 = await api0.recv("HEARTBEAT")
        hb1 = await api1.recv("HEARTBEAT")
        assert hb0.get_srcSystem() == 1 and hb1.get_srcSystem() == 2
        assert api0.peer == ("127.0.0.1", 14580 + port_offset)
        assert api1.peer == ("127.0.0.1", 14581 + port_offset)
        assert hb0.autopilot == mavlink.MAV_AUTOPILOT_PX4 and hb0.type == mavlink.MAV_TYPE_QUADROTOR
        assert px4_mode(hb0.custom_mode) == (4, 3)  # AUTO.LOITER
        await gcs.recv("HEARTBEAT", pred=lambda m: m.get_srcSystem() == 1)
        await gcs.recv("HEARTBEAT", pred=lambda m: m.get_srcSystem() == 2)
        for name in ("SYS_STATUS", "EXTENDED_SYS_STATE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT",
                     "ATTITUDE", "GPS_RAW_INT", "BATTERY_STATUS", "HOME_POSITION"):
            await api0.recv(name)
        ss = await api0.recv("SYS_STATUS")
        assert ss.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK
        assert ss.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_SENSOR_GPS


async def test_link_keeps_its_partner(port_offset, mav_client):
    """As PX4 with ``-o``: a valid frame from another port is answered on the partner's port, never redirects."""
    first = await mav_client(14540 + port_offset)
    other = await mav_client(14540 + port_offset + 30)
    async with Fleet(default_configs(1), speedup=5, port_offset=port_offset):
        await first.recv("HEARTBEAT")
        other.send(other.mav.heartbeat_encode(6, 8, 0, 0, 4), to=("127.0.0.1", 14580 + port_offset))
        # REQUEST_MESSAGE AUTOPILOT_VERSION: the answer goes to the partner
        other.send(other.mav.command_long_encode(1, 1, 512, 0, 148.0, 0, 0, 0, 0, 0, 0),
                   to=("127.0.0.1", 14580 + port_offset))
        mark = first.mark()
        await first.recv("AUTOPILOT_VERSION", since=mark, timeout=3)
        await first.recv("HEARTBEAT", since=mark, timeout=3)
        await asyncio.sleep(0.3)
        assert not other.messages
        # garbage from a third party changes nothing either
        other.send_raw(b"\x00garbage\xfd\x05", to=("127.0.0.1", 14580 + port_offset))
        mark = first.mark()
        await first.recv("LOCAL_POSITION_NED", since=mark, timeout=2)
        assert not other.messages


@pytest.mark.wallclock  # its subject is the rate of sim time against the wall clock: at full priority (conftest)
async def test_time_boot_ms_runs_in_sim_time(port_offset, mav_client):
    client = await mav_client(14540 + port_offset)
    async with Fleet(default_configs(1), speedup=8, port_offset=port_offset):
        a = await client.recv("ATTITUDE")
        t_a = client.messages[-1][0]
        await asyncio.sleep(0.5)
        mark = client.mark()
        b = await client.recv("ATTITUDE", since=mark)
        t_b = client.messages[-1][0]
        rate = (b.time_boot_ms - a.time_boot_ms) / 1000.0 / (t_b - t_a)
        assert rate == pytest.approx(8.0, rel=0.15)


COMMAND_CASES = [
    # (command, params, expected result)
    (400, [NAN], DENIED),
    (400, [2.0], DENIED),
    (400, [INF], DENIED),
    (400, [1.0, INF], DENIED),
    (22, [NAN] * 7, TEMP_REJECTED),  # disarmed
    (22, [0, 0, 0, NAN, NAN, NAN, INF], DENIED),
    (22, [0, 0, 0, NAN, 91.0, NAN, NAN], DENIED),
    (176, [NAN, 4, 3], DENIED),
    (176, [1, 99, 0], DENIED),
    (176, [1, 4, 42], DENIED),
    (176, [0, 4, 3], DENIED),
    (176, [1, 4, 4], DENIED),  # mission: none stored
    (176, [1, 1, 0], DENIED),  # manual: no RC
    (176, [1, 6, 0], TEMP_REJECTED),  # offboard without a setpoint stream
    (511, [-3, 1000], DENIED),
    (511, [3.5, 1000], DENIED),
    (511, [32, -5], DENIED),
    (511, [32, NAN], DENIED),
    (511, [9999, 1000], UNSUPPORTED),
    (512, [NAN], DENIED),
    (512, [9999], UNSUPPORTED),
    (31999, [0], UNSUPPORTED),
    (246, [1], UNSUPPORTED),  # reboot: not offered
]


async def test_command_ack_results_for_bad_input(port_offset, mav_client):
    client = await mav_client(14540 + port_offset)
    async with Fleet(default_configs(1), speedup=5, port_offset=port_offset) as fleet:
        v = fleet.vehicles[0]
        await client.recv("HEARTBEAT")
        for command, params, expected in COMMAND_CASES:
            before = (v.state.armed, v.state.mode, v.state.pos_ned_m, v.state.landed)
            mark = client.mark()
            client.command_long(command, *params)
            ack = await client.ack(command, since=mark)
            assert ack.result == expected, (command, params, ack)
            assert ack.target_system == 255 and ack.target_component == 190
            assert (v.state.armed, v.state.mode, v.state.pos_ned_m, v.state.landed) == before
        assert v.drops.command_unsupported >= 4 and v.drops.command_denied >= 15
        # commands for someone else get no answer at all
        mark = client.mark()
        client.command_long(400, 1.0, target_system=7)
        with pytest.raises(TimeoutError):
            await client.ack(400, timeout=0.5, since=mark)
        assert not v.state.armed and v.drops.foreign_target == 1
        # and a good one works
        mark = client.mark()
        client.command_long(400, 1.0)
        assert (await client.ack(400, since=mark)).result == ACCEPTED
        assert v.state.armed
        mark = client.mark()
        client.command_long(22, *[NAN] * 7)
        assert (await client.ack(22, since=mark)).result == ACCEPTED
        await wait_state(v, lambda s: s.mode is Mode.HOLD and not s.landed)
        # disarming in the air is refused, COMMAND_INT takeoff with a bad frame is denied
        mark = client.mark()
        client.command_long(400, 0.0)
        assert (await client.ack(400, since=mark)).result == TEMP_REJECTED
        mark = client.mark()
        client.send(client.mav.command_int_encode(1, 1, 1, 22, 0, 0, NAN, NAN, NAN, NAN, 0, 0, 10.0))
        assert (await client.ack(22, since=mark)).result == DENIED
        mark = client.mark()
        client.send(client.mav.command_int_encode(1, 1, 6, 22, 0, 0, NAN, NAN, NAN, NAN, 0, 0, 5.0))
        assert (await client.ack(22, since=mark)).result == ACCEPTED
        await wait_state(v, lambda s: s.mode is Mode.HOLD and abs(s.altitude_m - 5.0) < 0.2)


async def test_parameter_protocol(port_offset, mav_client):
    client = await mav_client(14540 + port_offset)
    async with Fleet(default_configs(1), speedup=5, port_offset=port_offset) as fleet:
        v = fleet.vehicles[0]
        await client.recv("HEARTBEAT")
        mark = client.mark()
        client.send(client.mav.param_request_list_encode(1, 1))
        first = await client.recv("PARAM_VALUE", since=mark)
        count = first.param_count
        await client.until(lambda: sum(m.get_type() == "PARAM_VALUE" for _t, m in client.messages[mark:]) >= count,
                           timeout=5)
        values = {m.param_id: m for _t, m in client.messages[mark:] if m.get_type() == "PARAM_VALUE"}
        assert {"MIS_TAKEOFF_ALT", "RTL_RETURN_ALT", "COM_OF_LOSS_T", "COM_OBL_RC_ACT", "MPC_XY_VEL_MAX"} <= set(values)
        assert sorted(m.param_index for m in values.values()) == list(range(count))
        assert values["MIS_TAKEOFF_ALT"].param_value == pytest.approx(2.5)
        assert values["MPC_XY_VEL_MAX"].param_value == pytest.approx(72.0)  # 60 m/s × headroom 1.2

        async def read(name=b"", index=-1):
            mark = client.mark()
            client.send(client.mav.param_request_read_encode(1, 1, name, index))
            return await client.recv("PARAM_VALUE", since=mark, timeout=2)

        async def set_(name: bytes, value: float, ptype=mavlink.MAV_PARAM_TYPE_REAL32):
            mark = client.mark()
            client.send(client.mav.param_set_encode(1, 1, name, value, ptype))
            return await client.recv("PARAM_VALUE", since=mark, timeout=2, pred=lambda m: m.param_id == name.decode())

        assert (await read(b"RTL_RETURN_ALT")).param_value == pytest.approx(60.0)
        by_index = await read(index=values["COM_OF_LOSS_T"].param_index)
        assert by_index.param_id == "COM_OF_LOSS_T"
        assert (await set_(b"COM_OF_LOSS_T", 2.5)).param_value == pytest.approx(2.5)
        assert v.inputs.params.offboard_loss_s == pytest.approx(2.5)
        rejected = v.drops.param_rejected
        assert (await set_(b"COM_OF_LOSS_T", NAN)).param_value == pytest.approx(2.5)
        assert (await set_(b"COM_OF_LOSS_T", 1e9)).param_value == pytest.approx(2.5)
        assert (await set_(b"MAV_SYS_ID", 9.0, mavlink.MAV_PARAM_TYPE_INT32)) is not None
        assert v.get_param("MAV_SYS_ID") == 1.0
        assert v.drops.param_rejected == rejected + 3
        # PX4 integers travel byte-wise in the float
        import struct

        wire = struct.unpack("<f", struct.pack("<i", 4))[0]
        echo = await set_(b"COM_OBL_RC_ACT", wire, mavlink.MAV_PARAM_TYPE_INT32)
        assert struct.unpack("<i", struct.pack("<f", echo.param_value))[0] == 4
        assert v.inputs.params.offboard_loss_action == 4
        # an unknown name gets no answer
        with pytest.raises(TimeoutError):
            await read(b"NO_SUCH_PARAM")


async def test_empty_mission_list_and_uploads(port_offset, mav_client):
    client = await mav_client(14540 + port_offset)
    async with Fleet(default_configs(1), speedup=5, port_offset=port_offset):
        await client.recv("HEARTBEAT")
        mark = client.mark()
        client.send(client.mav.mission_request_list_encode(1, 1, 0))
        count = await client.recv("MISSION_COUNT", since=mark)
        assert count.count == 0 and count.target_system == 255
        mark = client.mark()
        client.send(client.mav.mission_count_encode(1, 1, 0, 0))
        assert (await client.recv("MISSION_ACK", since=mark)).type == mavlink.MAV_MISSION_ACCEPTED
        mark = client.mark()
        client.send(client.mav.mission_count_encode(1, 1, 3, 0))  # an upload starts (tests/integration/test_sitl_missions.py)
        assert (await client.recv("MISSION_REQUEST_INT", since=mark)).seq == 0
        mark = client.mark()
        client.send(client.mav.mission_clear_all_encode(1, 1, 0))
        assert (await client.recv("MISSION_ACK", since=mark)).type == mavlink.MAV_MISSION_ACCEPTED


def _intervals_ms(client, mtype, since):
    stamps = [m.time_boot_ms for _t, m in client.messages[since:] if m.get_type() == mtype]
    return [b - a for a, b in zip(stamps, stamps[1:])]


async def test_set_message_interval_is_honoured_per_link(port_offset, mav_client):
    api = await mav_client(14540 + port_offset)
    gcs = await mav_client(14550 + port_offset)
    async with Fleet(default_configs(1), speedup=5, port_offset=port_offset):
        await api.recv("HEARTBEAT")
        await gcs.recv("HEARTBEAT")
        mark = api.mark()
        api.command_long(511, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 100_000)  # 10 Hz
        assert (await api.ack(511, since=mark)).result == ACCEPTED
        await asyncio.sleep(0.1)
        mark, gmark = api.mark(), gcs.mark()
        await asyncio.sleep(0.8)  # 4 s of sim time
        assert statistics.median(_intervals_ms(api, "LOCAL_POSITION_NED", mark)) == pytest.approx(100, abs=21)
        assert statistics.median(_intervals_ms(gcs, "LOCAL_POSITION_NED", gmark)) == pytest.approx(1000, abs=21)
        # stop one stream, then request the default back
        mark = api.mark()
        api.command_long(511, mavlink.MAVLINK_MSG_ID_ATTITUDE, -1)
        assert (await api.ack(511, since=mark)).result == ACCEPTED
        await asyncio.sleep(0.1)
        mark = api.mark()
        await asyncio.sleep(0.4)
        assert not any(m.get_type() == "ATTITUDE" for _t, m in api.messages[mark:])
        api.command_long(511, mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 200_000)
        await api.recv("ATTITUDE_QUATERNION", since=mark, timeout=2)
        api.command_long(511, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 0)
        await asyncio.sleep(0.1)
        mark = api.mark()
        await asyncio.sleep(0.6)
        assert statistics.median(_intervals_ms(api, "LOCAL_POSITION_NED", mark)) == pytest.approx(40, abs=21)
        mark = api.mark()
        api.command_long(510, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
        interval = await api.recv("MESSAGE_INTERVAL", since=mark)
        assert interval.interval_us == pytest.approx(1e6 / 30, abs=1)


async def test_request_message_capabilities_and_timesync(port_offset, mav_client):
    client = await mav_client(14540 + port_offset)
    configs = default_configs(1)
    async with Fleet(configs, speedup=5, port_offset=port_offset):
        await client.recv("HEARTBEAT")
        mark = client.mark()
        client.command_long(512, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        assert (await client.ack(512, since=mark)).result == ACCEPTED
        version = await client.recv("AUTOPILOT_VERSION", since=mark)
        assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
        mark = client.mark()
        client.command_long(520, 1)
        await client.recv("AUTOPILOT_VERSION", since=mark)
        mark = client.mark()
        client.command_long(512, mavlink.MAVLINK_MSG_ID_HOME_POSITION)
        home = await client.recv("HOME_POSITION", since=mark)
        assert home.latitude == round(configs[0].home_lat_deg * 1e7)
        assert home.altitude == round(configs[0].home_alt_m * 1000)
        mark = client.mark()
        client.send(client.mav.timesync_encode(0, 123456789))
        sync = await client.recv("TIMESYNC", since=mark)
        assert sync.ts1 == 123456789 and sync.tc1 > 0


async def test_bad_setpoints_never_move_the_vehicle(port_offset, mav_client):
    client = await mav_client(14540 + port_offset)
    async with Fleet(default_configs(1), speedup=10, port_offset=port_offset) as fleet:
        v = fleet.vehicles[0]
        await client.recv("HEARTBEAT")
        assert v.command(400, 1.0).ok and v.command(22).ok
        await wait_state(v, lambda s: s.mode is Mode.HOLD)
        held = v.state.hold_ned_m
        enc = client.mav.set_position_target_local_ned_encode
        client.send(enc(0, 1, 1, 1, 0, NAN, 0, -5, 0, 0, 0, 0, 0, 0, 0, 0))
        client.send(enc(0, 1, 1, 1, 0, 50.0, INF, -5, 0, 0, 0, 0, 0, 0, 0, 0))
        client.send(enc(0, 1, 1, 1, 0b111111111, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0))
        client.send(enc(0, 1, 1, 8, 0, 50.0, 0, -5, 0, 0, 0, 0, 0, 0, 0, 0))  # BODY_NED
        client.send(enc(0, 1, 1, 1, 512, 50.0, 0, -5, 0, 0, 0, 0, 0, 0, 0, 0))  # force
        client.send(client.mav.set_position_target_global_int_encode(0, 1, 1, 6, 0, 0, 0, 10, 0, 0, 0, 0, 0, 0, 0, 0))
        await client.until(lambda: v.drops.bad_setpoint + v.drops.unsupported_frame >= 6, timeout=3)
        assert v.drops.bad_setpoint == 4 and v.drops.unsupported_frame == 2
        assert v.state.setpoint is None
        await asyncio.sleep(0.3)
        assert v.state.mode is Mode.HOLD and v.state.hold_ned_m == held
        assert math.dist(v.state.pos_ned_m, held) < 0.05


async def _fly_offboard(client, v, clock, seconds_sim: float, rate_hz: float = 10.0):
    """Stream a hover setpoint at ``rate_hz`` sim for ``seconds_sim`` on ``clock`` (a ManualClock), each one in
    the vehicle before time moves on; switch to OFFBOARD on the way."""
    enc = client.mav.set_position_target_local_ned_encode
    mask = 0b110111000000  # position + velocity
    loop = asyncio.get_running_loop()
    end_s = clock.now() + seconds_sim
    while clock.now() < end_s:
        client.send(enc(0, 1, 1, 1, mask, 0.0, 0.0, -5.0, 0.0, 0.0, 0.0, 0, 0, 0, 0, 0))
        deadline = loop.time() + 10.0
        while v.state.setpoint is None or v.state.setpoint.t_s < clock.now() - 1e-9:
            assert loop.time() < deadline, "setpoint not delivered"
            await asyncio.sleep(0.001)
        if v.state.mode is not Mode.OFFBOARD:
            mark = client.mark()
            client.command_long(176, 1, 6, 0)
            assert (await client.ack(176, since=mark, timeout=5)).result == ACCEPTED
        await clock.advance(1.0 / rate_hz)
    assert v.state.mode is Mode.OFFBOARD


@pytest.mark.parametrize("loss_s,action,mode,wire", [(1.0, 5, Mode.HOLD, (4, 3)), (2.0, 4, Mode.LAND, (4, 6))])
async def test_offboard_loss_failsafe_fires_within_timeout(port_offset, mav_client, loss_s, action, mode, wire):
    """On a ManualClock: the stream's last setpoint and the failsafe are the vehicle's times, not the machine's
    (at a wall-clock speed-up, a starved test process paused the stream past COM_OF_LOSS_T)."""
    from sitl import ManualClock

    clock = ManualClock()
    client = await mav_client(14540 + port_offset)
    async with Fleet(default_configs(1), port_offset=port_offset, clock=clock) as fleet:
        v = fleet.vehicles[0]
        await clock.advance(1.0)
        await client.recv("HEARTBEAT", timeout=5)
        assert v.set_param("COM_OF_LOSS_T", loss_s) and v.set_param("COM_OBL_RC_ACT", action)
        assert v.command(400, 1.0).ok and v.command(22, *[NAN] * 6, 5.0 + v.config.home_alt_m).ok
        await _take_off_on(clock, v)
        await _fly_offboard(client, v, clock, 2.0)
        last = v.state.setpoint.t_s
        mark = client.mark()
        while v.state.mode is Mode.OFFBOARD:
            assert clock.now() < last + loss_s + 2.0, v.state
            await clock.advance(0.02)
        assert v.state.mode is mode
        late = v.state.failsafe_at_s - last
        assert loss_s < late <= loss_s + 0.5, late
        await clock.advance(2.0)  # a heartbeat and the STATUSTEXT go out as sim time passes
        hb = await client.recv("HEARTBEAT", since=mark, timeout=5, pred=lambda m: px4_mode(m.custom_mode) == wire)
        assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        text = await client.recv("STATUSTEXT", since=mark, timeout=5)
        assert "Failsafe" in text.text


async def test_battery_status_reports_propulsion_energy(port_offset, mav_client):
    client = await mav_client(14540 + port_offset)
    small = [replace(c, param_defaults={"BAT1_CAPACITY": 500.0}) for c in default_configs(1)]
    async with Fleet(small, speedup=20, port_offset=port_offset) as fleet:
        v = fleet.vehicles[0]
        await client.recv("HEARTBEAT")
        assert v.command(400, 1.0).ok and v.command(22).ok
        t0_s = v.state.t_s
        await wait_state(v, lambda s: s.t_s >= t0_s + 20.0, timeout=60)  # 20 s of sim flight (1 s wall at x20)
        mark = client.mark()
        energy_at_mark_j = v.state.energy_used_j
        hover_w = v.config.propulsion.power_w(0.0)
        # the first one built since the mark (less the 1 s stream period; 100 J: the field's hJ resolution): on a
        # loaded machine older ones may still be waiting in the socket, the physics having caught up in a burst
        low_j = energy_at_mark_j - 2 * hover_w - 100
        bat = await client.recv("BATTERY_STATUS", since=mark, timeout=20,
                                pred=lambda m: m.energy_consumed * 100 >= low_j)
        energy_j = v.state.energy_used_j
        assert energy_j > 0.5 * 20 * hover_w
        assert bat.energy_consumed * 100 <= energy_j + 100  # and not ahead of the vehicle's own count
        assert bat.current_consumed > 0 and 0 < bat.battery_remaining < 100
        assert bat.voltages[0] > 20000 and bat.voltages[1] == 65535
        assert bat.current_battery == pytest.approx(hover_w / (bat.voltages[0] / 1000) * 100, rel=0.05)


async def test_signing_signed_command_accepted_unsigned_ignored(port_offset, mav_client):
    key = bytes(range(100, 132))
    signed = await mav_client(14540 + port_offset, signing_key=key)
    async with Fleet(default_configs(1), speedup=5, port_offset=port_offset,
                     signing_key=key) as fleet:
        v = fleet.vehicles[0]
        await signed.recv("HEARTBEAT")
        assert signed.mav.signing.goodsig_count > 0  # the vehicle signs what it sends
        unsigned = mavlink.MAVLink(None, srcSystem=254, srcComponent=190)
        buf = unsigned.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(unsigned)
        mark = signed.mark()
        signed.send_raw(buf)
        with pytest.raises(TimeoutError):
            await signed.ack(400, timeout=0.5, since=mark)
        assert not v.state.armed and v.drops.unsigned == 1
        wrong = mavlink.MAVLink(None, srcSystem=253, srcComponent=190)
        wrong.signing.secret_key, wrong.signing.sign_outgoing = bytes(32), True
        wrong.signing.timestamp = signed.mav.signing.timestamp
        signed.send_raw(wrong.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(wrong))
        await asyncio.sleep(0.2)
        assert not v.state.armed and v.drops.bad_signature == 1
        # an unsigned heartbeat is let in, but does not redirect the link
        signed.send_raw(unsigned.heartbeat_encode(6, 8, 0, 0, 4).pack(unsigned))
        intruder = await mav_client(14540 + port_offset + 31)
        intruder.send(intruder.mav.heartbeat_encode(6, 8, 0, 0, 4), to=("127.0.0.1", 14580 + port_offset))
        await asyncio.sleep(0.3)
        assert v.api_link.remote == ("127.0.0.1", 14540 + port_offset) and not intruder.messages
        mark = signed.mark()
        signed.command_long(400, 1.0)
        assert (await signed.ack(400, since=mark)).result == ACCEPTED
        assert v.state.armed


async def test_ardupilot_personality(port_offset, mav_client):
    client = await mav_client(14540 + port_offset)
    async with Fleet(default_configs(1, "ardupilot"), speedup=10,
                     port_offset=port_offset) as fleet:
        v = fleet.vehicles[0]
        hb = await client.recv("HEARTBEAT")
        assert hb.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA and hb.custom_mode == 0  # STABILIZE
        mark = client.mark()
        client.command_long(400, 1.0)
        assert (await client.ack(400, since=mark)).result == ACCEPTED
        mark = client.mark()
        client.command_long(22, 0, 0, 0, NAN, NAN, NAN, 5.0)
        assert (await client.ack(22, since=mark)).result == TEMP_REJECTED  # not in GUIDED
        mark = client.mark()
        client.command_long(176, 1, 4)  # GUIDED
        assert (await client.ack(176, since=mark)).result == ACCEPTED
        mark = client.mark()
        client.command_long(22, 0, 0, 0, NAN, NAN, NAN, NAN)
        assert (await client.ack(22, since=mark)).result == DENIED  # ArduPilot needs the altitude
        mark = client.mark()
        client.command_long(22, 0, 0, 0, NAN, NAN, NAN, 5.0)
        assert (await client.ack(22, since=mark)).result == ACCEPTED
        await wait_state(v, lambda s: not s.guided_takeoff and not s.landed)
        assert v.state.altitude_m == pytest.approx(5.0, abs=0.2) and v.state.mode is Mode.OFFBOARD
        await client.recv("HEARTBEAT", pred=lambda m: m.custom_mode == 4)
        mark = client.mark()
        client.send(client.mav.param_request_read_encode(1, 1, b"RTL_ALT", -1))
        rtl = await client.recv("PARAM_VALUE", since=mark)
        assert rtl.param_value == pytest.approx(6000.0) and rtl.param_type == mavlink.MAV_PARAM_TYPE_INT32
        mark = client.mark()
        client.send(client.mav.set_mode_encode(1, 1, 9))  # SET_MODE message: LAND
        await wait_state(v, lambda s: s.mode is Mode.LAND)
        await wait_state(v, lambda s: not s.armed, timeout=30)
        assert v.state.mode is Mode.LAND  # ArduPilot stays in LAND after disarming


async def test_setpoints_fly_a_moving_reference(port_offset, mav_client):
    """A 20 Hz stream of a 30 m/s straight line is tracked closely.

    On a :class:`ManualClock`, each setpoint is in the vehicle before time moves on, so the verdict is the
    controller's, not the machine's load (at a wall-clock speed-up, a busy machine delays the stream).
    """
    from sitl import ManualClock

    clock = ManualClock()
    client = await mav_client(14540 + port_offset)
    async with Fleet(default_configs(1), port_offset=port_offset, clock=clock) as fleet:
        v = fleet.vehicles[0]
        await clock.advance(1.0)
        await client.recv("HEARTBEAT", timeout=5)
        assert v.command(400, 1.0).ok and v.command(22, *[NAN] * 6, 10.0 + v.config.home_alt_m).ok
        await _take_off_on(clock, v)
        enc = client.mav.set_position_target_local_ned_encode
        mask = 0b110000000000
        loop = asyncio.get_running_loop()

        async def delivered(n: float) -> None:
            deadline = loop.time() + 10.0
            while (v.state.setpoint is None or v.state.setpoint.pos_ned_m[0] != pytest.approx(n, abs=1e-3)):
                assert loop.time() < deadline, "setpoint not delivered"
                await asyncio.sleep(0.001)

        t0 = clock.now()
        errors = []
        while clock.now() - t0 < 12.0:
            t = clock.now() - t0
            # accelerate at 3 m/s² to 30 m/s, then cruise (ramp-in jerk ignored: small)
            if t < 10.0:
                n, vn, an = 1.5 * t * t, 3.0 * t, 3.0
            else:
                n, vn, an = 150.0 + 30.0 * (t - 10.0), 30.0, 0.0
            client.send(enc(0, 1, 1, 1, mask, n, 0.0, -10.0, vn, 0.0, 0.0, an, 0.0, 0.0, 0, 0))
            await delivered(n)
            if v.state.mode is not Mode.OFFBOARD:
                mark = client.mark()
                client.command_long(176, 1, 6, 0)
                assert (await client.ack(176, since=mark, timeout=5)).result == ACCEPTED
            if t > 2.0:
                errors.append(abs(v.state.pos_ned_m[0] - n))
            await clock.advance(0.05)
        assert v.state.mode is Mode.OFFBOARD
        rms = math.sqrt(sum(e * e for e in errors) / len(errors))
        print(f"tracking rms {rms:.3f} m over {len(errors)} samples")
        assert rms < 0.5, rms


async def test_injected_manual_clock_drives_physics_and_time_boot_ms(port_offset, mav_client):
    from sitl import ManualClock

    clock = ManualClock()
    client = await mav_client(14540 + port_offset)
    async with Fleet(default_configs(1), port_offset=port_offset, clock=clock) as fleet:
        v = fleet.vehicles[0]
        await clock.advance(1.0)
        hb = await client.recv("HEARTBEAT", timeout=2)
        assert fleet.sim_time_s == pytest.approx(1.0) and v.state.t_s == pytest.approx(1.0)
        await asyncio.sleep(0.2)  # wall time passes, sim time does not
        assert fleet.sim_time_s == pytest.approx(1.0)
        assert v.command(400, 1.0).ok and v.command(22).ok
        mark = client.mark()
        await clock.advance(3.0)
        lpn = await client.recv("LOCAL_POSITION_NED", since=mark, timeout=2,
                                pred=lambda m: m.time_boot_ms >= 3990)
        assert lpn.time_boot_ms == 4000 and lpn.z < -2.0
        assert hb.get_srcSystem() == 1


async def test_rtl_over_mavlink_returns_and_lands(port_offset, mav_client):
    client = await mav_client(14540 + port_offset)
    cfg = [replace(c, param_defaults={"RTL_RETURN_ALT": 15.0}) for c in default_configs(1)]
    async with Fleet(cfg, speedup=20, port_offset=port_offset) as fleet:
        v = fleet.vehicles[0]
        await client.recv("HEARTBEAT")
        assert v.command(400, 1.0).ok and v.command(22).ok
        await wait_state(v, lambda s: s.mode is Mode.HOLD)
        v.state = replace(v.state, pos_ned_m=(60.0, -40.0, -8.0), hold_ned_m=(60.0, -40.0, -8.0))
        # the highest point of the return, step by step: a poller starved on a loaded machine can miss the climb
        peak_m = [v.state.altitude_m]
        step = fleet.step

        def step_and_watch() -> None:
            step()
            peak_m[0] = max(peak_m[0], v.state.altitude_m)

        fleet.step = step_and_watch
        mark = client.mark()
        client.command_long(20)
        assert (await client.ack(20, since=mark)).result == ACCEPTED
        await client.recv("HEARTBEAT", since=mark, pred=lambda m: px4_mode(m.custom_mode) == (4, 5))
        await wait_state(v, lambda s: s.landed, timeout=30)
        assert 14.5 < peak_m[0] < 16.0  # up to RTL_RETURN_ALT first
        assert math.hypot(*v.state.pos_ned_m[:2]) < 1.5
        await wait_state(v, lambda s: not s.armed and s.mode is Mode.HOLD)
