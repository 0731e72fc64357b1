"""The small protocols a vehicle answers: the mission protocol (upload, download, clear, current item,
flying the stored mission through :mod:`sitl.mission`), TIMESYNC, MAVLink FTP,
the parameter protocol.

Uploads follow the MAVLink mission protocol: MISSION_COUNT, then the vehicle
requests each item with MISSION_REQUEST_INT, checks it, and only after the
last one replaces the stored plan and ACKs; an error or a cancelled upload
leaves the old plan. An item out of sequence is dropped and the session goes
on (PX4 says nothing, ArduPilot MAV_MISSION_INVALID_SEQUENCE). An item that
does not come is re-requested on the personality's timers (:data:`UPLOAD_TIMERS`): PX4 every 250 ms, ArduPilot
every second, until the partner has been silent for 5 s (PX4) or 8 s
(ArduPilot); then the upload ends with MAV_MISSION_OPERATION_CANCELLED. The
timers run on the partner's wall clock, on which it answers: at x10 a
250 ms re-request is 2.5 s of vehicle time, not the 25 ms of wall time a
loaded ground station would miss. The deprecated MISSION_ITEM and
MISSION_REQUEST are accepted; downloads always answer with MISSION_ITEM_INT.

Each handler is ``handler(vehicle, link, msg)``; :class:`sitl.vehicle.Vehicle` routes the messages here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Optional

from . import mission, model
from .codec import mavlink as M
from .config import Personality
from .params import decode_wire, encode_wire
from .state import Mode, Outcome, Result

if TYPE_CHECKING:
    from .link import Link
    from .vehicle import Vehicle

__all__ = ["UPLOAD_TIMERS", "Upload", "UploadTimers", "enter_mission", "ftp", "mission_ack", "mission_clear_all",
           "mission_count", "mission_item", "mission_request_item", "mission_request_list", "mission_set_current",
           "mission_start", "mission_step", "mission_tick", "msg_mission_current", "fence_step",
           "param_request_list", "param_request_read", "param_set", "timesync"]


@dataclass(frozen=True)
class UploadTimers:
    """How a vehicle waits for the items of an upload, in the partner's wall seconds."""

    rerequest_s: float  # an item not received this long after its request is requested again
    give_up_s: float  # this long without an item (or the count) from the partner cancels the upload
    timeout_text: str  # the STATUSTEXT that says so


# The autopilots' own timers: PX4's MavlinkMissionManager re-requests every 250 ms
# (MAVLINK_MISSION_RETRY_TIMEOUT_DEFAULT) and gives up after 5 s without a message
# (MAVLINK_MISSION_PROTOCOL_TIMEOUT_DEFAULT: "Operation timeout"); ArduPilot's MissionItemProtocol
# re-requests every second (wp_recv_timeout_ms) and cancels after 8 s without an item (upload_timeout_ms).
# A count of re-requests would cancel an upload whose partner is merely slow, e.g. a loaded ground station.
UPLOAD_TIMERS = {Personality.PX4: UploadTimers(0.25, 5.0, "Operation timeout"),
                 Personality.ARDUPILOT: UploadTimers(1.0, 8.0, "Mission upload timeout")}
"""Personality -> the timers of its uploads (:func:`mission_tick`)."""
_SEV_WARNING, _SEV_INFO = 4, 6
_MISSION_STATE_NO_MISSION, _NOT_STARTED, _ACTIVE, _COMPLETE = 1, 2, 3, 5


@dataclass(slots=True)
class Upload:
    """An upload in progress: items so far, the partner it came from, when to re-request."""

    link: "Link"
    sysid: int
    compid: int
    mission_type: int
    count: int
    items: list = field(default_factory=list)
    deadline_s: float = 0.0  # vehicle time of the next re-request
    heard_s: float = 0.0  # vehicle time the partner last sent an item (or the count)


def _type_of(msg) -> int:
    return int(getattr(msg, "mission_type", 0))


def _ack(link: "Link", sysid: int, compid: int, result: int, mission_type: int) -> None:
    link.emit(M.MAVLink_mission_ack_message(sysid, compid, result, mission_type))


def _request(vehicle: "Vehicle", up: Upload) -> None:
    up.link.emit(M.MAVLink_mission_request_int_message(up.sysid, up.compid, len(up.items), up.mission_type))
    up.deadline_s = vehicle.now_s() + UPLOAD_TIMERS[vehicle.personality].rerequest_s * vehicle.speedup


def mission_request_list(vehicle: "Vehicle", link: "Link", msg) -> None:
    if vehicle.for_me(msg.target_system, msg.target_component):
        kind = _type_of(msg)
        count = len(vehicle.plans.of(kind)) if kind in (0, 1, 2) else 0
        link.emit(M.MAVLink_mission_count_message(msg.get_srcSystem(), msg.get_srcComponent(), count, kind))


def mission_request_item(vehicle: "Vehicle", link: "Link", msg) -> None:
    """MISSION_REQUEST_INT, and the deprecated MISSION_REQUEST: both answered with MISSION_ITEM_INT."""
    if not vehicle.for_me(msg.target_system, msg.target_component):
        return
    kind = _type_of(msg)
    items = vehicle.plans.of(kind) if kind in (0, 1, 2) else ()
    if not 0 <= msg.seq < len(items):
        _ack(link, msg.get_srcSystem(), msg.get_srcComponent(), mission.INVALID_SEQUENCE, kind)
        return
    it = items[msg.seq]
    current = int(kind == 0 and it.seq == vehicle.plans.current)
    link.emit(M.MAVLink_mission_item_int_message(
        msg.get_srcSystem(), msg.get_srcComponent(), it.seq, it.frame, it.command, current, it.autocontinue,
        it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z, kind))


def mission_count(vehicle: "Vehicle", link: "Link", msg) -> None:
    """Start an upload (a new MISSION_COUNT restarts one in progress: the partner is retrying)."""
    if not vehicle.for_me(msg.target_system, msg.target_component):
        return
    sysid, compid, kind = msg.get_srcSystem(), msg.get_srcComponent(), _type_of(msg)
    vehicle.upload = None
    if kind not in (0, 1, 2):
        _ack(link, sysid, compid, mission.UNSUPPORTED, kind)
    elif msg.count > mission.MAX_ITEMS:
        _ack(link, sysid, compid, mission.NO_SPACE, kind)
    elif msg.count == 0:
        _commit(vehicle, kind, ())
        _ack(link, sysid, compid, mission.ACCEPTED, kind)
    else:
        vehicle.upload = Upload(link, sysid, compid, kind, msg.count, heard_s=vehicle.now_s())
        _request(vehicle, vehicle.upload)


def mission_item(vehicle: "Vehicle", link: "Link", msg) -> None:
    """MISSION_ITEM_INT (or the deprecated float MISSION_ITEM) during an upload."""
    up = vehicle.upload
    if up is None or not vehicle.for_me(msg.target_system, msg.target_component):
        return
    if msg.get_srcSystem() != up.sysid or _type_of(msg) != up.mission_type:
        return
    up.heard_s = vehicle.now_s()
    if msg.seq != len(up.items):  # out of sequence (a duplicate, a resend): dropped, the session goes on
        # PX4 ignores it and re-requests on its timer; ArduPilot says INVALID_SEQUENCE. An immediate re-request
        # (older PX4) answers each duplicate with a request, which a partner answers with another duplicate.
        if vehicle.personality is Personality.ARDUPILOT:
            _ack(link, up.sysid, up.compid, mission.INVALID_SEQUENCE, up.mission_type)
        return
    x, y = msg.x, msg.y
    if msg.get_type() == "MISSION_ITEM":
        x, y = (int(round(x * 1e7)), int(round(y * 1e7))) if math.isfinite(x) and math.isfinite(y) else (2**31, 2**31)
    item = mission.Item(msg.seq, msg.frame, msg.command, msg.current, msg.autocontinue, msg.param1, msg.param2,
                        msg.param3, msg.param4, int(x), int(y), msg.z, up.mission_type)
    result = mission.check_item(item, up.mission_type)
    if result == mission.ACCEPTED and len(up.items) + 1 == up.count:
        result = mission.check_plan((*up.items, item), up.mission_type)
    if result != mission.ACCEPTED:
        vehicle.upload = None  # the stored plan stays as it was
        _ack(up.link, up.sysid, up.compid, result, up.mission_type)
        vehicle.statustext(_SEV_WARNING, f"Mission item {msg.seq} rejected ({result})")
        return
    up.items.append(item)
    if len(up.items) < up.count:
        _request(vehicle, up)
        return
    vehicle.upload = None
    _commit(vehicle, up.mission_type, tuple(up.items))
    _ack(up.link, up.sysid, up.compid, mission.ACCEPTED, up.mission_type)


def mission_ack(vehicle: "Vehicle", link: "Link", msg) -> None:
    """A partner's MISSION_ACK: an error during our upload cancels it (download ACKs need nothing)."""
    up = vehicle.upload
    if up is not None and msg.get_srcSystem() == up.sysid and msg.type != mission.ACCEPTED \
            and vehicle.for_me(msg.target_system, msg.target_component):
        vehicle.upload = None


def mission_tick(vehicle: "Vehicle") -> None:
    """Re-request an overdue item; once the partner has been silent for the give-up time, cancel the upload (the
    old plan stays)."""
    up = vehicle.upload
    if up is None:
        return
    now = vehicle.now_s()
    if now < up.deadline_s:
        return
    timers = UPLOAD_TIMERS[vehicle.personality]
    if now - up.heard_s >= timers.give_up_s * vehicle.speedup:
        vehicle.upload = None
        _ack(up.link, up.sysid, up.compid, mission.CANCELLED, up.mission_type)
        vehicle.statustext(_SEV_WARNING, timers.timeout_text)
        return
    _request(vehicle, up)


def _first_item(vehicle: "Vehicle", items) -> int:
    """ArduPilot keeps home as mission item 0 and never flies it."""
    return 1 if vehicle.personality is Personality.ARDUPILOT and len(items) > 1 else 0


def _commit(vehicle: "Vehicle", kind: int, items: tuple) -> None:
    vehicle.plans = vehicle.plans.with_items(kind, items, _first_item(vehicle, items))
    if kind == mission.MissionType.FENCE:
        c = vehicle.config
        vehicle.fence = mission.resolve_fence(items, (c.home_lat_deg, c.home_lon_deg, c.home_alt_m))
        vehicle.fence_breached = False
    if kind == mission.MissionType.RALLY:
        c = vehicle.config
        vehicle.rally_ne_m = mission.resolve_rally(items, (c.home_lat_deg, c.home_lon_deg, c.home_alt_m))
        vehicle.inputs = replace(vehicle.inputs, rally_ne_m=vehicle.rally_ne_m)
    if kind == mission.MissionType.MISSION:
        vehicle.run = None
        if vehicle.state.mode is Mode.MISSION:  # a new mission while flying one: fly it from its start
            if items:
                _begin(vehicle)
            else:
                vehicle.state, _ = model.set_mode(vehicle.state, vehicle.inputs, Mode.HOLD)
        _broadcast(vehicle, msg_mission_current(vehicle, None))


def mission_clear_all(vehicle: "Vehicle", link: "Link", msg) -> None:
    if not vehicle.for_me(msg.target_system, msg.target_component):
        return
    kind = _type_of(msg)
    if kind not in (0, 1, 2, 255):
        _ack(link, msg.get_srcSystem(), msg.get_srcComponent(), mission.UNSUPPORTED, kind)
        return
    vehicle.upload = None
    for k in ((0, 1, 2) if kind == 255 else (kind,)):
        _commit(vehicle, k, ())
    _ack(link, msg.get_srcSystem(), msg.get_srcComponent(), mission.ACCEPTED, kind)


def mission_set_current(vehicle: "Vehicle", link: "Link", msg) -> None:
    if not vehicle.for_me(msg.target_system, msg.target_component):
        return
    if not _set_current(vehicle, msg.seq):
        vehicle.statustext(_SEV_WARNING, f"Mission item {msg.seq} does not exist")


def _set_current(vehicle: "Vehicle", seq: int) -> bool:
    items = vehicle.plans.mission
    if not 0 <= seq < len(items):
        return False
    vehicle.plans = replace(vehicle.plans, current=seq, finished=False)
    if vehicle.state.mode is Mode.MISSION:
        _begin(vehicle)
    _broadcast(vehicle, msg_mission_current(vehicle, None))
    return True


# ---------------------------------------------------------------- flying


def _begin(vehicle: "Vehicle") -> None:
    c = vehicle.config
    vehicle.run = mission.start(vehicle.plans.mission, (c.home_lat_deg, c.home_lon_deg, c.home_alt_m),
                                vehicle.plans.current)


def enter_mission(vehicle: "Vehicle") -> Outcome:
    """Switch to AUTO.MISSION / AUTO: denied without a mission; flies from the current item."""
    if not vehicle.plans.mission:
        return Outcome(Result.DENIED, "Mission denied: no mission")
    if vehicle.state.mode is Mode.MISSION and vehicle.run is not None:
        return model.ACCEPTED
    if vehicle.plans.finished:  # flown to the end before: start it again
        vehicle.plans = replace(vehicle.plans, current=_first_item(vehicle, vehicle.plans.mission), finished=False)
    vehicle.state, outcome = model.set_mode(vehicle.state, vehicle.inputs, Mode.MISSION)
    if outcome.ok:
        vehicle.state = replace(vehicle.state, speed_limit_m_s=None)
        _begin(vehicle)
    return outcome


def mission_start(vehicle: "Vehicle", p: list[float]) -> tuple[Outcome, list]:
    """MAV_CMD_MISSION_START: param1 the first item (NaN/0: the current one), then AUTO."""
    items = vehicle.plans.mission
    if not items:
        return Outcome(Result.DENIED, "Mission denied: no mission"), []
    first = p[0]
    if math.isfinite(first) and first != 0.0:
        if first != int(first) or not _set_current(vehicle, int(first)):
            return Outcome(Result.DENIED, "param1 (first item) out of range"), []
    vehicle.run = None
    return enter_mission(vehicle), []


def fence_step(vehicle: "Vehicle") -> None:
    """Before the physics step: on entering a breach of the stored fence (armed, in the air), GF_ACTION."""
    fence = vehicle.fence
    if fence.empty:
        return
    s = vehicle.state
    now = s.armed and not s.landed and mission.breached(fence, s.pos_ned_m)
    if now and not vehicle.fence_breached:
        vehicle.state, what = mission.on_breach(s, vehicle.inputs)
        vehicle.statustext(_SEV_WARNING, f"Geofence breached: {what}")
    vehicle.fence_breached = now


def mission_step(vehicle: "Vehicle") -> None:
    """Before the physics step: follow the mission, announce reached/current items."""
    fence_step(vehicle)
    run = vehicle.run
    if run is None or vehicle.state.mode is not Mode.MISSION:
        return
    vehicle.state, vehicle.run, events = mission.follow(vehicle.state, run, vehicle.plans.mission, vehicle.inputs)
    last = vehicle.plans.mission[-1].seq
    for kind, seq in events:
        if kind == "reached":
            _broadcast(vehicle, M.MAVLink_mission_item_reached_message(seq))
            if seq == last:
                vehicle.plans = replace(vehicle.plans, finished=True)
                _broadcast(vehicle, msg_mission_current(vehicle, None))
        else:
            vehicle.plans = replace(vehicle.plans, current=seq)
            _broadcast(vehicle, msg_mission_current(vehicle, None))
    if vehicle.run.done:
        vehicle.statustext(_SEV_INFO, "Mission finished")
        vehicle.run = None


def msg_mission_current(vehicle: "Vehicle", link):
    items = vehicle.plans.mission
    in_mission = vehicle.state.mode is Mode.MISSION
    if not items:
        state = _MISSION_STATE_NO_MISSION
    elif vehicle.plans.finished:
        state = _COMPLETE
    elif in_mission and vehicle.run is not None:
        state = _ACTIVE
    else:
        state = _NOT_STARTED
    return (M.MAVLink_mission_current_message, (vehicle.plans.current, len(items), state, int(in_mission)))


def _broadcast(vehicle: "Vehicle", msg) -> None:
    for link in vehicle.links:
        link.emit(msg)


def timesync(vehicle: "Vehicle", link: "Link", msg) -> None:
    if msg.tc1 == 0:
        link.emit(M.MAVLink_timesync_message(int(vehicle.now_s() * 1e9), msg.ts1))


def ftp(vehicle: "Vehicle", link: "Link", msg) -> None:
    """No file system here: NAK every MAVLink FTP request (ACK session resets),
    so ground stations fall back to the parameter protocol at once."""
    if msg.target_system not in (0, vehicle.sysid) or msg.target_component not in (0, 1):
        vehicle.drops.foreign_target += 1
        return
    req = bytes(msg.payload[:12])
    if len(req) < 12:
        return
    seq = int.from_bytes(req[0:2], "little")
    session, opcode = req[2], req[3]
    if opcode in (1, 2):  # TerminateSession, ResetSessions
        reply_op, data = 128, b""
    else:
        reply_op, data = 129, bytes((10 if opcode in (3, 4, 5, 6, 7, 9) else 7,))  # FileNotFound / UnknownCommand
    body = ((seq + 1) & 0xFFFF).to_bytes(2, "little") + bytes((session, reply_op, len(data), opcode, 0, 0))
    payload = list(body + bytes(4) + data) + [0] * (251 - 12 - len(data))
    link.emit(M.MAVLink_file_transfer_protocol_message(0, msg.get_srcSystem(), msg.get_srcComponent(), payload))


# ---------------------------------------------------------------- parameters


def _param_value(vehicle: "Vehicle", index: int):
    spec = vehicle.table[index]
    wire = vehicle.values[spec.key] * spec.scale
    return M.MAVLink_param_value_message(spec.name.encode(), encode_wire(vehicle.personality, spec, wire),
                                         spec.type, len(vehicle.table), index)


def _lookup(vehicle: "Vehicle", param_id, index: int) -> Optional[int]:
    if 0 <= index < len(vehicle.table):
        return index
    name = param_id.decode("ascii", "replace") if isinstance(param_id, (bytes, bytearray)) else str(param_id)
    return vehicle._param_index.get(name.rstrip("\x00"))


def param_request_list(vehicle: "Vehicle", link: "Link", msg) -> None:
    if vehicle.for_me(msg.target_system, msg.target_component):
        for k in range(len(vehicle.table)):
            link.emit(_param_value(vehicle, k))


def param_request_read(vehicle: "Vehicle", link: "Link", msg) -> None:
    if not vehicle.for_me(msg.target_system, msg.target_component):
        return
    k = _lookup(vehicle, msg.param_id, msg.param_index)
    if k is None:
        vehicle.drops.param_rejected += 1
        return
    link.emit(_param_value(vehicle, k))


def param_set(vehicle: "Vehicle", link: "Link", msg) -> None:
    if not vehicle.for_me(msg.target_system, msg.target_component):
        return
    k = _lookup(vehicle, msg.param_id, -1)
    if k is None:
        vehicle.drops.param_rejected += 1
        return
    spec = vehicle.table[k]
    if not vehicle.set_param(spec.name, decode_wire(vehicle.personality, spec, msg.param_value)):
        vehicle.drops.param_rejected += 1
    link.emit(_param_value(vehicle, k))
