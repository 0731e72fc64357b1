"""One vehicle's MAVLink link: decode (:mod:`mecflight.bridge.codec`), record, dispatch to waiters, encode, log.

The datagrams come from a connection factory (:mod:`mecflight.bridge.udp`, or a
fake, or the virtual network); the frames go to the ``.tlog`` as they pass.
"""

from __future__ import annotations

import asyncio
import math
from typing import Any, Callable

from mecflight.bridge.clock import arrival_stamps, step_wait_s
from mecflight.bridge.codec import FRAMES, Fields, MavlinkCodec, RawFrame, unpack_spec
from mecflight.bridge.common import ConnectionFactory, Datagrams, FlightError
from mecflight.bridge.tlog import TlogWriter

__all__ = ["MavlinkLink"]


class MavlinkLink:
    """One vehicle's MAVLink link: decode, record, dispatch to waiters, encode, log.

    ``on_message(msg, t_mission, wall_s)`` sees every decoded message first;
    then pending waiters whose predicate accepts it are resolved.

    ``reads`` (message ids) says which types ``on_message`` looks into: while no waiter is pending, frames
    of other types are not unpacked (a fifth of a fleet's telemetry is SYS_STATUS, GPS_RAW_INT and VFR_HUD,
    which nobody reads); they still count in ``rx``, go to the tlog, and reach ``on_heard(sysid, t_mission)``
    (so a vehicle that sends only those is not silent). ``None``: every frame is unpacked.

    ``readers`` (message id -> ``reader(values, sysid, t_mission, wall_s)``): while no waiter is pending, frames
    of these types (numbers only, see :class:`~mecflight.bridge.codec.Fields`) go to their reader as payload
    values in wire order, without a message object, instead of to ``on_message``: the 20 Hz position stream
    costs an unpack, not a pymavlink object and a type switch.
    """

    def __init__(self, name: str, url: str, factory: ConnectionFactory, clock, tlog: TlogWriter | None,
                 on_message: Callable[[Any, float, float], None] | None = None, signing_key: bytes | None = None,
                 link_id: int = 0, reads: frozenset[int] | None = None,
                 on_heard: Callable[[int, float], None] | None = None,
                 readers: dict[int, Callable[[tuple, int, float, float], None]] | None = None) -> None:
        self.name = name
        self.url = url
        self.factory = factory
        self.clock = clock
        self.tlog = tlog
        self.codec = MavlinkCodec(signing_key=signing_key, link_id=link_id)
        self._unsigned = not self.codec.signing
        self.on_message = on_message
        self.reads = reads
        self.on_heard = on_heard
        self.readers = readers
        # (now, wall_now, unix_us(now)) of an arrival in one call, when the clock offers it (MissionClock's stamps)
        self._stamps = arrival_stamps(clock)
        self.pipe: Datagrams | None = None
        self._waiters: list[tuple[Callable[[Any], bool], asyncio.Future]] = []
        self.rx = self.tx = 0

    @property
    def readers(self) -> dict[int, Callable[[tuple, int, float, float], None]] | None:
        return self._readers

    @readers.setter
    def readers(self, readers: dict[int, Callable[[tuple, int, float, float], None]] | None) -> None:
        self._readers = dict(readers) if readers else None
        # The clean-datagram path: each reader with its type's unpack, looked up once per type (set with the
        # readers, so a link whose readers are taken away reads every frame through on_message on both paths)
        self._value_readers = {msgid: (reader, *unpack_spec(msgid)) for msgid, reader in (readers or {}).items()}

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
        """Handle one datagram; False when nothing in it was acceptable (the pipe then keeps its peer).

        A clean datagram (``frames``: :meth:`sitl.wire.FrameCodec.split`'s) on an unsigned link with no waiter
        pending is handled here, as :meth:`_on_any` would: the same calls with the same arguments, in one pass
        and with the tlog's records of the datagram written at once (the receivers send nothing from these
        calls, so the file's order is the same). A virtual flight's telemetry takes this path: ~2 frames a
        datagram, ~170 000 datagrams in a 39-vehicle flight."""
        if self._waiters or not self._unsigned:
            return self._on_any(data)
        frames = FRAMES.split(data)
        if frames is None:
            return self._on_any(data)
        t, wall, stamp_us = self._stamps()
        tlog = self.tlog
        if tlog is not None:
            tlog.write_frames(stamp_us, data, frames)
        self.rx += len(frames)
        readers, reads, on_heard, on_message = self._value_readers, self.reads, self.on_heard, self.on_message
        for f in frames:
            start, _total, msgid, hlen, plen = f
            spec = readers.get(msgid)
            if spec is not None:
                read, unpack, size, zeros = spec
                first = start + hlen
                read(unpack(data[first:first + plen] + zeros[plen:]) if plen < size else unpack(data[first:first + size]),
                     data[start + (5 if hlen == 10 else 3)], t, wall)
            elif reads is None or msgid in reads:
                if on_message is not None:
                    on_message(FRAMES.message(data, f), t, wall)
            elif on_heard is not None:
                on_heard(data[start + (5 if hlen == 10 else 3)], t)
        return True

    def _on_any(self, data: bytes) -> bool:
        """Any datagram, decoded by the codec: signed links, frames pymavlink's robust parser must take, and
        every frame unpacked to a message while a waiter is pending."""
        clock, tlog = self.clock, self.tlog
        t, wall = clock.now(), clock.wall_now()
        waiting = bool(self._waiters)
        msgs = self.codec.decode(data, None if waiting else self.reads, None if waiting else self.readers)
        stamp_us = clock.unix_us(t) if tlog is not None and msgs else 0
        for msg in msgs:
            self.rx += 1
            kind = type(msg)
            if kind is Fields:
                if tlog is not None:
                    tlog.write(stamp_us, msg.buf)
                self.readers[msg.msgid](msg.values, msg.sysid, t, wall)
                continue
            if kind is RawFrame:
                if tlog is not None:
                    tlog.write(stamp_us, msg.buf)
                if self.on_heard is not None:
                    self.on_heard(msg.sysid, t)
                continue
            if tlog is not None:
                tlog.write(stamp_us, bytes(msg.get_msgbuf()))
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
        self.send_frame(self.codec.encode(msg))

    def send_values(self, cls: type, values: tuple) -> None:
        """``send(cls(*values))`` without building the message (:meth:`MavlinkCodec.encode_values`)."""
        self.send_frame(self.codec.encode_values(cls, values))

    def send_frame(self, buf: bytes) -> None:
        """Send (and log) an encoded frame, e.g. :meth:`MavlinkCodec.encode_payload`'s."""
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
            return await asyncio.wait_for(fut, self.clock.wall_s(step_wait_s(self.clock, timeout_s))
                                          if math.isfinite(timeout_s) else None)
        except asyncio.TimeoutError:
            raise FlightError(self.name, step, f"no {what} within {timeout_s:g} s") from None

    async def wait_for(self, pred: Callable[[Any], bool], timeout_s: float, step: str, what: str) -> Any:
        return await self.wait(self.waiter(pred), timeout_s, step, what)
