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

Every MAVSDK object lives in a :class:`MavsdkSession`, which also tears them down:
MAVSDK's native core aborts the process when a plugin is destroyed on another
thread while its ``Mavsdk`` instance is being destroyed, and its asyncio wrappers
would let exactly that happen (see the class).
"""

from __future__ import annotations

import asyncio
import gc
import logging
from collections.abc import AsyncIterator, Callable
from typing import Any

import numpy as np

from mecflight.bridge.clock import step_wait_s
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

__all__ = ["MavsdkBackend", "MavsdkSession", "route_mavsdk_logs"]

log = logging.getLogger("mecflight.mavsdk")

_RATE_SETTERS = {
    "LOCAL_POSITION_NED": "set_rate_position_velocity_ned",
    "GLOBAL_POSITION_INT": "set_rate_position",
    "BATTERY_STATUS": "set_rate_battery",
    "EXTENDED_SYS_STATE": "set_rate_landed_state",
    "ATTITUDE": "set_rate_attitude_euler",
}


# A setpoint call is a local enqueue in MAVSDK; this only bounds a wedged one (mission seconds).
_SETPOINT_TIMEOUT_S = 5.0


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
        self.session = MavsdkSession()
        self._system = None
        self._action = self._offboard = self._telemetry_plugin = None
        self._types: dict[str, Any] = {}

    def _on_vehicle(self, msg: Any, t: float, wall: float) -> None:
        self.telemetry.update(msg, t, wall, self.info.sysid if self.info else None)

    def _on_client(self, msg: Any, t: float, wall: float) -> None:
        if msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
            self.client_setpoints.append((wall, t))

    def _wall(self, mission_s: float) -> float:
        return self.clock.wall_s(step_wait_s(self.clock, mission_s))

    async def _call(self, step: str, coro, timeout_s: float) -> Any:
        try:
            return await self.session.call(coro, max(self._wall(timeout_s), 1.0))
        except TimeoutError:
            raise FlightError(self.name, step, f"MAVSDK did not finish within {timeout_s:g} s") from None
        except Exception as exc:  # MavsdkError and its plugin subclasses
            if type(exc).__module__.startswith("mavsdk"):
                text = self.telemetry.last_statustext()
                raise FlightError(self.name, step, f"MAVSDK: {exc}" + (f" ({text})" if text else "")) from None
            raise

    async def open(self) -> None:
        from mavsdk.asyncio.plugins.action import ActionAsync
        from mavsdk.asyncio.plugins.offboard import AccelerationNed, OffboardAsync, PositionNedYaw, VelocityNedYaw
        from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

        self._types = {"action": ActionAsync, "offboard": OffboardAsync, "telemetry": TelemetryAsync,
                       "pos": PositionNedYaw, "vel": VelocityNedYaw, "acc": AccelerationNed}
        route_mavsdk_logs()
        port = await self.tap.open()
        await self.session.open(f"udpout://127.0.0.1:{port}")

    async def close(self) -> None:
        # The session drops nothing before it has destroyed it; ours are released only after.
        await self.session.close()
        self._offboard = self._action = self._telemetry_plugin = self._system = None
        self.tap.close()
        if self.tlog is not None:
            self.tlog.close()

    async def connect(self, timeout_s: float) -> VehicleInfo:
        system = await self.session.first_autopilot(max(self._wall(timeout_s), 1.0))
        if system is None:
            raise FlightError(self.name, "heartbeat", f"no HEARTBEAT from an autopilot on {self.url} within {timeout_s:g} s")
        self._system = system
        tel = self.telemetry
        await self._wait_state(lambda: tel.autopilot is not None, timeout_s, "heartbeat", "HEARTBEAT at the tap")
        autopilot = Autopilot.from_heartbeat(tel.autopilot)
        if autopilot is None:
            raise FlightError(self.name, "heartbeat", f"autopilot type {tel.autopilot} is neither PX4 (12) nor ArduPilot (3)")
        self.info = VehicleInfo(await system.get_system_id(), 1, autopilot)
        self._action = self.session.plugin(self._types["action"], system)
        self._offboard = self.session.plugin(self._types["offboard"], system)
        self._telemetry_plugin = self.session.plugin(self._types["telemetry"], system)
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
        await self._wait_state(lambda: bool(self.telemetry.glob) and self.telemetry.glob[-1].relative_alt_m >= altitude_m - tol,
                               timeout_s, "takeoff", f"take-off altitude {altitude_m:g} m")

    async def send_setpoint(self, t: float, index: int, pos_ned_m, vel_ned_m_s, acc_ned_m_s2) -> None:
        T = self._types
        self.telemetry.setpoints.append((self.clock.wall_now(), t, index))
        await self._call("setpoint", self._offboard.set_position_velocity_acceleration_ned(
            T["pos"](float(pos_ned_m[0]), float(pos_ned_m[1]), float(pos_ned_m[2]), 0.0),
            T["vel"](float(vel_ned_m_s[0]), float(vel_ned_m_s[1]), float(vel_ned_m_s[2]), 0.0),
            T["acc"](float(acc_ned_m_s2[0]), float(acc_ned_m_s2[1]), float(acc_ned_m_s2[2]))), _SETPOINT_TIMEOUT_S)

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


class MavsdkSession:
    """One ``Mavsdk`` instance and every system, plugin, stream and call made from it; closed in one order.

    Why: each asyncio plugin call runs ``loop.run_in_executor(None, lambda: self._plugin.x())``,
    so an executor thread holds the wrapper until a moment after the call's result has
    reached the loop. If that is the wrapper's last reference it is finalised in the worker
    thread, and its ``__del__`` → ``destroy()`` runs concurrently with ``Mavsdk.destroy()``
    on the loop thread: MAVSDK's core then aborts the whole process. The binding's own
    rule is explicit destruction (``Mavsdk.__del__`` warns "call destroy() explicitly"; a
    plugin "is destroyed together with its owner"), and its destroy locks only stop a
    double release, not this ordering. So the session

    * keeps a strong reference to every wrapper it hands out, so no other thread can drop the last one;
    * runs plugin calls through :meth:`call`, which never abandons a call in a worker thread:
      a timeout raises but the call stays tracked, and :meth:`close` waits for it;
    * closes, on the loop thread: open streams (async generators) first, then waits for the
      calls still running, destroys each plugin, then the systems, runs ``gc.collect()`` (what
      is already unreachable is finalised here and now), and only then ``Mavsdk.destroy()``.

    After that every remaining ``__del__`` finds its handle released and does nothing,
    wherever it runs. A call still running after ``drain_s`` (MAVSDK's own command
    timeouts end one well before) leaves the instance undestroyed, held for the rest of
    the process: MAVSDK's exit hook destroys it after the executor threads have been
    joined, which is safe, where destroying it now would not be.
    """

    _parked: list["MavsdkSession"] = []  # sessions whose calls outlived drain_s: kept alive until exit

    def __init__(self, drain_s: float = 15.0) -> None:
        self.drain_s = drain_s
        self.sdk: Any = None
        self._systems: list[Any] = []
        self._plugins: list[Any] = []
        self._streams: list[Any] = []
        self._pending: set[asyncio.Future] = set()

    async def open(self, url: str) -> "MavsdkSession":
        """A ground-station ``Mavsdk`` with one connection (``udpin://…`` / ``udpout://…``)."""
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk

        self.sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        await self.sdk.add_any_connection(url)
        return self

    async def first_autopilot(self, timeout_s: float) -> Any:
        """The first autopilot's asyncio ``System`` (kept by the session), or None after ``timeout_s``."""
        system = await self.sdk.first_autopilot(timeout_s=timeout_s)
        if system is not None:
            self._systems.append(system)
        return system

    @property
    def system(self) -> Any:
        """The autopilot :meth:`first_autopilot` found last."""
        return self._systems[-1]

    def plugin(self, factory: Callable[[Any], Any], system: Any = None) -> Any:
        """``factory(system)`` (e.g. ``TelemetryAsync``), kept until :meth:`close` destroys it."""
        plugin = factory(system if system is not None else self._systems[-1])
        self._plugins.append(plugin)
        return plugin

    def stream(self, agen: AsyncIterator) -> AsyncIterator:
        """A subscription (async generator), closed by :meth:`close` if the caller has not."""
        self._streams.append(agen)
        return agen

    async def call(self, awaitable, timeout_s: float) -> Any:
        """Await a plugin call; ``TimeoutError`` after ``timeout_s`` wall seconds, the call itself kept running.

        Not cancelled: its executor thread could not be stopped anyway, only forgotten,
        and a forgotten one is what must not outlive the instance."""
        task = asyncio.ensure_future(awaitable)
        self._pending.add(task)
        task.add_done_callback(_retire(self._pending))
        done, _ = await asyncio.wait({task}, timeout=timeout_s)
        if not done:
            raise TimeoutError(f"MAVSDK call not finished within {timeout_s:g} s")
        return task.result()

    async def first(self, agen: AsyncIterator, pred: Callable[[Any], bool], timeout_s: float) -> Any:
        """First item of subscription ``agen`` matching ``pred`` within ``timeout_s``; the stream is closed here."""
        self.stream(agen)

        async def scan():
            async for item in agen:
                if pred(item):
                    return item
            raise EOFError("the MAVSDK stream ended")

        try:
            return await asyncio.wait_for(scan(), timeout_s)
        finally:
            await agen.aclose()

    async def close(self) -> bool:
        """Streams, running calls, plugins, systems, garbage, instance — in that order, on this thread.

        True when the instance was destroyed; False when a call outlived ``drain_s`` and the
        session was parked instead. Idempotent."""
        if self.sdk is None:
            return True
        for agen in self._streams:
            try:
                await agen.aclose()
            except Exception:  # noqa: BLE001 - a stream that failed is closed all the same
                log.debug("closing a MAVSDK stream failed", exc_info=True)
        self._streams.clear()
        if self._pending:
            await asyncio.wait(set(self._pending), timeout=self.drain_s)
        if self._pending:
            log.warning("%d MAVSDK call(s) still running after %g s; the instance is left to the exit hook",
                        len(self._pending), self.drain_s)
            MavsdkSession._parked.append(self)
            return False
        for plugin in reversed(self._plugins):
            plugin.destroy()
        for system in self._systems:
            system._system.destroy()  # the asyncio System has no destroy() of its own
        gc.collect()
        sdk, self.sdk = self.sdk, None
        sdk.destroy()
        self._plugins.clear()
        self._systems.clear()
        return True


def _retire(pending: set) -> Callable[[asyncio.Future], None]:
    def done(task: asyncio.Future) -> None:
        pending.discard(task)
        if not task.cancelled():
            task.exception()  # retrieved: a call abandoned by its caller must not warn at exit
    return done


_LOGS_ROUTED = False


def route_mavsdk_logs() -> None:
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
