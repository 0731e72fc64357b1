"""MAVLink connection URLs and the UDP datagram pipes behind them, on asyncio.

``udp_factory`` is the real connection factory; tests pass a fake one with the
same signature, and ``--speedup max`` one on the in-process network
(:func:`udp_factory_on`). URLs:

``udpin://HOST:PORT``  listen on HOST:PORT and answer whoever last sent a
                       valid frame (the PX4 SITL convention: the vehicle sends
                       to 14540 + i); garbage, and with signing an unsigned or
                       forged frame, never redirects the link;
``udpout://HOST:PORT`` send to HOST:PORT from an ephemeral port.

mavutil's ``udpin:HOST:PORT`` / ``udpout:HOST:PORT`` and MAVSDK's
``udp://HOST:PORT`` (= udpin) spellings are accepted too.
"""

from __future__ import annotations

import asyncio
import ipaddress
from typing import Any, Callable

from planner.errors import InputError

from mecflight.bridge.common import ConnectionFactory, Datagrams

__all__ = ["parse_url", "udp_factory", "udp_factory_on"]


def parse_url(url: str) -> tuple[str, str, int]:
    """``(mode, host, port)`` with mode ``"in"`` or ``"out"``; :class:`InputError` otherwise."""
    raw = url.strip()
    for prefix, mode in (("udpin://", "in"), ("udpout://", "out"), ("udp://", "in"), ("udpin:", "in"), ("udpout:", "out"),
                         ("udp:", "in")):
        if raw.startswith(prefix):
            rest = raw[len(prefix):]
            break
    else:
        raise InputError("connect", url, "unsupported URL; use udpin://HOST:PORT or udpout://HOST:PORT")
    host, sep, port_s = rest.rpartition(":")
    if not sep or not port_s.isdigit() or not 0 < int(port_s) < 65536:
        raise InputError("connect", url, "expected HOST:PORT with a port in 1..65535")
    host = host or ("0.0.0.0" if mode == "in" else "127.0.0.1")
    if all(part.isdigit() for part in host.split(".")):  # dotted numbers are an address, never a name to resolve
        try:
            ipaddress.IPv4Address(host)
        except ValueError:
            raise InputError("connect", url, f"{host} is not an IPv4 address") from None
    if mode == "out" and host == "0.0.0.0":
        raise InputError("connect", url, "udpout needs a destination host, not 0.0.0.0")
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
        accepted = self.on_datagram(data)
        if not self.fixed_peer and accepted is not False:
            self.peer = addr  # udpin: answer the latest sender of a valid frame (garbage cannot steal the link)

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
    return await _open_pipe(asyncio.get_running_loop().create_datagram_endpoint, url, on_datagram)


def udp_factory_on(create_endpoint: Callable[..., Any]) -> ConnectionFactory:
    """A :data:`ConnectionFactory` like :func:`udp_factory` on another datagram layer: ``create_endpoint`` has
    the signature of ``loop.create_datagram_endpoint`` (e.g. :class:`~mecflight.bridge.virtual.VirtualNetwork`)."""

    async def factory(url: str, on_datagram: Callable[[bytes], None]) -> Datagrams:
        return await _open_pipe(create_endpoint, url, on_datagram)

    return factory


async def _open_pipe(create_endpoint: Callable[..., Any], url: str, on_datagram: Callable[[bytes], None]) -> Datagrams:
    mode, host, port = parse_url(url)
    try:
        if mode == "in":
            _, proto = await create_endpoint(lambda: _UdpPipe(on_datagram, None), local_addr=(host, port))
        else:
            _, proto = await create_endpoint(lambda: _UdpPipe(on_datagram, (host, port)),
                                             local_addr=("127.0.0.1" if host.startswith("127.") else "0.0.0.0", 0))
    except OSError as exc:
        raise InputError("connect", url, f"cannot open: {exc.strerror or exc}") from None
    return proto
