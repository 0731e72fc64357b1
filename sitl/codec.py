"""MAVLink framing for the SITL: split datagrams, check CRC and signature, encode.

Each UDP datagram is parsed on its own (a frame never spans datagrams), so
a corrupt datagram cannot swallow the next one. Frames are checked here —
magic, length, CRC with CRC_EXTRA, MAVLink 2 signature — and only then
handed to pymavlink to unpack. Every rejected frame is counted in
:class:`DropCounters`; nothing here raises on bad input.

Signing (MAVLink 2 message signing): the signature is
``sha256(key + frame[:-6])[:6]``; a stream ``(sysid, compid, link_id)``
must increase its 48-bit timestamp (10 µs since 2015-01-01), and a new
stream may start at most one minute behind our clock. The signature is
verified *before* the stream timestamp is updated, so a forged frame cannot
poison a stream.

Frames are unpacked and (unsigned) packed by :class:`sitl.wire.FrameCodec`: pymavlink's bytes and message
objects without pymavlink's per-frame buffer and header objects (at fleet scale the SITL packs some 60
frames per vehicle-second).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from operator import attrgetter
from typing import Optional

from pymavlink.dialects.v20 import common as mavlink

from .wire import FrameCodec, SignatureCheck, Verdict, signing_timestamp

__all__ = ["DropCounters", "FrameParser", "Encoder", "Fields", "frame_parts", "framer", "signing_timestamp",
           "CRC_EXTRA", "mavlink"]

CRC_EXTRA: dict[int, int] = {msgid: cls.crc_extra for msgid, cls in mavlink.mavlink_map.items()}
_X25 = mavlink.x25crc
_STX_V1, _STX_V2 = 0xFE, 0xFD
_IFLAG_SIGNED = 0x01
_SIG_LEN = 13
_UNSIGNED_OK = frozenset({0, 109})  # HEARTBEAT, RADIO_STATUS
_FRAMES = FrameCodec(mavlink)
_FRAMERS = _FRAMES.framers  # class -> frame(seq, sysid, compid, *args), filled by _FRAMES.framer


@dataclass(slots=True)
class DropCounters:
    """What a vehicle refused, by reason (counts of frames or messages)."""

    garbage: int = 0  # bytes before a start marker (counted per run)
    truncated: int = 0  # frame longer than what is left of the datagram
    malformed: int = 0  # unknown incompat flags and similar header faults
    bad_crc: int = 0
    unknown_msgid: int = 0
    decode_error: int = 0  # CRC fine but pymavlink could not unpack it
    unsigned: int = 0  # signing on: unsigned frame (not HEARTBEAT/RADIO_STATUS) dropped
    bad_signature: int = 0
    replayed: int = 0  # signing on: old or stale timestamp
    foreign_target: int = 0  # addressed to another system/component
    bad_setpoint: int = 0  # NaN/inf/out-of-range or ignore-everything setpoint
    unsupported_frame: int = 0  # setpoint in a coordinate frame we do not fly
    command_denied: int = 0  # COMMAND_* answered DENIED/TEMPORARILY_REJECTED/FAILED
    command_unsupported: int = 0
    param_rejected: int = 0
    internal_error: int = 0  # a handler raised; the frame was dropped, the vehicle lives on
    send_error: int = 0

    def total(self) -> int:
        return sum(_drop_counts(self))  # SYS_STATUS reports it at 6 Hz per vehicle: no fields() walk per call

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


_drop_counts = attrgetter(*(f.name for f in fields(DropCounters)))


class FrameParser:
    """Datagram → decoded pymavlink messages that passed every check."""

    def __init__(self, drops: DropCounters, signing_key: Optional[bytes] = None) -> None:
        self.drops = drops
        self.key = signing_key
        self._check = SignatureCheck(signing_key) if signing_key is not None else None

    def parse(self, data: bytes) -> list:
        """All acceptable messages in ``data``, in order."""
        frames = _FRAMES.split(data)
        if frames is not None:  # clean frames only: nothing for the checks below to count but signatures
            return self._unpack(data, frames)
        out = []
        drops = self.drops
        n = len(data)
        i = 0
        while i < n:
            b = data[i]
            if b != _STX_V2 and b != _STX_V1:
                j2 = data.find(b"\xfd", i)
                j1 = data.find(b"\xfe", i)
                drops.garbage += 1
                if j2 < 0 and j1 < 0:
                    break
                i = j2 if j1 < 0 else j1 if j2 < 0 else min(j1, j2)
                continue
            if b == _STX_V2:
                if n - i < 12:
                    drops.truncated += 1
                    break
                plen = data[i + 1]
                incompat = data[i + 2]
                if incompat & ~_IFLAG_SIGNED:
                    drops.malformed += 1
                    i += 1
                    continue
                signed = bool(incompat & _IFLAG_SIGNED)
                body = 10 + plen
                total = body + 2 + (_SIG_LEN if signed else 0)
                msgid = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
            else:
                if n - i < 8:
                    drops.truncated += 1
                    break
                plen = data[i + 1]
                signed = False
                body = 6 + plen
                total = body + 2
                msgid = data[i + 5]
            if i + total > n:
                drops.truncated += 1
                i += 1
                continue
            extra = CRC_EXTRA.get(msgid)
            if extra is None:
                drops.unknown_msgid += 1
                i += total
                continue
            crc = _X25(data[i + 1 : i + body])
            crc.accumulate(bytes((extra,)))
            if crc.crc != data[i + body] | (data[i + body + 1] << 8):
                drops.bad_crc += 1
                i += 1
                continue
            start = i
            i += total
            if self.key is not None and not self._signature_ok(data[start:i], signed, msgid):
                continue
            try:
                msg = _FRAMES.message(data, (start, total, msgid, body - plen, plen))
            except Exception:
                drops.decode_error += 1
                continue
            out.append(msg)
        return out

    def only(self, data: bytes, msgid: int) -> tuple | None:
        """Without signing, :meth:`sitl.wire.FrameCodec.only`: the payload values of a datagram that is one clean
        frame of ``msgid`` (what :meth:`parse` would accept and unpack), else None (signing: always None, the
        signature is checked by :meth:`parse`)."""
        return _FRAMES.only(data, msgid) if self.key is None else None

    def _unpack(self, data: bytes, frames: list) -> list:
        out = []
        for f in frames:
            start, total, msgid, hlen, plen = f
            if self.key is not None and not self._signature_ok(data[start:start + total], total > hlen + plen + 2, msgid):
                continue
            try:
                out.append(_FRAMES.message(data, f))
            except Exception:
                self.drops.decode_error += 1
        return out

    def _signature_ok(self, frame: bytes, signed: bool, msgid: int) -> bool:
        if not signed and msgid in _UNSIGNED_OK:
            return True
        verdict = self._check.verify(frame)
        if verdict is Verdict.OK:
            return True
        setattr(self.drops, verdict.value, getattr(self.drops, verdict.value) + 1)
        return False


def framer(cls: type):
    """:meth:`sitl.wire.FrameCodec.framer` of the SITL's dialect: ``frame(seq, sysid, compid, *args)``."""
    return _FRAMES.framer(cls)


def frame_parts(msgid: int):
    """:meth:`sitl.wire.FrameCodec.frame_parts` of the SITL's dialect."""
    return _FRAMES.frame_parts(msgid)


Fields = tuple
"""A message as ``(pymavlink class, constructor arguments)``, e.g. ``(MAVLink_attitude_message, (t_ms, roll, …))``:
what the vehicle's telemetry builders return, so an unsigned link packs it without making the message object
(:meth:`sitl.wire.FrameCodec.framer`)."""


class Encoder:
    """Packs messages as MAVLink 2 frames from one (sysid, compid, link): pymavlink messages, or :data:`Fields`.

    Each link has its own sequence number and, with signing, its own link id.
    """

    def __init__(self, sysid: int, compid: int = 1, signing_key: Optional[bytes] = None,
                 link_id: int = 0) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self._signing = signing_key is not None
        self.plain = not self._signing  # frames go out unsigned: a packer may frame them itself (frame_parts)
        self._sysid, self._compid = sysid, compid
        if signing_key is not None:
            self.mav.signing.secret_key = signing_key
            self.mav.signing.link_id = link_id
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = signing_timestamp()

    def pack(self, msg) -> bytes:
        mav = self.mav
        if type(msg) is tuple:  # Fields
            cls, args = msg
            if not self._signing:
                seq = mav.seq
                mav.seq = (seq + 1) & 0xFF
                frame = _FRAMERS.get(cls) or _FRAMES.framer(cls)  # the dict first: a call less per frame
                return frame(seq, self._sysid, self._compid, *args)
            msg = cls(*args)  # signing: pymavlink makes the signature
        if mav.signing.sign_outgoing:
            now = signing_timestamp()
            if now > mav.signing.timestamp:
                mav.signing.timestamp = now
            buf = msg.pack(mav)
        else:
            buf = _FRAMES.pack(msg, mav.seq, mav.srcSystem, mav.srcComponent)
        mav.seq = (mav.seq + 1) & 0xFF
        return buf
