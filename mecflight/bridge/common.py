"""What every bridge backend shares: errors, autopilot dialects, the telemetry record, the interface.

A backend drives one vehicle through the steps of docs/design.md §8 (heartbeat →
stream rates → home → arm → takeoff → setpoints → OFFBOARD/GUIDED → follow →
RTL or land). :mod:`mecflight.bridge.flight` runs one backend per vehicle and
owns the sequence, the barriers between vehicles and the mission clock; the
backends own the protocol. Two exist: :mod:`~mecflight.bridge.pymavlink_backend`
(our own MAVLink state machine on pymavlink's codec) and
:mod:`~mecflight.bridge.mavsdk_backend` (MAVSDK's action/offboard plugins).
Both record the vehicle's traffic through the same pymavlink decoder into a
:class:`Telemetry` and a ``.tlog``.

Every wait is bounded: a step that does not complete raises
:class:`FlightError` naming the vehicle, the step and what was missing.
"""

from __future__ import annotations

import abc
import enum
import itertools
import math
from dataclasses import dataclass, field
from typing import Awaitable, Callable, NamedTuple, Protocol, Sequence, TypeVar

import numpy as np

from sitl.wire import (APM_MODES, PX4_AUTO_SUBMODES, PX4_MAIN_MODES, apm_mode_name, px4_custom_mode,  # noqa: F401
                       px4_mode_name)

from mecflight.bridge.clock import step_wait_s
from mecflight.frames import Geodetic

__all__ = [
    "Autopilot",
    "BatteryReading",
    "GlobalPosition",
    "LandedState",
    "PositionVelocityNed",
    "columns",
    "ConnectionFactory",
    "Datagrams",
    "FlightError",
    "Timeouts",
    "Telemetry",
    "VehicleBackend",
    "VehicleInfo",
    "px4_mode_name",
]


class FlightError(Exception):
    """A step did not complete: ``str()`` is ``"<vehicle>: <step>: <what>"``."""

    def __init__(self, vehicle: str, step: str, problem: str) -> None:
        self.vehicle = vehicle
        self.step = step
        self.problem = problem
        super().__init__(f"{vehicle}: {step}: {problem}")


class Autopilot(enum.Enum):
    PX4 = "px4"
    ARDUPILOT = "ardupilot"

    @classmethod
    def from_heartbeat(cls, autopilot: int) -> "Autopilot | None":
        # MAV_AUTOPILOT_PX4 = 12, MAV_AUTOPILOT_ARDUPILOTMEGA = 3
        return {12: cls.PX4, 3: cls.ARDUPILOT}.get(int(autopilot))


# The mode numbers are sitl.wire's, shared with the built-in SITL.
PX4_MAIN_AUTO, PX4_MAIN_OFFBOARD = PX4_MAIN_MODES["AUTO"], PX4_MAIN_MODES["OFFBOARD"]
PX4_SUB_TAKEOFF, PX4_SUB_LOITER, PX4_SUB_RTL, PX4_SUB_LAND = (PX4_AUTO_SUBMODES[k] for k in ("TAKEOFF", "LOITER", "RTL",
                                                                                             "LAND"))
APM_GUIDED, APM_RTL, APM_LAND = APM_MODES["GUIDED"], APM_MODES["RTL"], APM_MODES["LAND"]


def mode_name(autopilot: Autopilot | None, custom_mode: int) -> str:
    if autopilot is Autopilot.ARDUPILOT:
        return apm_mode_name(custom_mode)
    return px4_mode_name(custom_mode)


@dataclass(frozen=True)
class VehicleInfo:
    sysid: int
    compid: int
    autopilot: Autopilot


@dataclass(frozen=True)
class Timeouts:
    """Per-step limits in mission seconds (the vehicle's clock).

    On a wall clock every step's wait (heartbeat_s … offboard_s, land_s, a command's tries together) lasts at
    least :data:`~mecflight.bridge.clock.STEP_WAIT_FLOOR_WALL_S` wall seconds (2 s), so a flight at
    ``--speedup 20`` on a loaded machine does not time out an ACK that is merely late; in virtual time the limits
    stay in mission seconds. ``link_loss_s``/``give_up_s`` have no floor: they are the flight's link-loss
    semantics (docs/design.md §8), measured in mission time.
    """

    heartbeat_s: float = 10.0
    command_s: float = 3.0  # one COMMAND_ACK (retried up to ``command_retries`` times)
    command_retries: int = 3
    streams_s: float = 5.0  # telemetry flowing after SET_MESSAGE_INTERVAL
    clock_s: float = 5.0  # samples for the time_boot_ms rate check (wall span below)
    home_s: float = 10.0
    arm_s: float = 10.0
    takeoff_s: float = 60.0  # scenario flight.takeoff_timeout_s overrides
    offboard_s: float = 10.0
    link_loss_s: float = 3.0  # no HEARTBEAT for this long: the link is down (setpoints keep streaming)
    give_up_s: float = 10.0  # no HEARTBEAT for this long (≥ link_loss_s): the vehicle is lost and ended
    land_s: float | None = None  # None: 60 s + 2 s per metre of altitude (+ RTL distance at 5 m/s)


class Datagrams(Protocol):
    """A datagram pipe to one vehicle: the connection factory's product."""

    def send(self, data: bytes) -> None: ...

    def close(self) -> None: ...


# factory(url, on_datagram) -> an open pipe; on_datagram(data) is called for every datagram received.
ConnectionFactory = Callable[[str, Callable[[bytes], None]], Awaitable[Datagrams]]


def _finite(x: float) -> float:
    return float(x) if x is not None and math.isfinite(x) else math.nan


class LandedState(enum.IntEnum):
    """MAV_LANDED_STATE (EXTENDED_SYS_STATE), named as MAVSDK's ``telemetry.LandedState``."""

    UNKNOWN = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKING_OFF = 3
    LANDING = 4


class PositionVelocityNed(NamedTuple):
    """One LOCAL_POSITION_NED as received: mission time ``t_s`` of arrival, the vehicle's ``boot_s``, its
    local NED position (m) and velocity (m/s)."""

    t_s: float
    boot_s: float
    north_m: float
    east_m: float
    down_m: float
    north_m_s: float
    east_m_s: float
    down_m_s: float

    @property
    def ned_m(self) -> np.ndarray:
        """(3,) the position; (K, 3) for the :func:`columns` of K rows."""
        return np.stack((self.north_m, self.east_m, self.down_m), axis=-1)

    @property
    def vel_ned_m_s(self) -> np.ndarray:
        """(3,) the velocity; (K, 3) for the :func:`columns` of K rows."""
        return np.stack((self.north_m_s, self.east_m_s, self.down_m_s), axis=-1)


class GlobalPosition(NamedTuple):
    """One GLOBAL_POSITION_INT as received (mission time ``t_s``, the vehicle's ``boot_s``)."""

    t_s: float
    boot_s: float
    lat_deg: float
    lon_deg: float
    alt_m: float
    relative_alt_m: float


class BatteryReading(NamedTuple):
    """One BATTERY_STATUS as received; NaN where the vehicle does not report the field."""

    t_s: float
    energy_consumed_j: float
    current_a: float
    voltage_v: float


_Row = TypeVar("_Row", PositionVelocityNed, GlobalPosition, BatteryReading)


def columns(rows: Sequence[_Row], row_type: type[_Row]) -> _Row:
    """The rows as one float array per field, (K,) each, under the row type's own names
    (``columns(tel.local, PositionVelocityNed).north_m``)."""
    width = len(row_type._fields)
    # fromiter over the flattened rows: a tenth of np.asarray's time on a list of tuples (a fleet's report
    # reads ~5000 rows per vehicle)
    table = np.fromiter(itertools.chain.from_iterable(rows), dtype=float, count=len(rows) * width).reshape(-1, width)
    return row_type(*table.T)


@dataclass
class Telemetry:
    """What one vehicle said, stamped with the mission clock on arrival.

    Rows (all times in mission seconds, ``boot_s`` the vehicle's time_boot_ms / 1000):
      local:   :class:`PositionVelocityNed`  LOCAL_POSITION_NED
      glob:    :class:`GlobalPosition`  GLOBAL_POSITION_INT
      battery: :class:`BatteryReading`  BATTERY_STATUS (energy_consumed_j NaN if unknown)
      clock:   (wall_s, boot_s)  perf_counter on arrival vs time_boot_ms, any stamped message
      setpoints: (wall_s, t, index)  each setpoint sent; index −1 for the pre-OFFBOARD prime
      silences: (start_t, end_t)  the vehicle said nothing for longer than ``SILENCE_S`` between these arrivals
    """

    SILENCE_S = 0.5  # mission seconds without any message that count as a silence

    local: list[PositionVelocityNed] = field(default_factory=list)
    glob: list[GlobalPosition] = field(default_factory=list)
    battery: list[BatteryReading] = field(default_factory=list)
    clock: list[tuple[float, float]] = field(default_factory=list)
    setpoints: list[tuple[float, float, int]] = field(default_factory=list)
    statustext: list[tuple[float, int, str]] = field(default_factory=list)
    events: list[tuple[float, str]] = field(default_factory=list)
    silences: list[tuple[float, float]] = field(default_factory=list)
    last_heartbeat_t: float = -math.inf
    last_message_t: float = -math.inf  # any message from the vehicle
    base_mode: int = 0
    custom_mode: int = 0
    system_status: int = 0
    autopilot: int | None = None
    landed_state: LandedState = LandedState.UNKNOWN
    home: tuple[float, ...] | None = None  # (lat_deg, lon_deg, alt_m, x, y, z) HOME_POSITION
    heartbeats: int = 0

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & 128)  # MAV_MODE_FLAG_SAFETY_ARMED

    def update(self, msg, t: float, wall_s: float, vehicle_sysid: int | None = None) -> None:
        """Record one decoded MAVLink message (duck-typed pymavlink message)."""
        if vehicle_sysid is not None and msg.get_srcSystem() != vehicle_sysid:
            return
        kind = msg.get_type()
        if kind == "HEARTBEAT" and msg.autopilot == 8:  # MAV_AUTOPILOT_INVALID: a GCS or companion, not the vehicle
            return
        if kind != "BAD_DATA":
            self.heard(t)
        if kind == "HEARTBEAT":
            self.last_heartbeat_t = t
            self.heartbeats += 1
            self.autopilot = msg.autopilot
            self.base_mode, self.custom_mode, self.system_status = msg.base_mode, msg.custom_mode, msg.system_status
        elif kind == "LOCAL_POSITION_NED":
            self.add_local((msg.time_boot_ms, msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz), t, wall_s)
        elif kind == "GLOBAL_POSITION_INT":
            self.add_global((msg.time_boot_ms, msg.lat, msg.lon, msg.alt, msg.relative_alt), t, wall_s)
        elif kind == "ATTITUDE":
            self.add_clock((msg.time_boot_ms,), t, wall_s)
        elif kind == "BATTERY_STATUS":
            energy = msg.energy_consumed * 100.0 if msg.energy_consumed >= 0 else math.nan  # hJ → J
            current = msg.current_battery / 100.0 if msg.current_battery >= 0 else math.nan
            volt = msg.voltages[0] / 1000.0 if msg.voltages and msg.voltages[0] != 65535 else math.nan
            self.battery.append(BatteryReading(t, energy, current, volt))
        elif kind == "EXTENDED_SYS_STATE":
            try:
                self.landed_state = LandedState(msg.landed_state)
            except ValueError:  # a value MAV_LANDED_STATE does not define
                self.landed_state = LandedState.UNKNOWN
        elif kind == "HOME_POSITION":
            self.home = (msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3,
                         _finite(msg.x), _finite(msg.y), _finite(msg.z))
        elif kind == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode("utf-8", "replace")
            self.statustext.append((t, msg.severity, text.rstrip("\x00")))

    # The rows of the position streams from their values in wire order (a LOCAL_POSITION_NED's, a
    # GLOBAL_POSITION_INT's, an ATTITUDE's first: time_boot_ms): update() for a message, a link's readers for
    # its frame's values (mecflight.bridge.link.MavlinkLink ``readers``).
    def add_local(self, v: tuple, t: float, wall_s: float) -> None:
        boot = v[0] / 1000.0
        self.local.append(PositionVelocityNed(t, boot, v[1], v[2], v[3], v[4], v[5], v[6]))
        self.clock.append((wall_s, boot))

    def add_global(self, v: tuple, t: float, wall_s: float) -> None:
        boot = v[0] / 1000.0
        self.glob.append(GlobalPosition(t, boot, v[1] * 1e-7, v[2] * 1e-7, v[3] * 1e-3, v[4] * 1e-3))
        self.clock.append((wall_s, boot))

    def add_clock(self, v: tuple, t: float, wall_s: float) -> None:
        self.clock.append((wall_s, v[0] / 1000.0))

    def heard(self, t: float) -> None:
        """The vehicle said something at ``t`` (any message; what, if anything, is recorded by :meth:`update`)."""
        if t - self.last_message_t > self.SILENCE_S and math.isfinite(self.last_message_t):
            self.silences.append((self.last_message_t, t))
        self.last_message_t = max(self.last_message_t, t)

    def last_statustext(self, since_t: float = -math.inf) -> str | None:
        for t, _, text in reversed(self.statustext):
            if t >= since_t:
                return text
            break
        return None

    def arrays(self) -> dict[str, np.ndarray]:
        def arr(rows: list, width: int) -> np.ndarray:
            return np.asarray(rows, dtype=float).reshape(-1, width)
        return {"local": arr(self.local, 8), "glob": arr(self.glob, 6), "battery": arr(self.battery, 4),
                "clock": arr(self.clock, 2), "setpoints": arr(self.setpoints, 3)}


class VehicleBackend(abc.ABC):
    """One vehicle. Methods raise :class:`FlightError` when their step fails or times out.

    Timeouts are mission seconds. ``telemetry`` fills as traffic arrives, from
    :meth:`open` until :meth:`close`.
    """

    name: str
    telemetry: Telemetry
    info: VehicleInfo | None
    clock: object  # the mission clock: now(), sleep()

    async def _wait_state(self, pred, timeout_s: float, step: str, what: str) -> None:
        """Poll telemetry until ``pred()`` holds (telemetry arrives by callback; this only looks)."""
        deadline = self.clock.now() + step_wait_s(self.clock, timeout_s)
        while not pred():
            if self.clock.now() >= deadline:
                text = self.telemetry.last_statustext()
                raise FlightError(self.name, step, f"{what} not reached within {timeout_s:g} s" + (f" ({text})" if text else ""))
            await self.clock.sleep(0.05)

    @abc.abstractmethod
    async def open(self) -> None: ...

    @abc.abstractmethod
    async def close(self) -> None: ...

    @abc.abstractmethod
    async def connect(self, timeout_s: float) -> VehicleInfo:
        """Wait for the vehicle's HEARTBEAT and learn its autopilot."""

    @abc.abstractmethod
    async def set_streams(self, rates_hz: dict[str, float], timeout_s: float) -> None:
        """Ask for telemetry rates (message name → Hz) and wait for position telemetry to flow."""

    @abc.abstractmethod
    async def request_home(self, timeout_s: float) -> tuple[Geodetic, np.ndarray]:
        """The vehicle's home and where its LOCAL_NED puts it: (Geodetic, (3,) ned_m)."""

    @abc.abstractmethod
    async def arm(self, timeout_s: float) -> None: ...

    @abc.abstractmethod
    async def takeoff(self, altitude_m: float, home: Geodetic, timeout_s: float) -> None:
        """Take off to ``altitude_m`` above home and wait until it is reached."""

    @abc.abstractmethod
    async def send_setpoint(self, t: float, index: int, pos_ned_m: np.ndarray, vel_ned_m_s: np.ndarray,
                            acc_ned_m_s2: np.ndarray) -> None:
        """Send one position+velocity+acceleration target; must not block for long."""

    @abc.abstractmethod
    async def start_offboard(self, timeout_s: float) -> None:
        """OFFBOARD (PX4) or GUIDED (ArduPilot), confirmed by HEARTBEAT."""

    @abc.abstractmethod
    def in_offboard(self) -> bool: ...

    @abc.abstractmethod
    async def end(self, action: str, timeout_s: float) -> None:
        """Command ``"land"`` or ``"rtl"`` and wait for the autopilot to accept it."""

    async def wait_landed(self, timeout_s: float, clock) -> None:
        """Wait until EXTENDED_SYS_STATE says on ground or the vehicle disarms."""
        deadline = clock.now() + step_wait_s(clock, timeout_s)
        tel = self.telemetry
        while clock.now() < deadline:
            if (tel.landed_state is LandedState.ON_GROUND and tel.heartbeats) or (not tel.armed and tel.heartbeats):
                return
            await clock.sleep(min(0.2, timeout_s))
        raise FlightError(self.name, "land", f"still airborne after {timeout_s:g} s (landed_state {tel.landed_state}, "
                          f"{'armed' if tel.armed else 'disarmed'})")
