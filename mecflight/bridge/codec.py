"""pymavlink's MAVLink 2 codec without its file IO, optionally signing; the signing key file.

MAVLink 2 signing (``signing_key``, 32 bytes): every outgoing frame is
signed (``sha256(key + frame)[:6]``, a 48-bit timestamp in 10 µs since
2015-01-01 that never goes backwards, our ``link_id``), and only signed
frames are accepted: unsigned frames of any type — HEARTBEAT included, since
an unsigned heartbeat could spoof the armed state or mode and keep a dead
link looking alive — forged signatures and replays are dropped and counted
in :class:`SigningDrops`. The signature is checked *before* a stream's
timestamp is advanced (pymavlink's own check does it the other way round, so
one forged frame with a future timestamp would lock out the real vehicle);
the check itself is :class:`sitl.wire.SignatureCheck`, the SITL's too.

Speed (docs/flying.md, "Virtual time"): a datagram whose every byte belongs to a well-formed frame with a
good CRC is split and unpacked by :class:`sitl.wire.FrameCodec` (pymavlink's result, in a fraction of its
per-byte parser's time); anything else takes pymavlink's robust parser as before. Frames of a type the caller
says it does not read (``decode_ids``) are handed back as :class:`RawFrame` (type, sender, bytes), not
unpacked; frames are encoded by the same codec unless signed (pymavlink signs).
"""

from __future__ import annotations

import operator
import struct
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Callable, NamedTuple

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from planner.errors import InputError
from sitl import wire
from sitl.wire import SIGNING_KEY_BYTES, FrameCodec, SignatureCheck, Verdict, signing_timestamp

__all__ = ["FRAMES", "Fields", "GCS_COMPID", "GCS_SYSID", "MavlinkCodec", "RawFrame", "SigningDrops", "mavlink", "pack_rows",
           "read_signing_key", "signing_timestamp", "unpack_spec"]

GCS_SYSID, GCS_COMPID = 255, 190
FRAMES = _FRAMES = FrameCodec(mavlink)  # the dialect's frame codec, shared (stateless)
_HEADER_V2 = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
try:
    from fastcrc.crc16 import mcrf4xx as _mcrf4xx

    def _crc16(b: bytes) -> int:
        return _mcrf4xx(b, 0xFFFF)
except ImportError:  # pragma: no cover - fastcrc ships with pymavlink >= 2.4.41
    def _crc16(b: bytes) -> int:
        return mavlink.x25crc(b).crc


class RawFrame(NamedTuple):
    """An accepted frame left undecoded (nobody reads its type): ``msgid``, sender ``sysid``, the frame ``buf``."""

    msgid: int
    sysid: int
    buf: bytes


class Fields(NamedTuple):
    """An accepted frame unpacked to its payload ``values`` in wire order (``ordered_fieldnames``), without a
    message object: ``msgid``, sender ``sysid``, the frame ``buf``."""

    msgid: int
    sysid: int
    buf: bytes
    values: tuple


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

    def decode(self, data: bytes, decode_ids: frozenset[int] | None = None,
               value_ids: frozenset[int] | dict | None = None) -> list[Any]:
        """The acceptable messages in one datagram (a frame never spans datagrams: leftovers are dropped).

        With ``decode_ids``, a clean datagram's frames of other types come back as :class:`RawFrame` (still
        signature-checked and counted), the others as messages; ``None`` decodes every frame. Frames of a type
        in ``value_ids`` (message types without array or char fields) come back as :class:`Fields`."""
        frames = _FRAMES.split(data)
        if frames is None:
            return self._decode_robust(data)
        good: list[Any] = []
        key = self.key
        for f in frames:
            start, total, msgid, hlen, plen = f
            if key is not None and not self._verify(data[start:start + total]):
                continue
            if value_ids is not None and msgid in value_ids:
                unpack, size, zeros = _UNPACKS.get(msgid) or unpack_spec(msgid)
                first = start + hlen
                values = unpack(data[first:first + plen] + zeros[plen:]) if plen < size else unpack(data[first:first + size])
                good.append(Fields(msgid, data[start + (5 if hlen == 10 else 3)], data[start:start + total], values))
            elif decode_ids is None or msgid in decode_ids:
                good.append(_FRAMES.message(data, f))
            else:
                good.append(RawFrame(msgid, data[start + (5 if hlen == 10 else 3)], data[start:start + total]))
        return good

    def _decode_robust(self, data: bytes) -> list[Any]:
        """pymavlink's byte-run parser, robust to garbage: for datagrams that are not clean frames."""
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

    def encode_values(self, cls: type, values: tuple) -> bytes:
        """``encode(cls(*values))`` without the message object: ``values`` in the constructor's order, for a
        message class without array fields (a setpoint stream's SET_POSITION_TARGET_LOCAL_NED, 20 per vehicle
        and second). Signed links build the message (pymavlink signs)."""
        mav = self.mav
        if mav.signing.sign_outgoing:
            return self.encode(cls(*values))
        spec = _SPECS.get(cls) or _spec(cls)
        return self.encode_payload(spec[2], spec[3], spec[0](*spec[1](values)).rstrip(b"\x00") or b"\x00")

    def encode_payload(self, msgid: int, crc_extra: bytes, payload: bytes) -> bytes:
        """The unsigned MAVLink 2 frame of a packed, trimmed ``payload`` (:func:`pack_rows`) with this link's next
        sequence number; ``crc_extra`` is the message type's (one byte)."""
        mav = self.mav
        seq = mav.seq
        mav.seq = (seq + 1) % 256
        body = _HEADER_V2.pack(0xFD, len(payload), 0, 0, seq, mav.srcSystem, mav.srcComponent, msgid & 0xFFFF,
                               msgid >> 16) + payload
        return body + _CRC.pack(_crc16(body[1:] + crc_extra))

    def encode(self, msg: Any) -> bytes:
        mav = self.mav
        sign = mav.signing
        if sign.sign_outgoing:  # wall clock, never backwards (pymavlink adds 1 per frame)
            sign.timestamp = max(sign.timestamp, signing_timestamp())
            buf = bytes(msg.pack(mav))
        else:
            buf = _FRAMES.pack(msg, mav.seq, mav.srcSystem, mav.srcComponent)
        mav.seq = (mav.seq + 1) % 256
        return buf


_SPECS: dict[type, tuple[Any, Callable[[tuple], tuple], int, bytes]] = {}


def _spec(cls: type) -> tuple[Any, Callable[[tuple], tuple], int, bytes]:
    """(pack, constructor order -> wire order, msgid, crc extra) of a message class without arrays."""
    if sum(cls.lengths) != len(cls.lengths):
        raise ValueError(f"{cls.__name__} has array fields: encode a message object")
    wire = operator.itemgetter(*(cls.fieldnames.index(name) for name in cls.ordered_fieldnames))
    spec = _SPECS[cls] = (cls.unpacker.pack, wire, cls.id, bytes((cls.crc_extra,)))
    return spec


_NUMPY_TYPES = {"B": "u1", "b": "i1", "H": "<u2", "h": "<i2", "I": "<u4", "i": "<i4", "Q": "<u8", "q": "<i8", "f": "<f4",
                "d": "<f8"}


def pack_rows(cls: type, values: tuple) -> tuple[bytes, int, list[int]]:
    """The payloads of many messages of ``cls`` (no array fields) packed at once: ``values`` in the constructor's
    order, each a scalar or an (n,) array. Returns ``(buf, size, lengths)``: message k's payload, trailing zeros
    trimmed as :meth:`MavlinkCodec.encode_values` trims them, is ``buf[k * size:k * size + lengths[k]]``.

    The same bytes as ``struct.pack`` of each message's values: numpy's float64 -> float32 and int casts are the
    C casts struct uses. Integer fields must hold in their type (struct would refuse; numpy would wrap) and
    floats must fit a float32 (struct would refuse; numpy gives inf): ValueError otherwise."""
    spec = _SPECS.get(cls) or _spec(cls)
    fmt = cls.unpacker.format.lstrip("<")
    wire = spec[1](tuple(range(len(values))))  # constructor positions in wire order
    wire = wire if isinstance(wire, tuple) else (wire,)
    n = max((np.size(v) for v in values), default=1)
    rows = np.zeros(n, dtype=np.dtype([(f"f{i}", _NUMPY_TYPES[c]) for i, c in enumerate(fmt)]))
    for i, (code, position) in enumerate(zip(fmt, wire)):
        column = np.asarray(values[position])
        target = rows.dtype[i]
        if code in "fd":
            with np.errstate(over="ignore"):  # an overflow to inf is what the next line refuses, not a warning
                cast = column.astype(target)
            if not np.array_equal(np.isfinite(cast), np.isfinite(column)):
                raise ValueError(f"{cls.__name__}: a value does not fit a float32")
        else:
            info = np.iinfo(target)
            if column.size and (column.min() < info.min or column.max() > info.max):
                raise ValueError(f"{cls.__name__}: a value does not fit {target}")
            cast = column.astype(target)
        rows[f"f{i}"] = cast
    size = rows.dtype.itemsize
    assert size == cls.unpacker.size  # packed: no alignment padding
    raw = rows.view(np.uint8).reshape(n, size)
    nonzero = raw != 0
    last = size - np.argmax(nonzero[:, ::-1], axis=1)  # one past the last non-zero byte
    lengths = np.where(nonzero.any(axis=1), last, 1)  # an all-zero payload keeps one byte
    return rows.tobytes(), size, lengths.tolist()


_UNPACKS: dict[int, tuple[Callable[[bytes], tuple], int, bytes]] = {}


def unpack_spec(msgid: int) -> tuple[Callable[[bytes], tuple], int, bytes]:
    """(unpack, payload size, zero padding) of a message type whose fields are all numbers, one value each: its
    values in wire order are then exactly the fields pymavlink's decode sets (MAVLink 2 trims trailing zeros)."""
    cls = mavlink.mavlink_map[msgid]
    if sum(cls.lengths) != len(cls.lengths) or any(t == "char" for t in cls.fieldtypes):
        raise ValueError(f"{cls.__name__} has array or char fields: decode a message object")
    size = cls.unpacker.size
    spec = _UNPACKS[msgid] = (cls.unpacker.unpack, size, bytes(size))
    return spec
