"""MAVLink wire conventions both ends share: signing, the signing key file, PX4/ArduPilot modes, port layouts,
and :class:`FrameCodec`, pymavlink's MAVLink 2 framing without its per-byte overhead.

The built-in SITL and the bridge (``mecflight.bridge``) each speak MAVLink,
and each used to carry its own copy of these rules; the copies drifted (only
one refused an all-zero key). This module is the one copy: ``sitl`` owns it
because the bridge may import ``sitl`` and not the other way round.
"""

from __future__ import annotations

import enum
import hashlib
import inspect
import struct
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any, Callable

__all__ = [
    "APM_MODES",
    "FrameCodec",
    "MAX_WIDE_INSTANCE",
    "PX4_AUTO_SUBMODES",
    "PX4_MAIN_MODES",
    "PortLayout",
    "SIGNING_KEY_BYTES",
    "SigningKeyError",
    "SignatureCheck",
    "Verdict",
    "apm_mode_name",
    "parse_signing_key",
    "ports_of",
    "px4_custom_mode",
    "px4_mode_name",
    "read_signing_key",
    "signing_timestamp",
]

SIGNING_KEY_BYTES = 32
_EPOCH_2015_S = 1420070400
NEW_STREAM_WINDOW = 60 * 100_000  # a new signed stream may start at most one minute behind our clock (10 µs units)
_SIG_LEN = 13  # link id, 6-byte timestamp, 6-byte signature
_MARKER_V2 = 0xFD
_IFLAG_SIGNED = 0x01


def signing_timestamp() -> int:
    """Now in MAVLink signing units (10 µs since 2015-01-01 00:00 UTC), wall clock."""
    return int((time.time() - _EPOCH_2015_S) * 100_000)


class SigningKeyError(ValueError):
    """A signing key that cannot be used; ``str()`` is the reason."""


def parse_signing_key(text: str) -> bytes:
    """A 32-byte key from 64 hex characters (whitespace ignored); SigningKeyError otherwise."""
    digits = "".join(text.split())
    if len(digits) != 2 * SIGNING_KEY_BYTES:
        raise SigningKeyError(f"expected 64 hex characters (32 bytes), got {len(digits)}")
    try:
        key = bytes.fromhex(digits)
    except ValueError:
        raise SigningKeyError("not hexadecimal") from None
    if key == bytes(SIGNING_KEY_BYTES):
        raise SigningKeyError("all zeros; generate one, e.g. `python -c \"import secrets; "
                              "print(secrets.token_hex(32))\"`")
    return key


def read_signing_key(path: str | Path) -> bytes:
    """:func:`parse_signing_key` of a file; SigningKeyError names what is wrong (not the path)."""
    try:
        text = Path(path).read_text(encoding="ascii")
    except FileNotFoundError:
        raise SigningKeyError("no such file") from None
    except UnicodeDecodeError:
        raise SigningKeyError("not ASCII hex text") from None
    except OSError as exc:
        raise SigningKeyError(f"cannot read: {exc.strerror or exc}") from None
    return parse_signing_key(text)


class Verdict(enum.Enum):
    OK = "ok"
    UNSIGNED = "unsigned"
    BAD_SIGNATURE = "bad_signature"
    REPLAYED = "replayed"


@dataclass
class SignatureCheck:
    """MAVLink 2 signature and replay check of whole frames, one per receiving link.

    The signature is checked first and only then the stream's timestamp, so a
    forged frame cannot advance a stream. A stream is (sysid, compid, link id);
    its timestamps must increase, and a new stream may start at most
    :data:`NEW_STREAM_WINDOW` behind our clock.
    """

    key: bytes
    streams: dict[tuple[int, int, int], int] = field(default_factory=dict)

    def verify(self, frame: bytes) -> Verdict:
        if len(frame) < 12 + _SIG_LEN or frame[0] != _MARKER_V2 or not frame[2] & _IFLAG_SIGNED:
            return Verdict.UNSIGNED
        if hashlib.sha256(self.key + frame[:-6]).digest()[:6] != frame[-6:]:
            return Verdict.BAD_SIGNATURE
        stream = (frame[5], frame[6], frame[-13])
        stamp = int.from_bytes(frame[-12:-6], "little")
        last = self.streams.get(stream)
        if last is not None:
            if stamp <= last:
                return Verdict.REPLAYED
        elif stamp + NEW_STREAM_WINDOW < signing_timestamp():
            return Verdict.REPLAYED
        self.streams[stream] = stamp
        return Verdict.OK


# PX4 custom modes: custom_mode = main << 16 | sub << 24 (px4_custom_mode.h).
PX4_MAIN_MODES = {"MANUAL": 1, "ALTCTL": 2, "POSCTL": 3, "AUTO": 4, "ACRO": 5, "OFFBOARD": 6,
                  "STABILIZED": 7, "RATTITUDE": 8}
PX4_AUTO_SUBMODES = {"READY": 1, "TAKEOFF": 2, "LOITER": 3, "MISSION": 4, "RTL": 5, "LAND": 6,
                     "RTGS": 7, "FOLLOW_TARGET": 8, "PRECLAND": 9}
# ArduCopter's flight modes (mode.h).
APM_MODES = {"STABILIZE": 0, "ACRO": 1, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5,
             "RTL": 6, "CIRCLE": 7, "LAND": 9, "DRIFT": 11, "SPORT": 13, "FLIP": 14,
             "AUTOTUNE": 15, "POSHOLD": 16, "BRAKE": 17, "THROW": 18, "AVOID_ADSB": 19,
             "GUIDED_NOGPS": 20, "SMART_RTL": 21, "FLOWHOLD": 22, "FOLLOW": 23, "ZIGZAG": 24,
             "SYSTEMID": 25, "AUTOROTATE": 26, "AUTO_RTL": 27}
_PX4_MAIN_NAME = {v: k for k, v in PX4_MAIN_MODES.items()}
_PX4_SUB_NAME = {v: k for k, v in PX4_AUTO_SUBMODES.items()}
_APM_NAME = {v: k for k, v in APM_MODES.items()}


def px4_custom_mode(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


def px4_mode_name(custom_mode: int) -> str:
    """``OFFBOARD``, ``AUTO.LOITER``, … for a PX4 HEARTBEAT.custom_mode."""
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    name = _PX4_MAIN_NAME.get(main, f"main{main}")
    return f"{name}.{_PX4_SUB_NAME.get(sub, sub)}" if main == PX4_MAIN_MODES["AUTO"] else name


def apm_mode_name(custom_mode: int) -> str:
    return _APM_NAME.get(custom_mode, f"mode{custom_mode}")


class PortLayout(enum.Enum):
    """Which ports a vehicle instance uses (:func:`ports_of`).

    ``PX4``: PX4 SITL's (``px4-rc.mavlink``): instance i's API link 14580+i → 14540+i, its GCS link
    18570+i → 14550. It only works for instances 0–9: instance 10's API target 14540+10 is every
    vehicle's GCS target, and from 40 on 14540+i is instance i−40's own API port.

    ``WIDE``: PX4's for instances 0–9 (so a small fleet has the ports a PX4 SITL would), and from 10 on
    a block of 100 ports per instance, ``20000 + 100·i``: the bridge's end of the API link at +0, the
    vehicle's API link at +1, its GCS link at +2, GCS target 14550 as PX4's. Blocks of 100 keep a fault
    proxy's shift of the whole layout (by less than 98) inside the instance's own block. Instances 0–253
    (:data:`MAX_WIDE_INSTANCE`): sysid = instance + 1 stays ≤ 254, below the GCS sysid 255. The
    in-process network of virtual-time flights uses it (no other process shares those ports).
    """

    PX4 = "px4"
    WIDE = "wide"


MAX_WIDE_INSTANCE = 253  # sysid 254; 255 is the ground station's (the bridge's) sysid
_WIDE_BASE, _WIDE_BLOCK, _PX4_INSTANCES = 20000, 100, 10


def ports_of(instance: int, port_offset: int = 0, layout: PortLayout = PortLayout.PX4) -> dict[str, int]:
    """The ports of one instance (``api_local`` sends to ``api_remote`` …) in ``layout``, plus the offset."""
    if layout is PortLayout.WIDE and instance >= _PX4_INSTANCES:
        base = _WIDE_BASE + _WIDE_BLOCK * instance + port_offset
        return {"api_local": base + 1, "api_remote": base, "gcs_local": base + 2, "gcs_remote": 14550 + port_offset}
    return {
        "api_local": 14580 + instance + port_offset,
        "api_remote": 14540 + instance + port_offset,
        "gcs_local": 18570 + instance + port_offset,
        "gcs_remote": 14550 + port_offset,
    }


# ---------------------------------------------------------------- framing
#
# pymavlink packs a frame through several objects per message (a header object, a bytearray grown three
# times, a CRC object) and parses a datagram byte run by byte run through a buffer it slices and re-measures
# per frame; at fleet scale (39 vehicles, ~60 frames per vehicle-second each way) that was a fifth of a
# virtual-time flight. FrameCodec does the same work in a few struct and CRC calls per frame, with what it
# needs per message class computed once. Its output is pymavlink's, byte for byte and field for field
# (tests/unit/test_frame_codec.py holds the two against each other on every message of both dialects).

try:  # pymavlink's own fast CRC (a pymavlink dependency); its pure-Python one otherwise
    from fastcrc.crc16 import mcrf4xx as _mcrf4xx
except ImportError:  # pragma: no cover - fastcrc ships with pymavlink >= 2.4.41
    _mcrf4xx = None

# fastcrc's mcrf4xx starts at 0xFFFF, X.25's start, unless told otherwise: called as it is, without a wrapper (one
# Python call less per frame packed or checked, some 800 000 in a 39-vehicle flight)
_MCRF4XX_STARTS_AT_FFFF = _mcrf4xx is not None and _mcrf4xx(b"123456789") == _mcrf4xx(b"123456789", 0xFFFF)
_HEADER_V2 = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
_STX_V1 = 0xFE


class FrameCodec:
    """pymavlink's MAVLink 2 encoding and decoding of whole frames for one dialect module, faster.

    :meth:`pack` builds an unsigned MAVLink 2 frame (trailing zero bytes of the payload trimmed, as
    pymavlink does); :meth:`split` finds the frames of a datagram when every byte of it belongs to a
    well-formed frame of a known message with a good CRC (``None`` otherwise: the caller then takes its
    general, robust path, so bad input is handled exactly as before); :meth:`message` unpacks one frame into
    the pymavlink message object ``MAVLink.decode`` would return (fields, header, ``get_msgbuf()``, CRC).
    Signatures are neither made nor checked here.
    """

    def __init__(self, dialect: ModuleType) -> None:
        self._map: dict[int, type] = dialect.mavlink_map
        self._header_cls = dialect.MAVLink_header
        x25 = dialect.x25crc
        self._crc16: Callable[[bytes], int] = (
            _mcrf4xx if _MCRF4XX_STARTS_AT_FFFF else (lambda b: _mcrf4xx(b, 0xFFFF)) if _mcrf4xx is not None
            else (lambda b: x25(b).crc))
        self._packers: dict[type, tuple[Any, Callable[[Any], tuple], int, int]] = {}
        self.framers: dict[type, Callable[..., bytes]] = {}  # what framer() made, by class (read it first)
        self._unpackers: dict[int, tuple[Any, int, bytes, Callable[..., Any]]] = {}
        self._extra: dict[int, bytes] = {msgid: bytes((cls.crc_extra,)) for msgid, cls in self._map.items()}

    # ------------------------------------------------------------ encode
    def _packer(self, msg: Any) -> tuple[Any, Callable[[Any], tuple], int, int]:
        cls = type(msg)
        spec = self._packers.get(cls)
        if spec is None:
            # The payload values in wire order, as the class's generated pack() lists them: arrays element
            # by element, char arrays as the raw bytes the constructor kept (pymavlink >= 2.4.41), else as set.
            alen = dict(zip(cls.ordered_fieldnames, cls.array_lengths))  # array_lengths is in wire order
            ftype = dict(zip(cls.fieldnames, cls.fieldtypes))
            items = []
            for name in cls.ordered_fieldnames:
                if ftype[name] == "char":
                    items.append(f"m._{name}_raw" if hasattr(msg, f"_{name}_raw") else f"m.{name}")
                elif alen[name]:
                    items.extend(f"m.{name}[{k}]" for k in range(alen[name]))
                else:
                    items.append(f"m.{name}")
            # Generated once per class from the dialect's own field names (identifiers), as pymavlink's
            # generator writes pack(): one tuple display, no per-field loop at run time.
            values = eval(f"lambda m: ({', '.join(items)},)")  # noqa: S307 - trusted, from the dialect module
            spec = self._packers[cls] = (cls.unpacker, values, cls.id, cls.crc_extra)
        return spec

    def pack(self, msg: Any, seq: int, sysid: int, compid: int) -> bytes:
        """One unsigned MAVLink 2 frame of ``msg``: pymavlink's ``msg.pack(mav)`` for that seq/sysid/compid."""
        unpacker, values, msgid, extra = self._packer(msg)
        payload = unpacker.pack(*values(msg)).rstrip(b"\x00") or b"\x00"  # MAVLink 2 trims trailing zeros
        head = _HEADER_V2.pack(0xFD, len(payload), 0, 0, seq, sysid, compid, msgid & 0xFFFF, msgid >> 16)
        body = head + payload
        return body + _CRC.pack(self._crc16(body[1:] + self._extra[msgid]))

    def framer(self, cls: type) -> Callable[..., bytes]:
        """``frame(seq, sysid, compid, *args)``: the frame :meth:`pack` makes of ``cls(*args)``, without the message.

        ``args`` in the constructor's order, with its defaults (extensions); arrays as sequences. At fleet scale
        the telemetry is most of the SITL's frames, and building a pymavlink message only to read its fields
        back cost as much as packing it. Classes with a char field are refused (ValueError): their constructor
        encodes the text, so those go through :meth:`pack`."""
        frame = self.framers.get(cls)
        if frame is not None:
            return frame
        ftype = dict(zip(cls.fieldnames, cls.fieldtypes))
        if "char" in ftype.values():
            raise ValueError(f"{cls.__name__} has a char field; pack the message instead")
        alen = dict(zip(cls.ordered_fieldnames, cls.array_lengths))  # array_lengths is in wire order
        params = inspect.signature(cls.__init__).parameters
        env: dict[str, Any] = {"S": cls.unpacker.pack, "HEAD": _HEADER_V2.pack, "CRC": _CRC.pack,
                               "crc16": self._crc16, "EXTRA": self._extra[cls.id]}
        args = []
        for name in cls.fieldnames:  # the constructor's order; f_ keeps a field called "type" or "id" a plain name
            default = params[name].default
            if default is inspect.Parameter.empty:
                args.append(f"f_{name}")
            else:
                env[f"d_{name}"] = default
                args.append(f"f_{name}=d_{name}")
        values = []
        for name in cls.ordered_fieldnames:  # the wire order, arrays element by element (as the class's pack())
            if alen[name]:
                values.extend(f"f_{name}[{k}]" for k in range(alen[name]))
            else:
                values.append(f"f_{name}")
        msgid = cls.id
        # Generated once per class from the dialect's own field names (identifiers), as _packer.
        code = (f"def frame(seq, sysid, compid, {', '.join(args)}):\n"
                f"    p = S({', '.join(values)}).rstrip(b'\\x00') or b'\\x00'\n"  # MAVLink 2 trims trailing zeros
                f"    b = HEAD(0xFD, len(p), 0, 0, seq, sysid, compid, {msgid & 0xFFFF}, {msgid >> 16}) + p\n"
                "    return b + CRC(crc16(b[1:] + EXTRA))\n")
        exec(code, env)  # noqa: S102 - trusted, from the dialect module
        frame = self.framers[cls] = env["frame"]
        return frame

    def frame_parts(self, msgid: int) -> tuple[Callable[..., bytes], Callable[..., bytes], Callable[..., int], bytes]:
        """``(head, crc, crc16, extra)``, what a hand-written packer of ``msgid`` needs to frame a payload ``p``
        (its trailing zeros trimmed) as :meth:`pack` does: ``b = head(0xFD, len(p), 0, 0, seq, sysid, compid,
        msgid & 0xFFFF, msgid >> 16) + p``, then ``b + crc(crc16(b[1:] + extra))``."""
        return _HEADER_V2.pack, _CRC.pack, self._crc16, self._extra[msgid]

    # ------------------------------------------------------------ decode
    def split(self, data: bytes) -> list[tuple[int, int, int, int, int]] | None:
        """``(start, length, msgid, header_len, payload_len)`` of every frame of a clean datagram, else None.

        Clean: MAVLink 1 or 2 frames back to back to the last byte, no incompat flag but signing, every
        msgid in the dialect, every CRC good. Signed frames keep their 13-byte signature in ``length``."""
        frames = []
        n, i = len(data), 0
        known, extra, crc16 = self._map, self._extra, self._crc16
        while i < n:
            stx = data[i]
            if stx == 0xFD:
                if n - i < 12:
                    return None
                plen, incompat = data[i + 1], data[i + 2]
                if incompat & ~_IFLAG_SIGNED:
                    return None
                hlen = 10
                total = 12 + plen + (_SIG_LEN if incompat else 0)
                msgid = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
            elif stx == _STX_V1:
                if n - i < 8:
                    return None
                plen, hlen = data[i + 1], 6
                total = 8 + plen
                msgid = data[i + 5]
            else:
                return None
            if i + total > n or msgid not in known:
                return None
            end = i + hlen + plen
            if crc16(data[i + 1:end] + extra[msgid]) != data[end] | (data[end + 1] << 8):
                return None
            frames.append((i, total, msgid, hlen, plen))
            i += total
        return frames

    def only(self, data: bytes, msgid: int) -> tuple | None:
        """The payload values (wire order, as ``cls.unpacker`` gives them) when ``data`` is exactly one clean
        unsigned MAVLink 2 frame of ``msgid`` (the checks of :meth:`split`), else None. The vehicles' offboard
        setpoints come one per datagram at 20 Hz each: those skip the frame list and the message object."""
        n = len(data)
        if (n < 12 or data[0] != 0xFD or data[2] or n != 12 + data[1] or data[7] != msgid & 0xFF
                or data[8] != (msgid >> 8) & 0xFF or data[9] != msgid >> 16):
            return None
        end = n - 2
        if self._crc16(data[1:end] + self._extra[msgid]) != data[end] | (data[end + 1] << 8):
            return None
        unpacker, size, zeros, _build = self._unpackers.get(msgid) or self._unpacker(msgid)
        plen = n - 12
        return unpacker.unpack(data[10:end] + zeros[plen:]) if plen < size else unpacker.unpack(data[10:10 + size])

    def _unpacker(self, msgid: int) -> tuple[Any, int, bytes, Callable[..., Any]]:
        cls = self._map[msgid]
        orders, lengths = cls.orders, cls.lengths
        chars = {i for i, f in enumerate(cls.native_format[1:]) if f in b"cs"}
        if sum(lengths) == len(lengths):  # no arrays: wire order -> field order
            items = [f"t[{orders[i]}]" for i in range(len(orders))]
            is_char = [orders[i] in chars for i in range(len(orders))]
        else:  # arrays: a list per array field, as MAVLink.decode builds it
            items, is_char = [], []
            for order in orders:
                tip, width = sum(lengths[:order]), lengths[order]
                char = order in chars
                items.append(f"t[{tip}]" if width == 1 or char else f"list(t[{tip}:{tip + width}])")
                is_char.append(char)
        # Generated once per class from the dialect's own field names (identifiers): see _packer.
        env = {"cls": cls, "new": object.__new__}
        if any(is_char):
            # char fields end at their first trailing NUL run (MAVLink.decode); the constructor keeps the raw
            # bytes and decodes the text, so it builds these messages
            items = [f"{x}.rstrip(b'\\x00')" if c else x for x, c in zip(items, is_char)]
            code = ("def build(t, header, buf, payload, crc):\n"
                    f"    m = cls({', '.join(items)})\n"
                    "    m._header, m._msgbuf, m._payload, m._crc = header, buf, payload, crc\n"
                    "    return m\n")
        else:
            # The constructor only stores its arguments and the class's constants: the attributes it would set
            # (names and order from a template instance), set directly, without the constructor's default
            # header object and calls (a third of the time; tests compare vars()).
            template = vars(cls(*([0] * len(cls.fieldnames))))
            fresh = {"_header": "header", "_msgbuf": "buf", "_payload": "payload", "_crc": "crc",
                     "_signed": "False", "_link_id": "None"}
            fields = dict(zip(cls.fieldnames, items))
            lines = ["def build(t, header, buf, payload, crc):", "    m = new(cls)"]
            for key in template:
                if key in fresh:
                    lines.append(f"    m.{key} = {fresh[key]}")
                elif key in fields:
                    lines.append(f"    m.{key} = {fields[key]}")
                else:
                    env[f"c_{key}"] = template[key]
                    lines.append(f"    m.{key} = c_{key}")
            code = "\n".join(lines + ["    return m", ""])
        exec(code, env)  # noqa: S102 - trusted, from the dialect module
        size = cls.unpacker.size
        spec = self._unpackers[msgid] = (cls.unpacker, size, bytes(size), env["build"])
        return spec

    def _header(self, msgid: int, incompat: int, compat: int, mlen: int, seq: int, sysid: int, compid: int) -> Any:
        h = object.__new__(self._header_cls)  # MAVLink_header.__init__'s attributes, in its order, without the call
        h.mlen, h.seq, h.srcSystem, h.srcComponent, h.msgId = mlen, seq, sysid, compid, msgid
        h.incompat_flags, h.compat_flags = incompat, compat
        return h

    def message(self, data: bytes, frame: tuple[int, int, int, int, int]) -> Any:
        """The pymavlink message of one frame of :meth:`split` (``_signed`` False: no key checked it here)."""
        start, total, msgid, hlen, plen = frame
        unpacker, size, zeros, build = self._unpackers.get(msgid) or self._unpacker(msgid)
        first = start + hlen
        end = first + plen
        if plen < size:  # MAVLink 2 trims trailing zeros; extensions absent in MAVLink 1
            values = unpacker.unpack(data[first:end] + zeros[plen:])
        else:
            values = unpacker.unpack(data[first:first + size])
        buf = bytearray(memoryview(data)[start:start + total])
        if hlen == 10:
            header = self._header(msgid, data[start + 2], data[start + 3], plen, data[start + 4], data[start + 5],
                                  data[start + 6])
        else:
            header = self._header(msgid, 0, 0, plen, data[start + 2], data[start + 3], data[start + 4])
        # the attributes MAVLink.decode sets, as it sets them (its payload slice starts at 6 for both versions)
        return build(values, header, buf, buf[6:len(buf) - (total - hlen - plen)], data[end] | (data[end + 1] << 8))
