"""One simulated autopilot: its two MAVLink links and the thin IO around ``model``.

A :class:`Vehicle` owns the pure :class:`~sitl.model.VehicleState`, the
parameter values and two :class:`Link` s (asyncio datagram endpoints):

* the API/offboard link, local port 14580+i, sending to 14540+i;
* the GCS link, local port 18570+i, sending to 14550.

Each link keeps its configured partner, as PX4 does with ``-o PORT``: a
datagram from anyone else is answered on the partner's port, never redirects
the link. With ``learn_partner`` a link starts without one and keeps the
first valid sender (with signing: the first signed frame's sender).
Handlers never raise into the event loop: a frame that makes one raise is
counted (``drops.internal_error``) and dropped.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from functools import partial
from typing import Optional

import pymap3d

from . import model
from .aero import estimated
from .codec import DropCounters, mavlink
from .environment import Environment
from . import failsafe, mission, services
from .link import Link
from .streams import API_RATES_HZ, GCS_RATES_HZ, STREAMABLE
from .telemetry import BUILDERS, direct
from .config import Personality, VehicleConfig
from .wire import PortLayout, ports_of
from .model import Mode, Outcome, Result, StepInputs, VehicleState
from .params import INT32, default_values, param_table
from .personality import (
    autopilot_id,
    boot_mode,
    decode_mode,
)

__all__ = ["Vehicle", "Link", "API_RATES_HZ", "GCS_RATES_HZ"]  # Link lives in sitl.link

log = logging.getLogger("sitl")

M = mavlink
GLOBAL_IDS = frozenset({M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_GPS_RAW_INT,
                         M.MAVLINK_MSG_ID_VFR_HUD})  # the telemetry that reports a geodetic position
_LOCAL_NED = 1
_GLOBAL_FRAMES_ABS = (0, 5)  # MAV_FRAME_GLOBAL, GLOBAL_INT
_GLOBAL_FRAMES_REL = (3, 6)  # GLOBAL_RELATIVE_ALT(_INT)
_SEV_WARNING, _SEV_NOTICE, _SEV_INFO = 4, 5, 6
_GPS_RAW_INT = M.MAVLINK_MSG_ID_GPS_RAW_INT
_NO_DIRECT: dict = {}  # a signed link's: every message through its builder and the encoder (pymavlink signs)
# SET_MESSAGE_INTERVAL's longest interval: one message an hour. Beyond that (1e38 from
# a fuzzer) a stream would be silenced by a value that merely claims to be a rate.
_MAX_INTERVAL_US = 3.6e9


class Vehicle:
    """A simulated autopilot. ``state`` is the pure model state, ``drops`` its counters."""

    def __init__(self, config: VehicleConfig, now_s: Callable[[], float],
                 signing_key: Optional[bytes] = None) -> None:
        self.config = config
        self.personality: Personality = config.personality
        self.sysid = config.sysid
        self.now_s = now_s
        self.drops = DropCounters()
        self.signing_key = signing_key
        self.table = param_table(self.personality)
        self._param_index = {spec.name: k for k, spec in enumerate(self.table)}
        self.values = default_values(config)
        self.rally_ne_m: tuple[tuple[float, float], ...] = ()  # the stored rally points, for RTL
        self.inputs = self._make_inputs()
        mode = boot_mode(self.personality)
        self.state = VehicleState(mode=mode)
        self.env = Environment(config.weather, config.gps, config.world_seed, config.instance) \
            if config.weather is not None or config.gps is not None else None
        self.seen = self.state  # what the vehicle reports: its estimate (the truth without an environment)
        self.raw_fixes: list = []  # (GpsFix, (lat, lon, alt)) for the GPS_RAW_INTs due this step (sitl.fleet)
        self.links: list[Link] = []
        self.step_s = 0.02  # the fleet sets its physics step here
        # vehicle seconds per wall second (the fleet sets its clock's speed-up here; 1 in virtual time): the mission
        # protocol's timers (services.UPLOAD_TIMERS) run on the partner's wall clock, on which the partner answers
        self.speedup = 1.0
        self.geo: Optional[tuple[float, float, float]] = None
        self._geo_t: float = -1.0
        self._ap = autopilot_id(self.personality)
        self.plans = mission.Plans()  # stored mission, fence, rally (sitl.services runs the protocol)
        self.upload: Optional[services.Upload] = None
        self.run: Optional[mission.Run] = None  # the mission being flown
        self.fence = mission.NO_FENCE  # the stored fence in local NED, and whether we are outside it
        self.fence_breached = False
        self._commands: dict[int, Callable] = {
            M.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm,
            M.MAV_CMD_NAV_TAKEOFF: self._cmd_takeoff,
            M.MAV_CMD_NAV_LAND: self._cmd_land,
            M.MAV_CMD_NAV_RETURN_TO_LAUNCH: self._cmd_rtl,
            M.MAV_CMD_DO_SET_MODE: self._cmd_set_mode,
            M.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_set_interval,
            M.MAV_CMD_GET_MESSAGE_INTERVAL: self._cmd_get_interval,
            M.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._cmd_capabilities,
            M.MAV_CMD_MISSION_START: lambda p, frame: services.mission_start(self, p),
        }
        self._handlers: dict[int, Callable] = {
            M.MAVLINK_MSG_ID_COMMAND_LONG: self._on_command_long,
            M.MAVLINK_MSG_ID_COMMAND_INT: self._on_command_int,
            M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED: self._on_setpoint_local,
            M.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT: self._on_setpoint_unsupported,
            M.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET: self._on_setpoint_unsupported,
            M.MAVLINK_MSG_ID_SET_MODE: self._on_set_mode,
            M.MAVLINK_MSG_ID_HEARTBEAT: partial(failsafe.heard, self),
            M.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: partial(services.param_request_list, self),
            M.MAVLINK_MSG_ID_PARAM_REQUEST_READ: partial(services.param_request_read, self),
            M.MAVLINK_MSG_ID_PARAM_SET: partial(services.param_set, self),
            M.MAVLINK_MSG_ID_MISSION_REQUEST_LIST: partial(services.mission_request_list, self),
            M.MAVLINK_MSG_ID_MISSION_COUNT: partial(services.mission_count, self),
            M.MAVLINK_MSG_ID_MISSION_CLEAR_ALL: partial(services.mission_clear_all, self),
            M.MAVLINK_MSG_ID_MISSION_REQUEST_INT: partial(services.mission_request_item, self),
            M.MAVLINK_MSG_ID_MISSION_REQUEST: partial(services.mission_request_item, self),
            M.MAVLINK_MSG_ID_MISSION_ITEM_INT: partial(services.mission_item, self),
            M.MAVLINK_MSG_ID_MISSION_ITEM: partial(services.mission_item, self),
            M.MAVLINK_MSG_ID_MISSION_ACK: partial(services.mission_ack, self),
            M.MAVLINK_MSG_ID_MISSION_SET_CURRENT: partial(services.mission_set_current, self),
            M.MAVLINK_MSG_ID_TIMESYNC: partial(services.timesync, self),
            M.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL: partial(services.ftp, self),
        }
        self._builders: dict[int, Callable] = {msgid: partial(build, self) for msgid, build in BUILDERS.items()}
        self._builders[M.MAVLINK_MSG_ID_MISSION_CURRENT] = partial(services.msg_mission_current, self)
        self._direct: dict[int, Callable] = direct(self)  # the hottest builders and their framing in one call

    # ------------------------------------------------------------ links
    def make_links(self, bind: str, port_offset: int, learn_partner: bool = False, layout=PortLayout.PX4) -> list[Link]:
        """The API and GCS links on ``layout``'s ports; ``learn_partner``: no partner at first (see :class:`Link`)."""
        ports = ports_of(self.config.instance, port_offset, layout)
        api_remote = None if learn_partner else ("127.0.0.1", ports["api_remote"])
        gcs_remote = None if learn_partner else ("127.0.0.1", ports["gcs_remote"])
        api = Link(self, "api", (bind, ports["api_local"]), api_remote, API_RATES_HZ, self.signing_key, 0)
        gcs = Link(self, "gcs", (bind, ports["gcs_local"]), gcs_remote, GCS_RATES_HZ, self.signing_key, 1)
        self.links = [api, gcs]
        return self.links

    @property
    def api_link(self) -> Link:
        return self.links[0]

    @property
    def gcs_link(self) -> Link:
        return self.links[1]

    # ------------------------------------------------------------ time & physics
    def stamp_s(self) -> float:
        """Sim time to stamp an arriving setpoint with: the clock, at most one step
        ahead of the physics (so an overloaded fleet does not over-extrapolate)."""
        return min(self.now_s(), self.state.t_s + self.step_s)

    def advance(self, dt_s: float) -> None:
        """One physics step; report mode changes the model made by itself."""
        services.mission_tick(self)
        services.mission_step(self)
        silence = None if self.gcs_heard_s is None else self.state.t_s - self.gcs_heard_s
        before, notes = failsafe.check(self.state, self.inputs, silence)
        air = self.env.advance(before, dt_s) if self.env is not None else None
        after = model.step(before, self.inputs, dt_s, air)
        self.state = after
        self.seen = after if air is None else estimated(after, self.env.air)
        for severity, text in failsafe.announce(before, after, notes):
            self.statustext(severity, text)

    def _make_inputs(self) -> StepInputs:
        return StepInputs(
            params=model.FlightParams.from_values(self.values, self.personality is Personality.ARDUPILOT),
            failsafe=failsafe.FailsafeParams.from_values(self.values),
            propulsion=self.config.propulsion,
            rally_ne_m=self.rally_ne_m,
            ardupilot=self.personality is Personality.ARDUPILOT,
        )

    # ------------------------------------------------------------ geodesy
    def geo_stale(self) -> bool:
        """Whether the geodetic position is not this step's (a GLOBAL_IDS message due needs :meth:`set_geo`)."""
        return self._geo_t != self.state.t_s

    def set_geo(self, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        self.geo = (lat_deg, lon_deg, alt_m)
        self._geo_t = self.state.t_s

    def geodetic(self) -> tuple[float, float, float]:
        if self._geo_t != self.state.t_s or self.geo is None:
            n, e, d = self.seen.pos_ned_m
            c = self.config
            lat, lon, alt = pymap3d.ned2geodetic(n, e, d, c.home_lat_deg, c.home_lon_deg, c.home_alt_m)
            self.set_geo(float(lat), float(lon), float(alt))
        return self.geo  # type: ignore[return-value]

    # ------------------------------------------------------------ telemetry
    def emit_due(self, due: list) -> None:
        """Build and pack the streams due this step, ``due`` a list of ``(link, columns)`` (``sitl.streams``
        columns, in sending order); one message due on both links is built once (builders do not depend on the
        link), but GPS_RAW_INT: each carries a fix of its own (``raw_fixes``). On an unsigned link the
        messages of :func:`sitl.telemetry.direct` are built and framed in one call."""
        builders, made, msgids = self._builders, {}, STREAMABLE
        for link, cols in due:
            enc, out = link.encoder, link.out
            direct = self._direct if enc.plain else _NO_DIRECT
            mav = enc.mav
            for c in cols:
                msgid = msgids[c]
                frame = direct.get(msgid)
                if frame is not None:
                    out.append(frame(mav))
                    continue
                fields = made.get(msgid)
                if fields is None:
                    builder = builders.get(msgid)
                    if builder is None:
                        continue
                    fields = builder(link)
                    if msgid != _GPS_RAW_INT:
                        made[msgid] = fields
                out.append(enc.pack(fields))  # Link.emit, one call less per frame
        self.raw_fixes.clear()

    def statustext(self, severity: int, text: str) -> None:
        raw = text.encode("ascii", "replace")[:50]
        for link in self.links:
            link.emit(M.MAVLink_statustext_message(severity, raw))

    # ------------------------------------------------------------ inbound
    def for_me(self, target_system: int, target_component: int) -> bool:
        if target_system not in (0, self.sysid) or target_component not in (0, 1):
            self.drops.foreign_target += 1
            return False
        return True

    def handle(self, link: Link, msg) -> None:
        """Act on one decoded message that arrived on ``link``."""
        handler = self._handlers.get(msg.get_msgId())
        if handler is not None:
            self._link_in_use = link
            try:
                handler(link, msg)
            finally:
                self._link_in_use = None

    def _ack(self, link: Link, msg, command: int, outcome: Outcome) -> None:
        link.emit(M.MAVLink_command_ack_message(command, int(outcome.result), 0, 0, msg.get_srcSystem(),
                                                msg.get_srcComponent()))
        if outcome.result is Result.UNSUPPORTED:
            self.drops.command_unsupported += 1
        elif not outcome.ok:
            self.drops.command_denied += 1
            if outcome.text and outcome.result is not Result.DENIED:
                link.emit(M.MAVLink_statustext_message(_SEV_WARNING, outcome.text.encode("ascii", "replace")[:50]))

    def _on_command_long(self, link: Link, msg) -> None:
        if not self.for_me(msg.target_system, msg.target_component):
            return
        params = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
        outcome, follow = self.run_command(msg.command, params, None)
        self._ack(link, msg, msg.command, outcome)
        for builder in follow:
            link.emit(builder(link))

    def _on_command_int(self, link: Link, msg) -> None:
        if not self.for_me(msg.target_system, msg.target_component):
            return
        params = [msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z]
        outcome, follow = self.run_command(msg.command, params, msg.frame)
        self._ack(link, msg, msg.command, outcome)
        for builder in follow:
            link.emit(builder(link))

    def command(self, command: int, *params: float, frame: Optional[int] = None) -> Outcome:
        """Run a MAV_CMD in-process, as if it arrived in a COMMAND_LONG (or, with
        ``frame``, a COMMAND_INT whose x/y are ``params[4:6]``); returns its outcome."""
        p = list(params) + [math.nan] * (7 - len(params))
        outcome, _follow = self.run_command(command, p[:7], frame)
        return outcome

    def run_command(self, command: int, p: list[float], frame: Optional[int]) -> tuple[Outcome, list]:
        handler = self._commands.get(command)
        if handler is None:
            return Outcome(Result.UNSUPPORTED, f"command {command} unsupported"), []
        if any(math.isinf(x) for x in p):
            return Outcome(Result.DENIED, "infinite parameter"), []
        try:
            return handler(p, frame)
        except Exception:
            self.drops.internal_error += 1
            log.debug("sitl: command %s failed", command, exc_info=True)
            return Outcome(Result.FAILED, "internal error"), []

    # commands ---------------------------------------------------------
    def _cmd_arm(self, p, frame):
        if p[0] not in (0.0, 1.0):
            return Outcome(Result.DENIED, "param1 must be 0 or 1"), []
        force = p[1] == model.FORCE_DISARM_MAGIC
        if p[0] == 1.0:
            self.state, outcome = model.arm(self.state, self.inputs)
        else:
            self.state, outcome = model.disarm(self.state, force)
        return outcome, []

    @staticmethod
    def _bad_lat_lon(p, frame) -> Optional[Outcome]:
        """Latitude/longitude in param5/6 (degrees; COMMAND_INT: degE7) are not flown
        to, but must be NaN or in range."""
        scale = 1e-7 if frame is not None else 1.0
        lat, lon = p[4] * scale, p[5] * scale
        if not math.isnan(lat) and not -90.0 <= lat <= 90.0:
            return Outcome(Result.DENIED, "latitude out of range")
        if not math.isnan(lon) and not -180.0 <= lon <= 180.0:
            return Outcome(Result.DENIED, "longitude out of range")
        return None

    def _cmd_takeoff(self, p, frame):
        bad = self._bad_lat_lon(p, frame)
        if bad is not None:
            return bad, []
        alt = p[6]
        ardupilot = self.personality is Personality.ARDUPILOT
        rel: Optional[float]
        if math.isnan(alt):
            if ardupilot:
                return Outcome(Result.DENIED, "param7 (altitude) required"), []
            rel = None
        elif frame is not None:
            if frame in _GLOBAL_FRAMES_REL:
                rel = alt
            elif frame in _GLOBAL_FRAMES_ABS:
                rel = alt - self.config.home_alt_m
            else:
                return Outcome(Result.DENIED, f"frame {frame} unsupported for takeoff"), []
        else:
            rel = alt if ardupilot else alt - self.config.home_alt_m
        if rel is not None and not 0.5 <= rel <= 1000.0:
            return Outcome(Result.DENIED, "takeoff altitude out of range"), []
        self.state, outcome = model.takeoff(self.state, self.inputs, rel, guided=ardupilot)
        return outcome, []

    def _cmd_land(self, p, frame):
        bad = self._bad_lat_lon(p, frame)
        if bad is not None:
            return bad, []
        self.state, outcome = model.set_mode(self.state, self.inputs, Mode.LAND)
        return outcome, []

    def _cmd_rtl(self, p, frame):
        self.state, outcome = model.set_mode(self.state, self.inputs, Mode.RTL)
        return outcome, []

    def _cmd_set_mode(self, p, frame):
        base = _as_int(p[0], 0, 255)
        if base is None:
            return Outcome(Result.DENIED, "param1 (base mode) not an integer in 0..255"), []
        if not base & 1:
            return Outcome(Result.DENIED, "only custom modes are supported"), []
        return self._switch_mode(p[1], p[2]), []

    def _switch_mode(self, custom: float, sub: float) -> Outcome:
        mode = decode_mode(self.personality, custom, sub)
        if isinstance(mode, str):
            return Outcome(Result.DENIED, mode)
        if mode is Mode.MISSION:
            return services.enter_mission(self)
        self.state, outcome = model.set_mode(self.state, self.inputs, mode)
        return outcome

    def _cmd_set_interval(self, p, frame):
        msgid = _as_int(p[0], 0, 0xFFFFFF)
        if msgid is None or math.isnan(p[1]) or p[1] < -1.0 or p[1] > _MAX_INTERVAL_US:
            return Outcome(Result.DENIED, "bad message id or interval"), []
        if msgid == M.MAVLINK_MSG_ID_HEARTBEAT:  # what every client discovers the vehicle by
            return Outcome(Result.DENIED, "HEARTBEAT rate is fixed"), []
        if msgid not in self._builders:
            return Outcome(Result.UNSUPPORTED, f"message {msgid} not streamed"), []
        self._current_link.set_interval(msgid, p[1])
        return model.ACCEPTED, []

    def _cmd_get_interval(self, p, frame):
        msgid = _as_int(p[0], 0, 0xFFFFFF)
        if msgid is None:
            return Outcome(Result.DENIED, "bad message id"), []
        interval = self._current_link.interval_us(msgid) if msgid in self._builders else 0
        reply = M.MAVLink_message_interval_message(msgid, interval)
        return model.ACCEPTED, [lambda link: reply]

    def _cmd_request_message(self, p, frame):
        msgid = _as_int(p[0], 0, 0xFFFFFF)
        if msgid is None:
            return Outcome(Result.DENIED, "bad message id"), []
        builder = self._builders.get(msgid)
        if builder is None:
            return Outcome(Result.UNSUPPORTED, f"message {msgid} unavailable"), []
        return model.ACCEPTED, [builder]

    def _cmd_capabilities(self, p, frame):
        return model.ACCEPTED, [self._builders[M.MAVLINK_MSG_ID_AUTOPILOT_VERSION]]

    # setpoints & modes --------------------------------------------------
    def _on_setpoint_local(self, link: Link, msg) -> None:
        self.setpoint_local(msg.time_boot_ms, msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz, msg.afx, msg.afy,
                            msg.afz, msg.yaw, msg.yaw_rate, msg.type_mask, msg.target_system, msg.target_component,
                            msg.coordinate_frame)

    def setpoint_local(self, time_boot_ms: int, x: float, y: float, z: float, vx: float, vy: float, vz: float,
                       afx: float, afy: float, afz: float, yaw: float, yaw_rate: float, type_mask: int,
                       target_system: int, target_component: int, coordinate_frame: int) -> None:
        """SET_POSITION_TARGET_LOCAL_NED's fields in wire order (``sitl.link``'s fast path passes the payload)."""
        if not self.for_me(target_system, target_component):
            return
        if coordinate_frame != _LOCAL_NED:
            self.drops.unsupported_frame += 1
            return
        sp, _why = model.make_setpoint(self.stamp_s(), type_mask, (x, y, z), (vx, vy, vz), (afx, afy, afz), yaw,
                                       yaw_rate)
        if sp is None:
            self.drops.bad_setpoint += 1
            return
        old = self.state
        self.state = model.accept_setpoint(old, sp)
        # the new state's numbers are old's (only the setpoint changed): sitl.fleetstep need not read them back
        if old is not self.sp_to:
            self.sp_from = old
        self.sp_to = self.state

    def _on_setpoint_unsupported(self, link: Link, msg) -> None:
        if self.for_me(msg.target_system, getattr(msg, "target_component", 0)):
            self.drops.unsupported_frame += 1

    def _on_set_mode(self, link: Link, msg) -> None:
        if msg.target_system != self.sysid:
            self.drops.foreign_target += 1
            return
        if not msg.base_mode & 1:
            self.drops.command_denied += 1
            return
        if self.personality is Personality.PX4:
            outcome = self._switch_mode(float((msg.custom_mode >> 16) & 0xFF), float((msg.custom_mode >> 24) & 0xFF))
        else:
            outcome = self._switch_mode(float(msg.custom_mode), 0.0)
        if not outcome.ok:
            self.drops.command_denied += 1

    def set_param(self, name: str, wire_value: float) -> bool:
        """Set a parameter by wire name and wire value; False (unchanged) when refused."""
        k = self._param_index.get(name)
        if k is None:
            return False
        spec = self.table[k]
        if spec.read_only or not math.isfinite(wire_value) or not spec.min <= wire_value <= spec.max:
            return False
        if spec.type == INT32 and wire_value != int(wire_value):
            return False
        self.values[spec.key] = wire_value / spec.scale
        self.inputs = self._make_inputs()
        return True

    def get_param(self, name: str) -> float:
        """Wire value of a parameter by wire name (KeyError if unknown)."""
        spec = self.table[self._param_index[name]]
        return self.values[spec.key] * spec.scale

    # the link a command arrived on (SET_MESSAGE_INTERVAL applies per link)
    @property
    def _current_link(self) -> Link:
        return self._link_in_use or self.links[0]

    _link_in_use: Optional[Link] = None
    sp_from: Optional[VehicleState] = None  # sp_to's numbers (time, position, ...) are sp_from's: ...
    sp_to: Optional[VehicleState] = None  # ... it is sp_from with new setpoints only (setpoint_local)
    gcs_heard_s: Optional[float] = None  # sim time of the last ground-station HEARTBEAT (sitl.failsafe.heard)


def _as_int(value: float, lo: int, hi: int) -> Optional[int]:
    if not math.isfinite(value) or value != int(value) or not lo <= value <= hi:
        return None
    return int(value)

