"""Virtual time: the jumping loop, the in-process network, the clocks on it, and what --speedup max refuses."""

from __future__ import annotations

import asyncio
import subprocess
import sys
import time

import pytest

from mecflight.bridge.clock import MissionClock
from mecflight.bridge.codec import MavlinkCodec, mavlink
from mecflight.bridge.virtual import (EPHEMERAL_FIRST_PORT, LoopTimer, VirtualMissionClock, VirtualNetwork,
                                      VirtualTimeLoop, virtual_loop)
from mecflight.faults import FaultProxy, LinkFaults
from mecflight.flying import PROXY_PORT_SHIFT
from sitl.wire import ports_of
from sitl.clock import LoopClock


def _run(coro):
    with asyncio.Runner(loop_factory=virtual_loop) as runner:
        return runner.run(coro)


class _Sink(asyncio.DatagramProtocol):
    def __init__(self) -> None:
        self.got: list[tuple[bytes, tuple, float]] = []

    def datagram_received(self, data, addr) -> None:
        self.got.append((data, addr, asyncio.get_running_loop().time()))


def test_sleep_jumps_virtual_time_without_waiting():
    async def main():
        loop = asyncio.get_running_loop()
        t0 = time.perf_counter()
        await asyncio.sleep(3600.0)
        return loop.time(), time.perf_counter() - t0

    virtual_s, wall_s = _run(main())
    assert virtual_s == 3600.0
    assert wall_s < 1.0  # an hour of mission time is one jump


def test_timers_fire_in_time_order_and_wait_for_times_out_on_virtual_time():
    async def main():
        loop = asyncio.get_running_loop()
        fired: list[tuple[str, float]] = []
        for name, delay in (("c", 3.0), ("a", 1.0), ("b", 2.0), ("a2", 1.0)):
            loop.call_later(delay, lambda n=name: fired.append((n, loop.time())))
        with pytest.raises(asyncio.TimeoutError):
            await asyncio.wait_for(loop.create_future(), 5.0)
        return fired, loop.time()

    fired, now = _run(main())
    assert fired == [("a", 1.0), ("a2", 1.0), ("b", 2.0), ("c", 3.0)]
    assert now == pytest.approx(5.0, abs=1e-9)


def test_time_stands_still_while_frames_are_in_transit():
    """A ping-pong of 200 datagrams between two endpoints runs at one instant; a sleeper wakes after it."""

    async def main():
        loop = asyncio.get_running_loop()
        net = VirtualNetwork()
        log: list[tuple[str, float, int]] = []

        class Echo(asyncio.DatagramProtocol):
            def connection_made(self, transport) -> None:
                self.tr = transport

            def datagram_received(self, data, addr) -> None:
                n = int(data)
                log.append(("rx", loop.time(), net.in_transit))
                if n < 200:
                    self.tr.sendto(str(n + 1).encode(), addr)

        a, _ = await net.create_datagram_endpoint(Echo, local_addr=("127.0.0.1", 1000))
        await net.create_datagram_endpoint(Echo, local_addr=("127.0.0.1", 2000))
        sleeper = asyncio.ensure_future(asyncio.sleep(0.001))
        a.sendto(b"0", ("127.0.0.1", 2000))
        assert net.in_transit == 1
        await sleeper
        return log, loop.time(), net

    log, woke, net = _run(main())
    assert len(log) == 201 and all(t == 0.0 for _, t, _n in log)  # every hop before the 1 ms timer
    assert all(n == 0 for _, _t, n in log)  # delivered one at a time: nothing else was in flight
    assert woke == pytest.approx(0.001)
    assert net.stats.sent == net.stats.delivered == 201 and net.in_transit == 0


def test_network_addresses_ephemeral_ports_and_drops():
    async def main():
        net = VirtualNetwork()
        sink_tr, sink = await net.create_datagram_endpoint(_Sink, local_addr=("0.0.0.0", 14540))
        tr1, _ = await net.create_datagram_endpoint(asyncio.DatagramProtocol, local_addr=("127.0.0.1", 0))
        tr2, _ = await net.create_datagram_endpoint(asyncio.DatagramProtocol, local_addr=("127.0.0.1", 0),
                                                    remote_addr=("127.0.0.1", 14540))
        with pytest.raises(OSError, match="in use"):
            await net.create_datagram_endpoint(asyncio.DatagramProtocol, local_addr=("127.0.0.1", 14540))
        tr1.sendto(b"one", ("127.0.0.1", 14540))  # a wildcard bind receives for any host
        tr2.sendto(b"two")  # connected: to its remote
        tr1.sendto(b"nobody", ("127.0.0.1", 9))
        await asyncio.sleep(0)
        sink_tr.close()
        tr1.sendto(b"late", ("127.0.0.1", 14540))
        await asyncio.sleep(0)
        return sink.got, tr1.get_extra_info("sockname"), tr2.get_extra_info("sockname"), net.stats

    got, name1, name2, stats = _run(main())
    first = EPHEMERAL_FIRST_PORT
    assert name1 == ("127.0.0.1", first) and name2 == ("127.0.0.1", first + 1)  # deterministic ephemeral ports
    assert [(d, a) for d, a, _t in got] == [(b"one", name1), (b"two", name2)]
    assert stats.as_dict() == {"sent": 4, "delivered": 2, "no_endpoint": 2, "unheard_frames": 0}


@pytest.mark.parametrize("port_offset", [0, 25440, 40000])
def test_fault_proxies_of_consecutive_uavs_bind_at_any_offset(port_offset):
    """Each UAV's proxy listens on a fixed port (the vehicle's API peer, one per instance) and sends from a port
    the network picks: that pick never takes the next UAV's fixed port. At offset 25440 the proxies listen from
    40000 on, where the ephemeral ports used to start (``mecflight fly --link-faults`` then failed: "virtual
    address 127.0.0.1:40001 already in use")."""
    async def main():
        net = VirtualNetwork()
        shifted = port_offset + PROXY_PORT_SHIFT
        proxies = [FaultProxy(("127.0.0.1", ports_of(i, shifted)["api_remote"]),
                              ("127.0.0.1", ports_of(i, port_offset)["api_remote"]), LinkFaults(), lambda: 0.0,
                              create_endpoint=net.create_datagram_endpoint) for i in range(4)]
        for proxy in proxies:
            await proxy.start()
        names = [p._up_tr.get_extra_info("sockname") for p in proxies]  # noqa: SLF001
        for proxy in proxies:
            await proxy.stop()
        return names

    assert [port for _host, port in _run(main())] == [EPHEMERAL_FIRST_PORT + k for k in range(4)]


def test_a_sender_sees_every_bind_and_unbind_at_the_address_it_sends_to():
    """A transport resolves an address once and keeps it until an endpoint binds or unbinds anywhere: a listener
    that appears, is replaced or goes away is seen by the next datagram (and by ``reaches``), and the sender's
    wildcard address reaches the receiver as 127.0.0.1."""

    async def main():
        net = VirtualNetwork()
        tx, _ = await net.create_datagram_endpoint(asyncio.DatagramProtocol, local_addr=("0.0.0.0", 5000))
        dst = ("127.0.0.1", 6000)
        tx.sendto(b"0", dst)  # nobody yet (and that answer is cached)
        heard = [tx.reaches(dst, frames=3)]
        first_tr, first = await net.create_datagram_endpoint(_Sink, local_addr=dst)
        heard.append(tx.reaches(dst))
        tx.sendto(b"1", dst)
        tx.sendto(bytearray(b"2"), ["127.0.0.1", 6000])  # an unhashable address, a bytearray: as a socket takes them
        await asyncio.sleep(0)
        first_tr.close()
        tx.sendto(b"3", dst)  # gone
        await asyncio.sleep(0)
        second_tr, second = await net.create_datagram_endpoint(_Sink, local_addr=("0.0.0.0", 6000))
        tx.sendto(b"4", dst)  # its replacement, on the wildcard host
        await asyncio.sleep(0)
        return heard, first.got, second.got, net.stats

    heard, first, second, stats = _run(main())
    assert heard == [False, True]
    assert [(d, a) for d, a, _t in first] == [(b"1", ("127.0.0.1", 5000)), (b"2", ("127.0.0.1", 5000))]
    assert type(first[1][0]) is bytes and [d for d, _a, _t in second] == [b"4"]
    assert stats.as_dict() == {"sent": 5, "delivered": 3, "no_endpoint": 2, "unheard_frames": 3}


def test_executor_work_holds_virtual_time():
    """Time does not jump past a thread that is still working: its result arrives at the same virtual instant."""

    async def main():
        loop = asyncio.get_running_loop()
        sleeper = asyncio.ensure_future(asyncio.sleep(10.0))
        await asyncio.sleep(0)
        await loop.run_in_executor(None, time.sleep, 0.05)
        at_result = loop.time()
        await sleeper
        return at_result, loop.time(), loop.executor_jobs

    at_result, after, jobs = _run(main())
    assert at_result == 0.0 and after == 10.0 and jobs == 0


def test_clocks_on_the_loop():
    async def main():
        loop = asyncio.get_running_loop()
        await asyncio.sleep(5.0)
        mission = VirtualMissionClock(unix_epoch_s=1_700_000_000.0)
        sim = LoopClock()
        assert sim.now() == 0.0  # before start
        sim.start()
        timer = LoopTimer()
        before = timer()
        timer.bind(loop)
        await mission.sleep_until(2.5)
        await sim.sleep(1.0)
        return mission, sim, before, timer()

    mission, sim, before, timed = _run(main())
    assert mission.kind == "virtual" and MissionClock.kind == "wall" and mission.speedup == 1.0
    assert mission.now() == pytest.approx(3.5) and sim.now() == pytest.approx(3.5)
    assert mission.wall_now() == pytest.approx(8.5)  # loop seconds: jitter figures are mission time
    assert mission.unix_us(2.0) == 1_700_000_002_000_000
    assert before == 0.0 and timed == pytest.approx(8.5)


def test_the_bridge_link_runs_on_the_virtual_network():
    """udpin answers whoever sent the last valid frame, as on UDP; frames are real MAVLink 2 bytes."""

    async def main():
        net = VirtualNetwork()
        received: list = []
        pipe = await net.connection_factory()("udpin://127.0.0.1:14540", lambda data: received.append(data) or True)
        tr, sink = await net.create_datagram_endpoint(_Sink, local_addr=("127.0.0.1", 14580))
        vehicle = MavlinkCodec(sysid=1, compid=1)
        tr.sendto(vehicle.encode(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)), ("127.0.0.1", 14540))
        await asyncio.sleep(0)
        pipe.send(b"reply")
        await asyncio.sleep(0)
        return received, sink.got

    received, back = _run(main())
    [frame] = received
    assert frame[0] == 0xFD and MavlinkCodec().decode(frame)[0].get_type() == "HEARTBEAT"
    assert [(d, a) for d, a, _t in back] == [(b"reply", ("127.0.0.1", 14540))]


def test_virtual_loop_is_a_selector_loop():
    loop = virtual_loop()
    try:
        assert isinstance(loop, VirtualTimeLoop) and isinstance(loop, asyncio.SelectorEventLoop)
        assert loop.time() == 0.0
    finally:
        loop.close()


@pytest.mark.parametrize("extra, says", [
    (["--backend", "mavsdk"], "--backend pymavlink"),
    (["--connect", "udpin://127.0.0.1:14540", "udpin://127.0.0.1:14541"], "built-in SITL"),
    (["--edge-executor", "dask://127.0.0.1:8786"], "--edge-executor emulated"),
])
def test_speedup_max_refuses_wall_clock_parties(tmp_path, extra, says):
    proc = subprocess.run([sys.executable, "-m", "mecflight", "fly", "--speedup", "max", "--out", str(tmp_path), *extra],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("--speedup: max: ") and says in lines[0], proc.stderr
    assert not (tmp_path / "report.json").exists()


def test_speedup_must_be_a_number_or_max(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "mecflight", "fly", "--speedup", "fast", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "expected a number or max, got 'fast'" in proc.stderr
    assert "Traceback" not in proc.stderr
