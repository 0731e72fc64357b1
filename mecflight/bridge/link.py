"""MAVLink over UDP on asyncio: pymavlink's codec, a datagram pipe, waiters, the tlog.

``udp_factory`` is the real connection factory (STYLE §7); tests pass a fake
one with the same signature. URLs:

``udpin://HOST:PORT``  listen on HOST:PORT and answer whoever last sent a
                       valid frame (the PX4 SITL convention: the vehicle sends
                       to 14540 + i); garbage, and with signing an unsigned or
                       forged frame, never redirects the link;
``udpout://HOST:PORT`` send to HOST:PORT from an ephemeral port.

mavutil's ``udpin:HOST:PORT`` / ``udpout:HOST:PORT`` and MAVSDK's
``udp://HOST:PORT`` (= udpin) spellings are accepted too.

MAVLink 2 signing (``signing_key``, 32 bytes): every outgoing frame is
signed (``sha256(key + frame)[:6]``, a 48-bit timestamp in 10 µs since
2015-01-01 that never goes backwards, our ``link_id``), and only signed
frames are accepted: unsigned frames of any type — HEARTBEAT included, since
an unsigned heartbeat could spoof the armed state or mode and keep a dead
link looking alive — forged signatures and replays are dropped and counted
in :class:`SigningDrops`. The signature is checked *before* a stream's
timestamp is advanced (pymavlink's own check does it the other way round, so
one forged frame with a future timestamp would lock out the real vehicle).
"""

from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from planner.errors import InputError
from sitl import wire
from sitl.wire import SIGNING_KEY_BYTES, SignatureCheck, Verdict, signing_timestamp

from mecflight.bridge.common import ConnectionFactory, Datagrams, FlightError
from mecflight.bridge.tlog import TlogWriter

__all__ = ["MavlinkCodec", "MavlinkLink", "SigningDrops", "mavlink", "parse_url", "read_signing_key",
           "signing_timestamp", "udp_factory", "udp_factory_on"]

GCS_SYSID, GCS_COMPID = 255, 190


def read_signing_key(path: str | Path) -> bytes:
    """A 32-byte MAVLink 2 signing key from a file of 64 hex characters (whitespace ignored).

    Raises :class:`InputError` ``F: signing key: what is wrong`` (:func:`sitl.wire.read_signing_key`).
    """
    try:
        return wire.read_signing_key(path)
    except wire.SigningKeyError as exc:
        raise InputError(str(path), "signing key", str(exc)) from None


@dataclass(slots=True)
class SigningDrops:
    """Frames a signing link refused, by reason; ``accepted`` counts the good signatures."""

    accepted: int = 0
    unsigned: int = 0
    bad_signature: int = 0
    replayed: int = 0  # timestamp not after the stream's last, or a new stream over a minute old

    def refused(self) -> int:
        return self.unsigned + self.bad_signature + self.replayed

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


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
        raise InputError("--connect", url, f"cannot open: {exc.strerror or exc}") from None
    return proto


class MavlinkCodec:
    """pymavlink's MAVLink 2 encoder/decoder without its file IO, optionally signing.

    With ``signing_key`` every encoded frame is signed and :meth:`decode`
    returns only frames with a good signature and a fresh timestamp; what it
    refuses is counted in ``signing_drops``. ``bad_data`` counts datagram
    parts pymavlink could not decode at all.
    """

    def __init__(self, sysid: int = GCS_SYSID, compid: int = GCS_COMPID, signing_key: bytes | None = None,
                 link_id: int = 0) -> None:
        if signing_key is not None and (not isinstance(signing_key, (bytes, bytearray)) or len(signing_key) != SIGNING_KEY_BYTES):
            raise ValueError(f"signing_key must be {SIGNING_KEY_BYTES} bytes")
        if not 0 <= link_id <= 255:
            raise ValueError("link_id must be in 0..255")
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        self.key = bytes(signing_key) if signing_key is not None else None
        self.signing_drops = SigningDrops()
        self.bad_data = 0
        self._check = SignatureCheck(self.key) if self.key is not None else None
        if self.key is not None:
            self._rx = mavlink.MAVLink(None)  # decodes without pymavlink's signature check; ours is in _verify
            self._rx.robust_parsing = True
            sign = self.mav.signing
            sign.secret_key, sign.link_id, sign.sign_outgoing = self.key, link_id, True
            sign.timestamp = signing_timestamp()
        else:
            self._rx = self.mav

    @property
    def signing(self) -> bool:
        return self.key is not None

    def decode(self, data: bytes) -> list[Any]:
        """The acceptable messages in one datagram (a frame never spans datagrams: leftovers are dropped)."""
        rx = self._rx
        try:
            msgs = rx.parse_buffer(data) or []
        except Exception:  # hostile input: robust parsing should not raise, but never let a datagram kill the link
            msgs = [None]
        if rx.buf_len() > 0 or msgs == [None]:
            self.bad_data += 1  # a truncated frame: forget it, so it cannot swallow the next datagram
            rx.buf, rx.buf_index, rx.expected_length = bytearray(), 0, mavlink.HEADER_LEN_V1 + 2
            msgs = [m for m in msgs if m is not None]
        good = []
        for m in msgs:
            if isinstance(m, (mavlink.MAVLink_bad_data, mavlink.MAVLink_unknown)):
                self.bad_data += 1  # an unknown msgid cannot be CRC-checked: for us it is noise, not a frame
            elif self.key is None or self._verify(bytes(m.get_msgbuf())):
                good.append(m)
        return good

    def _verify(self, buf: bytes) -> bool:
        """sitl.wire's check: signature first, then the stream's timestamp."""
        verdict = self._check.verify(buf)
        drops = self.signing_drops
        if verdict is Verdict.OK:
            drops.accepted += 1
            return True
        setattr(drops, verdict.value, getattr(drops, verdict.value) + 1)
        return False

    def encode(self, msg: Any) -> bytes:
        sign = self.mav.signing
        if sign.sign_outgoing:  # wall clock, never backwards (pymavlink adds 1 per frame)
            sign.timestamp = max(sign.timestamp, signing_timestamp())
        buf = bytes(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256
        return buf


class MavlinkLink:
    """One vehicle's MAVLink link: decode, record, dispatch to waiters, encode, log.

    ``on_message(msg, t_mission, wall_s)`` sees every decoded message first;
    then pending waiters whose predicate accepts it are resolved.
    """

    def __init__(self, name: str, url: str, factory: ConnectionFactory, clock, tlog: TlogWriter | None,
                 on_message: Callable[[Any, float, float], None] | None = None, signing_key: bytes | None = None,
                 link_id: int = 0) -> None:
        self.name = name
        self.url = url
        self.factory = factory
        self.clock = clock
        self.tlog = tlog
        self.codec = MavlinkCodec(signing_key=signing_key, link_id=link_id)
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

    def _on_datagram(self, data: bytes) -> bool:
        """Handle one datagram; False when nothing in it was acceptable (the pipe then keeps its peer)."""
        t, wall = self.clock.now(), self.clock.wall_now()
        msgs = self.codec.decode(data)
        for msg in msgs:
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
        return bool(msgs)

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
