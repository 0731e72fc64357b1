"""The default backend: our own MAVLink state machine over pymavlink's codec.

Dialect from HEARTBEAT.autopilot:

======================  =====================================  ==================================
step                    PX4                                    ArduPilot (Copter)
======================  =====================================  ==================================
stream rates            MAV_CMD_SET_MESSAGE_INTERVAL           same
home                    MAV_CMD_REQUEST_MESSAGE(HOME_POSITION) same
arm                     MAV_CMD_COMPONENT_ARM_DISARM           GUIDED first, then arm
takeoff                 MAV_CMD_NAV_TAKEOFF, param7 AMSL       MAV_CMD_NAV_TAKEOFF, param7 above home
follow                  MAV_CMD_DO_SET_MODE OFFBOARD (6<<16)   stays in GUIDED
end                     MAV_CMD_NAV_LAND / _RETURN_TO_LAUNCH   same (DO_SET_MODE LAND/RTL fallback)
======================  =====================================  ==================================

Setpoints are SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_LOCAL_NED with
position, velocity and acceleration (yaw and yaw rate ignored). The bridge
sends its own GCS HEARTBEAT once per mission second.

Missions (``fly --mode mission``): :meth:`upload_verified` runs the mission protocol
(:mod:`mecflight.bridge.mission_client`) for the mission, fence and rally lists;
:meth:`start_mission` is MAV_CMD_MISSION_START from a given item, confirmed by AUTO.MISSION (PX4) / AUTO
(ArduPilot) in HEARTBEAT; MISSION_CURRENT and MISSION_ITEM_REACHED fill ``progress``.

``signing_key`` (32 bytes) turns on MAVLink 2 signing for this vehicle's
link: everything sent is signed, and only signed frames from the vehicle are
believed (see :mod:`mecflight.bridge.link`); ``signing_drops`` counts what
was refused.
"""

from __future__ import annotations

import asyncio
import math
from typing import Any, Callable, Sequence

import numpy as np

from mecflight.bridge.clock import arrival_stamps, step_wait_s
from mecflight.bridge.common import (
    APM_GUIDED,
    APM_MODES,
    APM_LAND,
    APM_RTL,
    PX4_MAIN_AUTO,
    PX4_MAIN_OFFBOARD,
    PX4_SUB_LAND,
    PX4_AUTO_SUBMODES,
    PX4_SUB_RTL,
    Autopilot,
    ConnectionFactory,
    FlightError,
    GlobalPosition,
    LandedState,
    PositionVelocityNed,
    Telemetry,
    VehicleBackend,
    VehicleInfo,
    mode_name,
    px4_custom_mode,
)
from mecflight.bridge.codec import SigningDrops, mavlink, pack_rows
from mecflight.bridge.link import MavlinkLink
from mecflight.bridge.mission_client import MissionClient, UploadStatus, WireItem
from mecflight.bridge.udp import udp_factory
from mecflight.bridge.tlog import TlogWriter
from mecflight.frames import Geodetic

__all__ = ["MissionProgress", "PymavlinkBackend", "READ_IDS", "STREAM_IDS", "TYPE_MASK_PVA"]

# Position, velocity and acceleration used; yaw and yaw rate ignored.
TYPE_MASK_PVA = mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE

STREAM_IDS = {
    "LOCAL_POSITION_NED": mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    "GLOBAL_POSITION_INT": mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    "BATTERY_STATUS": mavlink.MAVLINK_MSG_ID_BATTERY_STATUS,
    "EXTENDED_SYS_STATE": mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    "ATTITUDE": mavlink.MAVLINK_MSG_ID_ATTITUDE,
    "HOME_POSITION": mavlink.MAVLINK_MSG_ID_HOME_POSITION,
    "SYS_STATUS": mavlink.MAVLINK_MSG_ID_SYS_STATUS,
    "GPS_RAW_INT": mavlink.MAVLINK_MSG_ID_GPS_RAW_INT,
    "VFR_HUD": mavlink.MAVLINK_MSG_ID_VFR_HUD,
}

# What _on_message looks into (Telemetry.update, MissionProgress.update); other types are only heard, not
# unpacked, unless a waiter is pending (MavlinkLink ``reads``).
READ_IDS = frozenset({
    mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mavlink.MAVLINK_MSG_ID_ATTITUDE, mavlink.MAVLINK_MSG_ID_BATTERY_STATUS,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, mavlink.MAVLINK_MSG_ID_HOME_POSITION, mavlink.MAVLINK_MSG_ID_STATUSTEXT,
    mavlink.MAVLINK_MSG_ID_MISSION_ITEM_REACHED, mavlink.MAVLINK_MSG_ID_MISSION_CURRENT,
})

_RESULT = {e: v.name.removeprefix("MAV_RESULT_") for e, v in mavlink.enums["MAV_RESULT"].items()}
_CMD = {e: v.name.removeprefix("MAV_CMD_") for e, v in mavlink.enums["MAV_CMD"].items()}
_OK = (mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_IN_PROGRESS)
APM_AUTO, PX4_SUB_MISSION = APM_MODES["AUTO"], PX4_AUTO_SUBMODES["MISSION"]


class MissionProgress:
    """What the vehicle said about its mission: ``reached`` (mission-clock t, seq) per MISSION_ITEM_REACHED,
    ``current`` the latest MISSION_CURRENT seq (None before one), ``state`` its mission_state (0 unknown)."""

    def __init__(self) -> None:
        self.reached: list[tuple[float, int]] = []
        self.current: int | None = None
        self.state = 0

    def update(self, msg: Any, t: float) -> None:
        kind = msg.get_type()
        if kind == "MISSION_ITEM_REACHED":
            self.reached.append((t, int(msg.seq)))
        elif kind == "MISSION_CURRENT":
            self.current = int(msg.seq)
            self.state = int(getattr(msg, "mission_state", 0) or 0)


class PymavlinkBackend(VehicleBackend):
    def __init__(self, name: str, url: str, clock, factory: ConnectionFactory = udp_factory,
                 tlog_path: str | None = None, command_retries: int = 3, signing_key: bytes | None = None,
                 link_id: int = 0) -> None:
        self.name = name
        self.url = url
        self.clock = clock
        self.telemetry = Telemetry()
        self.info: VehicleInfo | None = None
        self.tlog = TlogWriter(tlog_path) if tlog_path else None
        self.link = MavlinkLink(name, url, factory, clock, self.tlog, on_message=self._on_message,
                                signing_key=signing_key, link_id=link_id, reads=READ_IDS, on_heard=self._heard_reader(),
                                readers=self._readers())
        self.command_retries = max(1, command_retries)
        self._heartbeat_task: asyncio.Task | None = None
        self._setpoint = mavlink.MAVLink_set_position_target_local_ned_message
        self.progress = MissionProgress()
        self._mission: MissionClient | None = None

    @property
    def signing(self) -> bool:
        return self.link.codec.signing

    @property
    def signing_drops(self) -> SigningDrops:
        return self.link.codec.signing_drops

    # -- plumbing -------------------------------------------------------------

    def _on_message(self, msg: Any, t: float, wall: float) -> None:
        self.telemetry.update(msg, t, wall, self.info.sysid if self.info else None)
        if self.info is not None and msg.get_srcSystem() == self.info.sysid:
            self.progress.update(msg, t)

    def _readers(self) -> dict:
        """The position streams (30 of a vehicle's 35 read messages a second), HEARTBEAT and EXTENDED_SYS_STATE
        straight from their frames' values: what :meth:`_on_message` does for them (MissionProgress reads none of
        them), i.e. :meth:`Telemetry.heard` and ``add_local``/``add_global``/``add_clock`` or the state fields of
        :meth:`Telemetry.update` in one call each (a fleet's bridge takes ~200 000 of them a
        flight: the calls between were a fifth of its receive path)."""
        tel = self.telemetry
        silence_s, silences, local, glob, stamps = tel.SILENCE_S, tel.silences, tel.local, tel.glob, tel.clock
        new, pvn, gp = tuple.__new__, PositionVelocityNed, GlobalPosition
        inf = -math.inf

        def read_local(v: tuple, sysid: int, t: float, wall: float) -> None:
            info = self.info
            if info is None or sysid == info.sysid:
                last = tel.last_message_t
                if t > last:
                    if t - last > silence_s and last != inf:
                        silences.append((last, t))
                    tel.last_message_t = t
                boot = v[0] / 1000.0
                local.append(new(pvn, (t, boot, v[1], v[2], v[3], v[4], v[5], v[6])))
                stamps.append((wall, boot))

        def read_global(v: tuple, sysid: int, t: float, wall: float) -> None:
            info = self.info
            if info is None or sysid == info.sysid:
                last = tel.last_message_t
                if t > last:
                    if t - last > silence_s and last != inf:
                        silences.append((last, t))
                    tel.last_message_t = t
                boot = v[0] / 1000.0
                glob.append(new(gp, (t, boot, v[1] * 1e-7, v[2] * 1e-7, v[3] * 1e-3, v[4] * 1e-3)))
                stamps.append((wall, boot))

        def read_clock(v: tuple, sysid: int, t: float, wall: float) -> None:
            info = self.info
            if info is None or sysid == info.sysid:
                last = tel.last_message_t
                if t > last:
                    if t - last > silence_s and last != inf:
                        silences.append((last, t))
                    tel.last_message_t = t
                stamps.append((wall, v[0] / 1000.0))

        def read_heartbeat(v: tuple, sysid: int, t: float, wall: float) -> None:
            # (custom_mode, type, autopilot, base_mode, system_status, mavlink_version): Telemetry.update's
            info = self.info
            if (info is None or sysid == info.sysid) and v[2] != 8:  # MAV_AUTOPILOT_INVALID: a GCS, not the vehicle
                last = tel.last_message_t
                if t > last:
                    if t - last > silence_s and last != inf:
                        silences.append((last, t))
                    tel.last_message_t = t
                tel.last_heartbeat_t = t
                tel.heartbeats += 1
                tel.autopilot, tel.base_mode, tel.custom_mode, tel.system_status = v[2], v[3], v[0], v[4]

        def read_extended_state(v: tuple, sysid: int, t: float, wall: float) -> None:
            # (vtol_state, landed_state): Telemetry.update's
            info = self.info
            if info is None or sysid == info.sysid:
                last = tel.last_message_t
                if t > last:
                    if t - last > silence_s and last != inf:
                        silences.append((last, t))
                    tel.last_message_t = t
                state = landed.get(v[1])
                tel.landed_state = LandedState.UNKNOWN if state is None else state

        landed = {int(s): s for s in LandedState}
        return {mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: read_local,
                mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: read_global,
                mavlink.MAVLINK_MSG_ID_ATTITUDE: read_clock,
                mavlink.MAVLINK_MSG_ID_HEARTBEAT: read_heartbeat,
                mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: read_extended_state}

    def _heard_reader(self) -> Callable[[int, float], None]:
        """The link's ``on_heard``: :meth:`Telemetry.heard` for the vehicle's frames nobody reads (SYS_STATUS,
        GPS_RAW_INT, VFR_HUD: ~100 000 in a 39-vehicle flight), filtered as Telemetry.update filters a message."""
        tel = self.telemetry
        silence_s, silences, inf = tel.SILENCE_S, tel.silences, -math.inf

        def on_heard(sysid: int, t: float) -> None:
            info = self.info
            if info is None or sysid == info.sysid:
                last = tel.last_message_t
                if t > last:
                    if t - last > silence_s and last != inf:
                        silences.append((last, t))
                    tel.last_message_t = t

        return on_heard

    async def open(self) -> None:
        await self.link.open()
        self._heartbeat_task = asyncio.create_task(self._heartbeats(), name=f"{self.name}-gcs-heartbeat")

    async def close(self) -> None:
        if self._heartbeat_task is not None:
            self._heartbeat_task.cancel()
            try:
                await self._heartbeat_task
            except (asyncio.CancelledError, Exception):
                pass
            self._heartbeat_task = None
        self.link.close()
        if self.tlog is not None:
            self.tlog.close()

    async def _heartbeats(self) -> None:
        msg = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                                mavlink.MAV_STATE_ACTIVE, 3)
        while True:
            self.link.send(msg)
            await self.clock.sleep(1.0)

    def _target(self) -> tuple[int, int]:
        if self.info is None:
            raise FlightError(self.name, "connect", "no vehicle yet")
        return self.info.sysid, self.info.compid

    def _from_vehicle(self, msg: Any) -> bool:
        return self.info is not None and msg.get_srcSystem() == self.info.sysid

    async def command(self, command: int, params: tuple[float, ...], step: str, timeout_s: float,
                      accept_unsupported: bool = False) -> int:
        """COMMAND_LONG with retries (``confirmation`` counts them); returns the MAV_RESULT, raises if refused."""
        sysid, compid = self._target()
        p = (list(params) + [0.0] * 7)[:7]
        per_try = step_wait_s(self.clock, timeout_s) / self.command_retries  # the floor covers the tries together
        name = _CMD.get(command, str(command))
        for attempt in range(self.command_retries):
            fut = self.link.waiter(lambda m: m.get_type() == "COMMAND_ACK" and m.command == command and self._from_vehicle(m))
            self.link.send(mavlink.MAVLink_command_long_message(sysid, compid, command, attempt, *p))
            try:
                ack = await asyncio.wait_for(fut, self.clock.wall_s(per_try))
            except asyncio.TimeoutError:
                continue
            if ack.result in _OK or (accept_unsupported and ack.result == mavlink.MAV_RESULT_UNSUPPORTED):
                return ack.result
            if ack.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED and attempt + 1 < self.command_retries:
                await self.clock.sleep(per_try)
                continue
            text = self.telemetry.last_statustext()
            raise FlightError(self.name, step, f"{name} refused: {_RESULT.get(ack.result, ack.result)}"
                              + (f" ({text})" if text else ""))
        raise FlightError(self.name, step, f"no COMMAND_ACK for {name} within {timeout_s:g} s")

    # -- steps ----------------------------------------------------------------

    async def connect(self, timeout_s: float) -> VehicleInfo:
        hb = await self.link.wait_for(
            lambda m: m.get_type() == "HEARTBEAT" and m.autopilot != mavlink.MAV_AUTOPILOT_INVALID
            and m.type not in (mavlink.MAV_TYPE_GCS, mavlink.MAV_TYPE_ONBOARD_CONTROLLER),
            timeout_s, "heartbeat", f"HEARTBEAT from an autopilot on {self.url}")
        autopilot = Autopilot.from_heartbeat(hb.autopilot)
        if autopilot is None:
            raise FlightError(self.name, "heartbeat", f"autopilot type {hb.autopilot} is neither PX4 (12) nor ArduPilot (3)")
        self.info = VehicleInfo(hb.get_srcSystem(), hb.get_srcComponent(), autopilot)
        self.telemetry.update(hb, self.clock.now(), self.clock.wall_now(), self.info.sysid)
        return self.info

    async def set_streams(self, rates_hz: dict[str, float], timeout_s: float) -> None:
        for name, hz in rates_hz.items():
            result = await self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (STREAM_IDS[name], 1e6 / hz),
                                        "stream rates", timeout_s, accept_unsupported=True)
            if result == mavlink.MAV_RESULT_UNSUPPORTED:
                self.telemetry.events.append((self.clock.now(), f"stream {name} unsupported"))
        tel = self.telemetry
        n_local, n_glob = len(tel.local), len(tel.glob)
        await self._wait_state(lambda: len(tel.local) >= n_local + 3 and len(tel.glob) >= n_glob + 1, timeout_s,
                               "stream rates", "LOCAL_POSITION_NED and GLOBAL_POSITION_INT telemetry")

    async def request_home(self, timeout_s: float) -> tuple[Geodetic, np.ndarray]:
        fut = self.link.waiter(lambda m: m.get_type() == "HOME_POSITION" and self._from_vehicle(m))
        try:
            await self.command(mavlink.MAV_CMD_REQUEST_MESSAGE, (mavlink.MAVLINK_MSG_ID_HOME_POSITION,), "home",
                               timeout_s / 2, accept_unsupported=True)
            msg = await self.link.wait(fut, timeout_s / 2, "home", "HOME_POSITION")
            home = Geodetic(msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)
            local = np.array([msg.x, msg.y, msg.z], dtype=float)
            return home, np.where(np.isfinite(local), local, 0.0)
        except FlightError:
            if not fut.done():
                fut.cancel()
            return home_from_position(self.name, self.telemetry)

    async def _set_mode(self, custom_mode_main: int, custom_sub: int, step: str, timeout_s: float) -> None:
        await self.command(mavlink.MAV_CMD_DO_SET_MODE, (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode_main,
                                                         custom_sub), step, timeout_s)

    async def arm(self, timeout_s: float) -> None:
        assert self.info is not None
        if self.info.autopilot is Autopilot.ARDUPILOT:
            await self._set_mode(APM_GUIDED, 0, "arm", timeout_s)
            await self._wait_state(lambda: self.telemetry.custom_mode == APM_GUIDED, timeout_s, "arm", "GUIDED mode")
        await self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), "arm", timeout_s)
        await self._wait_state(lambda: self.telemetry.armed, timeout_s, "arm", "armed state in HEARTBEAT")

    async def takeoff(self, altitude_m: float, home: Geodetic, timeout_s: float) -> None:
        assert self.info is not None
        nan = math.nan
        if self.info.autopilot is Autopilot.PX4:
            params = (-1.0, 0.0, 0.0, nan, nan, nan, home.alt_m + altitude_m)  # PX4: param7 is AMSL
        else:
            params = (0.0, 0.0, 0.0, nan, 0.0, 0.0, altitude_m)  # ArduPilot: param7 above home
        await self.command(mavlink.MAV_CMD_NAV_TAKEOFF, params, "takeoff", min(timeout_s, 10.0))
        tol = max(0.5, 0.05 * altitude_m)
        await self._wait_state(lambda: bool(self.telemetry.glob) and self.telemetry.glob[-1].relative_alt_m >= altitude_m - tol,
                               timeout_s, "takeoff", f"take-off altitude {altitude_m:g} m")

    async def send_setpoint(self, t: float, index: int, pos_ned_m, vel_ned_m_s, acc_ned_m_s2) -> None:
        self.send_setpoint_now(t, index, pos_ned_m, vel_ned_m_s, acc_ned_m_s2)

    def send_setpoint_now(self, t: float, index: int, pos_ned_m, vel_ned_m_s, acc_ned_m_s2) -> None:
        """:meth:`send_setpoint` without a coroutine: a datagram handed to the link, nothing awaited."""
        sysid, compid = self._target()
        self.telemetry.setpoints.append((self.clock.wall_now(), t, index))
        px, py, pz = pos_ned_m
        vx, vy, vz = vel_ned_m_s
        ax, ay, az = acc_ned_m_s2
        self.link.send_values(self._setpoint, (int(t * 1000) & 0xFFFFFFFF, sysid, compid, mavlink.MAV_FRAME_LOCAL_NED,
                                               TYPE_MASK_PVA, px, py, pz, vx, vy, vz, ax, ay, az, 0.0, 0.0))

    def timeline_sender(self, t_s: Sequence[float], pva: np.ndarray) -> Callable[[int], None] | None:
        """``send(k)``: :meth:`send_setpoint_now` of timeline sample k, i.e. of ``(t_s[k], k, pva[k, 0:3],
        pva[k, 3:6], pva[k, 6:9])`` ((n,) and (n, 9), LOCAL_NED): the same frame, its payload packed with all the
        timeline's others in one numpy pass (:func:`~mecflight.bridge.codec.pack_rows`) instead of one pack per
        sample (a fleet sends 20 a second per vehicle). None on a signed link (pymavlink signs message objects)
        or for values a frame cannot carry (the per-sample path then refuses them as it would)."""
        if self.signing:
            return None
        sysid, compid = self._target()
        times = list(t_s)
        pva = np.asarray(pva, dtype=float)
        boot_ms = np.trunc(np.asarray(times, dtype=float) * 1000).astype(np.int64) & 0xFFFFFFFF  # int(t * 1000)
        cls = self._setpoint
        try:
            buf, size, lengths = pack_rows(cls, (boot_ms, sysid, compid, mavlink.MAV_FRAME_LOCAL_NED, TYPE_MASK_PVA,
                                                 *pva.T, 0.0, 0.0))
        except ValueError:
            return None
        msgid, extra = cls.id, bytes((cls.crc_extra,))
        link = self.link
        setpoints, stamps, encode, tlog = (self.telemetry.setpoints, arrival_stamps(self.clock),
                                           link.codec.encode_payload, link.tlog)

        def send_sample(k: int) -> None:
            _, wall, stamp_us = stamps()  # wall_now() and unix_us() from one reading (the sender runs in virtual time)
            setpoints.append((wall, times[k], k))
            first = k * size
            frame = encode(msgid, extra, buf[first:first + lengths[k]])
            link.tx += 1  # link.send_frame(frame), inline: a fleet sends ~100 000 of these a flight
            if tlog is not None:
                tlog.write(stamp_us, frame)
            pipe = link.pipe
            if pipe is not None:
                pipe.send(frame)

        return send_sample

    def in_offboard(self) -> bool:
        if self.info is None:
            return False
        if self.info.autopilot is Autopilot.ARDUPILOT:
            return self.telemetry.custom_mode == APM_GUIDED
        return (self.telemetry.custom_mode >> 16) & 0xFF == PX4_MAIN_OFFBOARD

    async def start_offboard(self, timeout_s: float) -> None:
        assert self.info is not None
        if not self.in_offboard():
            if self.info.autopilot is Autopilot.ARDUPILOT:
                await self._set_mode(APM_GUIDED, 0, "offboard", timeout_s)
            else:
                await self._set_mode(PX4_MAIN_OFFBOARD, 0, "offboard", timeout_s)
        what = "GUIDED" if self.info.autopilot is Autopilot.ARDUPILOT else "OFFBOARD"
        await self._wait_state(self.in_offboard, timeout_s, "offboard", f"{what} mode in HEARTBEAT")

    def mode(self) -> str:
        return mode_name(self.info.autopilot if self.info else None, self.telemetry.custom_mode)

    async def end(self, action: str, timeout_s: float) -> None:
        assert self.info is not None
        px4 = self.info.autopilot is Autopilot.PX4
        if action == "rtl":
            cmd, mode = mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, (PX4_MAIN_AUTO, PX4_SUB_RTL) if px4 else (APM_RTL, 0)
        else:
            cmd, mode = mavlink.MAV_CMD_NAV_LAND, (PX4_MAIN_AUTO, PX4_SUB_LAND) if px4 else (APM_LAND, 0)
        want = px4_custom_mode(*mode) if px4 else mode[0]
        try:
            await self.command(cmd, (0.0, 0.0, 0.0, math.nan, math.nan, math.nan, math.nan), action, timeout_s)
        except FlightError:
            await self._set_mode(mode[0], mode[1], action, timeout_s)  # the mode is the same request, said differently
        tel = self.telemetry
        await self._wait_state(lambda: tel.custom_mode == want or not tel.armed, timeout_s, action,
                               f"{mode_name(self.info.autopilot, want)} mode in HEARTBEAT")


    # -- missions -------------------------------------------------------------

    @property
    def mission_client(self) -> MissionClient:
        if self._mission is None:
            self._mission = MissionClient(self.name, self.link, self.clock, self._target(),
                                          statustext=self.telemetry.last_statustext)
        return self._mission

    async def upload_verified(self, lists: dict[int, tuple[WireItem, ...]]) -> dict[int, UploadStatus]:
        """Upload each list (type → items, in order), each verified by download; FlightError if any fails."""
        return {kind: await self.mission_client.upload_verified(items, kind) for kind, items in lists.items()}

    async def read_param(self, name: str, timeout_s: float) -> float | None:
        """A parameter's value by PARAM_REQUEST_READ (retried), None when the vehicle does not answer for it."""
        sysid, compid = self._target()
        per_try = step_wait_s(self.clock, timeout_s) / self.command_retries  # the floor covers the tries together

        def match(m: Any) -> bool:
            if m.get_type() != "PARAM_VALUE" or not self._from_vehicle(m):
                return False
            pid = m.param_id if isinstance(m.param_id, str) else bytes(m.param_id).decode("ascii", "replace")
            return pid.rstrip("\x00") == name

        for _ in range(self.command_retries):
            fut = self.link.waiter(match)
            self.link.send(mavlink.MAVLink_param_request_read_message(sysid, compid, name.encode(), -1))
            try:
                return float((await asyncio.wait_for(fut, self.clock.wall_s(per_try))).param_value)
            except asyncio.TimeoutError:
                continue
        return None

    def in_mission(self) -> bool:
        if self.info is None:
            return False
        if self.info.autopilot is Autopilot.ARDUPILOT:
            return self.telemetry.custom_mode == APM_AUTO
        return self.telemetry.custom_mode == px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_MISSION)

    async def start_mission(self, first_seq: int, last_seq: int, timeout_s: float) -> None:
        """MAV_CMD_MISSION_START from item ``first_seq``, then wait for AUTO.MISSION / AUTO in HEARTBEAT."""
        await self.command(mavlink.MAV_CMD_MISSION_START, (float(first_seq), float(last_seq)), "mission start",
                           timeout_s)
        what = "AUTO" if self.info is not None and self.info.autopilot is Autopilot.ARDUPILOT else "AUTO.MISSION"
        await self._wait_state(self.in_mission, timeout_s, "mission start", f"{what} mode in HEARTBEAT")


def home_from_position(name: str, tel: Telemetry) -> tuple[Geodetic, np.ndarray]:
    """No HOME_POSITION: a vehicle on the ground before arming is at its home."""
    if not tel.glob or not tel.local:
        raise FlightError(name, "home", "no HOME_POSITION and no GLOBAL_POSITION_INT/LOCAL_POSITION_NED to take it from")
    if tel.armed:
        raise FlightError(name, "home", "no HOME_POSITION, and the vehicle is already armed (cannot take home from its position)")
    g, loc = tel.glob[-1], tel.local[-1]
    return Geodetic(g.lat_deg, g.lon_deg, g.alt_m), loc.ned_m
