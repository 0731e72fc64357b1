"""The bridge's fast receive path gives what the general one gives: the same frames, calls, records and stamps."""

from __future__ import annotations

import random

from mecflight.bridge.clock import MissionClock
from mecflight.bridge.codec import mavlink
from mecflight.bridge.link import MavlinkLink
from mecflight.bridge.pymavlink_backend import READ_IDS
from mecflight.bridge.tlog import TlogWriter


class _Clock(MissionClock):
    def __init__(self) -> None:
        self.t = 0.0
        super().__init__(1.0, timer=lambda: self.t)


def _datagrams(rng: random.Random) -> list[bytes]:
    """Datagrams of 1-6 frames as a vehicle sends them (from two senders), MAVLink 1 and signed ones among them (those
    take the general path on either link)."""
    mavs = [mavlink.MAVLink(None, srcSystem=s, srcComponent=1) for s in (1, 2)]
    signed = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    signed.signing.secret_key, signed.signing.sign_outgoing, signed.signing.timestamp = bytes(32), True, 1
    v1 = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    v1.WIRE_PROTOCOL_VERSION = "1.0"
    makers = [
        lambda: mavlink.MAVLink_local_position_ned_message(rng.randrange(10**6), *(rng.uniform(-50, 50) for _ in range(6))),
        lambda: mavlink.MAVLink_global_position_int_message(1, 473977420, 85455940, 500000, 20000, 0, 0, 0, 0),
        lambda: mavlink.MAVLink_attitude_message(rng.randrange(10**6), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        lambda: mavlink.MAVLink_heartbeat_message(2, 12, 129, 6 << 16, 4, 3),
        lambda: mavlink.MAVLink_sys_status_message(1, 1, 1, 200, 12000, 100, 80, 0, 0, 0, 0, 0, 0),
        lambda: mavlink.MAVLink_extended_sys_state_message(0, 2),
        lambda: mavlink.MAVLink_statustext_message(6, b"ready"),
    ]
    out = []
    for _ in range(400):
        mav = rng.choice(mavs)
        out.append(b"".join(bytes(rng.choice(makers)().pack(mav)) for _ in range(rng.randrange(1, 7))))
    out.append(bytes(makers[0]().pack(signed)))
    out.append(bytes(makers[0]().pack(v1)) + bytes(makers[4]().pack(mavs[0])))
    return out


def _recorder(tmp_path, name: str, clock: _Clock):
    calls: list = []
    tlog = TlogWriter(tmp_path / f"{name}.tlog")
    link = MavlinkLink("uav0", "fake:0", None, clock, tlog, reads=READ_IDS,
                       on_message=lambda m, t, w: calls.append(("msg", bytes(m.get_msgbuf()), vars(m).keys(), t, w)),
                       on_heard=lambda sysid, t: calls.append(("heard", sysid, t)),
                       readers={mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: lambda v, s, t, w: calls.append(("local", v, s, t, w)),
                                mavlink.MAVLINK_MSG_ID_ATTITUDE: lambda v, s, t, w: calls.append(("att", v, s, t, w))})
    return link, tlog, calls


def test_clean_datagrams_make_the_same_calls_and_records_as_the_general_path(tmp_path):
    """One link takes the fast path (_on_clean where it applies), the other the codec's decode for every datagram
    (_on_any): the same callbacks with the same arguments in the same order, the same rx count and tlog bytes."""
    rng = random.Random(9)
    clock = _Clock()  # one clock for both: the same Unix epoch in both tlogs
    fast, fast_tlog, fast_calls = _recorder(tmp_path, "fast", clock)
    slow, slow_tlog, slow_calls = _recorder(tmp_path, "slow", clock)
    datagrams = _datagrams(rng)
    for data in datagrams[::20]:  # and some a bit off: the robust path for both
        flipped = bytearray(data)
        flipped[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
        datagrams.append(bytes(flipped))
    for k, data in enumerate(datagrams):
        clock.t = 0.01 * (k // 3)  # a few datagrams per instant, as a fleet's batch
        assert fast._on_datagram(data) == slow._on_any(data)  # noqa: SLF001
    fast_tlog.close()
    slow_tlog.close()
    assert fast_calls == slow_calls and len(fast_calls) > 1000
    assert fast.rx == slow.rx
    assert (tmp_path / "fast.tlog").read_bytes() == (tmp_path / "slow.tlog").read_bytes()


def test_unix_stamps_are_the_same_remembered_or_not():
    clock = _Clock()
    for t in (0.0, 0.0, 1.25, 1.25, 0.1 + 0.2, 3.0, 1.25, 1e6 + 0.000_000_5):
        assert clock.unix_us(t) == clock._unix_epoch_us + int(round(t * 1e6))  # noqa: SLF001
    clock.t = 2.0
    assert clock.unix_us() == clock._unix_epoch_us + 2_000_000  # noqa: SLF001
