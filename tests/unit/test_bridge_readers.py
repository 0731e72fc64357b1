"""The link's readers: the position streams recorded from their frames' values, as from the decoded messages."""

from __future__ import annotations

import random

import pytest

from mecflight.bridge.clock import MissionClock
from mecflight.bridge.codec import Fields, MavlinkCodec, mavlink
from mecflight.bridge.pymavlink_backend import PymavlinkBackend


class _Clock(MissionClock):
    def __init__(self) -> None:
        self.t = 0.0
        super().__init__(1.0, timer=lambda: self.t)


async def _no_factory(url, cb):  # pragma: no cover - the tests feed the link directly
    raise AssertionError("not opened")


def _datagrams(rng: random.Random, sysid: int, n: int) -> list[bytes]:
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
    out = []
    for k in range(n):
        f = [rng.uniform(-100, 100) if rng.random() < 0.8 else 0.0 for _ in range(6)]
        frames = [mavlink.MAVLink_local_position_ned_message(k * 50, *f),
                  mavlink.MAVLink_global_position_int_message(k * 50, rng.randrange(-900000000, 900000000),
                                                              rng.randrange(-1800000000, 1800000000),
                                                              rng.randrange(-1000, 100000), rng.choice([0, 5000]),
                                                              0, 0, rng.choice([0, -3]), 0),
                  mavlink.MAVLink_attitude_message(k * 50, *f),
                  mavlink.MAVLink_heartbeat_message(2, 12, 129, 6 << 16, 4, 3)]
        rng.shuffle(frames)
        out.append(b"".join(bytes(m.pack(mav)) for m in frames[:rng.randrange(1, 5)]))
    return out


@pytest.mark.parametrize("vehicle_sysid", [None, 1, 2])
def test_readers_record_what_the_messages_would(vehicle_sysid):
    fast, slow = (PymavlinkBackend("uav0", "fake:0", _Clock(), factory=_no_factory) for _ in range(2))
    slow.link.readers = None  # every read type through on_message
    if vehicle_sysid is not None:
        fast.info = slow.info = type("Info", (), {"sysid": vehicle_sysid})()
    for k, data in enumerate(_datagrams(random.Random(5), 1, 200)):
        for b in (fast, slow):
            b.clock.t = 0.05 * k + (0.7 if k == 100 else 0.0)  # one silence
            b.link._on_datagram(data)  # noqa: SLF001 - the pipe's callback
    a, b = fast.telemetry, slow.telemetry
    assert (a.local, a.glob, a.clock, a.silences, a.last_message_t) == (b.local, b.glob, b.clock, b.silences, b.last_message_t)
    assert a.heartbeats == b.heartbeats and fast.link.rx == slow.link.rx
    assert (len(a.local) > 50) == (vehicle_sysid in (None, 1))


def test_fields_are_the_message_values_in_wire_order():
    codec, mav = MavlinkCodec(), mavlink.MAVLink(None, srcSystem=7, srcComponent=1)
    msg = mavlink.MAVLink_global_position_int_message(1234, -5, 6, 0, 0, 0, 0, 0, 0)  # trailing zeros trimmed
    (got,) = codec.decode(bytes(msg.pack(mav)), frozenset(), frozenset({msg.id}))
    assert type(got) is Fields and got.sysid == 7 and got.values == (1234, -5, 6, 0, 0, 0, 0, 0, 0)
    assert got.buf == bytes(msg.get_msgbuf())


def test_types_with_arrays_or_text_cannot_be_read_as_values():
    codec, mav = MavlinkCodec(), mavlink.MAVLink(None, srcSystem=7, srcComponent=1)
    text = mavlink.MAVLink_statustext_message(6, b"hello")
    with pytest.raises(ValueError, match="char"):
        codec.decode(bytes(text.pack(mav)), frozenset(), frozenset({mavlink.MAVLINK_MSG_ID_STATUSTEXT}))


def test_rows_carry_the_fields_scaled_to_si():
    from mecflight.bridge.common import GlobalPosition, PositionVelocityNed, Telemetry

    tel = Telemetry()
    tel.update(mavlink.MAVLink_local_position_ned_message(1500, 1.0, 2.0, -3.0, 0.5, -0.5, 0.25), 7.0, 70.0)
    tel.update(mavlink.MAVLink_global_position_int_message(2500, 473977420, 85455940, 488000, 10000, 0, 0, 0, 0), 8.0,
               80.0)
    tel.update(mavlink.MAVLink_attitude_message(3500, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), 9.0, 90.0)
    assert tel.local == [PositionVelocityNed(7.0, 1.5, 1.0, 2.0, -3.0, 0.5, -0.5, 0.25)]
    assert tel.glob == [GlobalPosition(8.0, 2.5, 473977420 * 1e-7, 85455940 * 1e-7, 488.0, 10.0)]
    assert tel.clock == [(70.0, 1.5), (80.0, 2.5), (90.0, 3.5)] and tel.last_message_t == 9.0
