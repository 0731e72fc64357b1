"""Virtual time for a whole flight: one event loop, one clock, an in-process network.

``mecflight fly --speedup max`` runs the built-in SITL fleet, the bridge, the
dispatcher and the recorder in one asyncio loop whose clock is *virtual*:

* :class:`VirtualTimeLoop` — ``loop.time()`` starts at 0 and moves only when
  nothing can run: no ready callback (a datagram in transit is a ready
  callback, see below), no pending I/O or executor job. Then it jumps straight
  to the earliest timer, as trio's ``MockClock(autojump_threshold=0)`` does, and
  as PX4's lockstep SITL advances the simulator only when the autopilot has
  caught up. Every ``asyncio.sleep``, ``wait_for`` timeout and ``call_later``
  therefore runs on mission time, and a flight takes as long as its CPU work.
* :class:`VirtualNetwork` — datagram endpoints addressed like UDP sockets
  (``(host, port)``), delivered in send order, in batches: one ``loop.call_soon``
  carries every datagram sent before it runs (a SITL tick's 39 telemetry
  datagrams are one ready callback, not 39). Frames are
  the same encoded MAVLink 2 bytes a socket would carry; ``in_transit`` counts
  those sent and not yet delivered, and while it is non-zero the loop has a
  ready callback, so the clock cannot move past a frame in flight. Delivery
  order is the send order, so two runs with the same inputs are identical.
  Telemetry to an address nobody holds (every vehicle's GCS link streams to
  14550, where no ground station listens in a flight) is not even built: the
  network tells the SITL's links (``reaches``) and counts those frames in
  ``stats.unheard_frames`` instead of carrying datagrams to be dropped.
* :class:`VirtualMissionClock` — the bridge's mission clock on the loop's time
  (``speedup`` 1: one mission second per loop second); its "wall" readings,
  used for jitter figures, are loop time too, i.e. mission time.

Loopback UDP would also work (a datagram is in the receiver's socket buffer
when ``sendto`` returns), but the in-process transport makes "nothing in
transit" a counter rather than an assumption about the kernel, cannot drop a
datagram on a full socket buffer under load, needs no ports (so virtual
flights never collide with other processes) and skips two syscalls per
datagram. See docs/flying.md.
"""

from __future__ import annotations

import asyncio
import itertools
import selectors
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from mecflight.bridge.clock import MissionClock
from mecflight.bridge.common import ConnectionFactory
from sitl.wire import MAX_WIDE_INSTANCE, PortLayout

__all__ = ["EPHEMERAL_FIRST_PORT", "VIRTUAL_INSTANCES", "VIRTUAL_LAYOUT", "LoopTimer", "NetworkStats",
           "VirtualMissionClock", "VirtualNetwork", "VirtualTimeLoop", "virtual_loop"]

# Built-in SITL instances a virtual-time flight uses, in UAV order (UAV i is instance i, sysid i + 1), on the wide
# port layout: PX4's ports for 0-9, a block of 100 ports per instance from 10 on (PX4's layout collides at 10, where
# 14540+10 is the GCS port 14550, and at 40), up to sysid 254 (255 is the bridge's).
VIRTUAL_LAYOUT = PortLayout.WIDE
VIRTUAL_INSTANCES: tuple[int, ...] = tuple(range(MAX_WIDE_INSTANCE + 1))


class _JumpSelector(selectors.DefaultSelector):
    """A selector that, instead of sleeping until the next timer, moves its loop's clock there."""

    loop: "VirtualTimeLoop"
    POLL_EVERY = 64  # rounds with callbacks ready between two polls of the descriptors

    _rounds = 0

    def select(self, timeout: float | None = None):  # type: ignore[override]
        if timeout == 0:
            # Callbacks are ready. The descriptors (in a virtual flight only the loop's self-pipe: signals,
            # threads' wake-ups) are polled every POLL_EVERY rounds and before every jump, not on every round: a
            # flight's loop turns ~200 times per mission second, and a syscall each time was most of its cost.
            self._rounds += 1
            if self._rounds < self.POLL_EVERY:
                return []
        self._rounds = 0
        events = super().select(0)
        if events or timeout == 0:
            return events
        loop = self.loop
        if timeout is None or loop.executor_jobs:
            # No timer at all, or a thread is still working for us: wait for real (the thread's result, a
            # signal or a call_soon_threadsafe wakes us); virtual time stands still meanwhile.
            return super().select(None)
        loop.advance_to(loop._scheduled[0]._when)  # noqa: SLF001 - the head timer is live (_run_once drops cancelled)
        return []


class VirtualTimeLoop(asyncio.SelectorEventLoop):
    """An event loop on virtual time: ``time()`` jumps to the next timer when nothing else can run.

    ``jumps`` counts the jumps; ``executor_jobs`` the executor jobs in progress (time stands still while
    one runs, so a thread's work takes no mission time but is never skipped over).
    """

    def __init__(self) -> None:
        self._virtual_s = 0.0
        self.jumps = 0
        self.executor_jobs = 0
        selector = _JumpSelector()
        selector.loop = self
        super().__init__(selector)

    def time(self) -> float:
        return self._virtual_s

    def advance_to(self, t_s: float) -> None:
        if t_s > self._virtual_s:
            self._virtual_s = t_s
            self.jumps += 1

    def run_in_executor(self, executor, func, *args):  # type: ignore[override]
        fut = super().run_in_executor(executor, func, *args)
        self.executor_jobs += 1

        def done(_f) -> None:
            self.executor_jobs -= 1

        fut.add_done_callback(done)
        return fut


def virtual_loop() -> VirtualTimeLoop:
    """Loop factory for ``asyncio.Runner(loop_factory=virtual_loop)``."""
    return VirtualTimeLoop()


class VirtualMissionClock(MissionClock):
    """Mission seconds = the running loop's seconds since construction (virtual on a :class:`VirtualTimeLoop`).

    ``unix_epoch_s`` is the Unix time that mission time 0 maps to in tlogs (default: now, wall clock).
    """

    kind = "virtual"
    step_floor_wall_s = 0.0  # no wall time passes: a step's mission-second limit stays as it is

    def __init__(self, loop: asyncio.AbstractEventLoop | None = None, unix_epoch_s: float | None = None) -> None:
        self._loop = loop or asyncio.get_running_loop()
        super().__init__(1.0, timer=self._loop.time)
        if unix_epoch_s is not None:
            self._unix_epoch = float(unix_epoch_s)
            self._unix_epoch_us = int(self._unix_epoch * 1e6)
        self._wakes: dict[float, list[asyncio.Future]] = {}  # loop time -> the sleepers it wakes, in arrival order

    async def sleep_until(self, mission_s: float) -> None:
        if mission_s > self._timer() - self._epoch:
            await self._wake_at(mission_s + self._epoch)

    async def sleep(self, mission_s: float) -> None:
        if mission_s > 0:
            await self._wake_at(self._timer() + mission_s)

    def call_at(self, mission_s: float, callback: Callable[..., object], *args: Any) -> asyncio.TimerHandle:
        """A loop timer at mission time ``mission_s`` (:class:`~mecflight.bridge.stream.Metronome`'s)."""
        return self._loop.call_at(mission_s + self._epoch, callback, *args)

    def _wake_at(self, when: float) -> asyncio.Future:
        """A future done at loop time ``when``. Sleepers until the same time share one timer: a fleet's setpoint
        streams all wait for the same timeline sample, one timer (and heap entry) per sample instead of one per
        vehicle; each sleeper has a future of its own, so cancelling one leaves the others asleep."""
        loop = self._loop
        waiters = self._wakes.get(when)
        if waiters is None:
            waiters = self._wakes[when] = []
            loop.call_at(when, self._wake, when)
        fut = loop.create_future()
        waiters.append(fut)
        return fut

    def _wake(self, when: float) -> None:
        for fut in self._wakes.pop(when):
            if not fut.done():
                fut.set_result(None)


class LoopTimer:
    """``time()`` of the loop it is bound to (0 before): a clock for objects made before the loop exists."""

    def __init__(self) -> None:
        self._time: Callable[[], float] | None = None

    def bind(self, loop: asyncio.AbstractEventLoop) -> None:
        self._time = loop.time

    def __call__(self) -> float:
        return 0.0 if self._time is None else self._time()


@dataclass(slots=True)
class NetworkStats:
    """Datagrams the network carried: sent, delivered, and dropped for want of an endpoint at the address; and
    ``unheard_frames``, MAVLink frames a sender did not build because :meth:`_Transport.reaches` said nobody
    holds their address (they cost nothing; over UDP they would have been sent and dropped)."""

    sent: int = 0
    delivered: int = 0
    no_endpoint: int = 0
    unheard_frames: int = 0

    def as_dict(self) -> dict[str, int]:
        return {"sent": self.sent, "delivered": self.delivered, "no_endpoint": self.no_endpoint,
                "unheard_frames": self.unheard_frames}


class _Transport(asyncio.DatagramTransport):
    def __init__(self, net: "VirtualNetwork", local: tuple[str, int], protocol: asyncio.DatagramProtocol,
                 remote: tuple[str, int] | None) -> None:
        super().__init__()
        self._net, self._local, self._protocol, self._remote = net, local, protocol, remote
        self._receive = protocol.datagram_received  # bound once: the network calls it for every datagram
        self._closing = False
        self._src = ("127.0.0.1", local[1]) if local[0] == "0.0.0.0" else local  # what receivers see as the sender
        # The endpoint each address sent to resolved to, valid while the network's bindings are those of
        # generation _gen: a vehicle's link sends ~35 datagrams a mission second to one address, and resolving it
        # each time (two dict probes, the address normalised) was a tenth of the network's cost.
        self._peers: dict[Any, _Transport | None] = {}
        self._gen = -1

    def _peer(self, addr: Any) -> "_Transport | None":
        """The endpoint holding ``addr`` now (None: nobody), through the cache."""
        net = self._net
        if self._gen != net._gen:  # noqa: SLF001 - an endpoint bound or unbound since: resolve afresh
            self._peers.clear()
            self._gen = net._gen  # noqa: SLF001
        try:
            return self._peers[addr]
        except KeyError:
            target = self._peers[addr] = net._lookup((str(addr[0]), int(addr[1])))  # noqa: SLF001
            return target
        except TypeError:  # an unhashable address (a list): resolve, do not cache
            return net._lookup((str(addr[0]), int(addr[1])))  # noqa: SLF001

    def sendto(self, data, addr=None) -> None:  # type: ignore[override]
        if self._closing:
            return
        if addr is None:
            addr = self._remote
            if addr is None:
                raise OSError("sendto on an unconnected virtual endpoint needs an address")
        net = self._net
        try:  # _peer's cache hit, inline: a fleet's every datagram passes here
            target = self._peers[addr] if self._gen == net._gen else self._peer(addr)  # noqa: SLF001
        except (KeyError, TypeError):
            target = self._peer(addr)
        # queue for target (None: nobody holds the address; counted and dropped); the first of a batch schedules
        # the one ready callback that carries all sent before it runs
        stats = net.stats
        stats.sent += 1
        if target is None:
            stats.no_endpoint += 1
            return
        net.in_transit += 1
        queue = net._queue  # noqa: SLF001
        queue.append((target, data if type(data) is bytes else bytes(data), self._src))
        if len(queue) == 1:
            net.loop.call_soon(net._deliver)  # noqa: SLF001

    def reaches(self, addr: tuple[str, int], frames: int = 0) -> bool:
        """Whether an endpoint holds ``addr`` now; if not, ``frames`` are counted as not built (``unheard_frames``).

        A sender may ask before encoding what it would send there (the built-in SITL's links do, see
        :class:`sitl.link.Link`): what nobody would receive then costs nothing, as it changes nothing."""
        try:  # _peer's cache hit, inline: the SITL's links ask before every telemetry batch
            target = self._peers[addr] if self._gen == self._net._gen else self._peer(addr)  # noqa: SLF001
        except (KeyError, TypeError):
            target = self._peer(addr)
        if target is not None:
            return True
        self._net.stats.unheard_frames += frames
        return False

    def is_closing(self) -> bool:
        return self._closing

    def close(self) -> None:
        if not self._closing:
            self._closing = True
            self._net._unbind(self._local, self)  # noqa: SLF001
            self._net.loop.call_soon(self._protocol.connection_lost, None)

    abort = close

    def get_extra_info(self, name: str, default: Any = None) -> Any:
        if name == "sockname":
            return self._local
        if name == "peername":
            return self._remote
        return default

    def get_protocol(self):
        return self._protocol

    def set_protocol(self, protocol) -> None:
        self._protocol = protocol
        self._receive = protocol.datagram_received

    def get_write_buffer_size(self) -> int:
        return 0


EPHEMERAL_FIRST_PORT = 1 << 17
"""The first port a bind to port 0 gets: above every port a layout binds (the wide layout reaches some 85 000 at
254 UAVs and the largest offset), so an ephemeral port taken early never collides with a fixed one bound later
(from 40000, a fault proxy's outbound socket took the port the next UAV's proxy then had to listen on)."""


class VirtualNetwork:
    """In-process datagram endpoints on one loop; ``create_datagram_endpoint`` mirrors the loop's method.

    Addresses are ``(host, port)`` like UDP; an endpoint bound to ``0.0.0.0`` receives for any host; port 0
    allocates the next free port from :data:`EPHEMERAL_FIRST_PORT` (deterministically). A datagram to an
    address nobody holds is counted in ``stats.no_endpoint`` and dropped, as UDP would; a sender that asks
    first (``reaches``) does not build it at all.
    """

    def __init__(self, loop: asyncio.AbstractEventLoop | None = None) -> None:
        self.loop = loop or asyncio.get_running_loop()
        self.stats = NetworkStats()
        self.in_transit = 0
        self._queue: list[tuple[_Transport, bytes, tuple[str, int]]] = []  # sent, not yet delivered
        self._endpoints: dict[tuple[str, int], _Transport] = {}
        self._ephemeral = itertools.count(EPHEMERAL_FIRST_PORT)
        self._gen = 0  # bumped on every bind and unbind: the generation of the transports' peer caches

    async def create_datagram_endpoint(self, protocol_factory: Callable[[], asyncio.DatagramProtocol],
                                       local_addr: tuple[str, int] | None = None,
                                       remote_addr: tuple[str, int] | None = None, **_ignored):
        host, port = local_addr if local_addr is not None else ("127.0.0.1", 0)
        host, port = str(host), int(port)
        if port == 0:
            port = next(p for p in self._ephemeral if (host, p) not in self._endpoints)
        local = (host, port)
        if local in self._endpoints or ("0.0.0.0", port) in self._endpoints or (
                host == "0.0.0.0" and any(p == port for _h, p in self._endpoints)):
            raise OSError(98, f"virtual address {host}:{port} already in use")
        protocol = protocol_factory()
        transport = _Transport(self, local, protocol, remote_addr)
        self._endpoints[local] = transport
        self._gen += 1  # the transports' resolved peers are stale
        protocol.connection_made(transport)
        return transport, protocol

    def _unbind(self, local: tuple[str, int], transport: _Transport) -> None:
        if self._endpoints.get(local) is transport:
            del self._endpoints[local]
            self._gen += 1

    def _lookup(self, dst: tuple[str, int]) -> _Transport | None:
        endpoints = self._endpoints
        return endpoints.get(dst) or endpoints.get(("0.0.0.0", dst[1]))

    def _deliver(self) -> None:
        """Deliver the batch, in send order. What the receivers send meanwhile is the next batch, a callback
        of its own, so it arrives after the callbacks already ready, as a datagram would."""
        batch, self._queue = self._queue, []
        stats = self.stats
        for target, data, src in batch:
            self.in_transit -= 1
            if target._closing:  # noqa: SLF001
                stats.no_endpoint += 1
                continue
            stats.delivered += 1
            try:
                target._receive(data, src)  # noqa: SLF001
            except Exception as exc:  # noqa: BLE001 - as the loop treats a failing callback: report, go on
                self.loop.call_exception_handler({"message": "virtual datagram delivery failed", "exception": exc,
                                                  "protocol": target._protocol})  # noqa: SLF001

    def connection_factory(self) -> ConnectionFactory:
        """The bridge's :data:`ConnectionFactory` (``udpin://`` / ``udpout://`` URLs) on this network."""
        from mecflight.bridge.udp import udp_factory_on

        return udp_factory_on(self.create_datagram_endpoint)

