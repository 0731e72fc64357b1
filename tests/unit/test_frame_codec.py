"""``sitl.wire.FrameCodec`` against pymavlink: the same bytes out, the same message objects in.

Every message class of both dialects the project speaks (``common``: the SITL; ``ardupilotmega``: the
bridge) is packed with random field values by pymavlink and by the codec, and the frames must be equal; each
frame is then decoded by ``MAVLink.decode`` and by the codec, and the messages must be equal field for field
(pymavlink's ``__eq__``: type, CRC, seq, source, every field) with the same header, payload and buffer.
"""

from __future__ import annotations

import random
import struct

import pytest
from pymavlink.dialects.v20 import ardupilotmega, common

from sitl.wire import FrameCodec

DIALECTS = {"common": common, "ardupilotmega": ardupilotmega}
_INT = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-2**15, 2**15 - 1), "uint16_t": (0, 2**16 - 1),
        "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1), "int64_t": (-2**63, 2**63 - 1),
        "uint64_t": (0, 2**64 - 1)}


def _value(rng: random.Random, ftype: str, zero: bool):
    if zero:  # trailing zeros are trimmed from MAVLink 2 payloads: exercise the trim and the zero padding
        return 0.0 if ftype in ("float", "double") else 0
    if ftype == "float":
        return struct.unpack("<f", struct.pack("<f", rng.uniform(-1e6, 1e6)))[0]  # representable in float32
    if ftype == "double":
        return rng.uniform(-1e9, 1e9)
    lo, hi = _INT[ftype]
    return rng.randint(lo, hi)


def random_message(cls, rng: random.Random):
    zero_tail = rng.random() < 0.3
    kwargs = {}
    alens = dict(zip(cls.ordered_fieldnames, cls.array_lengths))  # array_lengths is in wire order
    for k, (name, ftype) in enumerate(zip(cls.fieldnames, cls.fieldtypes)):
        alen = alens[name]
        zero = zero_tail and k >= len(cls.fieldnames) // 2
        if ftype == "char":
            width = max(alen, 1)
            text = bytes(rng.randint(0x21, 0x7E) for _ in range(rng.randint(0, width)))
            kwargs[name] = b"" if zero else text
        elif alen:
            kwargs[name] = [_value(rng, ftype, zero) for _ in range(alen)]
        else:
            kwargs[name] = _value(rng, ftype, zero)
    return cls(**kwargs)


@pytest.mark.parametrize("dialect", sorted(DIALECTS))
def test_pack_and_decode_match_pymavlink_on_every_message(dialect):
    mod = DIALECTS[dialect]
    codec = FrameCodec(mod)
    rng = random.Random(23)
    mav = mod.MAVLink(None, srcSystem=7, srcComponent=1)
    rx = mod.MAVLink(None)
    for cls in mod.mavlink_map.values():
        for _ in range(3):
            msg = random_message(cls, rng)
            mav.seq = rng.randint(0, 255)
            theirs = bytes(msg.pack(mav))
            ours = codec.pack(msg, mav.seq, 7, 1)
            assert ours == theirs, cls.msgname
            frames = codec.split(ours)
            assert frames is not None and len(frames) == 1, cls.msgname
            want, got = rx.decode(bytearray(theirs)), codec.message(ours, frames[0])
            assert type(got) is type(want) and got == want, cls.msgname
            assert got.get_msgbuf() == want.get_msgbuf() and got.get_payload() == want.get_payload(), cls.msgname
            assert vars(got.get_header()) == vars(want.get_header()), cls.msgname
            assert got.to_dict() == want.to_dict(), cls.msgname
            assert vars(got) == {**vars(want), "_header": got.get_header()}, cls.msgname  # every attribute


def test_split_takes_back_to_back_frames_of_both_versions_and_signed_ones():
    codec = FrameCodec(common)
    v2 = common.MAVLink(None, srcSystem=3, srcComponent=1)
    v1 = common.MAVLink(None, srcSystem=4, srcComponent=1)
    signed = common.MAVLink(None, srcSystem=5, srcComponent=1)
    signed.signing.secret_key, signed.signing.sign_outgoing, signed.signing.timestamp = bytes(range(32)), True, 1000
    hb = common.MAVLink_heartbeat_message(2, 12, 1, 0, 3, 3)
    att = common.MAVLink_attitude_message(10, 0.1, 0.2, 0.3, 0.0, 0.0, 0.5)
    data = bytes(hb.pack(v2)) + bytes(att.pack(v1, force_mavlink1=True)) + bytes(att.pack(signed))
    frames = codec.split(data)
    assert [(f[2], f[3]) for f in frames] == [(0, 10), (30, 6), (30, 10)]
    assert sum(f[1] for f in frames) == len(data)
    rx = common.MAVLink(None)
    for f in frames:
        buf = bytearray(data[f[0]:f[0] + f[1]])
        assert codec.message(data, f) == rx.decode(buf)
    assert codec.message(data, frames[1]).get_srcSystem() == 4 and codec.message(data, frames[2]).get_seq() == 0


@pytest.mark.parametrize("damage", ["truncated", "bad crc", "garbage before", "garbage after", "unknown msgid",
                                    "incompat flag", "empty"])
def test_split_refuses_anything_not_clean(damage):
    """Not clean → None, and the caller's robust (pymavlink) path decides what the bytes were."""
    codec = FrameCodec(common)
    mav = common.MAVLink(None, srcSystem=1, srcComponent=1)
    good = bytes(common.MAVLink_heartbeat_message(2, 12, 1, 0, 3, 3).pack(mav))
    assert codec.split(good) is not None
    bad = {"truncated": good[:-1], "bad crc": good[:-1] + bytes((good[-1] ^ 1,)), "garbage before": b"\x00" + good,
           "garbage after": good + b"\x00", "unknown msgid": good[:7] + b"\x39\x30\x00" + good[10:],
           "incompat flag": good[:2] + b"\x02" + good[3:], "empty": b""}[damage]
    assert codec.split(bad) == ([] if damage == "empty" else None)
