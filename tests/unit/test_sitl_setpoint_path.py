"""An offboard setpoint datagram takes the vehicle's fast path (sitl.link: payload straight to
``Vehicle.setpoint_local``) only when it is one clean unsigned frame, and then ends exactly as the general path
(parse, message object, handler) does: the same setpoint, the same drop counters, every check kept."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common

from sitl import VehicleConfig
from sitl.codec import Encoder
from sitl.vehicle import Vehicle

_ADDR = ("127.0.0.1", 14540)


def _frame(seq: int = 0, sysid: int = 255, **kw) -> bytes:
    f = dict(time_boot_ms=1000, target_system=1, target_component=1, coordinate_frame=1, type_mask=0b100111111000,
             x=10.0, y=-5.0, z=-20.0, vx=1.0, vy=0.5, vz=0.0, afx=0.0, afy=0.0, afz=0.0, yaw=0.3, yaw_rate=0.0)
    f.update(kw)
    msg = common.MAVLink_set_position_target_local_ned_message(**f)
    enc = Encoder(sysid, 190)
    enc.mav.seq = seq
    return enc.pack(msg)


def _vehicle(key: bytes | None = None) -> Vehicle:
    v = Vehicle(VehicleConfig(instance=0), lambda: 3.25, key)
    v.make_links("127.0.0.1", 0)
    return v


def _general(v: Vehicle, data: bytes) -> None:
    """What Link.datagram_received did for every datagram before the fast path."""
    link = v.api_link
    for msg in link.parser.parse(data):
        v.handle(link, msg)


CLEAN = {
    "position+yaw": _frame(),
    "velocity only": _frame(type_mask=0b110111000111, yaw=0.0),
    "trailing zeros trimmed": _frame(x=0.0, y=0.0, z=0.0, type_mask=0, vx=0.0, vy=0.0, vz=0.0, yaw=0.0),
    "foreign system": _frame(target_system=7),
    "foreign component": _frame(target_component=5),
    "broadcast": _frame(target_system=0, target_component=0),
    "global frame": _frame(coordinate_frame=6),
    "NaN position": _frame(x=math.nan),
    "too far": _frame(y=2.0e6),
    "force": _frame(type_mask=512),
    "ignores everything": _frame(type_mask=0b110111111111),
    "infinite yaw": _frame(yaw=math.inf),
}


@pytest.mark.parametrize("name", sorted(CLEAN))
def test_fast_path_is_the_general_path(name):
    data = CLEAN[name]
    fast, slow = _vehicle(), _vehicle()
    assert fast.api_link.parser.only(data, 84) is not None  # the fast path takes it
    fast.api_link.datagram_received(data, _ADDR)
    _general(slow, data)
    assert fast.state == slow.state
    assert fast.drops.as_dict() == slow.drops.as_dict()
    assert fast.api_link.frames_received == 1


def test_a_valid_setpoint_is_stored():
    v = _vehicle()
    v.api_link.datagram_received(CLEAN["position+yaw"], _ADDR)
    sp = v.state.setpoint
    assert sp is not None and sp.pos_ned_m == (10.0, -5.0, -20.0) and sp.yaw_rad == pytest.approx(0.3)
    assert v.sp_to is v.state  # the fleet step's hint: only the setpoint changed since sp_from
    assert v.sp_from is not None and v.sp_from.pos_ned_m == v.state.pos_ned_m


def _bad_crc() -> bytes:
    d = bytearray(CLEAN["position+yaw"])
    d[-1] ^= 0xFF
    return bytes(d)


NOT_FAST = {
    "bad crc": _bad_crc(),
    "two frames": CLEAN["position+yaw"] + _frame(seq=1),
    "truncated": CLEAN["position+yaw"][:-3],
    "garbage first": b"\x00" + CLEAN["position+yaw"],
    "another message": Encoder(255, 190).pack(common.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)),
}


@pytest.mark.parametrize("name", sorted(NOT_FAST))
def test_other_datagrams_take_the_general_path(name):
    data = NOT_FAST[name]
    fast, slow = _vehicle(), _vehicle()
    assert fast.api_link.parser.only(data, 84) is None
    fast.api_link.datagram_received(data, _ADDR)
    _general(slow, data)
    assert fast.state == slow.state
    assert fast.drops.as_dict() == slow.drops.as_dict()


def test_signing_keeps_the_general_path():
    v = _vehicle(bytes(range(1, 33)))
    data = CLEAN["position+yaw"]  # unsigned: refused with signing on
    assert v.api_link.parser.only(data, 84) is None
    v.api_link.datagram_received(data, _ADDR)
    assert v.state.setpoint is None and v.drops.unsigned == 1
