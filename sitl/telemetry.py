"""A simulated vehicle's telemetry: one builder per streamed message, ``builder(vehicle, link)``.

Each returns the message as :data:`sitl.codec.Fields` (class and constructor arguments, packed without
the message object on an unsigned link) or, for the few sent seldom, a pymavlink message. They read the
vehicle's state (``v.state``), its estimate (``v.seen``, what it reports as its position) and its
geodetic position (``v.geodetic()``); :data:`BUILDERS` maps the message ids to them
(:class:`sitl.vehicle.Vehicle` binds them to itself).
"""

from __future__ import annotations

import math
import time

from . import environment, failsafe, model
from .codec import frame_parts, framer, mavlink as M
from .model import Mode
from .personality import base_mode_flags, capabilities, encode_mode, flight_sw_version

__all__ = ["BUILDERS", "direct"]

_SENSORS = (1 | 2 | 4 | 8 | 32 | 1024 | 2048 | 4096 | 8192 | 16384 | 32768 | (1 << 21)
            | (1 << 25) | (1 << 28))  # gyro..motors, AHRS, battery, pre-arm check
_ZERO4, _Q_LEVEL = (0, 0, 0, 0), (1.0, 0.0, 0.0, 0.0)


def _t_ms(v) -> int:
    return int(v.state.t_s * 1000.0) & 0xFFFFFFFF


def _t_us(v) -> int:
    return int(v.state.t_s * 1e6)


def heartbeat(v, link):
    s = v.state
    status = (5 if failsafe.active(s) else 4) if s.armed else 3  # MAV_STATE_CRITICAL / ACTIVE / STANDBY
    return (M.MAVLink_heartbeat_message,
            (2, v._ap, base_mode_flags(s.mode, s.armed), encode_mode(v.personality, s.mode), status, 3))


def _battery(v) -> tuple[int, int, int]:
    """(voltage mV, current cA, remaining %)."""
    s, p = v.state, v.inputs.params
    volt = model.pack_voltage_v(s, p)
    current = s.power_w / volt if volt > 0 else 0.0
    remaining = 100.0 * (1.0 - s.energy_used_j / max(p.battery_energy_j, 1.0))
    return (min(int(volt * 1000), 65534), min(int(current * 100), 32767),
            max(0, min(100, round(remaining))))


def sys_status(v, link):
    mv, ca, rem = _battery(v)
    errors = min(v.drops.total(), 65535)
    # sensors present, enabled, healthy; load 20 %; battery; drop rate; errors_comm, errors_count1..4
    return (M.MAVLink_sys_status_message, (_SENSORS, _SENSORS, _SENSORS, 200, mv, ca, rem, 0, errors, 0, 0, 0, 0))


def _landed_state(v) -> int:
    s = v.state
    if s.landed:
        return 1  # ON_GROUND
    if s.mode is Mode.TAKEOFF or s.guided_takeoff:
        return 3  # TAKEOFF
    if s.mode is Mode.LAND or (s.mode is Mode.RTL and s.rtl_phase is model.RtlPhase.DESCEND):
        return 4  # LANDING
    return 2  # IN_AIR


def extended_sys_state(v, link):
    return (M.MAVLink_extended_sys_state_message, (0, _landed_state(v)))


def battery_status(v, link):
    s, p = v.state, v.inputs.params
    mv, ca, rem = _battery(v)
    consumed_mah = int(s.charge_used_c / 3.6)
    energy_hj = int(s.energy_used_j / 100.0)
    left_j = max(p.battery_energy_j - s.energy_used_j, 0.0)
    time_left = int(left_j / s.power_w) if s.power_w > 1.0 else 0
    state = 1 if rem > 20 else 2 if rem > 10 else 3 if rem > 5 else 4
    voltages = [mv] + [65535] * 9
    # id, function, type, temperature (unknown), cells, current, consumed, energy, remaining, time left, state, …
    return (M.MAVLink_battery_status_message, (0, 1, 1, 32767, voltages, ca, consumed_mah, energy_hj, rem,
                                               min(time_left, 2**31 - 1), state, _ZERO4, 0, 0))


def home_position(v, link):
    c = v.config
    # lat, lon, alt; local x, y, z; q; approach x, y, z; time_usec
    return (M.MAVLink_home_position_message,
            (round(c.home_lat_deg * 1e7), round(c.home_lon_deg * 1e7), round(c.home_alt_m * 1000),
             0.0, 0.0, 0.0, _Q_LEVEL, 0.0, 0.0, 0.0, _t_us(v)))


def local_position_ned(v, link):
    s = v.seen
    (n, e, d), (vn, ve, vd) = s.pos_ned_m, s.vel_ned_m_s
    return (M.MAVLink_local_position_ned_message, (_t_ms(v), n, e, d, vn, ve, vd))


def _heading_cdeg(v) -> int:
    return int(math.degrees(v.state.yaw_rad) * 100.0) % 36000


def global_position_int(v, link):
    s = v.seen
    lat, lon, alt = v.geodetic()
    vn, ve, vd = s.vel_ned_m_s
    return (M.MAVLink_global_position_int_message,
            (_t_ms(v), round(lat * 1e7), round(lon * 1e7), round(alt * 1000),
             round(-s.pos_ned_m[2] * 1000), _i16(vn * 100), _i16(ve * 100), _i16(vd * 100),
             _heading_cdeg(v)))


def attitude(v, link):
    roll, pitch, yaw = model.attitude_rad(v.state)
    return (M.MAVLink_attitude_message, (_t_ms(v), roll, pitch, yaw, 0.0, 0.0, v.state.yaw_rate_rad_s))


def attitude_quaternion(v, link):
    q = model.attitude_quaternion(v.state)
    return M.MAVLink_attitude_quaternion_message(_t_ms(v), *q, 0.0, 0.0, v.state.yaw_rate_rad_s,
                                                 [0.0, 0.0, 0.0, 0.0])


def gps_raw_int(v, link):
    if v.env is not None:
        if v.raw_fixes:  # drawn and converted by the fleet for this step's GPS_RAW_INTs, in order
            fix, geodetic = v.raw_fixes.pop(0)
            return environment.gps_raw_int(fix, v.config, _t_us(v), geodetic)
        return environment.gps_raw_int(v.env.raw_fix(v.state), v.config, _t_us(v))
    s = v.state
    lat, lon, alt = v.geodetic()
    speed = s.horizontal_speed_m_s
    cog = (int(math.degrees(math.atan2(s.vel_ned_m_s[1], s.vel_ned_m_s[0])) * 100) % 36000
           if speed > 0.5 else 65535)
    # time_usec, fix_type 3D, lat, lon, alt, eph, epv, vel, cog, satellites_visible
    return (M.MAVLink_gps_raw_int_message,
            (_t_us(v), 3, round(lat * 1e7), round(lon * 1e7), round(alt * 1000), 80, 120,
             min(int(speed * 100), 65534), cog, 12))


def vfr_hud(v, link):
    s = v.state
    _lat, _lon, alt = v.geodetic()
    speed = s.horizontal_speed_m_s
    hover = v.config.propulsion.power_w(0.0)
    throttle = 0 if s.landed else max(0, min(100, int(50.0 * s.power_w / hover)))
    return (M.MAVLink_vfr_hud_message,
            (speed, speed, int(math.degrees(s.yaw_rad)) % 360, throttle, alt, -s.vel_ned_m_s[2]))


def system_time(v, link):
    return M.MAVLink_system_time_message(int(time.time() * 1e6), _t_ms(v))


def autopilot_version(v, link):
    uid = (0x5349544C << 16) | v.sysid  # "SITL" + sysid
    return M.MAVLink_autopilot_version_message(
        capabilities=capabilities(v.personality), flight_sw_version=flight_sw_version(v.personality),
        middleware_sw_version=0, os_sw_version=0, board_version=0, flight_custom_version=[0] * 8,
        middleware_custom_version=[0] * 8, os_custom_version=[0] * 8, vendor_id=0, product_id=0,
        uid=uid, uid2=[0] * 18)


def direct(v) -> dict:
    """msgid -> ``frame(mav)``: vehicle ``v``'s frame of a streamed message on an unsigned link whose pymavlink
    ``mav`` holds the sequence number, byte for byte the builder's ``Fields`` packed by the encoder. The three sent
    most (LOCAL_POSITION_NED, ATTITUDE, GLOBAL_POSITION_INT: some 60 % of a fleet's frames) are built, packed and
    framed in one call, without the builder's, the encoder's and the framer's calls (each a few hundred ns, on
    some 500 000 frames of a 100-vehicle flight); the other ``Fields`` builders skip the partial and the encoder.
    GPS_RAW_INT in weather is left to the builder: it takes the fix the fleet drew for it (``raw_fixes``)."""
    sysid, compid = v.sysid, 1
    out = {}

    def parts(cls):
        head, crc, crc16, extra = frame_parts(cls.id)
        return cls.unpacker.pack, head, crc, crc16, extra, cls.id & 0xFFFF, cls.id >> 16

    lpn, head, crc, crc16, extra, lo, hi = parts(M.MAVLink_local_position_ned_message)

    def local_position_ned_frame(mav, _p=lpn, _h=head, _c=crc, _x=crc16, _e=extra, _lo=lo, _hi=hi):
        s = v.seen
        (n, e, d), (vn, ve, vd) = s.pos_ned_m, s.vel_ned_m_s
        p = _p(int(v.state.t_s * 1000.0) & 0xFFFFFFFF, n, e, d, vn, ve, vd).rstrip(b"\x00") or b"\x00"
        seq = mav.seq
        mav.seq = (seq + 1) & 0xFF
        b = _h(0xFD, len(p), 0, 0, seq, sysid, compid, _lo, _hi) + p
        return b + _c(_x(b[1:] + _e))

    att, head, crc, crc16, extra, lo, hi = parts(M.MAVLink_attitude_message)

    def attitude_frame(mav, _p=att, _h=head, _c=crc, _x=crc16, _e=extra, _lo=lo, _hi=hi):
        s = v.state
        roll, pitch, yaw = model.attitude_rad(s)
        p = (_p(int(s.t_s * 1000.0) & 0xFFFFFFFF, roll, pitch, yaw, 0.0, 0.0, s.yaw_rate_rad_s).rstrip(b"\x00")
             or b"\x00")
        seq = mav.seq
        mav.seq = (seq + 1) & 0xFF
        b = _h(0xFD, len(p), 0, 0, seq, sysid, compid, _lo, _hi) + p
        return b + _c(_x(b[1:] + _e))

    gpi, head, crc, crc16, extra, lo, hi = parts(M.MAVLink_global_position_int_message)

    def global_position_int_frame(mav, _p=gpi, _h=head, _c=crc, _x=crc16, _e=extra, _lo=lo, _hi=hi):
        s = v.seen
        lat, lon, alt = v.geodetic()
        vn, ve, vd = s.vel_ned_m_s
        p = _p(_t_ms(v), round(lat * 1e7), round(lon * 1e7), round(alt * 1000), round(-s.pos_ned_m[2] * 1000),
               _i16(vn * 100), _i16(ve * 100), _i16(vd * 100), _heading_cdeg(v)).rstrip(b"\x00") or b"\x00"
        seq = mav.seq
        mav.seq = (seq + 1) & 0xFF
        b = _h(0xFD, len(p), 0, 0, seq, sysid, compid, _lo, _hi) + p
        return b + _c(_x(b[1:] + _e))

    framers = _FIELDS_FRAMERS
    for msgid, build in BUILDERS.items():  # the other Fields builders: built and framed without partial or encoder
        cls = framers.get(msgid)
        if cls is None or (msgid == M.MAVLINK_MSG_ID_GPS_RAW_INT and v.env is not None):  # in weather: raw_fixes
            continue

        def fields_frame(mav, _b=build, _f=framer(cls)):
            seq = mav.seq
            mav.seq = (seq + 1) & 0xFF
            return _f(seq, sysid, compid, *_b(v, None)[1])

        out[msgid] = fields_frame
    out[M.MAVLINK_MSG_ID_LOCAL_POSITION_NED] = local_position_ned_frame
    out[M.MAVLINK_MSG_ID_ATTITUDE] = attitude_frame
    out[M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT] = global_position_int_frame
    return out


def _i16(x: float) -> int:
    v = round(x)
    return v if -32768 <= v <= 32767 else (32767 if v > 0 else -32768)


BUILDERS = {
    M.MAVLINK_MSG_ID_HEARTBEAT: heartbeat,
    M.MAVLINK_MSG_ID_SYS_STATUS: sys_status,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: extended_sys_state,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: battery_status,
    M.MAVLINK_MSG_ID_HOME_POSITION: home_position,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: local_position_ned,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: global_position_int,
    M.MAVLINK_MSG_ID_ATTITUDE: attitude,
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: attitude_quaternion,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: gps_raw_int,
    M.MAVLINK_MSG_ID_VFR_HUD: vfr_hud,
    M.MAVLINK_MSG_ID_SYSTEM_TIME: system_time,
    M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: autopilot_version,
}
"""msgid -> builder of every message a vehicle streams or sends on request (MISSION_CURRENT: sitl.services)."""

_FIELDS_FRAMERS = {msgid: cls for msgid, cls in (
    (M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLink_heartbeat_message),
    (M.MAVLINK_MSG_ID_SYS_STATUS, M.MAVLink_sys_status_message),
    (M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, M.MAVLink_extended_sys_state_message),
    (M.MAVLINK_MSG_ID_BATTERY_STATUS, M.MAVLink_battery_status_message),
    (M.MAVLINK_MSG_ID_GPS_RAW_INT, M.MAVLink_gps_raw_int_message),
    (M.MAVLINK_MSG_ID_VFR_HUD, M.MAVLink_vfr_hud_message))}
"""msgid -> class of the builders that return :data:`sitl.codec.Fields` of that class (``direct`` frames them)."""
