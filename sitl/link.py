"""One MAVLink endpoint of a simulated vehicle: its streams, sequence numbers, partner and datagram IO.

A vehicle has two (the API and the GCS link, :meth:`sitl.vehicle.Vehicle.make_links`).
"""

from __future__ import annotations

import asyncio
import logging
import math
from typing import TYPE_CHECKING, Optional

from .codec import Encoder, FrameParser, mavlink as M
from .streams import COLUMN, STREAMABLE, StreamTable

if TYPE_CHECKING:
    from .vehicle import Vehicle

__all__ = ["Link"]

log = logging.getLogger("sitl")

_MAX_DATAGRAM = 1400
_SETPOINT_LOCAL = M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED
_MIN_INTERVAL_S = 0.001


class Link(asyncio.DatagramProtocol):
    """One UDP endpoint of a vehicle, with its own streams, sequence and partner.

    ``remote`` is the configured partner (PX4's ``mavlink start -o PORT``): the
    link sends there from the start and nothing ever changes it, so a stray
    sender cannot take a vehicle's telemetry away. ``remote=None`` is PX4's
    mode without ``-o``: the link is silent until the first valid frame and
    then keeps that sender for good (with signing, only a signed frame counts).

    A transport that can tell whether anyone listens at an address (``reaches(addr, frames) -> bool``, the
    in-process network's) lets the link skip building telemetry nobody would receive: a due stream whose
    partner address has no endpoint is rescheduled as if sent and counted in ``frames_unheard`` (and by the
    transport), not encoded. Over UDP, where that cannot be known, every due frame is built and sent.
    """

    def __init__(self, vehicle: "Vehicle", name: str, local: tuple[str, int],
                 remote: Optional[tuple[str, int]], rates_hz: dict[int, float],
                 signing_key: Optional[bytes], link_id: int) -> None:
        self.vehicle = vehicle
        self.name = name
        self.local = local
        self.remote = remote
        self.transport: Optional[asyncio.DatagramTransport] = None
        self.encoder = Encoder(vehicle.sysid, 1, signing_key, link_id)
        self.parser = FrameParser(vehicle.drops, signing_key)
        self.default_rates_hz = dict(rates_hz)
        self.table, self.row = StreamTable(1), 0  # its schedule: its own row, or its fleet's (attach)
        for msgid, hz in rates_hz.items():
            self.table.set(0, COLUMN[msgid], 1.0 / hz, 0.0)
        self.out: list[bytes] = []
        self.frames_sent = 0
        self.frames_received = 0
        self.frames_unheard = 0  # due telemetry not built: no endpoint at the partner's address
        self._reaches = None  # the transport's reaches(addr, frames), when it has one
        self.silent = False  # set by Fleet.silence: the vehicle crashed, nothing in or out any more

    # asyncio protocol -------------------------------------------------
    def connection_made(self, transport) -> None:  # type: ignore[override]
        self.transport = transport
        self._reaches = getattr(transport, "reaches", None)

    def datagram_received(self, data: bytes, addr) -> None:  # type: ignore[override]
        if self.silent:
            return
        vehicle = self.vehicle
        values = self.parser.only(data, _SETPOINT_LOCAL)
        if values is not None:  # one offboard setpoint, unsigned: as below, without the message object
            if self.remote is None:
                self.remote = (addr[0], addr[1])
            self.frames_received += 1
            try:
                vehicle.setpoint_local(*values)
            except Exception:
                vehicle.drops.internal_error += 1
                log.debug("sitl: handler failure on SET_POSITION_TARGET_LOCAL_NED", exc_info=True)
            self.flush()
            return
        try:
            msgs = self.parser.parse(data)
        except Exception:  # pragma: no cover - the parser is written not to raise
            vehicle.drops.internal_error += 1
            log.exception("sitl: parser failure")
            return
        if not msgs:
            return
        if self.remote is None and (self.parser.key is None or any(_signed(m) for m in msgs)):
            self.remote = (addr[0], addr[1])  # learnt once, as PX4's get_client_source_initialized()
        self.frames_received += len(msgs)
        for msg in msgs:
            try:
                vehicle.handle(self, msg)
            except Exception:
                vehicle.drops.internal_error += 1
                log.debug("sitl: handler failure on %s", msg.get_type(), exc_info=True)
        self.flush()

    def error_received(self, exc) -> None:  # type: ignore[override]
        self.vehicle.drops.send_error += 1

    # sending -----------------------------------------------------------
    def emit(self, msg) -> None:
        self.out.append(self.encoder.pack(msg))

    def flush(self) -> None:
        if not self.out:
            return
        out, self.out = self.out, []
        transport = self.transport
        if self.silent or transport is None or transport.is_closing() or self.remote is None:
            return
        self.frames_sent += len(out)
        chunk: list[bytes] = []
        size = 0
        try:
            for frame in out:
                if size + len(frame) > _MAX_DATAGRAM and chunk:
                    transport.sendto(b"".join(chunk), self.remote)
                    chunk, size = [], 0
                chunk.append(frame)
                size += len(frame)
            if chunk:
                transport.sendto(b"".join(chunk), self.remote)
        except OSError:
            self.vehicle.drops.send_error += 1

    # streams -----------------------------------------------------------
    def attach(self, table: StreamTable, row: int) -> None:
        """Keep the schedule in ``row`` of ``table`` (a fleet's, for all its links), from where it stands."""
        table.take_row(row, self.table, self.row)
        self.table, self.row = table, row

    @property
    def streams(self) -> dict[int, float]:
        """msgid -> interval (sim s) of every message the link streams."""
        row = self.table.interval_s[self.row].tolist()
        return {msgid: interval for msgid, interval in zip(STREAMABLE, row) if interval != math.inf}

    def set_interval(self, msgid: int, interval_us: float) -> None:
        """SET_MESSAGE_INTERVAL's semantics: < 0 stops, 0 restores the default rate, else that interval (at
        least 1 ms); the stream starts now."""
        column = COLUMN.get(msgid)
        if column is None:
            return  # not a message a link streams (the vehicle refuses those before)
        if interval_us < 0:
            interval = math.inf
        elif interval_us == 0:
            hz = self.default_rates_hz.get(msgid)
            interval = math.inf if hz is None else 1.0 / hz
        else:
            interval = max(interval_us * 1e-6, _MIN_INTERVAL_S)
        self.table.set(self.row, column, interval, math.inf if interval == math.inf else self.vehicle.now_s())

    def interval_us(self, msgid: int) -> int:
        column = COLUMN.get(msgid)
        interval = math.inf if column is None else float(self.table.interval_s[self.row, column])
        return -1 if interval == math.inf else int(round(interval * 1e6))

    def unheard(self, frames: int) -> bool:
        """Whether ``frames`` due frames would reach no one, and are then not to be built (counted in
        ``frames_unheard``, and by the transport): a silent link, or a transport that can tell nobody listens
        at the partner's address (``sitl.fleet`` asks the same, inlined). Their streams are rescheduled as if
        sent, so they go on in phase when a listener appears."""
        if self.silent:
            return True
        reaches, remote = self._reaches, self.remote
        if reaches is not None and remote is not None and not reaches(remote, frames):
            self.frames_unheard += frames
            return True
        return False


def _signed(msg) -> bool:
    buf = msg.get_msgbuf()
    return len(buf) > 2 and buf[0] == 0xFD and bool(buf[2] & 0x01)
