"""The link-fault proxy: parsing, loss, blackout, duplication, delay — on loopback."""

import asyncio
import random
import socket

import pytest

from mecflight.faults import FaultProxy, LinkFaults, parse_link_faults
from planner.errors import InputError

pytestmark = pytest.mark.timeout(60)


def test_parse_spec():
    f = parse_link_faults("loss=0.1,jitter_ms=30,blackout=20s+3s,blackout=50+1,seed=4")
    assert (f.loss, f.jitter_ms, f.seed) == (0.1, 30.0, 4)
    assert f.blackouts == ((20.0, 3.0), (50.0, 1.0))
    assert f.in_blackout(21.5) and not f.in_blackout(23.0)


@pytest.mark.parametrize("spec, key", [("loss=2", "loss"), ("wobble=1", "wobble"), ("blackout=3s", "blackout"),
                                       ("loss", "loss"), ("jitter_ms=abc", "jitter_ms")])
def test_bad_spec_is_a_clean_error(spec, key):
    with pytest.raises(InputError) as info:
        parse_link_faults(spec)
    assert str(info.value).startswith(f"--link-faults: {key}")


def test_fate_is_seeded_and_loss_rate_holds():
    f = LinkFaults(loss=0.2, duplicate=0.1, jitter_ms=5)
    a = [f.fate(random.Random(1), 0.0) for _ in range(1)]
    b = [f.fate(random.Random(1), 0.0) for _ in range(1)]
    assert a == b
    rng = random.Random(7)
    fates = [f.fate(rng, 0.0) for _ in range(20000)]
    assert abs(sum(not x for x in fates) / 20000 - 0.2) < 0.02
    assert abs(sum(len(x) == 2 for x in fates) / 20000 - 0.08) < 0.02
    assert all(0 <= d <= 0.005 for x in fates for d in x)


def _udp(port=0):
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", port))
    s.setblocking(False)
    return s


async def _run(faults, n=400, now=lambda: 0.0):
    bridge = _udp()
    vehicle = _udp()
    proxy_port = _udp().getsockname()[1]  # a free port for the proxy to take
    loop = asyncio.get_running_loop()
    got: list[int] = []
    last: dict = {}

    async def read():
        while True:
            data, last["addr"] = await loop.sock_recvfrom(bridge, 64)
            got.append(int.from_bytes(data, "little"))

    async with FaultProxy(("127.0.0.1", proxy_port), bridge.getsockname(), faults, now, down_faults=LinkFaults()) as proxy:
        reader = asyncio.ensure_future(read())
        for i in range(n):
            vehicle.sendto(i.to_bytes(4, "little"), ("127.0.0.1", proxy_port))
            if i % 20 == 19:
                await asyncio.sleep(0.002)  # a paced stream, as MAVLink is — not a burst that overflows buffers
        await asyncio.sleep(0.5)
        reader.cancel()
        # and back: bridge replies to the proxy, the proxy to the vehicle
        bridge.sendto(b"pong", last["addr"])
        back = await asyncio.wait_for(loop.sock_recvfrom(vehicle, 64), 2)
    bridge.close(); vehicle.close()
    return got, back[0], proxy.stats


def test_clean_link_forwards_both_ways_in_order():
    got, back, stats = asyncio.run(_run(LinkFaults()))
    assert got == list(range(400)) and back == b"pong"
    assert stats.dropped == {"up": 0, "down": 0}


def test_lossy_duplicating_link():
    got, _, stats = asyncio.run(_run(LinkFaults(loss=0.3, duplicate=0.2, seed=3)))
    assert 0.2 < stats.dropped["up"] / 400 < 0.4
    assert stats.duplicated["up"] > 0 and len(got) == stats.forwarded["up"] + stats.duplicated["up"]


def test_blackout_drops_everything_in_the_window():
    async def go():
        bridge, vehicle = _udp(), _udp()
        port = _udp().getsockname()[1]
        async with FaultProxy(("127.0.0.1", port), bridge.getsockname(), LinkFaults(blackouts=((0.0, 10.0),)),
                              lambda: 5.0, down_faults=LinkFaults()) as proxy:
            for i in range(50):
                vehicle.sendto(b"x", ("127.0.0.1", port))
            await asyncio.sleep(0.2)
        bridge.close(); vehicle.close()
        return proxy.stats
    stats = asyncio.run(go())
    assert stats.dropped["up"] == 50 and stats.forwarded["up"] == 0


def test_jitter_delays_and_reorders():
    got, _, stats = asyncio.run(_run(LinkFaults(jitter_ms=40, seed=1), n=200))
    assert sorted(got) == list(range(200)) and got != list(range(200))


def test_refuses_non_loopback():
    with pytest.raises(ValueError):
        FaultProxy(("0.0.0.0", 1), ("127.0.0.1", 2), LinkFaults(), lambda: 0.0)
