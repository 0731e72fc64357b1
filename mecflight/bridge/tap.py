"""A MAVLink relay between a vehicle and a local client (MAVSDK), decoding both directions.

The MAVSDK backend does not get at MAVSDK's raw traffic, so MAVSDK talks to
the vehicle through this tap: the vehicle side is opened with the injected
connection factory (so a fake vehicle works too), the client side is a
loopback UDP socket the client reaches with ``udpout://127.0.0.1:PORT``.
Datagrams are forwarded unchanged (signing and sequence numbers survive);
every message is decoded with pymavlink for the telemetry record and the
``.tlog``, exactly as the pymavlink backend records its own link.
"""

from __future__ import annotations

import asyncio
from typing import Any, Callable

from mecflight.bridge.common import ConnectionFactory, Datagrams
from mecflight.bridge.codec import MavlinkCodec
from mecflight.bridge.tlog import TlogWriter

__all__ = ["MavlinkTap"]


class _ClientSide(asyncio.DatagramProtocol):
    def __init__(self, on_datagram: Callable[[bytes, tuple], None]) -> None:
        self.on_datagram = on_datagram
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport) -> None:  # type: ignore[override]
        self.transport = transport

    def datagram_received(self, data: bytes, addr: tuple) -> None:
        self.on_datagram(data, addr)

    def error_received(self, exc: Exception) -> None:
        pass


class MavlinkTap:
    """``on_vehicle(msg, t, wall)`` for every message from the vehicle; ``on_client(msg, t, wall)`` for the client's."""

    def __init__(self, name: str, url: str, factory: ConnectionFactory, clock, tlog: TlogWriter | None,
                 on_vehicle: Callable[[Any, float, float], None], on_client: Callable[[Any, float, float], None]) -> None:
        self.name = name
        self.url = url
        self.factory = factory
        self.clock = clock
        self.tlog = tlog
        self.on_vehicle = on_vehicle
        self.on_client = on_client
        self._vehicle_codec = MavlinkCodec()
        self._client_codec = MavlinkCodec()
        self._vehicle: Datagrams | None = None
        self._client: _ClientSide | None = None
        self._client_addr: tuple | None = None
        self.client_port: int | None = None

    async def open(self) -> int:
        self._vehicle = await self.factory(self.url, self._from_vehicle)
        loop = asyncio.get_running_loop()
        transport, proto = await loop.create_datagram_endpoint(lambda: _ClientSide(self._from_client),
                                                               local_addr=("127.0.0.1", 0))
        self._client = proto
        self.client_port = transport.get_extra_info("sockname")[1]
        return self.client_port

    def close(self) -> None:
        if self._vehicle is not None:
            self._vehicle.close()
            self._vehicle = None
        if self._client is not None and self._client.transport is not None:
            self._client.transport.close()
            self._client = None

    def _record(self, codec: MavlinkCodec, data: bytes, sink: Callable[[Any, float, float], None]) -> None:
        t, wall = self.clock.now(), self.clock.wall_now()
        for msg in codec.decode(data):
            if self.tlog is not None:
                self.tlog.write(self.clock.unix_us(t), bytes(msg.get_msgbuf()))
            sink(msg, t, wall)

    def _from_vehicle(self, data: bytes) -> None:
        if self._client is not None and self._client.transport is not None and self._client_addr is not None:
            self._client.transport.sendto(data, self._client_addr)
        self._record(self._vehicle_codec, data, self.on_vehicle)

    def _from_client(self, data: bytes, addr: tuple) -> None:
        self._client_addr = addr
        if self._vehicle is not None:
            self._vehicle.send(data)
        self._record(self._client_codec, data, self.on_client)
