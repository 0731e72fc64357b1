"""The small protocols a vehicle answers without state of its own: missions (none stored), TIMESYNC, MAVLink FTP.

Each handler is ``handler(vehicle, link, msg)``; :class:`sitl.vehicle.Vehicle` routes the messages here.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from .codec import mavlink as M

if TYPE_CHECKING:
    from .link import Link
    from .vehicle import Vehicle

__all__ = ["ftp", "mission_clear_all", "mission_count", "mission_request_item", "mission_request_list", "timesync"]

_MISSION_ACCEPTED, _MISSION_NO_SPACE, _MISSION_INVALID_SEQUENCE = 0, 4, 13


def mission_request_list(vehicle: "Vehicle", link: "Link", msg) -> None:
    if vehicle.for_me(msg.target_system, msg.target_component):
        link.emit(M.MAVLink_mission_count_message(msg.get_srcSystem(), msg.get_srcComponent(), 0,
                                                  getattr(msg, "mission_type", 0)))


def mission_count(vehicle: "Vehicle", link: "Link", msg) -> None:
    if vehicle.for_me(msg.target_system, msg.target_component):
        result = _MISSION_ACCEPTED if msg.count == 0 else _MISSION_NO_SPACE
        link.emit(M.MAVLink_mission_ack_message(msg.get_srcSystem(), msg.get_srcComponent(), result,
                                                getattr(msg, "mission_type", 0)))


def mission_clear_all(vehicle: "Vehicle", link: "Link", msg) -> None:
    if vehicle.for_me(msg.target_system, msg.target_component):
        link.emit(M.MAVLink_mission_ack_message(msg.get_srcSystem(), msg.get_srcComponent(),
                                                _MISSION_ACCEPTED, getattr(msg, "mission_type", 0)))


def mission_request_item(vehicle: "Vehicle", link: "Link", msg) -> None:
    if vehicle.for_me(msg.target_system, msg.target_component):
        link.emit(M.MAVLink_mission_ack_message(msg.get_srcSystem(), msg.get_srcComponent(),
                                                _MISSION_INVALID_SEQUENCE, getattr(msg, "mission_type", 0)))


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
