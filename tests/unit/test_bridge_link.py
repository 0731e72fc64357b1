"""``MavlinkLink``'s receive path: types nobody reads are heard and logged, not unpacked; waiters see everything."""

from __future__ import annotations

import asyncio

from pymavlink import mavutil

from mecflight.bridge.clock import MissionClock
from mecflight.bridge.codec import mavlink
from mecflight.bridge.link import MavlinkLink
from mecflight.bridge.pymavlink_backend import READ_IDS, PymavlinkBackend
from mecflight.bridge.tlog import TlogWriter

LOCAL, SYS_STATUS, VFR_HUD = (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink.MAVLINK_MSG_ID_SYS_STATUS,
                              mavlink.MAVLINK_MSG_ID_VFR_HUD)


class _Clock(MissionClock):
    """Mission time set by the test."""

    def __init__(self) -> None:
        self.t = 0.0
        super().__init__(1.0, timer=lambda: self.t)


class _Pipe:
    def send(self, data: bytes) -> None:
        pass

    def close(self) -> None:
        pass


def _link(tlog=None, **kw) -> tuple[MavlinkLink, list]:
    on_datagram = []

    async def factory(url, cb):
        on_datagram.append(cb)
        return _Pipe()

    link = MavlinkLink("uav0", "fake:0", factory, _Clock(), tlog, **kw)
    asyncio.run(link.open())
    return link, on_datagram


def _frames(sysid: int = 1) -> tuple[bytes, bytes]:
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
    status = bytes(mavlink.MAVLink_sys_status_message(1, 1, 1, 200, 12000, 100, 80, 0, 0, 0, 0, 0, 0).pack(mav))
    local = bytes(mavlink.MAVLink_local_position_ned_message(1000, 1.0, 2.0, -3.0, 0.0, 0.0, 0.0).pack(mav))
    return status, local


def test_unread_types_are_heard_and_logged_not_unpacked(tmp_path):
    seen, heard = [], []
    tlog = TlogWriter(tmp_path / "x.tlog")
    link, _ = _link(tlog, on_message=lambda m, t, w: seen.append(m.get_type()), reads=frozenset({LOCAL}),
                    on_heard=lambda sysid, t: heard.append((sysid, t)))
    status, local = _frames(sysid=3)
    link.clock.t = 2.5
    assert link._on_datagram(status + local) is True  # noqa: SLF001 - the pipe's callback
    assert seen == ["LOCAL_POSITION_NED"] and heard == [(3, 2.5)] and link.rx == 2
    tlog.close()
    log = mavutil.mavlink_connection(str(tmp_path / "x.tlog"))
    assert [log.recv_match().get_type() for _ in range(2)] == ["SYS_STATUS", "LOCAL_POSITION_NED"]


def test_a_pending_waiter_gets_every_type_unpacked():
    link, _ = _link(reads=frozenset({LOCAL}))
    status, _local = _frames()

    async def main():
        fut = link.waiter(lambda m: m.get_type() == "SYS_STATUS")
        link._on_datagram(status)  # noqa: SLF001
        return await asyncio.wait_for(fut, 1.0)

    assert asyncio.run(main()).voltage_battery == 12000


def test_a_vehicle_heard_only_through_unread_types_is_not_silent():
    b = PymavlinkBackend("uav0", "fake:0", _Clock(), factory=_link()[0].factory)
    assert SYS_STATUS not in READ_IDS and VFR_HUD not in READ_IDS
    status, _ = _frames()
    for k in range(20):  # 10 s of SYS_STATUS at 2 Hz, nothing else
        b.clock.t = 0.5 * k
        b.link._on_datagram(status)  # noqa: SLF001
    assert b.telemetry.last_message_t == 9.5 and b.telemetry.silences == []
    b.clock.t = 12.0
    b.link._on_datagram(status)  # noqa: SLF001
    assert b.telemetry.silences == [(9.5, 12.0)]
