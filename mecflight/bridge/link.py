"""MAVLink over UDP on asyncio: pymavlink's codec, a datagram pipe, waiters, the tlog.

``udp_factory`` is the real connection factory (STYLE §7); tests pass a fake
one with the same signature. URLs:

``udpin://HOST:PORT``  listen on HOST:PORT and answer whoever sends (the PX4
                       SITL convention: the vehicle sends to 14540 + i);
``udpout://HOST:PORT`` send to HOST:PORT from an ephemeral port.

mavutil's ``udpin:HOST:PORT`` / ``udpout:HOST:PORT`` and MAVSDK's
``udp://HOST:PORT`` (= udpin) spellings are accepted too.
"""

from __future__ import annotations

import asyncio
import math
from typing import Any, Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from planner.errors import InputError

from mecflight.bridge.common import ConnectionFactory, Datagrams, FlightError
from mecflight.bridge.tlog import TlogWriter

__all__ = ["MavlinkCodec", "MavlinkLink", "mavlink", "parse_url", "udp_factory"]

GCS_SYSID, GCS_COMPID = 255, 190


def parse_url(url: str) -> tuple[str, str, int]:
    """``(mode, host, port)`` with mode ``"in"`` or ``"out"``; :class:`InputError` otherwise."""
    raw = url.strip()
    for prefix, mode in (("udpin://", "in"), ("udpout://", "out"), ("udp://", "in"), ("udpin:", "in"), ("udpout:", "out"),
                         ("udp:", "in")):
        if raw.startswith(prefix):
            rest = raw[len(prefix):]
            break
    else:
        raise InputError("--connect", url, "unsupported URL; use udpin://HOST:PORT or udpout://HOST:PORT")
    host, sep, port_s = rest.rpartition(":")
    if not sep or not port_s.isdigit() or not 0 < int(port_s) < 65536:
        raise InputError("--connect", url, "expected HOST:PORT with a port in 1..65535")
    host = host or ("0.0.0.0" if mode == "in" else "127.0.0.1")
    if mode == "out" and host == "0.0.0.0":
        raise InputError("--connect", url, "udpout needs a destination host, not 0.0.0.0")
    return mode, host, int(port_s)


class _UdpPipe(asyncio.DatagramProtocol):
    def __init__(self, on_datagram: Callable[[bytes], None], peer: tuple[str, int] | None) -> None:
        self.on_datagram = on_datagram
        self.peer = peer
        self.transport: asyncio.DatagramTransport | None = None
        self.fixed_peer = peer is not None

    def connection_made(self, transport) -> None:  # type: ignore[override]
        self.transport = transport

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        if not self.fixed_peer:
            self.peer = addr  # udpin: answer the latest sender
        self.on_datagram(data)

    def error_received(self, exc: Exception) -> None:  # e.g. ICMP port unreachable on loopback: keep going
        pass

    def send(self, data: bytes) -> None:
        if self.transport is not None and self.peer is not None and not self.transport.is_closing():
            self.transport.sendto(data, self.peer)

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()


async def udp_factory(url: str, on_datagram: Callable[[bytes], None]) -> Datagrams:
    """Open a UDP pipe for ``url``."""
    mode, host, port = parse_url(url)
    loop = asyncio.get_running_loop()
    try:
        if mode == "in":
            _, proto = await loop.create_datagram_endpoint(lambda: _UdpPipe(on_datagram, None), local_addr=(host, port))
        else:
            _, proto = await loop.create_datagram_endpoint(lambda: _UdpPipe(on_datagram, (host, port)),
                                                           local_addr=("127.0.0.1" if host.startswith("127.") else "0.0.0.0", 0))
    except OSError as exc:
        raise InputError("--connect", url, f"cannot open: {exc.strerror or exc}") from None
    return proto


class MavlinkCodec:
    """pymavlink's MAVLink 2 encoder/decoder without its file IO."""

    def __init__(self, sysid: int = GCS_SYSID, compid: int = GCS_COMPID) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True

    def decode(self, data: bytes) -> list[Any]:
        msgs = self.mav.parse_buffer(data) or []
        return [m for m in msgs if m.get_type() != "BAD_DATA"]

    def encode(self, msg: Any) -> bytes:
        buf = bytes(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256
        return buf


class MavlinkLink:
    """One vehicle's MAVLink link: decode, record, dispatch to waiters, encode, log.

    ``on_message(msg, t_mission, wall_s)`` sees every decoded message first;
    then pending waiters whose predicate accepts it are resolved.
    """

    def __init__(self, name: str, url: str, factory: ConnectionFactory, clock, tlog: TlogWriter | None,
                 on_message: Callable[[Any, float, float], None] | None = None) -> None:
        self.name = name
        self.url = url
        self.factory = factory
        self.clock = clock
        self.tlog = tlog
        self.codec = MavlinkCodec()
        self.on_message = on_message
        self.pipe: Datagrams | None = None
        self._waiters: list[tuple[Callable[[Any], bool], asyncio.Future]] = []
        self.rx = self.tx = 0

    @property
    def mav(self):
        return self.codec.mav

    async def open(self) -> None:
        self.pipe = await self.factory(self.url, self._on_datagram)

    def close(self) -> None:
        if self.pipe is not None:
            self.pipe.close()
            self.pipe = None
        for _, fut in self._waiters:
            if not fut.done():
                fut.cancel()
        self._waiters.clear()

    def _on_datagram(self, data: bytes) -> None:
        t, wall = self.clock.now(), self.clock.wall_now()
        for msg in self.codec.decode(data):
            self.rx += 1
            if self.tlog is not None:
                self.tlog.write(self.clock.unix_us(t), bytes(msg.get_msgbuf()))
            if self.on_message is not None:
                self.on_message(msg, t, wall)
            if self._waiters:
                keep = []
                for pred, fut in self._waiters:
                    if fut.done():
                        continue
                    try:
                        hit = pred(msg)
                    except AttributeError:
                        hit = False
                    if hit:
                        fut.set_result(msg)
                    else:
                        keep.append((pred, fut))
                self._waiters = keep

    def send(self, msg: Any) -> None:
        buf = self.codec.encode(msg)
        self.tx += 1
        if self.tlog is not None:
            self.tlog.write(self.clock.unix_us(), buf)
        if self.pipe is not None:
            self.pipe.send(buf)

    def waiter(self, pred: Callable[[Any], bool]) -> asyncio.Future:
        """A future resolved with the next message ``pred`` accepts (register before sending the request)."""
        fut = asyncio.get_running_loop().create_future()
        self._waiters.append((pred, fut))
        return fut

    async def wait(self, fut: asyncio.Future, timeout_s: float, step: str, what: str) -> Any:
        """Await a waiter for at most ``timeout_s`` mission seconds."""
        try:
            return await asyncio.wait_for(fut, self.clock.wall_s(timeout_s) if math.isfinite(timeout_s) else None)
        except asyncio.TimeoutError:
            raise FlightError(self.name, step, f"no {what} within {timeout_s:g} s") from None

    async def wait_for(self, pred: Callable[[Any], bool], timeout_s: float, step: str, what: str) -> Any:
        return await self.wait(self.waiter(pred), timeout_s, step, what)
