"""The links' stream schedules (``sitl.streams.StreamTable``): the same due messages, in the same order, as one
loop over each link's streams, for a fleet's table and a lone link's; SET_MESSAGE_INTERVAL's semantics."""

from __future__ import annotations

import asyncio
import math
import random

from sitl import Fleet, VehicleConfig
from sitl.codec import mavlink as M
from sitl.link import Link
from sitl.streams import API_RATES_HZ, GCS_RATES_HZ, STREAMABLE, StreamTable
from sitl.vehicle import Vehicle


def _reference_due(streams: list[dict[int, list[float]]], t_s: float) -> list[tuple[int, int]]:
    """The per-link loop the table replaced: every stream with next ≤ t is due, then one interval on (or an
    interval after t when it fell behind)."""
    out = []
    for row, link in enumerate(streams):
        for msgid in STREAMABLE:
            s = link.get(msgid)
            if s is not None and s[1] <= t_s:
                out.append((row, msgid))
                s[1] += s[0]
                if s[1] <= t_s:
                    s[1] = t_s + s[0]
    return out


def test_table_matches_the_per_link_loop_over_random_rates_and_stalls():
    rng = random.Random(5)
    n = 7
    table = StreamTable(n)
    ref: list[dict[int, list[float]]] = [{} for _ in range(n)]
    for row in range(n):
        for column, msgid in enumerate(STREAMABLE):
            if rng.random() < 0.6:
                interval, start = 1.0 / rng.choice([0.5, 1, 4, 5, 15, 20, 30, 50, 200]), rng.uniform(0, 0.2)
                table.set(row, column, interval, start)
                ref[row][msgid] = [interval, start]
    t, checked = 0.0, 0
    for step in range(3000):
        t += 0.02 if step % 97 else 0.7  # now and then a stall: late streams restart one interval after now
        rows, columns = table.due(t)
        got = [(r, STREAMABLE[c]) for r, c in zip(rows, columns)]
        assert got == _reference_due(ref, t)
        checked += len(got)
    assert checked > 10_000


def test_an_empty_table_has_nothing_due():
    """A fleet stepped before it started has no links yet."""
    assert StreamTable(0).due(1.0) == ([], [])


def _link(rates=API_RATES_HZ, now=lambda: 3.0) -> Link:
    v = Vehicle(VehicleConfig(instance=0), now)
    return Link(v, "api", ("127.0.0.1", 0), ("127.0.0.1", 1), rates, None, 0)


def test_set_interval_stops_restores_and_sets_a_stream():
    link = _link(GCS_RATES_HZ)
    att = M.MAVLINK_MSG_ID_ATTITUDE
    assert link.interval_us(att) == round(1e6 / GCS_RATES_HZ[att])
    link.set_interval(att, 250_000)
    assert link.interval_us(att) == 250_000 and link.streams[att] == 0.25
    link.set_interval(att, 10)  # at most 1 kHz
    assert link.interval_us(att) == 1000
    link.set_interval(att, -1)
    assert link.interval_us(att) == -1 and att not in link.streams
    link.set_interval(att, 0)  # the default rate again
    assert link.interval_us(att) == round(1e6 / GCS_RATES_HZ[att])
    quat = M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION  # no default: 0 leaves it off
    link.set_interval(quat, 0)
    assert link.interval_us(quat) == -1
    link.set_interval(quat, 100_000)  # started now (t = 3 s): due at once, then every 0.1 s
    rows, columns = link.table.due(3.0)
    assert quat in [STREAMABLE[c] for c in columns]
    assert link.interval_us(12345) == -1


def test_a_fleet_takes_over_each_link_schedule_and_sends_the_default_rates():
    """Per vehicle and sim second, each link sends its default rates (from both links, in one fleet table)."""

    async def main():
        sent: list[tuple[int, int]] = []

        class Sink:
            def __init__(self, port):
                self.port = port

            def sendto(self, data, addr=None):
                i = 0
                while i < len(data):  # MAVLink 2 frames back to back: msgid at bytes 7..9
                    plen = data[i + 1]
                    sent.append((self.port, data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16))
                    i += 12 + plen

            def is_closing(self):
                return False

            def close(self):
                pass

        async def endpoint(factory, local_addr=None, **_kw):
            protocol, transport = factory(), Sink(local_addr[1])
            protocol.connection_made(transport)
            return transport, protocol

        class Clock:
            min_tick_s = 0.0

            def start(self):
                pass

            def now(self):
                return fleet.sim_time_s

            async def sleep(self, s):
                await asyncio.get_running_loop().create_future()

        fleet = Fleet([VehicleConfig(instance=i) for i in range(3)], clock=Clock(), create_endpoint=endpoint)
        await fleet.start()
        try:
            fleet.vehicles[1].api_link.set_interval(M.MAVLINK_MSG_ID_ATTITUDE, 100_000)  # 10 Hz on one link
            for _ in range(500):  # 10 s at 50 Hz
                fleet.step()
                fleet.flush()
        finally:
            await fleet.stop()
        return fleet, sent

    fleet, sent = asyncio.run(main())
    for v in fleet.vehicles:
        for link, rates in ((v.api_link, API_RATES_HZ), (v.gcs_link, GCS_RATES_HZ)):
            for msgid, hz in rates.items():
                want = 10.0 if (v is fleet.vehicles[1] and link is v.api_link and msgid == M.MAVLINK_MSG_ID_ATTITUDE) \
                    else hz
                got = sum(1 for port, m in sent if port == link.local[1] and m == msgid)
                assert abs(got - 10 * want) <= 1 + math.ceil(0.02 * 10 * want), (link.name, msgid, got, want)
