"""The backend's readers (positions, ATTITUDE, HEARTBEAT, EXTENDED_SYS_STATE from their frames' values, and
the frames nobody reads) leave the
telemetry as the decoded messages do."""

from __future__ import annotations

import dataclasses
import random

import pytest

from mecflight.bridge.codec import mavlink
from mecflight.bridge.common import LandedState
from mecflight.bridge.pymavlink_backend import PymavlinkBackend
from tests.unit.test_bridge_readers import _Clock, _no_factory


def _datagrams(rng: random.Random, n: int) -> list[bytes]:
    """From the vehicle (sysid 1) and another system (2): HEARTBEATs of autopilots and of a GCS (autopilot 8,
    MAV_AUTOPILOT_INVALID), EXTENDED_SYS_STATE with landed states MAVLink defines and one it does not (9)."""
    mavs = {s: mavlink.MAVLink(None, srcSystem=s, srcComponent=1) for s in (1, 2)}
    out = []
    for k in range(n):
        msgs = [mavlink.MAVLink_heartbeat_message(rng.choice([2, 6]), rng.choice([12, 3, 8]), rng.randrange(256),
                                                  rng.randrange(2**32), rng.randrange(8), 3),
                mavlink.MAVLink_extended_sys_state_message(rng.randrange(5), rng.choice([0, 1, 2, 3, 4, 9])),
                mavlink.MAVLink_local_position_ned_message(k * 50, *(rng.uniform(-50, 50) for _ in range(6))),
                mavlink.MAVLink_global_position_int_message(k * 50, rng.randrange(-900000000, 900000000),
                                                            rng.randrange(-1800000000, 1800000000), 500000, 20000,
                                                            0, 0, 0, 0),
                mavlink.MAVLink_attitude_message(k * 50 + 7, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
                mavlink.MAVLink_sys_status_message(1, 1, 1, 200, 12000, 100, 80, 0, 0, 0, 0, 0, 0)]
        rng.shuffle(msgs)
        out.append(b"".join(bytes(m.pack(mavs[rng.choice([1, 1, 2])])) for m in msgs[:rng.randrange(1, 7)]))
    return out


@pytest.mark.parametrize("vehicle_sysid", [None, 1])
def test_state_readers_record_what_the_messages_would(vehicle_sysid):
    fast, slow = (PymavlinkBackend("uav0", "fake:0", _Clock(), factory=_no_factory) for _ in range(2))
    slow.link.readers = None  # every read type through on_message (the clean path too)
    assert mavlink.MAVLINK_MSG_ID_HEARTBEAT in fast.link._value_readers  # noqa: SLF001
    # a frame nobody reads: Telemetry.heard, filtered as Telemetry.update filters a message
    slow.link.on_heard = lambda sysid, t: (slow.info is None or sysid == slow.info.sysid) and slow.telemetry.heard(t)
    if vehicle_sysid is not None:
        fast.info = slow.info = type("Info", (), {"sysid": vehicle_sysid})()
    seen = set()
    for k, data in enumerate(_datagrams(random.Random(11), 400)):
        for b in (fast, slow):
            b.clock.t = 0.05 * k + (0.9 if k > 200 else 0.0) + (0.7 if k > 300 else 0.0)  # two silences
            b.link._on_datagram(data)  # noqa: SLF001 - the pipe's callback
        seen.add(fast.telemetry.landed_state)
        assert dataclasses.asdict(fast.telemetry) == dataclasses.asdict(slow.telemetry), k
    a = fast.telemetry
    assert a.heartbeats > 50 and a.silences and a.local and a.glob and a.clock and LandedState.UNKNOWN in seen and LandedState.IN_AIR in seen
    assert fast.link.rx == slow.link.rx


def test_a_heartbeat_waiter_still_sees_the_message():
    """While a waiter is pending (connect's HEARTBEAT) every frame is a message again, readers or not."""
    b = PymavlinkBackend("uav0", "fake:0", _Clock(), factory=_no_factory)

    async def main():
        fut = b.link.waiter(lambda m: m.get_type() == "HEARTBEAT")
        mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        b.link._on_datagram(bytes(mavlink.MAVLink_heartbeat_message(2, 12, 129, 7, 4, 3).pack(mav)))  # noqa: SLF001
        return await fut

    import asyncio

    msg = asyncio.run(main())
    assert msg.custom_mode == 7 and b.telemetry.heartbeats == 1 and b.telemetry.custom_mode == 7
