"""The MAVSDK backend (``--backend mavsdk``): MAVSDK's action and offboard plugins.

The official client path for PX4 users: arming, take-off, offboard start and
the end action are MAVSDK calls (``Action.arm``, ``set_takeoff_altitude`` +
``takeoff``, ``Offboard.set_position_velocity_acceleration_ned`` +
``Offboard.start``, ``Action.land`` / ``return_to_launch``). MAVSDK reaches
the vehicle through a :class:`~mecflight.bridge.tap.MavlinkTap`, which records
both directions into the telemetry and the ``.tlog`` with the same decoder the
pymavlink backend uses, so home, clock check, tracking and the report are
computed identically.

Differences to know: MAVSDK's own timeouts are wall-clock; it re-sends the
last offboard setpoint at 20 Hz (wall) by itself, so the ``.tlog`` holds more
SET_POSITION_TARGET_LOCAL_NED than the timeline has samples; and MAVSDK's
``PositionNedYaw`` always carries a yaw, so setpoints hold yaw 0 (north).
"""

from __future__ import annotations

import asyncio
from typing import Any

import numpy as np

from mecflight.bridge.common import (
    APM_GUIDED,
    PX4_MAIN_OFFBOARD,
    Autopilot,
    ConnectionFactory,
    FlightError,
    Telemetry,
    VehicleBackend,
    VehicleInfo,
    mode_name,
)
from mecflight.bridge.udp import udp_factory
from mecflight.bridge.pymavlink_backend import home_from_position
from mecflight.bridge.tap import MavlinkTap
from mecflight.bridge.tlog import TlogWriter
from mecflight.frames import Geodetic

__all__ = ["MavsdkBackend"]

_RATE_SETTERS = {
    "LOCAL_POSITION_NED": "set_rate_position_velocity_ned",
    "GLOBAL_POSITION_INT": "set_rate_position",
    "BATTERY_STATUS": "set_rate_battery",
    "EXTENDED_SYS_STATE": "set_rate_landed_state",
    "ATTITUDE": "set_rate_attitude_euler",
}


class MavsdkBackend(VehicleBackend):
    def __init__(self, name: str, url: str, clock, factory: ConnectionFactory = udp_factory,
                 tlog_path: str | None = None) -> None:
        self.name = name
        self.url = url
        self.clock = clock
        self.telemetry = Telemetry()
        self.info: VehicleInfo | None = None
        self.tlog = TlogWriter(tlog_path) if tlog_path else None
        self.tap = MavlinkTap(name, url, factory, clock, self.tlog, self._on_vehicle, self._on_client)
        self.client_setpoints: list[tuple[float, float]] = []  # (wall_s, t) every setpoint MAVSDK put on the wire
        self._mavsdk = None
        self._system = None
        self._action = self._offboard = self._telemetry_plugin = None
        self._types: dict[str, Any] = {}

    def _on_vehicle(self, msg: Any, t: float, wall: float) -> None:
        self.telemetry.update(msg, t, wall, self.info.sysid if self.info else None)

    def _on_client(self, msg: Any, t: float, wall: float) -> None:
        if msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
            self.client_setpoints.append((wall, t))

    def _wall(self, mission_s: float) -> float:
        return self.clock.wall_s(mission_s)

    async def _call(self, step: str, coro, timeout_s: float) -> Any:
        try:
            return await asyncio.wait_for(coro, max(self._wall(timeout_s), 1.0))
        except asyncio.TimeoutError:
            raise FlightError(self.name, step, f"MAVSDK did not finish within {timeout_s:g} s") from None
        except Exception as exc:  # MavsdkError and its plugin subclasses
            if type(exc).__module__.startswith("mavsdk"):
                text = self.telemetry.last_statustext()
                raise FlightError(self.name, step, f"MAVSDK: {exc}" + (f" ({text})" if text else "")) from None
            raise

    async def open(self) -> None:
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
        from mavsdk.asyncio.plugins.action import ActionAsync
        from mavsdk.asyncio.plugins.offboard import AccelerationNed, OffboardAsync, PositionNedYaw, VelocityNedYaw
        from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

        self._types = {"action": ActionAsync, "offboard": OffboardAsync, "telemetry": TelemetryAsync,
                       "pos": PositionNedYaw, "vel": VelocityNedYaw, "acc": AccelerationNed}
        _route_mavsdk_logs()
        port = await self.tap.open()
        self._mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        await self._mavsdk.add_any_connection(f"udpout://127.0.0.1:{port}")

    async def close(self) -> None:
        for plugin in (self._offboard, self._action, self._telemetry_plugin):
            destroy = getattr(plugin, "destroy", None)
            if destroy is not None:
                try:
                    destroy()
                except Exception:  # noqa: BLE001
                    pass
        self._offboard = self._action = self._telemetry_plugin = None
        if self._mavsdk is not None:
            self._mavsdk.destroy()
            self._mavsdk = None
        self.tap.close()
        if self.tlog is not None:
            self.tlog.close()

    async def connect(self, timeout_s: float) -> VehicleInfo:
        system = await self._mavsdk.first_autopilot(timeout_s=max(self._wall(timeout_s), 1.0))
        if system is None:
            raise FlightError(self.name, "heartbeat", f"no HEARTBEAT from an autopilot on {self.url} within {timeout_s:g} s")
        self._system = system
        tel = self.telemetry
        await self._wait_state(lambda: tel.autopilot is not None, timeout_s, "heartbeat", "HEARTBEAT at the tap")
        autopilot = Autopilot.from_heartbeat(tel.autopilot)
        if autopilot is None:
            raise FlightError(self.name, "heartbeat", f"autopilot type {tel.autopilot} is neither PX4 (12) nor ArduPilot (3)")
        self.info = VehicleInfo(await system.get_system_id(), 1, autopilot)
        self._action = self._types["action"](system)
        self._offboard = self._types["offboard"](system)
        self._telemetry_plugin = self._types["telemetry"](system)
        return self.info

    async def set_streams(self, rates_hz: dict[str, float], timeout_s: float) -> None:
        for name, hz in rates_hz.items():
            setter = _RATE_SETTERS.get(name)
            if setter is not None:
                try:
                    await self._call("stream rates", getattr(self._telemetry_plugin, setter)(hz), timeout_s)
                except FlightError as exc:
                    self.telemetry.events.append((self.clock.now(), f"stream {name}: {exc.problem}"))
        tel = self.telemetry
        n_local, n_glob = len(tel.local), len(tel.glob)
        await self._wait_state(lambda: len(tel.local) >= n_local + 3 and len(tel.glob) >= n_glob + 1, timeout_s,
                               "stream rates", "LOCAL_POSITION_NED and GLOBAL_POSITION_INT telemetry")

    async def request_home(self, timeout_s: float) -> tuple[Geodetic, np.ndarray]:
        tel = self.telemetry
        try:
            await self._wait_state(lambda: tel.home is not None, timeout_s, "home", "HOME_POSITION")
        except FlightError:
            return home_from_position(self.name, tel)
        lat, lon, alt, x, y, z = tel.home
        local = np.array([x, y, z], dtype=float)
        return Geodetic(lat, lon, alt), np.where(np.isfinite(local), local, 0.0)

    async def arm(self, timeout_s: float) -> None:
        await self._call("arm", self._action.arm(), timeout_s)
        await self._wait_state(lambda: self.telemetry.armed, timeout_s, "arm", "armed state in HEARTBEAT")

    async def takeoff(self, altitude_m: float, home: Geodetic, timeout_s: float) -> None:
        await self._call("takeoff", self._action.set_takeoff_altitude(float(altitude_m)), timeout_s)
        await self._call("takeoff", self._action.takeoff(), timeout_s)
        tol = max(0.5, 0.05 * altitude_m)
        await self._wait_state(lambda: bool(self.telemetry.glob) and self.telemetry.glob[-1][5] >= altitude_m - tol,
                               timeout_s, "takeoff", f"take-off altitude {altitude_m:g} m")

    async def send_setpoint(self, t: float, index: int, pos_ned_m, vel_ned_m_s, acc_ned_m_s2) -> None:
        T = self._types
        self.telemetry.setpoints.append((self.clock.wall_now(), t, index))
        await self._offboard.set_position_velocity_acceleration_ned(
            T["pos"](float(pos_ned_m[0]), float(pos_ned_m[1]), float(pos_ned_m[2]), 0.0),
            T["vel"](float(vel_ned_m_s[0]), float(vel_ned_m_s[1]), float(vel_ned_m_s[2]), 0.0),
            T["acc"](float(acc_ned_m_s2[0]), float(acc_ned_m_s2[1]), float(acc_ned_m_s2[2])))

    def in_offboard(self) -> bool:
        if self.info is None:
            return False
        if self.info.autopilot is Autopilot.ARDUPILOT:
            return self.telemetry.custom_mode == APM_GUIDED
        return (self.telemetry.custom_mode >> 16) & 0xFF == PX4_MAIN_OFFBOARD

    def mode(self) -> str:
        return mode_name(self.info.autopilot if self.info else None, self.telemetry.custom_mode)

    async def start_offboard(self, timeout_s: float) -> None:
        if not self.in_offboard():
            await self._call("offboard", self._offboard.start(), timeout_s)
        await self._wait_state(self.in_offboard, timeout_s, "offboard", "OFFBOARD/GUIDED mode in HEARTBEAT")

    async def end(self, action: str, timeout_s: float) -> None:
        call = self._action.return_to_launch() if action == "rtl" else self._action.land()
        await self._call(action, call, timeout_s)
        await self._wait_state(lambda: not self.in_offboard() or not self.telemetry.armed, timeout_s, action,
                               "the end action's mode in HEARTBEAT")


_LOGS_ROUTED = False


def _route_mavsdk_logs() -> None:
    """MAVSDK's C++ log lines go to the ``mecflight.mavsdk`` logger instead of stdout.

    Once per process: mavsdk's ``log_subscribe`` drops its reference to the previous
    ctypes callback, and a C++ thread still logging through it then calls freed
    memory (a segfault seen when a second backend opened while the first logged).
    """
    global _LOGS_ROUTED
    if _LOGS_ROUTED:
        return
    _LOGS_ROUTED = True
    import logging

    from mavsdk import LogLevel, log_subscribe

    logger = logging.getLogger("mecflight.mavsdk")
    levels = {LogLevel.DEBUG: logging.DEBUG, LogLevel.INFO: logging.INFO, LogLevel.WARN: logging.WARNING,
              LogLevel.ERROR: logging.ERROR}

    def handler(level, message, file, line) -> bool:
        logger.log(levels.get(level, logging.INFO), "%s", message)
        return True

    log_subscribe(handler)
